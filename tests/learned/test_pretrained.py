"""Shipped checkpoints load through their cards and act; `make checkpoints` on the smoke preset."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from learned.checkpoint import CheckpointError
from learned.pretrained import REPO_ROOT, SHIPPED, available, load_model, policy_checkpoint

SHIPPED_DIR = REPO_ROOT / "checkpoints"


def test_every_shipped_checkpoint_loads_through_its_card_and_acts(world, tmp_path):
    """Every checkpoint in checkpoints/ (config on the card = what the code builds, hashes
    verified) runs a few path-following episodes through ``compare run``."""
    from compare.run import RunConfig, run

    got = available(SHIPPED_DIR)
    assert got, f"no checkpoint shipped in {SHIPPED_DIR}"
    assert set(got) <= set(SHIPPED) | {n for n in got if "@" in n}, sorted(got)
    for name, stem in got.items():
        model, card = load_model(stem)
        assert card["name"] in (name, name.split("@")[0]) and card["iterations"] > 0
        assert stem.with_suffix(".pt").stat().st_size <= 10 * 2**20
        if not card.get("finished", True):  # shipped to be continued: with its training state
            assert card["training_state"] and stem.with_name(f"{stem.name}.state.pt").is_file(), name
    sizes = {p.name: p.stat().st_size for p in SHIPPED_DIR.iterdir()}
    assert max(sizes.values()) <= 10_000_000, sizes  # 10 MB a file (states included)
    assert sum(sizes.values()) <= 60 * 2**20, sizes
    policies = [n.removeprefix("policy-") for n in got if n.startswith("policy-") and "@" not in n]
    if policies:
        s = run(RunConfig(setting="all-from-path", methods=tuple(policies), episodes=2,
                          split="seeds:200000-200000", checkpoints=str(SHIPPED_DIR)),
                tmp_path / "run", progress=False)
        assert set(s["methods"]) == set(policies)
    if "policy-ours@40-from-env" in got:  # an env model (as selection.json chose) is what ours loads there
        s = run(RunConfig(setting="40-from-env", methods=("ours",), episodes=2, split="seeds:200000-200000",
                          checkpoints=str(SHIPPED_DIR)), tmp_path / "run40", progress=False)
        cfg = json.loads((tmp_path / "run40" / "config.json").read_text())
        want = policy_checkpoint("ours", "40-from-env", SHIPPED_DIR).name
        assert want in ("policy-ours@env", "policy-ours@40-from-env")
        assert set(cfg["checkpoints"]) == {want}, cfg["checkpoints"]


def test_the_shipped_sets_together_fit_the_budget():
    """Issue 42: the ideal set and the realistic one (``checkpoints/realistic``) together at most
    120 MB (decimal), each file at most 10 MB."""
    files = [p for p in SHIPPED_DIR.rglob("*") if p.is_file()]
    assert files and max(p.stat().st_size for p in files) <= 10_000_000
    assert sum(p.stat().st_size for p in files) <= 120_000_000, sum(p.stat().st_size for p in files)


def test_every_finished_shipped_checkpoint_is_a_run_of_the_cpu_preset():
    """``compare checkpoints --unfinished`` leaves the shipped models alone: every card
    marked finished was trained with the cpu preset's trainer config, per-kind and
    per-preset overrides included (learned action execution's 7,500 iterations, the nearest
    neighbor's 6,000: issue 40's equal budget)."""
    from learned.pretrained import is_finished, read_card

    got = available(SHIPPED_DIR)
    finished = {n: s for n, s in got.items() if read_card(s).get("finished", True)}
    assert finished, f"no finished checkpoint in {SHIPPED_DIR}"
    assert [n for n, s in finished.items() if not is_finished(s, "cpu")] == []
    if "policy-learned-action" in finished:
        assert read_card(finished["policy-learned-action"])["iterations"] == 7500


def test_the_shipped_synthesizer_is_what_its_loop_trains_now():
    """``compare train synthesizer-localization --preset cpu`` reproduces the shipped model's
    architecture: the residual synthesizer with the weight prior, the interaction head and
    the contrastive loss its loop builds (the plain synthesizer shipped before did not)."""
    from learned.checkpoint import read_card
    from learned.loops import AUX_LOSS_WEIGHT, LOCALIZATION_SYNTHESIZER

    stem = SHIPPED_DIR / "synthesizer-localization"
    if not stem.with_suffix(".json").is_file():
        pytest.fail(f"no synthesizer-localization shipped in {SHIPPED_DIR}")
    cfg = read_card(stem)["config"]
    assert {k: cfg["synthesizer"].get(k) for k in LOCALIZATION_SYNTHESIZER} == LOCALIZATION_SYNTHESIZER
    assert cfg["head_inputs"] == "interaction" and cfg["aux_loss_weight"] == AUX_LOSS_WEIGHT


def test_a_truncated_or_mismatched_checkpoint_is_refused(smoke_checkpoints, tmp_path):
    import shutil

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    w = ck / "mapper-planner.pt"
    w.write_bytes(w.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="mapper-planner"):
        load_model(ck / "mapper-planner")
    card = json.loads((ck / "policy-ours.json").read_text())
    card["config"]["policy"]["hidden"] = 7
    (ck / "policy-ours.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="policy-ours"):
        load_model(ck / "policy-ours")
    with pytest.raises(CheckpointError, match="missing"):
        load_model(ck / "policy-teleport")


#: A base model, a fine-tune that depends on it and a mapper: what ``make checkpoints`` must
#: order, ship and resume (every shipped model's smoke training runs in the
#: ``smoke_checkpoints`` fixture, in-process).
MAKE_MODELS = ("mapper-free-space", "policy-ours", "policy-ours@5-from-path")


@pytest.mark.slow
def test_make_checkpoints_on_the_smoke_preset(tmp_path, cache_dir):
    env = {**os.environ, "NAVCOMPARE_CACHE": str(cache_dir)}
    out, work, curves = tmp_path / "ck", tmp_path / "runs", tmp_path / "curves.png"
    # -o: the suite runs in an installed environment, so set-up is not remade (from a worktree
    # sharing a venv, a remade set-up would re-point the editable install at the worktree)
    cmd = ["make", "--no-print-directory", "-o", ".venv/.setup-stamp", "checkpoints", "PRESET=smoke",
           f"CHECKPOINTS_DIR={out}",
           f"TRAIN_DIR={work}", f"CURVES={curves}", f"BIN={Path(sys.executable).parent}",
           f"ARGS=--models {','.join(MAKE_MODELS)}"]
    r = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert set(available(out)) == set(MAKE_MODELS)
    for name, stem in available(out).items():
        _, card = load_model(stem)
        assert card["training_state"] is None and card["iterations"] > 0, name
    assert curves.stat().st_size > 0
    # the fine-tune started from the base trained in this run, not from the repository's
    from learned.checkpoint import read_card
    from learned.loops import SELECT

    base, tuned = read_card(out / "policy-ours"), read_card(out / "policy-ours@5-from-path")
    assert tuned["seeds"]["init_from"]["sha256"] == base["weights"]["sha256"]
    # every run kept its best on validation by its loop's metric (the smoke runs evaluate once)
    for name in MAKE_MODELS:
        best, final = read_card(work / name / "best"), read_card(work / name / "final")
        metric, mode = SELECT["policy" if name.startswith("policy-") else name]
        assert best["selected"] == {"metric": metric, "mode": mode, "value": final["metrics"][metric]}, name
        assert best["iterations"] == final["iterations"], name
    # a second run resumes every finished run instead of training again
    r2 = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0
    said = r2.stdout + r2.stderr
    for m in MAKE_MODELS:
        assert f"{m}: finished in {work / m} before; nothing to train" in said, said[-2000:]
    assert all(read_card(out / m)["weights"]["sha256"] == read_card(work / m / "final")["weights"]["sha256"]
               for m in MAKE_MODELS)  # shipped again, unchanged


def test_an_unfinished_shipped_run_continues_to_the_bytes_of_an_uninterrupted_one(world, cache_dir,
                                                                                  tmp_path, capsys, caplog,
                                                                                  monkeypatch):
    """Ship a run stopped at iteration 20 of 30 (``--ship-only``: weights + training state),
    then ``compare checkpoints`` with an empty workdir continues it from the shipped state:
    the final weights equal those of one uninterrupted run, and the curves cover 0..30.
    The state is shipped in parts (a part limit far below its size, as the GRU's 13 MB
    state against the repository's 10 MB a file)."""
    import shutil

    from compare.cli import main
    from learned.checkpoint import checkpoint_exists, checkpoint_paths, read_card
    from learned.loops import train
    from learned.pretrained import read_curves, seed_run, train_shipped
    from sim.cache import Cache

    m, b = "mapper-free-space", [world.building.seed]
    whole = tmp_path / "whole"
    train(m, "smoke", whole, buildings=b, cache=Cache(cache_dir))
    assert read_card(whole / "final")["iterations"] == 30 and read_card(whole / "last")["iterations"] == 20

    stopped = tmp_path / "runs" / m  # the same run, cut after its checkpoint at 20
    stopped.mkdir(parents=True)
    for f in checkpoint_paths(whole / "last"):
        shutil.copy(f, stopped / f.name)
    shutil.copytree(whole / "tb", stopped / "tb")
    ck = tmp_path / "ck"
    import learned.checkpoint as C

    limit = read_card(whole / "last")["training_state"]["bytes"] // 3 + 1
    monkeypatch.setattr(C, "STATE_PART_BYTES", limit)
    assert main(["checkpoints", "--ship-only", "--models", f"{m},policy-gru", "--workdir",
                 str(tmp_path / "runs"), "--out", str(ck), "--preset", "smoke"]) == 0
    out = capsys.readouterr().out
    assert "unfinished, with its training state" in out and "policy-gru: no run" in out
    card = read_card(ck / m)
    assert card["finished"] is False and card["iterations"] == 20 and (ck / f"{m}.state.pt").is_file()
    parts = [ck / p["file"] for p in card["training_state"]["parts"]]
    assert [p.name for p in parts] == [f"{m}.state.pt", f"{m}.state-2.pt", f"{m}.state-3.pt"]
    assert all(0 < p.stat().st_size <= limit for p in parts)
    load_model(ck / m)  # an unfinished checkpoint still loads for evaluation

    # another trainer config (here: another iteration count) is not continued
    assert not seed_run(m, tmp_path / "other", ck, preset="smoke", iterations=4)
    assert not (tmp_path / "other").exists()

    import logging

    fresh = tmp_path / "fresh-machine"
    caplog.set_level(logging.INFO, logger="learned")
    train_shipped("smoke", ck, workdir=fresh, models=(m,), buildings=b, cache=Cache(cache_dir))
    assert "at iteration 20" in caplog.text  # it continued, it did not start again
    card = read_card(ck / m)
    assert card["finished"] is True and card["iterations"] == 30 and card["training_state"] is None
    assert not any(p.exists() for p in parts)  # every part of the state is gone
    assert card["weights"]["sha256"] == read_card(whole / "final")["weights"]["sha256"]
    steps = [s for s, _ in read_curves(ck / m)["train/loss"]]
    assert steps[0] <= 5 and steps[-1] == 30
    # --unfinished leaves a finished model as shipped
    assert main(["checkpoints", "--unfinished", "--models", m, "--workdir", str(tmp_path / "none"),
                 "--out", str(ck), "--preset", "smoke"]) == 0
    assert "finished in" in capsys.readouterr().out and not (tmp_path / "none").exists()
    # --select best ships the run's best on validation (here its one evaluation, at 30) ...
    shutil.copytree(whole, tmp_path / "done" / m)
    assert main(["checkpoints", "--ship-only", "--select", "best", "--models", m, "--workdir",
                 str(tmp_path / "done"), "--out", str(tmp_path / "ck-best"), "--preset", "smoke"]) == 0
    card = read_card(tmp_path / "ck-best" / m)
    assert card["finished"] is True and card["selected"]["metric"] == "val_free_space_ap"
    assert card["selected"]["run_iterations"] == 30 and card["shipped_from"].endswith("/best")
    # --continue-from takes a set shipped half-way whole: its finished model ships as it is,
    # without training again (no checkpoint of a new run), into another --out
    carry = tmp_path / "carry"
    assert main(["checkpoints", "--ship-only", "--models", m, "--workdir", str(tmp_path / "done"),
                 "--out", str(carry), "--preset", "smoke"]) == 0
    capsys.readouterr()
    assert main(["checkpoints", "--continue-from", str(carry), "--models", m, "--workdir",
                 str(tmp_path / "w2"), "--out", str(tmp_path / "ck2"), "--preset", "smoke"]) == 0
    assert f"{m}: continued from {carry}" in capsys.readouterr().out
    card = read_card(tmp_path / "ck2" / m)
    assert card["finished"] is True and card["iterations"] == 30
    assert card["weights"]["sha256"] == read_card(whole / "final")["weights"]["sha256"]
    assert not checkpoint_exists(tmp_path / "w2" / m / "last") and (tmp_path / "w2" / m / "tb").is_dir()
    assert main(["checkpoints", "--continue-from", str(tmp_path / "nowhere"), "--models", m,
                 "--out", str(tmp_path / "ck3"), "--preset", "smoke"]) == 2
    err = capsys.readouterr().err
    assert "--continue-from" in err and "no such directory" in err and err.count("\n") == 1
    # ... and an unknown selection is a one-line error that ships nothing
    capsys.readouterr()
    assert main(["checkpoints", "--ship-only", "--select", "worst", "--models", m, "--workdir",
                 str(tmp_path / "done"), "--out", str(tmp_path / "ck-worst"), "--preset", "smoke"]) == 2
    err = capsys.readouterr().err
    assert "unknown --select 'worst'; choose one of final, best" in err and err.count("\n") == 1
    assert not (tmp_path / "ck-worst").exists()

    # a training state is not continued on other data
    from learned.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="other data"):
        train(m, "smoke", stopped, buildings=b + b, cache=Cache(cache_dir))


