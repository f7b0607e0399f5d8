"""docs/results.md and the README's headline block are what ``compare.results_doc`` renders."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from compare import results_doc
from compare.results_doc import ResultsDocError

ROOT = Path(__file__).resolve().parents[2]


def _copy_inputs(tmp_path: Path) -> Path:
    shutil.copytree(ROOT / "bench", tmp_path / "bench")
    shutil.copy(ROOT / "README.md", tmp_path / "README.md")
    return tmp_path


@pytest.fixture
def old_targets(monkeypatch):
    """The files of the set shipped before (2026-12-21: no building bootstrap, no buildings, no
    tables, no selection recorded) as the rendered targets."""
    monkeypatch.setattr(results_doc, "TARGETS_DIR", Path("bench/targets-2026-12-21"))
    monkeypatch.setattr(results_doc, "TARGET_SPLITS", ("test", "seeds"))


def test_the_shipped_targets_are_the_fair_protocol_set_on_the_fifty_test_buildings():
    d = json.loads((ROOT / results_doc.TARGETS_DIR / "test" / "targets.json").read_text())
    assert d["split"] == "test" and d["episodes"] == 1000
    assert d["building_seeds"] == list(range(200010, 200060))
    assert d["bootstrap"] == {"unit": "building", "resamples": 2000, "buildings": 50}
    # what served each row: the selection shipped with the set, decided on val
    assert d["checkpoint_selection"]["serve"]["gru"]["all-from-path"] == "base"
    for name, card in d["checkpoints"].items():
        shipped = json.loads((ROOT / "checkpoints" / f"{name}.json").read_text())
        assert card["sha256"] == shipped["weights"]["sha256"], name
    md = results_doc.render_results(ROOT)
    assert "### Split `test`" in md and "#### Table 1: path following" in md
    assert ("except `ours` at 40-from-env, `gru` at all-from-path, `nearest-neighbor` at all-from-path "
            "(the base)") in md
    # the classical part ran on its own on the same split: the headline takes its bars
    head = results_doc.render_headline(ROOT)
    assert "| Classical: median per-step position error <= 10 cm | 1.04 cm | pass |" in head
    assert "--parts classical" in head


def test_repo_docs_equal_what_the_generator_renders():
    outs = results_doc.outputs(ROOT)
    assert set(outs) == {results_doc.RESULTS_MD, results_doc.README}
    for rel, text in outs.items():
        assert (ROOT / rel).read_text(encoding="utf-8") == text, f"{rel} is out of date: run `make results`"


def test_rendering_is_deterministic_and_reads_the_json(tmp_path):
    root = _copy_inputs(tmp_path)
    first = results_doc.render_results(root)
    assert results_doc.render_results(root) == first
    # A number changed in a bench file shows up in the document.
    p = root / "bench" / "learned.json"
    p.write_text(p.read_text().replace('"mapper_planner_ms_40": 13.1', '"mapper_planner_ms_40": 99.9'))
    changed = results_doc.render_results(root)
    assert "| mapper + planner, 40 images | 99.9" in changed
    assert "| mapper + planner, 40 images | 99.9" not in first


def test_targets_say_which_bootstrap_their_intervals_came_from(tmp_path, old_targets):
    import json

    root = _copy_inputs(tmp_path)
    before = results_doc.render_results(root)
    assert before.count("Intervals: 95% bootstrap over episodes (the file records no `bootstrap`).") == 2
    p = root / results_doc.TARGETS_DIR / "test" / "targets.json"
    d = json.loads(p.read_text())
    d["bootstrap"] = {"unit": "building", "resamples": 2000, "buildings": 50}
    paired = next(t for t in d["targets"] if t["kind"].startswith("paired difference"))
    paired["significant"] = True
    p.write_text(json.dumps(d))
    after = results_doc.render_results(root)
    assert ("Intervals: 95% two-stage bootstrap over 50 buildings, then episodes within each drawn "
            "building, 2,000 resamples") in after
    assert after.count("Intervals: 95% bootstrap over episodes") == 1  # the other split's file
    lo, hi = paired["ci95"]
    assert f"[{100 * lo:.1f}, {100 * hi:.1f}]*" in after
    assert "; intervals: 95% two-stage bootstrap over 50 buildings" in results_doc.render_headline(root)


def test_a_test_file_without_its_buildings_is_shown_as_the_old_test_buildings(tmp_path, old_targets):
    """The shipped targets on ``test`` ran when test was seeds 200000-200009 (they record no
    ``building_seeds``): they are labelled so, never as today's test split."""
    import json

    root = _copy_inputs(tmp_path)
    old = results_doc.render_results(root)
    label = "`seeds:200000-200009` (the test split until 2026-12-21)"
    assert f"### Split {label}" in old and label in results_doc.render_headline(root)
    p = root / results_doc.TARGETS_DIR / "test" / "targets.json"
    d = json.loads(p.read_text())
    d["building_seeds"] = list(range(200010, 200060))
    p.write_text(json.dumps(d))
    new = results_doc.render_results(root)
    assert "### Split `test`" in new and f"### Split {label}" not in new


