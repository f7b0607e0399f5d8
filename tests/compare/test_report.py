"""`compare report`: every output from schema-correct inputs, determinism, bad input.

The inputs are small but real: trajectories are lattice rollouts on test building 0 with
forward failures drawn from a seeded generator, summaries come from ``compare.metrics``.
"""

from __future__ import annotations

import argparse
import json
import re

import numpy as np
import pandas as pd
import pytest

from compare import cli
from compare.commands.report import add_arguments
from compare.commands.report import run as cmd
from compare.metrics import bootstrap_info, summarize
from compare.report import (
    ReportError,
    choose_episodes,
    crossovers,
    full_order,
    path_order,
    report,
)
from sim.lattice import UNREACHABLE
from sim.metrics import SUCCESS_ACTIONS
from sim.types import FORWARD, LEFT, RIGHT, STAY

STEPS = 20
EXTRA = "my_pkg.mod:make"  # a researcher's row (underscore: must be escaped in LaTeX)


# --------------------------------------------------------------------------- fake inputs


def _episode(lat, k: int):
    """A start 14-18 actions from a goal node (deterministic in ``k``) and its optimal plan."""
    nodes = np.argwhere(lat.node_valid)  # (iy, ix)
    iy, ix = nodes[(k * 7919 + len(nodes) // 3) % len(nodes)]
    dist = lat.distances((int(ix), int(iy)))
    valid = lat.index(lat.valid_states())
    cand = valid[(dist[valid] >= 14) & (dist[valid] <= 18) & (dist[valid] < UNREACHABLE)]
    start = tuple(int(v) for v in lat.state_of(cand[k % len(cand)]))
    plan = lat.expert_plan(start, dist)
    return start, dist, plan, lat.rollout(start, plan)


def _execute(lat, start, dist, plan, fails, *, closed_loop: bool) -> dict:
    """Roll out ``STEPS`` steps: replay the plan (open loop) or act optimally from the true
    state (closed loop); a forward fails where ``fails`` says so."""
    opt = lat.optimal_actions(dist)
    s, states, acts, ff, col = start, [start], [], [], []
    for t in range(STEPS):
        i = int(lat.index(s))
        if closed_loop:
            a = STAY if dist[i] == 0 else next(a for a in (FORWARD, LEFT, RIGHT, STAY) if opt[i, a])
        else:
            a = plan[t] if t < len(plan) else STAY
        failed = bool(fails[t]) and a == FORWARD
        s, c = lat.step(s, a, fail=failed)
        states.append(s)
        acts.append(int(a))
        ff.append(failed)
        col.append(bool(c))
    return {"states": [list(x) for x in states], "actions": acts, "forward_failed": ff, "collided": col,
            "distance": [int(dist[lat.index(x)]) for x in states]}


def _rows(world, n_episodes: int, *, trajectories: bool = True, task: str = "path-following") -> list[dict]:
    lat = world.lattice
    rng = np.random.default_rng(0)
    rows = []
    for k in range(n_episodes):
        start, dist, plan, plan_states = _episode(lat, k)
        eid = f"test-{task}-{k:06d}"
        fails_a, fails_b = rng.random(STEPS) < 0.2, rng.random(STEPS) < 0.45
        runs = {"initial": None,
                "open-loop": _execute(lat, start, dist, plan, fails_a, closed_loop=False),
                "ours": _execute(lat, start, dist, plan, fails_a, closed_loop=True),
                "classical": _execute(lat, start, dist, plan, fails_b, closed_loop=k % 2 == 0),
                EXTRA: _execute(lat, start, dist, plan, fails_b, closed_loop=False)}
        for m, tr in runs.items():
            row = {"method": m, "episode_id": eid, "building_seed": int(world.building.seed),
                   "start_distance": int(dist[lat.index(start)]), "setting": "40-from-env",
                   "final_distance": int(tr["distance"][-1]) if tr else int(dist[lat.index(start)]),
                   "actions_taken": sum(a != STAY for a in tr["actions"]) if tr else 0,
                   "collisions": sum(tr["collided"]) if tr else 0,
                   "forward_failures": sum(tr["forward_failed"]) if tr else 0,
                   "wall_s": 0.01, "status": "ok", "reason": None, "diagnostics": None, "trajectory": None}
            if tr and trajectories:
                tr = {**tr, "plan_states": [list(s) for s in plan_states], "plan_ok": True,
                      "eta": list(np.linspace(1.0, len(plan), STEPS)) if m == "ours" else None,
                      "attention": None}
                row["trajectory"] = json.dumps(tr)
            if m == "classical":
                map_ok = k != 1  # one failed map
                row["diagnostics"] = json.dumps({
                    "fixes": 12 if map_ok else 0, "fix_failures": 8 if map_ok else 20, "replans": 1,
                    "replan_failures": k, "resyncs": 0, "map_ok": map_ok,
                    "map_reason": None if map_ok else "no points triangulated", "points": 2000,
                    "coverage": 0.2})
            rows.append(row)
    for r in rows:
        r["success"] = r["final_distance"] <= SUCCESS_ACTIONS
    return rows


def _write_run(path, rows: list[dict], *, task: str, setting: str = "40-from-env") -> None:
    path.mkdir(parents=True)
    df = pd.DataFrame(rows)
    df.to_parquet(path / "episodes.parquet", index=False)
    methods = {}
    for m in dict.fromkeys(df["method"]):
        d = df[df["method"] == m]
        methods[m] = summarize(d["final_distance"], d["start_distance"], d["actions_taken"], d["collisions"],
                               d["wall_s"], groups=d["building_seed"])
        methods[m]["errors"] = 0
    if "ours" in methods:
        methods["ours"]["vs_reference"] = {"reference": "open-loop", "difference": 0.25, "ci95": [0.05, 0.5],
                                           "significant": True}
    config = {"setting": setting, "task": task, "episodes": int(df["episode_id"].nunique()), "split": "test",
              "p_fail": 0.2, "seed": 0}
    summary = {"setting": setting, "task": task, "split": "test", "episodes": config["episodes"],
               "bootstrap": bootstrap_info(df["building_seed"]), "config": config,
               "versions": {"python": "3.11", "numpy": np.__version__},
               "git_commit": "0123abc", "methods": methods}
    (path / "summary.json").write_text(json.dumps(summary, indent=2))
    (path / "config.json").write_text(json.dumps({"config": config, "versions": summary["versions"],
                                                  "git_commit": "0123abc"}))


def _full_system_rows(n: int) -> list[dict]:
    rng = np.random.default_rng(1)
    rows = []
    methods = ["initial", "learned+open-loop", "learned+ours", "classical+classical", "classical+open-loop",
               "gt-map+ours", "learned+open-loop-no-noise"]
    for k in range(n):
        for m in methods:
            planner, _, executor = m.partition("+") if m != "initial" else (None, "", None)
            ok = not (planner == "classical" and k % 3 == 0)
            d = 17 if m == "initial" else int(rng.integers(0, 12))
            rows.append({"method": m, "episode_id": f"test-full-system-{k:06d}", "building_seed": 200000,
                         "start_distance": 17, "final_distance": d, "actions_taken": 15, "collisions": 0,
                         "forward_failures": 2, "wall_s": 0.1, "status": "ok", "reason": None,
                         "success": d <= SUCCESS_ACTIONS, "planner": planner or None,
                         "executor": executor or None,
                         "plan_ok": ok, "plan_reason": None if ok else "approximate solution only",
                         "plan_length": 17 if ok else 0})
    return rows


def _long_rows(n: int) -> list[dict]:
    rng = np.random.default_rng(2)
    return [{"method": m, "episode_id": f"test-long-{k:06d}", "building_seed": 200000, "start_distance": 34,
             "final_distance": 34 if m == "initial" else int(rng.integers(0, 25)), "actions_taken": 50,
             "collisions": 1, "wall_s": 0.1, "status": "ok"}
            for k in range(n) for m in ("initial", "open-loop", "ours", "classical")]


def _sweep(path, *, name="mapping", axis="images", maps: bool = False) -> None:
    path.mkdir(parents=True)
    values = [5, 10, 20, 40]
    doc = {"sweep": name, "axis": axis, "values": values, "metric": "free-space AP",
           "methods": {"learned": [0.40, 0.55, 0.62, 0.70], "classical": [0.10, 0.35, None, 0.80]},
           "ci95": {"learned": [[0.35, 0.45], [0.5, 0.6], [0.58, 0.66], [0.66, 0.74]],
                    "classical": [[0.05, 0.15], None, None, [0.75, 0.85]]},
           "crossover": {"learned-vs-classical": {"value": 30.0}},
           "diagnostics": {"classical": {"map_failures": [0.8, 0.4, 0.1, 0.0],
                                         "points": [100, 800, 1500, 3000]}},
           "config": {"split": "test"}, "versions": {"python": "3.11"}}
    (path / "sweep.json").write_text(json.dumps(doc))
    if maps:
        rng = np.random.default_rng(3)
        np.savez(path / "localization_maps.npz", quality=rng.random((4, 12, 16)),
                 extent=np.array([0.0, 0.0, 8.0, 6.0]),
                 ref_poses=np.array([[1, 1, 0], [4, 3, 1.57], [6, 5, 3.14]]),
                 contribution=rng.random((12, 16, 3)), building_seed=np.array(200000))


@pytest.fixture(scope="module")
def inputs(world, tmp_path_factory):
    root = tmp_path_factory.mktemp("report_inputs")
    _write_run(root / "all" / "path-following", _rows(world, 3), task="path-following")
    _write_run(root / "all" / "full-system", _full_system_rows(6), task="full-system")
    _write_run(root / "all" / "long", _long_rows(12), task="long")
    _write_run(root / "pf10", _rows(world, 3, trajectories=False), task="path-following",
               setting="10-from-path")
    _sweep(root / "mapping")
    _sweep(root / "localization", name="localization", axis="texture_richness", maps=True)
    _sweep(root / "loc-nomaps", name="localization", axis="texture_richness")
    return root


@pytest.fixture(scope="module")
def full_report(inputs, world):
    out = inputs / "report"
    doc = report([inputs / "all", inputs / "pf10", inputs / "mapping", inputs / "localization"], out)
    return out, doc


# --------------------------------------------------------------------------- outputs


@pytest.mark.slow
def test_every_output_is_written(full_report):
    out, doc = full_report
    for name in ("report.md", "report.html", "tables.tex", "report.json"):
        assert (out / name).stat().st_size > 0
    figs = out / "figures"
    stems = {p.stem for p in figs.glob("*.png")}
    assert {p.stem for p in figs.glob("*.pdf")} == stems
    assert any(s.startswith("sweep-mapping") for s in stems)
    assert any(s.startswith("long-final-distance") for s in stems)
    assert sum(s.startswith("trajectory-all-path-following") for s in stems) == 3  # --episodes-per-figure 3
    assert any(s.startswith("localization-quality") for s in stems)
    assert any(s.startswith("localization-contribution") for s in stems)
    gifs = sorted(figs.glob("*.gif"))
    assert len(gifs) == 2 and all(0 < g.stat().st_size <= 1_000_000 for g in gifs)
    assert all(p.stat().st_size > 0 for p in figs.iterdir())
    listed = json.loads((out / "report.json").read_text())
    assert listed["files"] == sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert doc["figures"] == listed["figures"] and doc["runs"][0] == "all-path-following"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".report.")]  # no temp folder left


