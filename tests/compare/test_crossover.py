"""Crossovers with intervals (issue 43): where one method overtakes another along a sweep's axis,
the bootstrap's paired draws, and the sentences."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from compare.crossover import CrossoverConfig, pair_crossover, sentence
from compare.errors import SweepError
from compare.metrics import bootstrap_counts, bootstrap_means
from compare.sweep import sweep_crossovers
from sim.config import ConfigError

VALUES = (5, 10, 20, 40, 80)


def test_bootstrap_counts_draw_what_bootstrap_means_draws():
    rng = np.random.default_rng(3)
    g, v = rng.integers(0, 7, size=53), rng.random(53)
    c = bootstrap_counts(g, n=500, seed=4)
    assert c.shape == (500, 53)
    # each resample draws as many episodes as its drawn buildings hold, the same as bootstrap_means
    np.testing.assert_allclose(c @ v / c.sum(1), bootstrap_means(v, g, n=500, seed=4), rtol=0, atol=1e-12)


def _cols(per_value, episodes=40):
    """Every episode scoring the value's fraction: every resample has the same means."""
    return np.tile(np.asarray(per_value, float), (episodes, 1))


def test_the_crossover_is_where_the_trailing_method_draws_level_interpolated_in_log_images():
    groups = np.repeat(np.arange(8), 5)
    a = _cols([0.6] * 5)
    b = _cols([0.2, 0.4, 0.5, 0.7, 0.9])  # b - a: -0.4, -0.2, -0.1, +0.1, +0.3
    r = pair_crossover(VALUES, a, b, groups, a="ours", b="classical", config=CrossoverConfig(resamples=200))
    assert r["leader"] == "ours" and r["trailing"] == "classical" and r["reached"]
    assert r["crossover"] == pytest.approx(np.sqrt(20 * 40), rel=1e-5)  # halfway between 20 and 40 in log
    assert r["ci95"] == [pytest.approx(np.sqrt(800), rel=1e-5)] * 2 and r["reached_fraction"] == 1.0
    assert not r["lower_censored"] and not r["upper_censored"]
    lin = pair_crossover(VALUES, a, b, groups, config=CrossoverConfig(resamples=200, scale="linear"))
    assert lin["crossover"] == pytest.approx(30.0)
    assert "`classical` draws level with or overtakes `ours` in success at 28 images" in sentence(r)
    assert r["lead_changes"] == 1 and "passes between" not in sentence(r)
    back = pair_crossover(VALUES, a, _cols([0.2, 0.7, 0.5, 0.7, 0.5]), groups, a="ours", b="classical",
                          config=CrossoverConfig(resamples=200))
    assert back["lead_changes"] == 4 and "the lead passes between them 4 times in [5, 80]" in sentence(back)


def test_a_leader_that_keeps_its_lead_is_not_overtaken_and_the_interval_says_beyond_the_axis():
    rng = np.random.default_rng(0)
    groups = np.repeat(np.arange(10), 20)
    a = (rng.random((200, 5)) < 0.7).astype(float)
    b = (rng.random((200, 5)) < 0.3).astype(float)
    r = pair_crossover(VALUES, a, b, groups, a="ours", b="gru")
    assert r["leader"] == "ours" and not r["reached"] and r["crossover"] is None
    assert r["upper_censored"] and r["ci95"][1] is None and r["reached_fraction"] < 0.05
    assert all(r["significant"])
    assert "`ours` leads `gru` in success over images 5-80 and is not overtaken there" in sentence(r)


def test_a_noisy_crossing_has_an_interval_around_it_and_the_direction_follows_the_leader():
    rng = np.random.default_rng(1)
    groups = np.repeat(np.arange(20), 30)
    p_a = np.array([0.8, 0.7, 0.5, 0.3, 0.2])  # a leads at first, b (flat 0.5) catches up near 20
    a = (rng.random((600, 5)) < p_a).astype(float)
    b = (rng.random((600, 5)) < 0.5).astype(float)
    r = pair_crossover(VALUES, b, a, groups, a="flat", b="falling")  # b of the pair leads here
    assert r["leader"] == "falling" and r["trailing"] == "flat" and r["reached"]
    lo, hi = r["ci95"]
    assert 10 <= lo <= r["crossover"] <= hi <= 40
    again = pair_crossover(VALUES, b, a, groups, a="flat", b="falling")
    assert again == r  # seeded: the same draws


def test_level_curves_have_no_leader():
    groups = np.repeat(np.arange(4), 5)
    r = pair_crossover(VALUES, _cols([0.5] * 5, 20), _cols([0.5] * 5, 20), groups, config=CrossoverConfig(
        resamples=100))
    assert r["leader"] is None and r["crossover"] is None and "level" in sentence(r)