def test_headline_block_is_replaced_between_markers():
    text = f"a\n{results_doc.HEADLINE_BEGIN}\nold\n{results_doc.HEADLINE_END}\nb\n"
    out = results_doc.replace_headline(text, "new\n")
    assert out == f"a\n{results_doc.HEADLINE_BEGIN}\nnew\n{results_doc.HEADLINE_END}\nb\n"
    with pytest.raises(ResultsDocError, match="README.md"):
        results_doc.replace_headline("no markers\n", "new\n")


@pytest.mark.parametrize("rel, content, match", [
    ("bench/sim.json", '{"batch": 64,', "not valid JSON"),
    ("bench/classical.json", '{"config": {}}', "missing field"),
    ("bench/train.json", "[1, 2]", "expected a JSON object"),
])
def test_malformed_file_raises_one_line_naming_it(tmp_path, rel, content, match):
    root = _copy_inputs(tmp_path)
    (root / rel).write_text(content)
    with pytest.raises(ResultsDocError, match=match) as e:
        results_doc.render_results(root)
    msg = str(e.value)
    assert msg.startswith(f"{rel}: ") and "\n" not in msg


def test_malformed_targets_and_cli_exit_status(tmp_path):
    root = _copy_inputs(tmp_path)
    rel = results_doc.TARGETS_DIR / "test" / "targets.json"
    (root / rel).write_text('{"split": "x"}')
    with pytest.raises(ResultsDocError, match=str(rel)):
        results_doc.render_headline(root)
    assert results_doc.main(["--root", str(root)]) == 2


def test_check_flags_a_hand_edit(tmp_path):
    root = _copy_inputs(tmp_path)
    assert results_doc.main(["--root", str(root)]) == 0
    assert results_doc.main(["--root", str(root), "--check"]) == 0
    md = root / results_doc.RESULTS_MD
    text = md.read_text()
    k = text.index("frames/s, 1 process | ") + len("frames/s, 1 process | ")  # a measured number
    md.write_text(text[:k] + str((int(text[k]) + 1) % 10) + text[k + 1:])
    assert results_doc.main(["--root", str(root), "--check"]) == 1


def test_imports_nothing_of_the_cli():
    code = "import sys, compare.results_doc; print(sorted(m for m in sys.modules if m.startswith('compare')))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    # the tables' renderer and the metrics it needs, nothing of the CLI or the runners
    assert out.stdout.strip() == ("['compare', 'compare.errors', 'compare.metrics', 'compare.paper_tables', "
                                  "'compare.results_doc']")


