"""`compare run` with every method (smoke checkpoints): the end-to-end files, batched learned
evaluation equal to the one-episode executor, workers, and missing or corrupt checkpoints."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from compare.cli import main
from compare.methods import FULL_METHODS, PATH_METHODS
from compare.run import TIMING_COLUMNS, RunConfig, RunError, run

TEST0 = "seeds:200000-200000"


def _rows(path):
    df = pd.read_parquet(path / "episodes.parquet")
    return df.drop(columns=[c for c in df.columns if c in TIMING_COLUMNS])


@pytest.mark.slow
def test_batched_learned_rows_equal_the_one_episode_executor(tmp_path, world, use_smoke_checkpoints):
    kw = dict(setting="10-from-path", methods=("ours", "gru", "learned-action", "nearest-neighbor"),
              episodes=4, split=TEST0)
    run(RunConfig(**kw), tmp_path / "batched", progress=False)
    run(RunConfig(**kw, batched=False), tmp_path / "single", progress=False)
    a, b = _rows(tmp_path / "batched"), _rows(tmp_path / "single")
    for col in ("method", "episode_id", "final_distance", "actions_taken", "collisions", "forward_failures"):
        assert a[col].tolist() == b[col].tolist(), col
    for ta, tb in zip(a["trajectory"], b["trajectory"], strict=True):
        ta, tb = json.loads(ta), json.loads(tb)
        for k in ("states", "actions", "forward_failed", "collided", "distance"):
            assert ta[k] == tb[k], k
        np.testing.assert_allclose(ta["eta"], tb["eta"], atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("actuation", ["lattice", "drift"])
def test_batched_rows_equal_the_one_episode_executor_when_sensed(tmp_path, world, use_smoke_checkpoints,
                                                                 actuation):
    """Realistic sensing (and drift): the batch renders every view live from the episode's noise
    seed and step and the registered images as the run does, so its trajectories are the
    environment's, bit for bit; the calibrated ``ours`` runs one episode at a time."""
    from compare.run import batched_methods
    from sim.sensing import ACTUATION_PRESETS, REALISTIC

    kw = dict(setting="10-from-path", methods=("gru", "ours-no-calibration"), episodes=2,
              split=TEST0, sensing=REALISTIC, actuation=ACTUATION_PRESETS[actuation])
    assert batched_methods(RunConfig(**kw)) == set(kw["methods"])
    assert "ours" not in batched_methods(RunConfig(**{**kw, "methods": ("ours",)}))
    run(RunConfig(**kw), tmp_path / "batched", progress=False)
    run(RunConfig(**kw, batched=False), tmp_path / "single", progress=False)
    a, b = _rows(tmp_path / "batched"), _rows(tmp_path / "single")
    for col in ("method", "episode_id", "final_distance", "actions_taken", "collisions", "forward_failures"):
        assert a[col].tolist() == b[col].tolist(), col
    for ta, tb in zip(a["trajectory"], b["trajectory"], strict=True):
        ta, tb = json.loads(ta), json.loads(tb)
        for k in ("states", "actions", "forward_failed", "collided", "distance"):
            assert ta[k] == tb[k], k


