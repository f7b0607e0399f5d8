"""The paper's Tables 1 and 2 from a targets directory's rows (`compare.paper_tables`)."""

from __future__ import annotations

import pandas as pd
import pytest

from compare.paper_tables import markdown, tables
from compare.targets import FULL, POLICIES, SETTINGS, _rows


def _row(path, final, buildings, start=None, taken=None):
    n = len(final)
    path.mkdir(parents=True)
    pd.DataFrame({"episode_id": [f"e{k:03d}" for k in range(n)], "building_seed": buildings,
                  "start_distance": start if start is not None else [10] * n, "final_distance": final,
                  "actions_taken": taken if taken is not None else [20] * n}
                 ).to_parquet(path / "episodes.parquet")


def test_tables_hold_the_shared_rows_each_setting_and_a_paired_column(tmp_path):
    pf, fs = tmp_path / "path-following", tmp_path / "full-system"
    b = [0] * 4 + [1] * 4
    _row(pf / "all-from-path/open-loop", [9, 9, 0, 9, 9, 9, 9, 0], b, start=[4, 6, 8, 10, 12, 14, 16, 18])
    _row(pf / "all-from-path/oracle", [0] * 8, b, taken=[10] * 8)
    _row(pf / "5-from-path/ours", [0, 0, 0, 0, 9, 9, 0, 0], b)
    _row(pf / "5-from-path/gru", [9, 9, 9, 9, 9, 9, 0, 0], b)  # ours wins the 4 of building 0
    _row(pf / "40-from-env/gru", [0] * 8, b)  # no ours at 40-from-env: no paired column
    _row(fs / "learned+ours", [0] * 8, b)
    _row(fs / "learned+open-loop", [9] * 8, b)
    t = tables(tmp_path, SETTINGS, POLICIES, FULL)
    rows = t["path-following"]["rows"]
    assert [(r["method"], r["setting"]) for r in rows] == [
        ("initial", None), ("open-loop", None), ("oracle", None), ("gru", "5-from-path"),
        ("gru", "40-from-env"), ("ours", "5-from-path")]
    init = rows[0]  # the start of the first row that ran
    assert init["mean_distance"] == pytest.approx(11.0) and init["success_rate"] == 0.0 and "spl" not in init
    assert rows[1]["success_rate"] == 0.25 and rows[1]["p75_distance"] == 9.0
    assert rows[2]["spl"] == pytest.approx(1.0)  # oracle: 10 actions on a 10-action shortest path
    gru5 = rows[3]
    assert gru5["versus"]["reference"] == "ours" and gru5["versus"]["episodes"] == 8
    assert gru5["versus"]["difference"] == pytest.approx(0.5)
    # one of two buildings won: the clustered interval reaches 0, so not significant
    assert gru5["versus"]["ci95"][0] == pytest.approx(0.0) and gru5["versus"]["significant"] is False
    assert "versus" not in rows[4] and "versus" not in rows[5]
    lo, hi = gru5["success_ci95"]
    assert lo <= gru5["success_rate"] <= hi
    full = t["full-system"]["rows"]
    assert [r["method"] for r in full] == ["initial", "learned+open-loop", "learned+ours"]
    assert full[1]["versus"]["difference"] == 1.0 and full[1]["versus"]["significant"] is True
    assert t["ablation"]["rows"] == []  # no ablation row ran
    md = "\n".join(markdown(t, {"unit": "building", "resamples": 2000, "buildings": 2}))
    assert "### Table 1: path following" in md and "### Table 2: full system" in md
    assert "| GRU | 5-from-path | 6.75 [" in md and "| 50.0 [0.0, 100.0] | 8 |" in md
    assert "| 100.0 [100.0, 100.0] * | 8 |" in md  # the significant full-system difference
    assert "two-stage bootstrap over 2 building(s), 2000 resamples" in md


def test_the_ablation_pairs_each_row_with_ours_on_the_same_observations(tmp_path):
    a = tmp_path / "path-following" / "all-from-path"
    b = [0, 0, 1, 1]
    _row(a / "ours", [0, 0, 0, 0], b)
    _row(a / "ours-paper", [0, 9, 0, 9], b)
    _row(a / "ours-perturbed", [0, 0, 9, 0], b)
    _row(a / "ours-uncalibrated-perturbed", [9, 9, 9, 9], b)
    t = tables(tmp_path, SETTINGS, POLICIES, FULL)["ablation"]["rows"]
    assert [(r["setting"], r["method"]) for r in t] == [
        ("clean", "ours-paper"), ("clean", "ours"), ("perturbed", "ours-uncalibrated-perturbed"),
        ("perturbed", "ours-perturbed")]
    assert t[0]["versus"]["reference"] == "ours" and t[0]["versus"]["difference"] == 0.5
    assert t[2]["versus"]["reference"] == "ours-perturbed" and t[2]["versus"]["difference"] == 0.75
    assert "versus" not in t[1] and "versus" not in t[3]
    md = "\n".join(markdown({"ablation": {"rows": t}}))
    assert "### Table 3: from the paper's policy to Ours" in md and "| Method | Observations |" in md
    assert "| Ours without start-view calibration | perturbed |" in md


def test_no_rows_no_tables(tmp_path):
    t = tables(tmp_path, SETTINGS, POLICIES, FULL)
    assert all(t[k]["rows"] == [] for k in ("path-following", "full-system", "ablation"))
    assert markdown(t) == []


def test_targets_run_the_oracle_once_beside_open_loop():
    dirs = [d for d, _ in _rows({"task": "path-following"}, "val", 2, 0, None)]
    assert [d for d in dirs if d.endswith(("/open-loop", "/oracle"))] == [
        "path-following/all-from-path/open-loop", "path-following/all-from-path/oracle"]


def test_two_sets_are_compared_row_by_row_over_the_episodes_both_ran(tmp_path):
    """Issue 42's one set or two: the rows both targets directories ran, paired."""
    from compare.paper_tables import compare_sets

    a, b = tmp_path / "ideal-set", tmp_path / "realistic-set"
    g = [0, 0, 1, 1]
    _row(a / "path-following/5-from-path/ours", [0, 0, 0, 0], g)
    _row(b / "path-following/5-from-path/ours", [0, 9, 0, 0], g)
    _row(a / "full-system/learned+ours", [0, 9, 9, 9], g)
    _row(b / "full-system/learned+ours", [0, 9, 9, 9], g)
    _row(a / "path-following/5-from-path/gru", [0, 0, 0, 0], g)  # only in one: left out
    rows = compare_sets(a, b)
    assert [r["run"] for r in rows] == ["full-system/learned+ours", "path-following/5-from-path/ours"]
    assert rows[0]["difference"] == 0.0 and rows[0]["ci95"] == [0.0, 0.0]
    assert rows[1]["difference"] == 0.25 and rows[1]["success_a"] == 1.0 and rows[1]["episodes"] == 4
    assert compare_sets(a, tmp_path / "none") == []
