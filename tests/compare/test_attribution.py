"""Stage attribution (issue 43): each pipeline's oracle substitutions in turn, paired gains that add
up to its gap to the upper bound, and the oracle rows of the full-system grid."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from compare import methods as M
from compare.attribution import CHAINS, attribution, chain_methods, sentences


def _frame(success: dict[str, list[int]]) -> pd.DataFrame:
    rows = [{"method": m, "episode_id": f"val/full-system/{i:05d}", "building_seed": 100000 + i // 5,
             "final_distance": 0.0 if ok else 9.0} for m, oks in success.items() for i, ok in enumerate(oks)]
    return pd.DataFrame(rows)


def test_the_gains_of_a_chain_add_up_to_its_gap_and_are_paired():
    n = 20
    df = _frame({"learned+ours": [1] * 4 + [0] * 16,  # 20%
                 "gt-map+ours": [1] * 12 + [0] * 8,  # 60%
                 "gt-map+oracle": [1] * n})  # 100%
    doc = attribution(df, resamples=500)
    learned = doc["pipelines"]["learned"]
    assert [r["method"] for r in learned["rows"]] == ["learned+ours", "gt-map+ours", "gt-map+oracle"]
    assert learned["gap"] == pytest.approx(0.8)
    gains = [r["gain"] for r in learned["rows"][1:]]
    assert gains == [pytest.approx(0.4), pytest.approx(0.4)] and sum(gains) == pytest.approx(learned["gap"])
    assert [r["share_of_gap"] for r in learned["rows"][1:]] == [pytest.approx(0.5)] * 2
    lo, hi = learned["rows"][1]["gain_ci95"]
    assert 0 < lo <= 0.4 <= hi  # paired: every episode's gain is 0 or 1
    assert doc["missing"] == {"classical": ["classical+classical", "gt-map+classical",
                                            "gt-map+classical-oracle-loc"]}
    assert "The learned pipeline (learned+ours, 20.0%) is 80.0 points" in sentences(doc)[0]
    assert json.dumps(attribution(df, resamples=500)) == json.dumps(doc)  # seeded


def test_every_row_the_chains_need_is_a_full_system_method():
    rows = chain_methods()
    assert set(rows) >= {start for start, _ in CHAINS.values()}
    assert all(M.is_full(m) for m in rows), [m for m in rows if not M.is_full(m)]
    assert {"gt-map+oracle", "gt-map+classical-oracle-loc"} <= set(M.EXTRA_FULL_METHODS)
    assert not {"gt-map+oracle"} & set(M.FULL_METHODS)  # opt-in: the default grid is unchanged


def test_the_oracle_executor_reaches_the_true_plans_goal_from_the_true_state(tmp_path, world):
    from compare.run import RunConfig, run

    s = run(RunConfig(setting="40-from-env", task="full-system", methods=("gt-map+oracle",), episodes=2,
                      split="seeds:200000-200000", p_fail=0.2), tmp_path / "run", progress=False)
    df = pd.read_parquet(tmp_path / "run" / "episodes.parquet")
    # it reads the state the environment exposes to its row only (else it could not act at all)
    assert (df["status"] == "ok").all() and (df["actions_taken"] > 0).all()
    assert s["methods"]["gt-map+oracle"]["success_rate"] == 1.0
