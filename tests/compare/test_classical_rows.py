"""The classical ablation rows are the tuned executor with one part switched off or swapped."""

from __future__ import annotations

import pytest

from compare import methods as M
from sim.cache import Cache


@pytest.mark.parametrize("row, check", [
    ("classical-astar", lambda c: c.planner.planner == "lattice-astar"),
    ("classical-vo", lambda c: not c.tracker.fixes),
    ("classical-pnp-only", lambda c: not c.tracker.guided and not c.tracker.motion),
])
def test_an_ablation_row_changes_only_its_part(row, check, world, tmp_path):
    ctx = M.Context(world, Cache(tmp_path / "cache"), "40-from-env", None)
    base = M.path_factory("classical")[0](ctx)
    ex = M.path_factory(row)[0](ctx)
    assert check(ex.cfg) and not check(base.cfg)
    assert ex.cfg.sfm == base.cfg.sfm and ex.cfg.occupancy == base.cfg.occupancy  # the same map
    if row == "classical-astar":
        assert ex.planner.cfg.planner == "lattice-astar" and base.planner.cfg.planner == "rrtconnect"


def test_the_astar_planning_stage_is_opt_in_and_plans_on_the_same_map(tmp_path):
    """``classical-astar+EXECUTOR`` (issue 41's ablation planner) runs only when named; its plan
    comes from A* over the lattice on the SfM map the OMPL row plans on (one map, built once)."""
    import json

    import pandas as pd

    from compare.run import RunConfig, resolve_methods, run
    from sim.splits import resolve_buildings

    assert "classical-astar+classical" in M.EXTRA_FULL_METHODS
    assert not any(m.startswith("classical-astar+") for m in resolve_methods(None, "full-system"))
    assert resolve_methods("classical-astar+open-loop", "full-system") == ["classical-astar+open-loop"]
    seed = resolve_buildings("seeds:200000-200000", 1)[0].seed
    methods = ("classical+open-loop", "classical-astar+open-loop")
    run(RunConfig(setting="40-from-env", task="full-system", methods=methods, episodes=1,
                  split=f"seeds:{seed}-{seed}"), tmp_path / "f", progress=False)
    df = pd.read_parquet(tmp_path / "f" / "episodes.parquet").set_index("method")
    info = {m: json.loads(df.loc[m, "plan_info"]) for m in methods}
    assert info["classical-astar+open-loop"]["planner"] == "lattice-astar"
    assert info["classical+open-loop"]["planner"] == "rrtconnect"
    assert info["classical-astar+open-loop"]["points"] == info["classical+open-loop"]["points"]
    assert set(df["status"]) == {"ok"}
