"""`compare targets`: every bar of issue 6 from per-row run directories (smoke checkpoints)."""

from __future__ import annotations

import json
import shutil

import pytest

from compare.cli import main
from compare.targets import PARTS, TargetsError, evaluate, markdown, targets

TEST0 = "seeds:200000-200000"


@pytest.mark.slow
def test_targets_runs_every_row_checks_every_bar_and_resumes(tmp_path, world, use_smoke_checkpoints):
    out = tmp_path / "t"
    doc = targets(split=TEST0, episodes=3, out=out, parts=("path-following", "full-system"), progress=False,
                  log=lambda m: None)
    bars = {b["target"]: b for b in doc["targets"]}
    # the 15, the network alone beside the perturbation bar, per-step draws, the leak audit
    # (shown under ideal sensing); the classical part's 5 bars and 4 shown rows (not asked for: missing)
    assert len(bars) == 28
    assert {b["status"] for n, b in bars.items() if "lassical" in n} == {"missing"}
    assert all(b["status"] in ("pass", "fail", "missing") for b in bars.values())
    # a success bar is the run's own summary, and its status follows the threshold
    b = bars["Ours (all-from-path) success >= 80%"]
    s = json.loads((out / "path-following/all-from-path/ours/summary.json").read_text())["methods"]["ours"]
    assert b["value"] == s["success_rate"] and b["status"] == ("pass" if s["success_rate"] >= 0.8 else "fail")
    # a paired bar is over the same episodes
    g = bars["Ours beats GRU (5-from-path)"]
    assert g["episodes"] == 3 and g["status"] == ("pass" if g["ci95"][0] > 0 else "fail")
    assert doc["bootstrap"] == {"unit": "building", "resamples": 2000, "buildings": 1}
    # the sweeps were not asked for: their bars say missing, with a reason
    assert bars["Mapper free-space AP increases with the number of images"]["status"] == "missing"
    # the bars' table, then Table 1 (initial, open-loop, oracle, 5 policies x 4 settings) and Table 2
    # (initial and the 6 full-system rows) and Table 3 (the 7 ablation rows), each with its header and rule
    assert (out / "targets.md").read_text().count("\n|") == 30 + 25 + 9 + 9
    assert f"--episodes 3 --parts path-following,full-system --out {out}`" in (out / "targets.md").read_text()
    t1 = doc["tables"]["path-following"]["rows"]
    assert [r["method"] for r in t1[:3]] == ["initial", "open-loop", "oracle"] and len(t1) == 23
    assert all(r["episodes"] == 3 for r in t1) and len(doc["tables"]["full-system"]["rows"]) == 7
    shown = [b for n, b in bars.items() if n.startswith("(shown, not a bar of the issue)")]
    assert [b["runs"][1].rsplit("/", 1)[1] for b in shown] == [
        "ours-uncalibrated-perturbed", "ours-perturbed-step", "ours-uncalibrated-perturbed-step", "open-loop"]
    assert all(b["episodes"] == 3 and b["status"] in ("pass", "fail") for b in shown)
    step = json.loads((out / "path-following/all-from-path/ours-perturbed-step/config.json").read_text())
    assert step["config"]["perturbation"] == "step" and step["config"]["methods"] == ["ours-perturbed"]
    # a rerun keeps finished rows (same bytes) and a row run with other weights is run again
    before = (out / "targets.json").read_bytes()
    rows = (out / "path-following/5-from-path/gru/episodes.jsonl").read_bytes()  # wall times in it
    conf = out / "path-following/5-from-path/ours/config.json"
    c = json.loads(conf.read_text())
    next(iter(c["checkpoints"].values()))["sha256"] = "0" * 64
    conf.write_text(json.dumps(c))
    again = targets(split=TEST0, episodes=3, out=out, parts=("path-following", "full-system"), resume=True,
                    progress=False, log=lambda m: None)
    assert (out / "path-following/5-from-path/gru/episodes.jsonl").read_bytes() == rows
    assert json.loads(conf.read_text())["checkpoints"] != c["checkpoints"]
    assert (out / "targets.json").read_bytes() == before
    assert again["targets"] == doc["targets"]