def test_the_classical_targets_section_renders_when_present(tmp_path):
    """`bench/targets-classical/test/targets.json` (written by `compare targets --parts classical`)
    gets its own section, with the bars' units: points, centimetres, rates with their counts."""
    from compare.results_doc import CLASSICAL_TARGETS, render_results
    from compare.targets import _bar

    root = _copy_inputs(tmp_path)
    shutil.rmtree(root / CLASSICAL_TARGETS.parent, ignore_errors=True)  # the shipped one, if any
    assert "classical pipeline's bars" not in render_results(root)
    bars = [_bar("gap", "success gap (oracle-loc - classical)", 0.05, ["a", "b"], 0.02, [0.0, 0.041], True,
                 significant=True, episodes=1000),
            _bar("err", "median per-step position error (m)", 0.10, ["a"], 0.0123, None, True, pct=False,
                 steps=20000, p90=0.05),
            _bar("wrong", "wrong-fix rate", 0.01, ["a"], 0.004, None, True, fixes=12345),
            _bar("replan", "replan success rate", 0.9, ["a"], 0.95, None, True, replans=200),
            _bar("bare", "episodes complete", 1.0, ["c"], 1.0, None, True, episodes=200),
            # a bar of a part not asked for (as the run lists it: missing) stays out of the table
            _bar("Ours (all-from-path) success >= 80%", "success rate", 0.8,
                 ["path-following/all-from-path/ours"], None, None, None)]
    doc = {"split": "test", "building_seeds": [200010], "episodes": 1000, "seed": 0, "parts": ["classical"],
           "bootstrap": {"unit": "building", "resamples": 2000, "buildings": 50}, "targets": bars,
           "skipped": {}, "checkpoints": {}, "git_commit": "abc1234"}
    (root / CLASSICAL_TARGETS).parent.mkdir(parents=True, exist_ok=True)
    (root / CLASSICAL_TARGETS).write_text(json.dumps(doc))
    md = render_results(root)
    assert "## The classical pipeline's bars" in md
    for cell in ("| gap | 2.0 points [0.0, 4.1]* | <= 5.0 points | pass |",
                 "| err | 1.23 cm (p90 5.00 cm, 20,000 steps) | <= 10 cm | pass |",
                 "| wrong | 0.4% of 12,345 fixes | <= 1.0% | pass |",
                 "| replan | 95.0% of 200 replans | >= 90.0% | pass |",
                 "| bare | 100.0% of 200 episodes | >= 100.0% | pass |"):
        assert cell in md, cell
    assert "compare targets --split test --episodes 1000 --parts classical" in md
    assert "Ours (all-from-path)" not in md.split("## The classical pipeline's bars")[1]


def test_a_targets_file_with_tables_renders_them(tmp_path, old_targets):
    """A targets file written since `compare targets` records the paper's tables shows them under its
    bars; the shipped files, written before, render as they did."""
    root = _copy_inputs(tmp_path)
    before = results_doc.render_results(root)
    assert "Table 1: path following" not in before
    p = root / results_doc.TARGETS_DIR / "test" / "targets.json"
    d = json.loads(p.read_text())
    row = {"method": "ours", "label": "Ours", "setting": "5-from-path",
           "run": "path-following/5-from-path/ours", "episodes": 1000, "mean_distance": 3.25,
           "mean_distance_ci95": [3.0, 3.5], "p75_distance": 4.0,
           "success_rate": 0.5, "success_ci95": [0.45, 0.55], "spl": 0.4}
    gru = {**row, "method": "gru", "label": "GRU", "success_rate": 0.25, "success_ci95": [0.2, 0.3],
           "versus": {"reference": "ours", "episodes": 1000, "difference": 0.25, "ci95": [0.2, 0.3],
                      "significant": True}}
    d["tables"] = {"path-following": {"settings": ["5-from-path"], "reference": "ours", "rows": [gru, row]},
                   "full-system": {"settings": ["40-from-env"], "reference": "learned+ours", "rows": []}}
    p.write_text(json.dumps(d))
    after = results_doc.render_results(root)
    assert "#### Table 1: path following" in after and "Table 2" not in after
    assert ("| GRU | 5-from-path | 3.25 [3.00, 3.50] | 4.0 | 25.0 [20.0, 30.0] | 0.400 | 25.0 [20.0, 30.0] * "
            "| 1000 |") in after