@pytest.mark.slow
def test_html_is_self_contained(full_report):
    out, _ = full_report
    page = (out / "report.html").read_text()
    assert 'src="http' not in page and "<link" not in page and "<script" not in page
    pngs = len(list((out / "figures").glob("*.png")))
    assert page.count('src="data:image/png;base64,') == pngs
    assert page.count('src="data:image/gif;base64,') == 2
    md = (out / "report.md").read_text()
    assert all(f"]({f})" in md for f in json.loads((out / "report.json").read_text())["figures"])


@pytest.mark.slow
def test_tables_tex_follow_the_paper(full_report):
    out, _ = full_report
    tex = (out / "tables.tex").read_text()
    assert tex.count(r"\toprule") == tex.count(r"\bottomrule") >= 4  # Table 1, 2, its grid, long paths
    t1 = tex.split(r"\label{tab:path-following}")[1].split(r"\end{table}")[0]
    assert "Method & Mean & 75th & Success" in t1
    labels = [line.split(" & ")[0] for line in t1.splitlines() if line.endswith(r"\\") and " & " in line][1:]
    # paper order, then our rows, then the researcher's; image-free rows once, others per setting
    assert labels == ["Initial", "Open loop action execution", "Ours (10 from path)", "Ours (40 from env)",
                      "Classical (SfM + tracking + GTSAM + OMPL) (10 from path)",
                      "Classical (SfM + tracking + GTSAM + OMPL) (40 from env)",
                      r"my\_pkg.mod:make (10 from path)", r"my\_pkg.mod:make (40 from env)"]
    assert re.search(r"Initial & 1\d\.\d\d & 1\d\.\d & 0\.0 \[0\.0, 0\.0\] & -- \\\\", t1)
    assert re.search(r"Ours \(10 from path\) & .* & \+25\.0 \[5\.0, 50\.0\]\* \\\\", t1)
    t2 = tex.split(r"\label{tab:full-system}")[1].split(r"\end{table}")[0]
    assert t2.index("Initial") < t2.index("Learned mapper + planner / open loop") < t2.index(
        "Classical map (SfM) / classical") < t2.index("Ground-truth map / ours") < t2.index("(no noise)")
    assert "my_pkg" not in tex  # every underscore escaped


