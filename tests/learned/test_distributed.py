"""Data-parallel training (learned.distributed + Trainer under torch.distributed, gloo):
2 ranks give one process's loss curve with the same global batch, only rank 0 writes,
resume is exact, and a real loop runs under torchrun."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from learned.checkpoint import CheckpointError, load_checkpoint, read_card
from learned.distributed import init_from_env, rank_generator
from learned.trainer import Trainer, TrainerConfig

LOCAL = 4  # items per rank
CFG = TrainerConfig(iterations=12, lr=1e-2, lr_step=5, lr_gamma=0.5, batch_size=LOCAL, checkpoint_every=4,
                    log_every=2, progress=False, device="cpu", seed=3, grad_clip=5.0,
                    weight_decay=0.05)  # weight decay makes Adam see the gradient scale
W_TRUE = np.linspace(-1.0, 1.0, 6, dtype=np.float32)


class Net(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.a = nn.Linear(6, 16)
        self.b = nn.Linear(16, 1)
        self.unused = nn.Linear(2, 2)  # never gets a gradient: stays untouched on every rank

    def forward(self, x):  # (B, 6) -> (B,)
        return self.b(torch.tanh(self.a(x)))[:, 0]


def _net() -> Net:
    torch.manual_seed(11)
    return Net()


def _draw(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    x = rng.normal(size=(LOCAL, 6)).astype(np.float32)  # (B, 6)
    y = (np.sin(x @ W_TRUE) + 0.1 * rng.normal(size=LOCAL)).astype(np.float32)  # (B,)
    return x, y


def _loss(model):
    def f(batch):
        x, y = batch
        return F.mse_loss(model(x), y), {}

    return f


def _trainer(out, cfg=CFG, batch_fn=None) -> Trainer:
    model = _net()
    return Trainer(model, _loss(model), batch_fn or (lambda rng, it: _draw(rng)), cfg, out, name="net")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_main(rank: int, world: int, port: int, root: str) -> None:
    """One rank: an uninterrupted run into ``root/full``, then a run cut after 6 iterations
    and resumed into ``root/cut``; histories to ``root/*.rankR.json``."""
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    root_p = Path(root)
    full = _trainer(root_p / "full")
    assert full.world_size == world and full.is_main == (rank == 0)
    out = {"full": full.fit(resume=False)}
    _trainer(root_p / "cut").fit(resume=False, until=6)
    out["cut"] = _trainer(root_p / "cut").fit(resume=True)
    (root_p / f"hist.rank{rank}.json").write_text(json.dumps(out))


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory):
    root = tmp_path_factory.mktemp("ddp")
    torch.multiprocessing.spawn(_rank_main, args=(2, _free_port(), str(root)), nprocs=2, join=True)
    return root


def test_one_process_is_unchanged_without_torchrun(tmp_path, monkeypatch):
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert init_from_env("cpu") is None
    tr = _trainer(tmp_path / "one")
    assert tr.dist is None and tr.is_main and tr.world_size == 1
    assert "distributed" not in read_card(_fit(tr)).keys()
    # rank 0 of one process draws from the single-process generator
    a, b = rank_generator(3, 0, 1), np.random.default_rng(np.random.SeedSequence(3))
    assert a.integers(1 << 30) == b.integers(1 << 30)
    r0, r1 = rank_generator(3, 0, 2), rank_generator(3, 1, 2)
    assert r0.integers(1 << 30) != r1.integers(1 << 30)
    with pytest.raises(ValueError, match="rank 2"):
        rank_generator(3, 2, 2)


def _fit(tr: Trainer) -> Path:
    tr.fit(resume=False)
    return tr.final_path


@pytest.mark.slow
def test_two_gloo_ranks_give_one_process_loss_curve_with_the_same_global_batch(two_ranks, tmp_path):
    gens = [rank_generator(CFG.seed, r, 2) for r in range(2)]

    def global_batch(rng, it):  # rank 0's items then rank 1's: the global batch of 2 x LOCAL
        parts = [_draw(g) for g in gens]
        return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

    one = _trainer(tmp_path / "one", replace(CFG, batch_size=2 * LOCAL), batch_fn=global_batch)
    ref = one.fit(resume=False)
    h0 = json.loads((two_ranks / "hist.rank0.json").read_text())
    h1 = json.loads((two_ranks / "hist.rank1.json").read_text())
    assert len(h0["full"]) == CFG.iterations
    np.testing.assert_allclose(h0["full"], ref, rtol=1e-5, atol=1e-7)
    assert h0["full"] == h1["full"]  # every rank logs the ranks' mean loss
    assert ref[-1] < 0.8 * ref[0]  # it learned something, so the comparison means something
    ddp_model, card = load_checkpoint(two_ranks / "full" / "final", Net(), None, name="net")
    for (k, a), b in zip(ddp_model.state_dict().items(), one.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=k)
    torch.testing.assert_close(ddp_model.unused.weight, _net().unused.weight)
    assert card["distributed"] == {"world_size": 2, "backend": "gloo", "global_batch_size": 2 * LOCAL}
    # only rank 0 wrote: one TensorBoard file, the checkpoints, nothing per rank
    assert len(list((two_ranks / "full" / "tb").glob("events.out.tfevents.*"))) == 1
    assert sorted(p.name for p in (two_ranks / "full").iterdir()) == [
        "final.json", "final.pt", "final.state.pt", "last.json", "last.pt", "last.state.pt", "tb"]


@pytest.mark.slow
def test_two_ranks_resume_exactly_and_refuse_another_world_size(two_ranks, tmp_path):
    h0 = json.loads((two_ranks / "hist.rank0.json").read_text())
    assert h0["cut"] == h0["full"]  # cut after 6 iterations, resumed: the same curve
    a, _ = load_checkpoint(two_ranks / "full" / "final", Net(), None)
    b, _ = load_checkpoint(two_ranks / "cut" / "final", Net(), None)
    for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    import shutil

    shutil.copytree(two_ranks / "cut", tmp_path / "cut")
    (tmp_path / "cut" / "final.json").unlink()  # leave only the ranks' `last` to resume from
    with pytest.raises(CheckpointError, match="2 rank"):
        _trainer(tmp_path / "cut").fit(resume=True)


@pytest.mark.slow
def test_a_training_loop_runs_under_torchrun(tmp_path, cache_dir):
    """`compare train` under torchrun with 2 gloo ranks on the smoke preset."""
    out = tmp_path / "mfs"
    env = {**os.environ, "NAVCOMPARE_CACHE": str(cache_dir), "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
           "-m", "compare.cli", "train", "mapper-free-space", "--preset", "smoke", "--iterations", "3",
           "--out", str(out)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    card = read_card(out / "final")
    assert card["iterations"] == 3 and card["distributed"]["world_size"] == 2
    assert len(list((out / "tb").glob("events.out.tfevents.*"))) == 1
    assert r.stdout.count("mapper-free-space (smoke): 3 iterations") == 1  # rank 0 reports, once