def test_bad_config_and_mismatched_outcomes_are_one_line_errors():
    with pytest.raises(ConfigError, match="metric"):
        CrossoverConfig(metric="accuracy")
    with pytest.raises(ConfigError, match="resamples"):
        CrossoverConfig(resamples=5)
    with pytest.raises(SweepError, match="shapes"):
        pair_crossover(VALUES, np.zeros((3, 5)), np.zeros((3, 4)), [0, 0, 1])


def _fake_sweep(d, methods, success, *, axis="images", values=VALUES, config=None, diagnostics=None):
    """A path-following sweep directory: ``success[m][vi]`` the final distances of 12 episodes
    (None: the method did not run at that value)."""
    from compare.sweep.common import _fmt

    d.mkdir(parents=True)
    means = {m: [None if f is None else float(np.mean(np.asarray(f) <= 3)) for f in success[m]]
             for m in methods}
    (d / "sweep.json").write_text(json.dumps({
        "sweep": "path-following", "axis": axis, "values": list(values), "metric": "success_rate",
        "methods": means, "ci95": {m: [None] * len(values) for m in methods},
        "crossover": {"reference": "ours", "challenger": "classical"},
        "config": {"seed": 0, **(config or {})},
        "diagnostics": diagnostics or {}}))
    for vi, v in enumerate(values):
        rows = [{"method": m, "episode_id": f"test/path-following/{i:05d}", "building_seed": 200000 + i // 3,
                 "final_distance": float(success[m][vi][i]), "start_distance": 8.0, "actions_taken": 10}
                for m in methods if success[m][vi] is not None for i in range(12)]
        (d / "runs" / f"{axis}={_fmt(v)}").mkdir(parents=True)
        pd.DataFrame(rows).to_parquet(d / "runs" / f"{axis}={_fmt(v)}" / "episodes.parquet")


FAR, NEAR, HALF = [9.0] * 12, [0.0] * 12, [0.0] * 6 + [9.0] * 6
SUCCESS = {"ours": [NEAR, NEAR, HALF, HALF, HALF], "classical": [FAR, HALF, HALF, NEAR, NEAR],
           "open-loop": [HALF] * 5, "gru": [NEAR, None, NEAR, NEAR, NEAR]}


def test_a_sweep_directory_gives_every_pair_and_leaves_out_a_method_not_run_everywhere(tmp_path):
    _fake_sweep(tmp_path / "s", list(SUCCESS), SUCCESS)
    cfg = CrossoverConfig(resamples=200)
    r = sweep_crossovers(tmp_path / "s", config=cfg)
    assert [(p["a"], p["b"]) for p in r["pairs"]] == [("ours", "classical"), ("ours", "open-loop"),
                                                      ("classical", "open-loop")]
    assert list(r["not_compared"]) == ["gru"] and r["buildings"] == 4 and r["episodes"] == 12
    oc = r["pairs"][0]
    assert oc["leader"] == "ours" and oc["reached"] and oc["crossover"] == 20.0  # level at 20
    assert oc["sentence"].startswith(
        "`classical` draws level with or overtakes `ours` in success at 20 images")
    assert json.dumps(sweep_crossovers(tmp_path / "s", config=cfg)) == json.dumps(r)
    with pytest.raises(SweepError, match="no complete outcomes of 'gru'"):
        sweep_crossovers(tmp_path / "s", pairs=[("ours", "gru")], config=cfg)
    with pytest.raises(SweepError, match="no sweep.json"):
        sweep_crossovers(tmp_path / "missing")


def test_the_report_opens_with_where_learning_wins_from_the_sweep_file_alone(tmp_path):
    from compare.report import report

    _fake_sweep(tmp_path / "images", list(SUCCESS), SUCCESS)
    report([tmp_path / "images"], tmp_path / "r1", gif=False, episodes_per_figure=0)
    md = (tmp_path / "r1" / "report.md").read_text()
    assert md.startswith("# Navigation comparison report\n\n## Where learning wins\n")
    assert "`classical` draws level with or overtakes `ours` in success at 20 images" in md
    assert "| ours vs classical | ours | 20 [" in md
    assert (tmp_path / "r1" / "figures" / "answer-images.pdf").exists()
    tex = (tmp_path / "r1" / "tables.tex").read_text()
    assert "\\label{tab:crossovers-images}" in tex and "\\includegraphics" in tex
    # shipped as data: the sweep file with its crossovers and no runs gives the same section
    shipped = tmp_path / "shipped" / "images"
    shipped.mkdir(parents=True)
    doc = json.loads((tmp_path / "images" / "sweep.json").read_text())
    doc["crossovers"] = sweep_crossovers(tmp_path / "images")
    (shipped / "sweep.json").write_text(json.dumps(doc))
    report([shipped], tmp_path / "r2", gif=False, episodes_per_figure=0)
    md2 = (tmp_path / "r2" / "report.md").read_text()
    section = md.split("## Provenance")[0]
    assert md2.split("## Provenance")[0] == section