@pytest.mark.slow
def test_markdown_states_where_geometry_breaks(full_report):
    out, _ = full_report
    md = (out / "report.md").read_text()
    for section in ("## Provenance", "## Path following (Table 1)", "## Full system (Table 2)",
                    "## Long paths",
                    "## Factored experiments (sweeps)", "## Localization maps", "## Trajectories",
                    "## Where geometry breaks"):
        assert section in md
    assert "0123abc" in md and "40-from-env" in md
    assert "+25.0 [5.0, 50.0]* vs open-loop" in md  # the paired difference to the reference row, significant
    assert "* marks a significant one (its interval excludes 0)" in md
    assert "intervals: two-stage bootstrap: 1 building resampled" in md
    breaks = md.split("## Where geometry breaks")[1]
    # planted: classical's map failed in episode 1 of 3; fixes 12/8, 0/20, 12/8 -> 36 of 60 failed
    assert "classical (all-path-following): the map failed in 1 of 3 episodes (33.3%), most often: " \
           "no points triangulated." in breaks
    assert "Relocalization failed in 36 of 60 attempts (60.0%)." in breaks
    assert "Replanning failed 3 times (1.00 per episode, in 2 of 3 episodes)" in breaks
    assert "Planner classical (all-full-system) found no plan in 2 of 6 episodes (33.3%), most often: " \
           "approximate solution only." in breaks
    assert ("mapping sweep (mapping), classical: map_failures falls from 0.8 to 0 as images goes from "
            "5 to 40") in breaks
    assert "learned-vs-classical at images = 30" in md