def test_a_targets_file_says_which_rows_served_their_base(tmp_path, old_targets):
    root = _copy_inputs(tmp_path)
    p = root / results_doc.TARGETS_DIR / "test" / "targets.json"
    d = json.loads(p.read_text())
    assert "Base or fine-tune per setting" not in results_doc.render_results(root)  # files before it
    d["checkpoint_selection"] = {"path": "/x/checkpoints/selection.json", "sha256": "ab" * 32, "rule": "r",
                                 "serve": {"ours": {"all-from-path": "fine-tune"},
                                           "gru": {"all-from-path": "base", "5-from-path": "fine-tune"}}}
    p.write_text(json.dumps(d))
    assert ("Base or fine-tune per setting as `checkpoints/selection.json` (SHA-256 `abababababab`) decided "
            "on val: every row its setting's fine-tune except `gru` at all-from-path (the base).") \
        in results_doc.render_results(root)


def test_the_sensing_modes_render_beside_ideal_and_a_file_in_the_wrong_place_is_refused(tmp_path):
    """Issue 42: `compare targets --sensing realistic [--actuation drift]` on test renders its
    bars, and Tables 1 and 2 side by side with ideal (one success column per mode)."""
    root = _copy_inputs(tmp_path)
    assert "under realistic sensing" not in results_doc.render_results(root)
    ideal = json.loads((root / results_doc.TARGETS_DIR / "test" / "targets.json").read_text())
    ours = next(r for r in ideal["tables"]["path-following"]["rows"]
                if r["method"] == "ours" and r["setting"] == "all-from-path")
    mine = {**ours, "success_rate": 0.5, "success_ci95": [0.45, 0.55]}
    label, _, _, rel = results_doc.SENSING_TARGETS[0]
    doc = {**ideal, "sensing": {"mode": "realistic"}, "actuation": {"mode": "lattice"},
           "tables": {"path-following": {"rows": [mine]}}}
    (root / rel).parent.mkdir(parents=True)
    (root / rel).write_text(json.dumps(doc))
    md = results_doc.render_results(root)
    assert "## The paper's tables under realistic sensing and drift (issue 42)" in md
    assert "| Method | Setting | ideal: success % [95% CI] | realistic: success % [95% CI] |" in md
    lo, hi = (100 * v for v in ours["success_ci95"])
    assert (f"| Ours | all-from-path | {100 * ours['success_rate']:.1f} [{lo:.1f}, {hi:.1f}] | "
            f"50.0 [45.0, 55.0] |") in md
    assert "| Oracle (true state) | any |" in md and "## The paper's bars under realistic sensing" in md
    doc["sensing"] = {"mode": "ideal"}
    (root / rel).write_text(json.dumps(doc))
    with pytest.raises(ResultsDocError, match="ran under sensing 'ideal' and actuation 'lattice', not "
                                              "'realistic' and 'lattice'"):
        results_doc.render_results(root)