def _row(path, success, buildings):
    import pandas as pd

    path.mkdir(parents=True)
    pd.DataFrame({"episode_id": [f"e{k:03d}" for k in range(len(success))], "building_seed": buildings,
                  "final_distance": [0 if s else 9 for s in success]}).to_parquet(path / "episodes.parquet")


def test_a_paired_bar_resamples_buildings_and_says_whether_it_is_significant(tmp_path):
    pf = tmp_path / "path-following"
    # ours wins in building 0 and ties in building 1
    _row(pf / "5-from-path/ours", [1] * 10 + [1, 0] * 5, [0] * 10 + [1] * 10)
    _row(pf / "5-from-path/gru", [0] * 10 + [1, 0] * 5, [0] * 10 + [1] * 10)
    _row(pf / "10-from-path/ours", [1, 0] * 10, [0] * 10 + [1] * 10)
    _row(pf / "10-from-path/gru", [1, 0] * 10, [0] * 10 + [1] * 10)
    bars = {b["target"]: b for b in evaluate(tmp_path)}
    b5, b10 = bars["Ours beats GRU (5-from-path)"], bars["Ours beats GRU (10-from-path)"]
    assert b5["value"] == pytest.approx(0.5) and b5["episodes"] == 20
    # two buildings, 0 or 1 of them won: the clustered interval reaches 0, the episode one would not
    assert b5["ci95"][0] == pytest.approx(0.0) and b5["significant"] is False and b5["status"] == "fail"
    assert b10["value"] == 0.0 and b10["ci95"] == [0.0, 0.0] and b10["significant"] is False
    assert "significant" not in bars["Ours beats GRU (all-from-path)"]  # missing rows
    md = markdown(list(bars.values()), "# t", {"unit": "building", "resamples": 2000, "buildings": 2})
    assert "two-stage bootstrap over 2 building(s), 2000 resamples" in md
    assert "| significant |" in md and "| 50.0% | [0.0%, 100.0%] | no |" in md


def test_missing_rows_make_missing_bars_not_errors(tmp_path):
    bars = evaluate(tmp_path)
    assert {b["status"] for b in bars} == {"missing"}
    assert "missing" in markdown(bars, "# t")