# --------------------------------------------------------------------------- determinism, --out


@pytest.mark.slow
def test_same_inputs_same_bytes_and_rerun_in_place(inputs, world, tmp_path):
    dirs = [inputs / "all" / "path-following", inputs / "loc-nomaps"]
    a = report(dirs, tmp_path / "a", episodes_per_figure=1, gif=False)
    report(dirs, tmp_path / "b", episodes_per_figure=1, gif=False)
    for name in ("report.md", "tables.tex"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    md = (tmp_path / "a" / "report.md").read_text()
    assert "loc-nomaps: no localization_maps.npz, so no quality or contribution maps." in md
    assert len(a["figures"]) == 2  # the sweep and one trajectory
    report(dirs, tmp_path / "a", episodes_per_figure=1, gif=False)  # a report of the same inputs: replaced
    assert (tmp_path / "a" / "report.md").read_bytes() == (tmp_path / "b" / "report.md").read_bytes()
    with pytest.raises(ReportError, match="other inputs"):
        report(dirs[:1], tmp_path / "a", gif=False)


def test_out_with_other_files_is_refused(inputs, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ReportError, match="not a compare report"):
        report([inputs / "mapping"], out)
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


# --------------------------------------------------------------------------- bad input


def _corrupt(kind: str, root):
    d = root / kind
    root.mkdir(parents=True, exist_ok=True)
    if kind == "empty":
        d.mkdir()
    elif kind == "summary-json":
        d.mkdir()
        (d / "summary.json").write_text('{"methods": {"ours": ')
    elif kind == "summary-keys":
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"methods": {"ours": {"mean_distance": 1.0}}}))
    elif kind in ("no-parquet", "parquet"):
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"methods": {"ours": {
            "mean_distance": 1.0, "p75_distance": 1.0, "success_rate": 1.0, "success_ci95": [1, 1]}}}))
        if kind == "parquet":
            (d / "episodes.parquet").write_bytes(b"PAR1 truncated")
    elif kind == "sweep":
        d.mkdir()
        (d / "sweep.json").write_text(json.dumps({"sweep": "mapping", "axis": "images", "values": [5, 10],
                                                  "methods": {"learned": [0.5]}}))
    elif kind == "targets":
        d.mkdir()
        (d / "targets.json").write_text(json.dumps({"targets": "not a list"}))
    elif kind == "npz":
        _sweep(d)
        (d / "localization_maps.npz").write_bytes(b"PK\x03\x04 not a zip")
    return d