def test_image_sweeps_at_several_textures_give_the_win_map_and_a_texture_crossover_in_measured_units(
        tmp_path):
    from compare.report import report

    pair = {"ours": SUCCESS["ours"], "classical": SUCCESS["classical"]}
    _fake_sweep(tmp_path / "rich", list(pair), pair)  # the default texture richness (1.0)
    poor = {"ours": SUCCESS["ours"], "classical": [FAR] * 5}
    _fake_sweep(tmp_path / "poor", list(poor), poor, config={"texture_richness": [0.25]})
    tex_vals = (0.0, 0.25, 0.5, 0.75, 1.0)
    by_texture = {"ours": [HALF] * 5, "classical": [FAR, FAR, HALF, NEAR, NEAR]}
    _fake_sweep(tmp_path / "texture", list(by_texture), by_texture, axis="texture_richness", values=tex_vals,
                diagnostics={"classical": {"keypoints_per_view": [10, 60, 110, 160, 210],
                                           "points": [0, 500, 1000, 1500, 2000]}})
    report([tmp_path / "rich", tmp_path / "poor", tmp_path / "texture"], tmp_path / "r", gif=False,
           episodes_per_figure=0)
    md = (tmp_path / "r" / "report.md").read_text()
    assert "### Registered images x texture richness" in md
    # significant only where every episode differs the same way (a half-successful method's
    # episodes split by building): rich at 5 images, poor at 5 and 10
    assert ("Over 5 image counts x 2 texture richnesses (10 cells measured), `ours` has the significantly "
            "higher success in 3, `classical` in 0, and neither in 7.") in md
    assert (tmp_path / "r" / "figures" / "answer-images-x-texture.png").exists()
    # classical draws level at texture 0.5: 110 keypoints a view, 1000 map points
    assert ("In measured units the crossover lies at 110 SIFT keypoints per view (interval at most 10 to "
            "110) and 1000 points in the classical map (interval at most 0 to 1000).") in md


def test_each_sensing_mode_gets_its_own_win_map_and_its_own_cost(tmp_path):
    from compare.report import report

    pair = {"ours": SUCCESS["ours"], "classical": SUCCESS["classical"]}
    poor = {"ours": SUCCESS["ours"], "classical": [FAR] * 5}
    for mode in ("ideal", "realistic"):
        root = tmp_path / "answer" / mode
        _fake_sweep(root / "rich", list(pair), pair, config={"sensing": mode})
        _fake_sweep(root / "poor", list(poor), poor, config={"sensing": mode, "texture_richness": [0.25]})
        curve = {"hours": 1.0, "curve": [[0.5, 0.4], [1.0, 0.6]], "val": None}
        cost = {"training": {"learned": {"ours": curve}, "classical": None}, "eval_seconds_per_episode": {}}
        (root / "cost.json").write_text(json.dumps(cost))
    report([tmp_path / "answer"], tmp_path / "r", gif=False, episodes_per_figure=0)
    md = (tmp_path / "r" / "report.md").read_text()
    for mode in ("ideal", "realistic"):
        assert f"### Registered images x texture richness (path-following, {mode}, lattice)" in md
        assert f"### Cost of each side ({mode})" in md
        assert (tmp_path / "r" / "figures" / f"cost-training-{mode}.png").exists()
    maps = sorted(p.name for p in (tmp_path / "r" / "figures").glob("answer-images-x-texture*.png"))
    assert maps == ["answer-images-x-texture-path-following-ideal-lattice.png",
                    "answer-images-x-texture-path-following-realistic-lattice.png"]


def test_a_texture_sweep_without_a_crossover_still_states_its_range_in_measured_units(tmp_path):
    from compare.report import report

    tex_vals = (0.0, 0.5, 1.0)
    lead = {"ours": [HALF] * 3, "classical": [NEAR] * 3}
    _fake_sweep(tmp_path / "texture", list(lead), lead, axis="texture_richness", values=tex_vals,
                diagnostics={"classical": {"keypoints_per_view": [10, 110, 210], "points": [0, 1000, 2000]}})
    report([tmp_path / "texture"], tmp_path / "r", gif=False, episodes_per_figure=0)
    md = (tmp_path / "r" / "report.md").read_text()
    assert ("In measured units, texture richness 0 to 1 spans 10 to 210 SIFT keypoints per view and 0 to "
            "2000 points in the classical map.") in md
