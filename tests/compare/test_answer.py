"""``compare answer`` (issue 43): the sweeps of the answer, what they run, the executors decided on
val first, resumable into one directory that ``compare report`` renders."""

from __future__ import annotations

import json

import pytest

from compare.answer import AnswerConfig, answer, plan, ship
from compare.cli import main
from compare.errors import SweepError
from sim.config import ConfigError

SPLIT = "seeds:200000-200000"


def test_the_plan_holds_every_sweep_of_the_issue_on_its_split():
    cfg = AnswerConfig()
    items = {name: (kind, kw) for name, kind, kw in plan(cfg, ("learned+ours", "classical+classical"))}
    assert items["path-following-images"][1]["images"] == "5,10,20,40,80,160"
    assert items["path-following-images"][1]["episodes"] == 200
    assert items["path-following-texture-richness"][1]["texture_richness"] == "1.0,0.5,0.25,0.0"
    assert items["path-following-texture-repetition"][1]["texture_repetition"] == "0.0,0.5,1.0"
    assert items["path-following-p-fail"][1]["p_fail"] == "0.0,0.1,0.2,0.3"
    assert {n for n in items if n.startswith("path-following-images-texture-")} == {
        f"path-following-images-texture-{t}" for t in ("0.5", "0.25", "0")}
    assert items["full-system-images"] == ("full-system", items["full-system-images"][1])
    assert items["full-system-images"][1]["methods"] == "learned+ours,classical+classical"
    assert items["attribution-40-from-env"][0] == "run"
    assert all(kw.get("split", "test") == "test" for _, kw in items.values())
    assert set(items["path-following-images"][1]["methods"].split(",")) == {
        "classical", "classical-oracle-loc", "ours", "ours-paper", "gru", "open-loop", "oracle"}


def test_bad_configs_and_items_are_one_line_errors(tmp_path, capsys):
    with pytest.raises(ConfigError, match="images"):
        AnswerConfig(images=(0, 5))
    with pytest.raises(ConfigError, match="executors"):
        AnswerConfig(executors="best")
    with pytest.raises(ConfigError, match=r"split.*seeds:9-2.*is empty"):
        AnswerConfig(split="seeds:9-2")
    with pytest.raises(ConfigError, match="'train' is refused"):
        AnswerConfig(split="train")
    assert main(["answer", "--out", str(tmp_path / "a"), "--executors", "own", "--only", "nope",
                 "--split", SPLIT]) == 2
    assert "unknown answer item 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "a" / "answer.json").exists()


def test_an_unfinished_answer_does_not_ship(tmp_path):
    from sim.config import json_safe, to_dict

    with pytest.raises(SweepError, match="no answer to ship"):
        ship(tmp_path / "none", tmp_path / "dest")
    cfg = AnswerConfig(split=SPLIT, executors="own")
    (tmp_path / "a").mkdir()
    rows = [f"{p}+{e}" for p, e in (("learned", "ours"), ("classical", "classical"))]
    (tmp_path / "a" / "answer.json").write_text(json.dumps(
        {"config": json_safe(to_dict(cfg)), "executors": {"rows": rows}, "items": {}}))
    with pytest.raises(SweepError, match="not finished: path-following-images, "):
        ship(tmp_path / "a", tmp_path / "dest")
    assert not (tmp_path / "dest").exists() and not list(tmp_path.glob(".dest*"))


@pytest.mark.slow
def test_a_small_answer_runs_resumes_and_renders(tmp_path, use_smoke_checkpoints, cache_dir):
    from compare.report import report
    from sim.cache import Cache

    cfg = AnswerConfig(split=SPLIT, images=(5, 10), image_episodes=1, texture_richness=(0.0, 1.0),
                       texture_repetition=(0.0, 1.0), p_fail=(0.0, 0.2), axis_episodes=1, map_textures=(0.0,),
                       map_episodes=1, path_methods=("ours", "classical", "open-loop"), executors="val",
                       val_episodes=1, attribution_episodes=1)
    doc = answer(cfg, tmp_path / "ans", cache=Cache(cache_dir), progress=False, log=lambda m: None)
    assert set(doc["items"]) == {n for n, _, _ in plan(cfg, ())}
    assert len(doc["executors"]["rows"]) == 4 and doc["executors"]["run"].endswith("val-executors")
    val = json.loads((tmp_path / "ans" / "val-executors" / "config.json").read_text())["config"]
    assert val["split"] == "val"  # the decision reads val only
    first = (tmp_path / "ans" / "answer.json").read_bytes()
    answer(cfg, tmp_path / "ans", cache=Cache(cache_dir), progress=False, log=lambda m: None)  # resumed
    assert (tmp_path / "ans" / "answer.json").read_bytes() == first
    with pytest.raises(SweepError, match="another config"):
        answer(AnswerConfig(split=SPLIT, image_episodes=2), tmp_path / "ans", cache=Cache(cache_dir),
               progress=False)
    rep = report([tmp_path / "ans"], tmp_path / "report", gif=False, episodes_per_figure=0)
    md = (tmp_path / "report" / "report.md").read_text()
    assert "## Where learning wins" in md and "### Stage attribution" in md
    assert "### Registered images x texture richness" in md and rep["sweeps"]
    cost = json.loads((tmp_path / "ans" / "cost.json").read_text())
    assert set(cost["eval_seconds_per_episode"]) == {"5 images", "10 images"}
    assert "### Cost of each side" in md
    # shipped as data: no per-value runs, no trajectories, and the same section from it alone
    got = ship(tmp_path / "ans", tmp_path / "shipped" / "ans")
    assert got["items"] == len(plan(cfg, ()))
    assert not list((tmp_path / "shipped" / "ans").glob("*/runs"))
    import pandas as pd

    eps = pd.read_parquet(tmp_path / "shipped" / "ans" / "attribution-40-from-env" / "episodes.parquet")
    assert "trajectory" not in eps.columns and len(eps)
    report([tmp_path / "shipped" / "ans"], tmp_path / "report2", gif=False, episodes_per_figure=0)
    md2 = (tmp_path / "report2" / "report.md").read_text()
    section = md.split("## Provenance")[0].replace(str(tmp_path / "ans"), str(tmp_path / "shipped" / "ans"))
    assert md2.split("## Provenance")[0] == section


def test_the_training_cost_of_the_shipped_set_chains_each_fine_tune_after_its_base():
    from compare.cost import training_cost
    from learned.catalog import REPO_ROOT

    doc = training_cost(REPO_ROOT / "checkpoints")
    ours = doc["learned"]["ours"]
    assert ours["models"] == ["policy-ours", "policy-ours@40-from-env"]
    hours = [h for h, _ in ours["curve"]]
    assert hours == sorted(hours) and 0 < hours[-1] <= ours["hours"] + 1e-9
    base_h = json.loads((REPO_ROOT / "checkpoints" / "policy-ours.json").read_text())["wall_time_s"] / 3600
    assert min(h for h, _ in ours["curve"][-6:]) > base_h  # the fine-tune's points start after its base
    cl = doc["classical"]
    best = [v for _, v in cl["curve"]]
    assert best == sorted(best) and best[-1] == pytest.approx(cl["val_success"])