def test_bad_input_is_refused_before_anything_is_written(tmp_path, capsys):
    with pytest.raises(TargetsError, match="unknown part 'maps'"):
        targets(out=tmp_path / "a", parts=("maps",))
    with pytest.raises(TargetsError, match="--episodes 0"):
        targets(out=tmp_path / "a", episodes=0, parts=PARTS)
    with pytest.raises(TargetsError, match="--sensing 'noisy'"):
        targets(out=tmp_path / "a", parts=PARTS, sensing="noisy")
    assert not (tmp_path / "a").exists()
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "x").write_text("")
    with pytest.raises(TargetsError, match="--resume"):
        targets(out=tmp_path / "b", parts=PARTS)
    assert main(["targets", "--parts", "maps", "--out", str(tmp_path / "c")]) == 2
    assert "unknown part 'maps'" in capsys.readouterr().err
    assert main(["targets", "--split", "nowhere", "--out", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "c").exists() and not (tmp_path / "d").exists()


def test_a_sweep_bar_reads_the_sweep_document(tmp_path):
    d = tmp_path / "sweep-localization"
    d.mkdir()
    doc = {"values": [5, 10], "methods": {"learned": [0.7, 0.8], "sift": [0.6, 0.85]}}
    (d / "sweep.json").write_text(json.dumps(doc))
    b = next(b for b in evaluate(tmp_path) if b["target"].startswith("Synthesizer"))
    assert b["status"] == "fail" and b["value"] == pytest.approx([0.1, -0.05])
    doc["methods"]["sift"] = [0.6, 0.7]
    (d / "sweep.json").write_text(json.dumps(doc))
    b = next(b for b in evaluate(tmp_path) if b["target"].startswith("Synthesizer"))
    assert b["status"] == "pass"


def _classical_row(path, final, trajs, status=None):
    import pandas as pd

    path.mkdir(parents=True)
    n = len(final)
    pd.DataFrame({"episode_id": [f"e{k:03d}" for k in range(n)], "building_seed": [k % 2 for k in range(n)],
                  "final_distance": final, "status": status or ["ok"] * n,
                  "trajectory": [json.dumps(t) for t in trajs]}).to_parquet(path / "episodes.parquet")


def test_the_classical_bars_read_the_rows_trajectories(tmp_path):
    """The gap to oracle localization is paired over episodes; the position error, wrong fixes
    and replans come from the per-step records; at texture 0 one crashed episode fails the bar."""
    c = tmp_path / "classical"
    ok = {"actions": [0, 0], "loc": ["fix", "fix"], "loc_error_m": [0.02, 0.3],
          "fix_error_m": [0.01, 0.7], "replan": [None, "ok"]}
    more = {"actions": [0, 0], "loc": ["gated", "fix"], "loc_error_m": [0.05, 0.04],
            "fix_error_m": [None, 0.02], "replan": ["failed", "ok, no true way"]}
    _classical_row(c / "40-from-env/classical", [0, 9, 0, 0], [ok, more, ok, more])
    _classical_row(c / "40-from-env/classical-oracle-loc", [0, 0, 0, 0], [{}] * 4)
    _classical_row(c / "texture-0/classical", [0, 9], [ok, {"actions": [0, 0], "loc": []}],
                   status=["ok", "error"])
    bars = {b["target"]: b for b in evaluate(tmp_path)}
    gap = bars["Classical within 5% of classical-oracle-loc (40-from-env)"]
    assert gap["value"] == pytest.approx(0.25) and gap["status"] == "fail" and gap["episodes"] == 4
    err = bars["Classical: median per-step position error <= 10 cm"]
    assert err["value"] == pytest.approx(0.045) and err["status"] == "pass" and err["steps"] == 8
    wrong = bars["Classical: accepted fixes more than 0.5 m off <= 1%"]
    assert wrong["value"] == pytest.approx(2 / 6) and wrong["status"] == "fail" and wrong["fixes"] == 6
    rep = next(b for n, b in bars.items() if n.startswith("Classical: replans succeed"))
    assert rep["value"] == pytest.approx(2 / 4) and rep["replans"] == 4 and rep["status"] == "fail"
    bare = bars["Classical at texture richness 0: no crash, every step's outcome recorded"]
    assert bare["value"] == 0.5 and bare["status"] == "fail"
    md = markdown(list(bars.values()), "# t")
    assert "| 0.045 |" in md  # metres, not a percentage


@pytest.mark.slow
def test_the_classical_part_runs_its_rows(tmp_path, world):
    """`--parts classical` on 2 episodes: the four rows run (texture 0 included), each step's
    localization and any replan are recorded, and every classical bar has a value."""
    out = tmp_path / "t"
    doc = targets(split=TEST0, episodes=2, out=out, parts=("classical",), progress=False, log=lambda m: None)
    bars = {b["target"]: b for b in doc["targets"] if "lassical" in b["target"]}
    assert len(bars) == 9 and all(b["status"] in ("pass", "fail") for b in bars.values()), bars
    import pandas as pd

    df = pd.read_parquet(out / "classical/texture-0/classical/episodes.parquet")
    traj = [json.loads(t) for t in df["trajectory"]]
    assert len(df) == 2 and all(len(t["loc"]) == len(t["actions"]) == len(t["fix_error_m"]) for t in traj)
    conf = json.loads((out / "classical/texture-0/classical/config.json").read_text())
    assert conf["config"]["world"]["building"]["texture_richness"] == 0.0


def _oracle_row(path, finals, states):
    import pandas as pd

    path.mkdir(parents=True)
    n = len(finals)
    pd.DataFrame({"episode_id": [f"e{k:03d}" for k in range(n)], "building_seed": [k % 2 for k in range(n)],
                  "final_distance": finals, "actions_taken": [3] * n, "collisions": [0] * n,
                  "forward_failures": [1] * n,
                  "trajectory": [json.dumps({"states": s, "actions": [3, 3, 3]}) for s in states]}
                 ).to_parquet(path / "episodes.parquet")


def test_realistic_sensing_makes_the_leak_audit_and_the_per_step_drop_bars_and_checks_the_oracle(tmp_path):
    """Issue 42's bars: under ideal the audit and the network alone's per-step drop are shown;
    under realistic sensing they are bars, and the oracle must come out the same as under ideal
    sensing on every episode (with lattice actuation only)."""
    pf = tmp_path / "path-following" / "all-from-path"
    # the audit reads the leak under ideal: 4 of 4 against open loop's 1 of 4
    _row(pf / "frame-identity", [1, 1, 1, 1], [0, 0, 1, 1])
    _row(pf / "open-loop", [1, 0, 0, 0], [0, 0, 1, 1])
    ideal = {b["target"]: b for b in evaluate(tmp_path)}
    audit = ideal["(shown, not a bar of the issue) Leak audit: frame-identity within 3% of open-loop "
                  "(all-from-path, ideal sensing)"]
    assert audit["value"] == pytest.approx(0.75) and audit["status"] == "fail" and audit["episodes"] == 4
    assert not any(n.startswith("The oracle under") for n in ideal)
    real = {b["target"]: b for b in evaluate(tmp_path, sensing="realistic")}
    assert real["Leak audit: frame-identity within 3% of open-loop (all-from-path, realistic sensing)"][
        "status"] == "fail"
    assert any(n.startswith("a change drawn anew every step: the network alone") for n in real)
    oracle = "The oracle under realistic sensing equals the ideal oracle (every episode)"
    assert real[oracle]["status"] == "missing"
    walk = [[[0, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0]]]
    _oracle_row(pf / "oracle", [0, 0], walk)
    _oracle_row(tmp_path / "path-following" / "ideal-sensing" / "oracle", [0, 0], walk)
    b = {b["target"]: b for b in evaluate(tmp_path, sensing="realistic")}[oracle]
    assert b["value"] == 1.0 and b["status"] == "pass" and b["episodes"] == 2
    shutil.rmtree(tmp_path / "path-following" / "ideal-sensing" / "oracle")
    moved = [walk[0], [[0, 0, 0], [1, 1, 0]]]
    _oracle_row(tmp_path / "path-following" / "ideal-sensing" / "oracle", [0, 0], moved)
    b = {b["target"]: b for b in evaluate(tmp_path, sensing="realistic")}[oracle]
    assert b["value"] == 0.5 and b["status"] == "fail"  # one trajectory moved
    assert not any(n.startswith("The oracle under") for n in
                   (b["target"] for b in evaluate(tmp_path, sensing="realistic", actuation="drift")))


def test_targets_run_the_audit_and_under_realistic_sensing_the_ideal_oracle():
    from compare.targets import IDEAL_ORACLE, _rows
    from sim.sensing import DRIFT, IDEAL, REALISTIC

    ideal = dict(_rows({"task": "path-following"}, "val", 2, 0, None, IDEAL))
    assert "path-following/all-from-path/frame-identity" in ideal and IDEAL_ORACLE not in ideal
    real = dict(_rows({"task": "path-following"}, "val", 2, 0, None, REALISTIC))
    assert real[IDEAL_ORACLE].sensing == IDEAL and real[IDEAL_ORACLE].methods == ("oracle",)
    assert real["path-following/all-from-path/oracle"].sensing == REALISTIC
    assert IDEAL_ORACLE not in dict(_rows({"task": "path-following"}, "val", 2, 0, None, REALISTIC, DRIFT))