@pytest.mark.slow
def test_end_to_end_every_method_two_buildings(tmp_path, world, use_smoke_checkpoints, capsys):
    out = tmp_path / "run"
    argv = ["run", "--setting", "40-from-env", "--task", "all", "--episodes", "2",
            "--split", "seeds:200000-200001", "--workers", "1",  # in process: the pool has its own tests
            "--out", str(out)]
    assert main(argv) == 0
    for task, names in (("path-following", PATH_METHODS), ("full-system", FULL_METHODS),
                        ("long", PATH_METHODS)):
        d = out / task
        for f in ("episodes.parquet", "summary.json", "config.json"):
            assert (d / f).stat().st_size > 0, (task, f)
        s = json.loads((d / "summary.json").read_text())
        assert s["task"] == task and s["episodes"] == 2
        assert set(s["methods"]) == set(names)
        df = pd.read_parquet(d / "episodes.parquet")
        assert set(df["building_seed"]) == {200000, 200001}
        assert df["trajectory"].notna().sum() == len(df) - (2 if "initial" in names else 0)
        if task == "full-system":
            assert {"planner", "executor", "plan_ok", "plan_reason"} <= set(df.columns)
            gt = df[df["method"] == "gt-map+open-loop"]
            assert gt["plan_ok"].all()
        conf = json.loads((d / "config.json").read_text())
        ours = "policy-ours@env"  # the env family's model (no selection file), never the all-from-path one
        assert ours in conf["checkpoints"] and conf["checkpoints"][ours]["sha256"]
        assert "policy-ours" not in conf["checkpoints"]
        assert ours in {v["checkpoint"] for v in conf["checkpoint_served"].values()}  # or PLANNER+ours
        assert conf["checkpoints"]["classical"]["values"] == "defaults"  # no tuned card in the smoke set
        if task == "path-following":  # the classical map apart from the executor's time
            c = s["methods"]["classical"]
            assert 0 < c["wall_executor_s_per_episode"] <= c["wall_s_per_episode"]
            row = df[df["method"] == "classical"].iloc[0]
            assert len(json.loads(row["step_ms"])) == len(json.loads(row["trajectory"])["loc"])
    printed = capsys.readouterr().out
    assert "learned+open-loop-no-noise" in printed and "classical-oracle-loc" in printed
    rep = tmp_path / "report"
    assert main(["report", str(out), "--out", str(rep), "--episodes-per-figure", "1", "--no-gif"]) == 0
    for f in ("report.md", "report.html", "tables.tex"):
        assert (rep / f).stat().st_size > 0, f
    assert list((rep / "figures").glob("*.png")) and list((rep / "figures").glob("*.pdf"))


