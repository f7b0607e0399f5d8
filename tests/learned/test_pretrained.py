"""Shipped checkpoints load through their cards and act; `make checkpoints` on the smoke preset."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from learned.checkpoint import CheckpointError
from learned.pretrained import REPO_ROOT, SHIPPED, available, load_model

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
        assert card["name"] == name.split("@")[0] and card["iterations"] > 0
        assert stem.with_suffix(".pt").stat().st_size <= 10 * 2**20
    total = sum(p.stat().st_size for p in SHIPPED_DIR.iterdir())
    assert total <= 60 * 2**20
    policies = [n.removeprefix("policy-") for n in got if n.startswith("policy-") and "@" not in n]
    if policies:
        s = run(RunConfig(setting="all-from-path", methods=tuple(policies), episodes=2,
                          split="seeds:200000-200000", checkpoints=str(SHIPPED_DIR)),
                tmp_path / "run", progress=False)
        assert set(s["methods"]) == set(policies)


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


@pytest.mark.slow
def test_make_checkpoints_on_the_smoke_preset(tmp_path, cache_dir):
    env = {**os.environ, "NAVCOMPARE_CACHE": str(cache_dir)}
    out, work, curves = tmp_path / "ck", tmp_path / "runs", tmp_path / "curves.png"
    cmd = ["make", "--no-print-directory", "checkpoints", "PRESET=smoke", f"CHECKPOINTS_DIR={out}",
           f"TRAIN_DIR={work}", f"CURVES={curves}", f"BIN={Path(sys.executable).parent}"]
    r = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert set(available(out)) == set(SHIPPED)
    for name, stem in available(out).items():
        _, card = load_model(stem)
        assert card["training_state"] is None and card["iterations"] > 0, name
    assert curves.stat().st_size > 0
    # a second run resumes every finished run instead of training again
    r2 = subprocess.run(cmd, cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r2.returncode == 0
