"""Issue 40's rows of `compare run` (smoke checkpoints): the per-setting baselines are loaded
for their setting through their cards, ``ours-paper`` runs without the matched pointer and
without the start-view calibration, the ablation rows switch one addition off, and missing
checkpoints of the new rows are named and skipped."""

from __future__ import annotations

import json
import shutil

import pandas as pd
import pytest

from compare.run import TIMING_COLUMNS, RunConfig, resolve_methods, run

TEST0 = "seeds:200000-200000"


def _rows(path):
    df = pd.read_parquet(path / "episodes.parquet")
    return df.drop(columns=[c for c in df.columns if c in TIMING_COLUMNS])


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["gru", "nearest-neighbor"])
def test_a_per_setting_baseline_loads_through_its_card_and_is_picked_for_its_setting(
        tmp_path, world, use_smoke_checkpoints, kind):
    from learned.pretrained import checkpoint_path, load_model, read_card

    stem = checkpoint_path(f"policy-{kind}@10-from-path")
    model, card = load_model(stem, name=f"policy-{kind}")
    base = read_card(checkpoint_path(f"policy-{kind}"))
    assert card["name"] == f"policy-{kind}@10-from-path"
    assert card["seeds"]["reference_setting"] == "10-from-path"
    # the card names its base, by name and by content
    assert card["seeds"]["init_from"] == {"name": f"policy-{kind}", "sha256": base["weights"]["sha256"],
                                          "iterations": base["iterations"]}
    assert type(model.policy).__name__ != "PathSignaturePolicy"
    for setting, want in (("10-from-path", f"policy-{kind}@10-from-path"),
                          ("all-from-path", f"policy-{kind}@all-from-path")):
        run(RunConfig(setting=setting, methods=(kind,), episodes=1, split=TEST0), tmp_path / setting,
            progress=False)
        conf = json.loads((tmp_path / setting / "config.json").read_text())
        assert set(conf["checkpoints"]) == {want}, conf["checkpoints"]


def test_the_paper_policy_is_built_and_trained_as_the_paper_says(smoke_checkpoints):
    """``policy-ours-paper`` (and its fine-tunes): a plain shallow encoder (no GroupNorm), the
    synthesizer on raw features, the auxiliary loss a squared error, attention summed as
    written; ``policy-ours`` keeps the engineered versions of all four."""
    import torch.nn as nn

    from learned.pretrained import load_model

    def built(name):
        model, card = load_model(smoke_checkpoints / name, name=name.split("@")[0])
        c = card["config"]
        norms = sum(isinstance(m, nn.GroupNorm) for m in model.encoder.modules())
        return (norms > 0, c["encoder"]["norm"], c["synthesizer"]["input_norm"], c["policy"]["aux_loss"],
                c["policy"]["normalize_attention"], card["training_config"]["aux_form"])

    assert built("policy-ours") == (True, "group", True, "contrastive", True, "contrastive")
    for name in ("policy-ours-paper", "policy-ours-paper@all-from-path", "policy-ours-paper@40-from-env"):
        assert built(name) == (False, "none", False, "mse", False, "mse"), name


@pytest.mark.slow
def test_ours_paper_uses_neither_the_matched_pointer_nor_the_calibration(tmp_path, world,
                                                                        use_smoke_checkpoints, monkeypatch):
    """With the matched pointer and the calibration made to fail, ``ours-paper`` (clean and
    perturbed, batched and one episode at a time) still runs; the rows that use them fail
    (so the traps are live), and ``ours-no-match`` runs the same weights without the match."""
    import learned.policy
    import sim.calibration
    from learned.pretrained import checkpoint_path, read_card

    for s in ("all-from-path", "40-from-env"):
        card = read_card(checkpoint_path(f"policy-ours-paper@{s}"))
        p = card["config"]["policy"]
        assert (p["pointer_match"], p["match_loss_weight"], p["stay_at_goal"], p["attention_sharpness"],
                p["pointer_update"], p["attention"]) == ("none", 0.0, False, 1.0, "after", "pointer")
        assert card["config"]["obs_augment"] == "none"
        assert card["seeds"]["init_from"]["name"] == "policy-ours-paper"
    # the shipped ours on all from path does match its pointer (smoke preset included)
    ours = read_card(checkpoint_path("policy-ours@all-from-path"))["config"]["policy"]
    assert ours["pointer_match"] == "window"

    def trap(what):
        def fail(*a, **k):
            raise RuntimeError(f"{what} used")
        return fail

    monkeypatch.setattr(learned.policy, "match_pointer", trap("matched pointer"))
    monkeypatch.setattr(sim.calibration, "CalibratedExecutor", trap("calibration"))
    methods = ("ours-paper", "ours-paper-perturbed", "ours-perturbed", "ours-no-calibration-perturbed",
               "ours-no-match-no-calibration-perturbed")
    for batched in (True, False):
        out = tmp_path / f"b{int(batched)}"
        cfg = RunConfig(setting="all-from-path", methods=methods, episodes=2, split=TEST0, batched=batched)
        run(cfg, out, progress=False)
        df = pd.read_parquet(out / "episodes.parquet").set_index("method")
        for m in ("ours-paper", "ours-paper-perturbed", "ours-no-match-no-calibration-perturbed"):
            assert (df.loc[m, "status"] == "ok").all(), (m, df.loc[m, "reason"].tolist())
        assert df.loc["ours-perturbed", "reason"].str.contains("calibration used").all()
        assert df.loc["ours-no-calibration-perturbed", "reason"].str.contains("matched pointer used").all()
        conf = json.loads((out / "config.json").read_text())
        assert "policy-ours-paper@all-from-path" in conf["checkpoints"]
    with pytest.raises(RuntimeError, match="matched pointer used"):  # the batched ours matches too
        run(RunConfig(setting="all-from-path", methods=("ours",), episodes=1, split=TEST0), tmp_path / "o",
            progress=False)