def test_missing_or_corrupt_checkpoint_is_a_one_line_error(tmp_path, capsys, smoke_checkpoints):
    import shutil

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    (ck / "policy-gru.pt").unlink()
    (ck / "policy-gru@10-from-path.pt").unlink()  # what gru loads for 10-from-path when it is there
    out = tmp_path / "o"
    argv = ["run", "--setting", "10-from-path", "--episodes", "1", "--split", TEST0, "--checkpoints", str(ck)]
    assert main([*argv, "--methods", "gru", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "policy-gru" in err and "make checkpoints" in err
    assert not out.exists()
    w = ck / "policy-ours@10-from-path.pt"  # what a 10-from-path run loads for ours
    w.write_bytes(w.read_bytes()[:100])  # truncated weights
    assert main([*argv, "--methods", "ours", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "policy-ours@10-from-path" in err
    assert not out.exists()


@pytest.mark.slow
def test_the_learned_planner_plans_with_the_cards_k_unless_asked(tmp_path, world, use_smoke_checkpoints,
                                                                  capsys):
    """``vi_iterations``: the card's K gives the default rows; another K other plans, and the
    run's config.json says which (a default run's config has no such key: it resumes runs
    from before the option)."""
    from learned.pretrained import checkpoint_path, read_card

    k = read_card(checkpoint_path("mapper-planner"))["config"]["planner"]["iterations"]
    kw = dict(setting="40-from-env", task="full-system", methods=("learned+open-loop-no-noise",),
              episodes=3, split=TEST0)
    run(RunConfig(**kw), tmp_path / "card", progress=False)
    run(RunConfig(**kw, vi_iterations=k), tmp_path / "same", progress=False)
    run(RunConfig(**kw, vi_iterations=1), tmp_path / "one", progress=False)
    card, same, one = (_rows(tmp_path / d) for d in ("card", "same", "one"))
    pd.testing.assert_frame_equal(card, same)
    assert card["trajectory"].tolist() != one["trajectory"].tolist()
    conf = {d: json.loads((tmp_path / d / "config.json").read_text())["config"] for d in ("card", "one")}
    assert "vi_iterations" not in conf["card"] and conf["one"]["vi_iterations"] == 1
    out = tmp_path / "bad"
    assert main(["run", "--setting", "40-from-env", "--task", "full-system", "--episodes", "1", "--split",
                 TEST0, "--vi-iterations", "0", "--out", str(out)]) == 2
    assert "--vi-iterations" in capsys.readouterr().err and not out.exists()
    with pytest.raises(RunError, match="vi-iterations"):
        RunConfig(**kw, vi_iterations=5000)


@pytest.mark.slow
def test_perturbed_rows_and_the_start_view_calibration(tmp_path, world, use_smoke_checkpoints):
    """``NAME-perturbed`` runs NAME on perturbed observations; ``ours`` fits its calibration on
    the first view (the identity on clean ones), ``ours-uncalibrated`` has none."""
    from sim.calibration import STATUSES

    methods = ("ours", "ours-perturbed", "ours-uncalibrated-perturbed", "gru-perturbed")
    run(RunConfig(setting="all-from-path", methods=methods, episodes=2, split=TEST0, batched=False),
        tmp_path / "r", progress=False)
    df = pd.read_parquet(tmp_path / "r" / "episodes.parquet")
    assert sorted(set(df["method"])) == sorted(methods) and (df["status"] == "ok").all()
    conf = json.loads((tmp_path / "r" / "config.json").read_text())
    # every image-reading policy loads its own per-setting fine-tune (issue 40)
    assert {"policy-ours@all-from-path", "policy-gru@all-from-path"} <= set(conf["checkpoints"])

    def calib(m):
        rows = df[df["method"] == m]["diagnostics"]
        return [json.loads(d)["calibration"]["rgb_64"]["status"] for d in rows]

    assert calib("ours") == ["identity", "identity"]
    assert set(calib("ours-perturbed")) <= set(STATUSES) - {"identity", "no-start-view"}
    for m in ("ours-uncalibrated-perturbed", "gru-perturbed"):
        d = df[df["method"] == m]["diagnostics"]
        assert d.isna().all() or not any("calibration" in json.loads(x) for x in d.dropna()), m


@pytest.mark.slow
def test_per_step_perturbation_is_recorded_and_leaves_the_clean_rows_alone(tmp_path, world,
                                                                            use_smoke_checkpoints):
    """``--perturbation step`` draws a new camera change every step for the NAME-perturbed rows;
    the clean rows are the same as with one change per episode, and config.json says which."""
    from compare.cli import main

    args = ["run", "--setting", "all-from-path", "--task", "path-following", "--methods",
            "ours,ours-uncalibrated-perturbed", "--episodes", "3", "--split", TEST0, "--workers", "1"]
    assert main([*args, "--out", str(tmp_path / "e")]) == 0
    assert main([*args, "--perturbation", "step", "--out", str(tmp_path / "s")]) == 0
    conf = {k: json.loads((tmp_path / k / "config.json").read_text()) for k in ("e", "s")}
    assert conf["s"]["config"]["perturbation"] == "step" and "perturbation" not in conf["e"]["config"]
    df = {k: pd.read_parquet(tmp_path / k / "episodes.parquet").set_index(["method", "episode_id"])
          for k in ("e", "s")}
    cols = ["final_distance", "collisions", "actions_taken"]
    assert df["e"].loc["ours", cols].equals(df["s"].loc["ours", cols])
    assert main([*args, "--perturbation", "frame", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    with pytest.raises(RunError, match="perturbation"):
        RunConfig(setting="all-from-path", methods=("ours",), split=TEST0, perturbation="frame")


def test_perturbed_names_resolve_and_unknown_ones_are_a_one_line_error(use_smoke_checkpoints):
    from compare.methods import base_method, path_factory
    from compare.run import resolve_methods

    assert base_method("gru-perturbed") == "gru" and base_method("initial-perturbed") == "initial-perturbed"
    assert path_factory("ours-uncalibrated-perturbed")[1] is True
    assert path_factory("ours")[0].kind == "ours" and getattr(path_factory("ours")[0], "calibrated", False)
    assert resolve_methods("ours-uncalibrated,classical-perturbed", "path-following", "all-from-path") == [
        "ours-uncalibrated", "classical-perturbed"]
    for bad in ("foo-perturbed", "ours-perturbed-perturbed"):
        with pytest.raises(RunError, match="NAME-perturbed") as e:
            resolve_methods(bad, "path-following", "all-from-path")
        assert "\n" not in str(e.value)
