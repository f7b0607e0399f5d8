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