def test_weights_stored_in_half_precision_load_as_float32_and_keep_shared_tensors_once(
        smoke_checkpoints, tmp_path, capsys):
    import shutil

    import torch

    from compare.cli import main
    from learned.checkpoint import read_card
    from learned.pretrained import store_weights

    ck = tmp_path / "ck"
    shutil.copytree(smoke_checkpoints, ck)
    before, card0 = load_model(ck / "policy-ours")
    orig = {k: v.clone() for k, v in before.state_dict().items()}
    sd = torch.load(ck / "policy-ours.pt", weights_only=True)
    unique = {v.untyped_storage().data_ptr(): v.untyped_storage().nbytes() for v in sd.values()}
    size = (ck / "policy-ours.pt").stat().st_size
    # an unfinished model keeps float32: its training resumes from these weights
    c = json.loads((ck / "policy-gru.json").read_text())
    (ck / "policy-gru.json").write_text(json.dumps({**c, "finished": False}))
    got = store_weights(ck, ("policy-ours", "policy-gru", "policy-teleport"))
    assert set(got) == {"policy-ours"} and got["policy-ours"][0] == size
    new = (ck / "policy-ours.pt").stat().st_size
    assert new == got["policy-ours"][1] and new < 0.5 * sum(unique.values()) + 100_000  # each tensor once
    card = read_card(ck / "policy-ours")
    assert card["weights"]["dtype"] == "float16" and card["weights"]["bytes"] == new
    model, _ = load_model(ck / "policy-ours")  # the SHA-256 on the card is checked on load
    for k, v in model.state_dict().items():
        assert v.dtype == orig[k].dtype
        if v.is_floating_point():
            assert torch.equal(v, orig[k].half().to(v.dtype)), k
    assert store_weights(ck, ("policy-ours",)) == {} and store_weights(ck, ("policy-ours",), "float32") == {}
    # the command line: after shipping (here nothing to ship), the finished models are stored so
    assert main(["checkpoints", "--ship-only", "--models", "mapper-free-space", "--out", str(ck),
                 "--workdir", str(tmp_path / "none"), "--weights-dtype", "float16"]) == 0
    assert "mapper-free-space: weights stored as float16" in capsys.readouterr().out
    assert read_card(ck / "mapper-free-space")["weights"]["dtype"] == "float16"
    assert main(["checkpoints", "--ship-only", "--out", str(ck), "--weights-dtype", "int8"]) == 2
    assert "unknown --weights-dtype 'int8'" in capsys.readouterr().err
    assert card0["weights"].get("dtype") is None  # what training ships: as trained