@pytest.mark.slow
def test_ours_no_match_batched_equals_one_episode_and_leaves_the_cached_model_alone(tmp_path, world,
                                                                                   use_smoke_checkpoints):
    from compare.methods import load_cached, path_factory, policy_parts, policy_stem

    kw = dict(setting="all-from-path", methods=("ours-no-match", "ours"), episodes=3, split=TEST0)
    run(RunConfig(**kw), tmp_path / "batched", progress=False)
    run(RunConfig(**kw, batched=False), tmp_path / "single", progress=False)
    a, b = _rows(tmp_path / "batched"), _rows(tmp_path / "single")
    for col in ("method", "episode_id", "final_distance", "actions_taken", "collisions"):
        assert a[col].tolist() == b[col].tolist(), col
    f = path_factory("ours-no-match")[0]
    parts = policy_parts(f, "all-from-path", None)
    model, _ = load_cached(policy_stem("ours", "all-from-path", None), "policy-ours")
    assert parts.policy.cfg.pointer_match == "none" and model.policy.cfg.pointer_match == "window"
    assert parts.policy.head is model.policy.head  # the same weights
    assert policy_parts(path_factory("ours")[0], "all-from-path", None).policy is model.policy


@pytest.mark.slow
def test_the_paper_planner_rows_plan_with_their_own_checkpoint(tmp_path, world, use_smoke_checkpoints):
    from compare.methods import FULL_METHODS, checkpoints_needed

    assert {"learned-paper+open-loop", "learned-paper+ours", "learned-paper+ours-paper"} <= set(FULL_METHODS)
    need = checkpoints_needed("learned-paper+ours-paper", "full-system", "40-from-env", None)
    assert [p.name for p in need] == ["mapper-planner-paper", "policy-ours-paper@40-from-env"]
    methods = ("learned-paper+open-loop", "learned-paper+ours-paper")
    run(RunConfig(setting="40-from-env", task="full-system", methods=methods, episodes=1, split=TEST0),
        tmp_path / "f", progress=False)
    df = pd.read_parquet(tmp_path / "f" / "episodes.parquet")
    assert set(df["planner"]) == {"learned-paper"} and (df["status"] == "ok").all()
    conf = json.loads((tmp_path / "f" / "config.json").read_text())
    assert set(conf["checkpoints"]) == {"mapper-planner-paper", "policy-ours-paper@40-from-env"}
    cfg = json.loads((use_smoke_checkpoints / "mapper-planner-paper.json").read_text())["config"]
    assert cfg["free_space_loss_weight"] == 0.0 and cfg["mapper"]["ego_projection"] == "none"
    assert cfg["mapper"]["fuse_blocks"] == 0


def test_missing_checkpoints_of_the_new_rows_are_named_and_skipped(tmp_path, smoke_checkpoints):
    from compare.methods import checkpoints_needed

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    for p in ck.iterdir():
        if p.name.startswith(("policy-ours-paper", "mapper-planner-paper", "policy-gru@")):
            p.unlink()
    said: list[str] = []
    got = resolve_methods(None, "path-following", "10-from-path", ck, warn=said.append)
    assert "ours-paper" not in got and {"ours", "gru", "nearest-neighbor"} <= set(got)
    assert len(said) == 1 and "ours-paper" in said[0] and "policy-ours-paper" in said[0]
    # gru falls back to its all-from-path model, as ours does without its fine-tune
    assert [p.name for p in checkpoints_needed("gru", "path-following", "10-from-path", ck)] == ["policy-gru"]
    said.clear()
    full = resolve_methods(None, "full-system", "40-from-env", ck, warn=said.append)
    assert not [m for m in full if "paper" in m] and "learned+ours" in full
    assert len(said) == 1 and "learned-paper+open-loop" in said[0] and "mapper-planner-paper" in said[0]


@pytest.mark.slow
def test_ours_ahead_2_widens_the_matched_window_batched_and_one_episode_at_a_time(tmp_path, world,
                                                                                 use_smoke_checkpoints,
                                                                                 monkeypatch):
    """``ours-ahead-2[-no-calibration]`` runs the card's matched pointer with a window two
    entries ahead (an evaluation-time option), where ``ours`` keeps the card's one."""
    import learned.policy

    seen = []
    real = learned.policy.match_pointer

    def spy(*a, **k):
        seen.append(k.get("ahead"))
        return real(*a, **k)

    monkeypatch.setattr(learned.policy, "match_pointer", spy)
    for batched in (True, False):
        for method, ahead in (("ours-ahead-2-no-calibration", 2), ("ours-no-calibration", 1)):
            seen.clear()
            out = tmp_path / f"{method}-{int(batched)}"
            cfg = RunConfig(setting="all-from-path", methods=(method,), episodes=1, split=TEST0,
                            batched=batched)
            run(cfg, out, progress=False)
            assert seen and set(seen) == {ahead}, (method, batched, set(seen))