@pytest.mark.parametrize("kind,needle", [
    ("empty", "neither summary.json nor sweep.json"),
    ("summary-json", "not readable JSON"),
    ("summary-keys", "lacks p75_distance"),
    ("no-parquet", "no episodes.parquet"),
    ("parquet", "not a readable parquet"),
    ("sweep", "must have 2 numbers"),
    ("npz", "not a readable .npz"),
    ("targets", "not a compare targets file"),
])
def test_bad_input_is_one_line_and_writes_nothing(kind, needle, tmp_path):
    bad = _corrupt(kind, tmp_path / "in")
    out = tmp_path / "out"
    with pytest.raises(ReportError) as e:
        report([bad], out)
    msg = str(e.value)
    assert "\n" not in msg and needle in msg and str(bad) in msg
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["in"]


def test_command_line(inputs, tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    out = tmp_path / "r"
    args = parser.parse_args([str(inputs / "mapping"), "--out", str(out), "--no-gif",
                              "--episodes-per-figure", "0"])
    assert args.gif is False and args.episodes_per_figure == 0
    assert parser.parse_args(["x", "--out", "o"]).gif is True
    assert cmd(args) == 0 and (out / "report.html").exists()
    assert "wrote" in capsys.readouterr().out
    bad = parser.parse_args([str(tmp_path / "missing"), "--out", str(tmp_path / "r2")])
    with pytest.raises(ReportError, match="is not a directory"):
        cmd(bad)
    assert cli.main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r2")]) == 2  # one line
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("compare: error: ") and "missing" in err
    assert not (tmp_path / "r2").exists()


# --------------------------------------------------------------------------- pieces


def test_row_orders():
    assert path_order(["classical", "z:f", "ours", "initial", "oracle", "open-loop", "gru"]) == [
        "initial", "open-loop", "gru", "ours", "oracle", "classical", "z:f"]
    names = ["classical+ours", "learned+open-loop-no-noise", "initial", "learned+classical", "x"]
    assert full_order(names) == [
        "initial", "learned+classical", "classical+ours", "learned+open-loop-no-noise", "x"]


@pytest.mark.parametrize("crossover,expected", [
    (12.5, [("crossover", 12.5)]),
    ({"value": 20, "methods": ["learned", "classical"]}, [("learned vs classical", 20.0)]),
    ({"a-vs-b": 7, "c-vs-d": None}, [("a-vs-b", 7.0), ("c-vs-d", None)]),
    ({"a-vs-b": {"images": 15}}, [("a-vs-b", 15.0)]),
    (None, []),
])
def test_crossover_forms(crossover, expected):
    assert crossovers({"axis": "images", "crossover": crossover}) == expected


def test_sweep_crossover_is_labelled_by_its_methods_and_prefers_the_pair_analysis():
    c = {"classical_vs_learned": 5, "reference": "ours", "challenger": "classical", "compared": [5, 10]}
    assert crossovers({"axis": "images", "crossover": c}) == [("classical >= ours", 5.0)]
    c_none = dict(c, classical_vs_learned="not reached")
    assert crossovers({"axis": "images", "crossover": c_none}) == [("classical >= ours", None)]
    pair = {"a": "classical", "b": "ours", "leader": "classical", "trailing": "ours", "reached": False,
            "crossover": None}
    doc = {"axis": "images", "crossover": c, "crossovers": {"pairs": [pair]}}
    assert crossovers(doc) == [("ours reaches classical", None)]
    doc["crossovers"]["pairs"] = [dict(pair, reached=True, crossover=14.1)]
    assert crossovers(doc) == [("ours reaches classical", 14.1)]


def test_episode_choice_prefers_disagreement():
    rows = [{"method": m, "episode_id": e, "final_distance": d, "success": d <= 3, "trajectory": "{}"}
            for e, (a, b) in {"e0": (1, 1), "e1": (2, 9), "e2": (1, 2), "e3": (5, 5)}.items()
            for m, d in (("ours", a), ("classical", b))]
    df = pd.DataFrame(rows)
    assert choose_episodes(df, 1) == ["e1"]  # success differs
    assert choose_episodes(df, 3) == ["e1", "e2", "e0"]  # then final distance, then id order
    assert choose_episodes(df, 0) == [] and choose_episodes(df.drop(columns="trajectory"), 2) == []


def test_the_papers_rows_sit_beside_ours_with_their_own_labels():
    from compare.report.tables import full_order, method_label, path_order

    assert path_order(["ours", "gru", "ours-no-match", "ours-paper", "open-loop"]) == [
        "open-loop", "gru", "ours-paper", "ours", "ours-no-match"]
    assert method_label("ours-paper") == "Ours, the paper's method"
    assert method_label("learned-paper+ours-paper") == \
        "Learned mapper + planner (the paper's) / ours (the paper's)"
    got = full_order(["classical+ours", "learned-paper+ours-paper", "learned+ours",
                      "learned-paper+open-loop"])
    assert got == ["learned+ours", "learned-paper+open-loop", "learned-paper+ours-paper", "classical+ours"]


def test_the_leak_audit_is_a_line_not_a_table_row():
    """``frame-identity`` is printed as an audit sentence (leak or no leak) and kept out of the
    method rows."""
    from types import SimpleNamespace

    from compare.report.tables import audit_lines, path_rows

    def run(mode, fi, ol):
        sensed = {"sensing": {"mode": mode}} if mode else {}
        s = {"task": "path-following", "setting": "all-from-path", **sensed,
             "methods": {"open-loop": {"success_rate": ol, "mean_distance": 5.0},
                         "frame-identity": {"success_rate": fi, "mean_distance": 1.0}}}
        return SimpleNamespace(label=f"r-{mode}", summary=s, methods=s["methods"], setting="all-from-path",
                               task="path-following")

    ideal, real = run(None, 0.96, 0.40), run("realistic", 0.41, 0.40)
    lines = audit_lines([ideal, real])
    assert "ideal sensing" in lines[0] and "the frames leak the noise" in lines[0] and "+56.0" in lines[0]
    assert "realistic sensing" in lines[1] and "no leak" in lines[1]
    assert all(r.method != "frame-identity" for r in path_rows([ideal]))


def test_a_targets_directory_gives_the_papers_tables_a_figure_and_latex(tmp_path):
    """`compare report DIR` of a `compare targets` directory: its Tables 1-3 (Markdown and booktabs),
    the success-by-setting figure, the bars, and its sweeps as sweep sections."""
    from compare.paper_tables import tables
    from compare.targets import FULL, POLICIES, SETTINGS

    t = tmp_path / "targets-val"
    b = [0] * 4 + [1] * 4
    for rel, final in (("all-from-path/open-loop", [9, 0] * 4), ("all-from-path/ours", [0] * 8),
                       ("5-from-path/ours", [0, 9] * 4), ("5-from-path/gru", [9] * 8)):
        d = t / "path-following" / rel
        d.mkdir(parents=True)
        pd.DataFrame({"episode_id": [f"e{k}" for k in range(8)], "building_seed": b,
                      "start_distance": [12] * 8, "final_distance": final,
                      "actions_taken": [20] * 8}).to_parquet(d / "episodes.parquet")
    _sweep(t / "sweep-mapping")
    doc = {"split": "val", "episodes": 8, "parts": ["path-following"], "targets": [
        {"target": "Ours (5-from-path) success >= 44%", "kind": "success rate", "value": 0.5,
         "ci95": [0.25, 0.75], "threshold": 0.44, "status": "pass", "runs": []}],
        "bootstrap": bootstrap_info(b), "tables": tables(t, SETTINGS, POLICIES, FULL), "git_commit": "abc"}
    (t / "targets.json").write_text(json.dumps(doc))
    out = tmp_path / "rep"
    r = report([t], out, gif=False)
    assert r["targets"] == ["targets-val"] and r["sweeps"] == ["targets-val-sweep-mapping"]
    md = (out / "report.md").read_text()
    assert "## The paper's tables (targets-val: split val, 8 episodes a row)" in md
    assert "| GRU | 5-from-path | 9.00 [9.00, 9.00] | 9.0 | 0.0 [0.0, 0.0] | 0.000 | 50.0 [" in md
    assert "| Ours (5-from-path) success >= 44% | 50.0% | [25.0%, 75.0%] | - | 44.0% | pass |" in md
    assert "figures/targets-targets-val-table1.png" in md
    assert (out / "figures/targets-targets-val-table1.pdf").exists()
    assert md.index("## The paper's tables") < md.index("### mapping sweep (")
    tex = (out / "tables.tex").read_text()
    assert r"\label{tab:targets-targets-val-path-following}" in tex and r"Success \% [95\% CI]" in tex
    assert "| targets-val | targets | " in md  # provenance names it


def test_a_folder_of_answer_folders_expands_two_levels(tmp_path):
    from compare.report.load import load_inputs

    _sweep(tmp_path / "answer" / "ideal" / "mapping")
    _sweep(tmp_path / "answer" / "realistic" / "mapping")
    (tmp_path / "answer" / "notes").mkdir()
    got = load_inputs([tmp_path / "answer"])
    assert [s.label for s in got.sweeps] == ["answer-ideal-mapping", "answer-realistic-mapping"]
    (tmp_path / "empty" / "ideal").mkdir(parents=True)
    with pytest.raises(ReportError, match="two levels down"):
        load_inputs([tmp_path / "empty"])