def _answer_folder(d: Path, sensing: str, actuation: str = "lattice", *, texture: bool = False) -> None:
    """What ``compare answer`` ships: its record and sweep files with their crossovers, no runs."""
    from compare.sweep import sweep_crossovers
    from tests.compare.test_crossover import FAR, HALF, NEAR, SUCCESS, _fake_sweep

    config = {"split": "test", "image_episodes": 12, "axis_episodes": 12, "map_episodes": 12,
              "val_episodes": 12, "attribution_episodes": 0, "executors": "val", "seed": 0,
              "sensing": sensing, "actuation": actuation}
    d.mkdir(parents=True)
    (d / "answer.json").write_text(json.dumps({"format": "navcompare-answer/1", "config": config,
                                               "git_commit": "0123456789abcdef"}))
    sweeps = {"path-following-images": ({"ours": SUCCESS["ours"], "classical": SUCCESS["classical"]}, {})}
    if texture:
        sweeps["path-following-texture-richness"] = (
            {"ours": [HALF] * 5, "classical": [FAR, FAR, HALF, NEAR, NEAR]},
            {"axis": "texture_richness", "values": (0.0, 0.25, 0.5, 0.75, 1.0),
             "diagnostics": {"classical": {"keypoints_per_view": [10, 60, 110, 160, 210],
                                           "points": [0, 500, 1000, 1500, 2000]}}})
    for name, (success, kw) in sweeps.items():
        _fake_sweep(d / name, list(success), success, config={"sensing": sensing, "split": "test"}, **kw)
        doc = json.loads((d / name / "sweep.json").read_text())
        doc["crossovers"] = sweep_crossovers(d / name)
        shutil.rmtree(d / name / "runs")
        (d / name / "sweep.json").write_text(json.dumps(doc))


def test_the_answer_renders_into_results_and_the_readme_from_the_shipped_files(tmp_path):
    root = _copy_inputs(tmp_path)
    md0, block0, figs0 = results_doc.render_answer(root)
    assert md0 == [] and figs0 == {}
    assert block0.startswith("Where learning wins is not measured yet: `compare answer")
    _answer_folder(root / "bench/answer/ideal", "ideal")
    _answer_folder(root / "bench/answer/realistic", "realistic", texture=True)
    assert results_doc.main(["--root", str(root)]) == 0
    md = (root / results_doc.RESULTS_MD).read_text()
    assert "## Where learning wins (`compare answer`, issue 43)" in md
    assert "### Mode: ideal\n" in md and "### Mode: realistic\n" in md
    assert ("*Produced by `compare answer --out bench/answer/realistic --split test --episodes 12 "
            "--axis-episodes 12 --map-episodes 12 --val-episodes 12 --attribution-episodes 0 --executors val "
            "--seed 0 --sensing realistic` at commit `0123456`.*") in md
    for name in ("answer-ideal-path-following-images.png", "answer-realistic-path-following-images.png"):
        assert f"(figures/{name})" in md and (root / "docs/figures" / name).stat().st_size > 0
    readme = (root / "README.md").read_text()
    block = readme.split(results_doc.ANSWER_BEGIN)[1].split(results_doc.ANSWER_END)[0]
    # the most realistic mode measured; its figure; the images and the texture sentence, in units
    assert "under **realistic** sensing, split `test`" in block
    assert "![" in block and "(docs/figures/answer-realistic-path-following-images.png)" in block
    assert ("- Success over images 5-80: `ours` 50-100%, `classical` 0-100%. `classical` draws level with or "
            "overtakes `ours` in success at 20 images") in block
    assert "#### The sweeps in numbers" in md
    assert "| ours | 100.0% | 100.0% | 50.0% | 50.0% | 50.0% |" in md
    assert "In measured units the crossover lies at 110 SIFT keypoints per view" in block
    # same files, same bytes (figures included); a changed figure is out of date
    assert results_doc.main(["--root", str(root), "--check"]) == 0
    (root / "docs/figures/answer-ideal-path-following-images.png").write_bytes(b"x")
    assert results_doc.main(["--root", str(root), "--check"]) == 1
    # a folder whose record ran in another mode is refused, naming it
    rec = root / "bench/answer/ideal/answer.json"
    rec.write_text(rec.read_text().replace('"sensing": "ideal"', '"sensing": "realistic"'))
    with pytest.raises(ResultsDocError, match="bench/answer.*not 'ideal' and 'lattice' as its folder"):
        results_doc.render_answer(root)
