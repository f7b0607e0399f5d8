"""Shared fixtures: an isolated cache and a real generated building, built once per session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def pytest_configure(config):
    """Under pytest-xdist each worker runs torch on its share of the cores (one thread each
    on this 2-core machine): two workers with a thread per core each made OpenMP's waiting
    threads take the cores from each other (a 17 s training test took 311 s)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    if workers > 1:
        import torch

        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


def _shared_dir(tmp_path_factory, name: str) -> Path:
    """A directory of this test session: under pytest-xdist one that every worker shares
    (the parent of the workers' base temporary directories), else a fresh one."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        d = tmp_path_factory.getbasetemp().parent / name
        d.mkdir(exist_ok=True)
        return d
    return tmp_path_factory.mktemp(name)


@pytest.fixture(autouse=True)
def _seeded_global_generators():
    """Every test starts from the same global generator state (torch, numpy, random), so one
    that builds a model without a generator of its own draws the same weights whatever ran
    before it in its xdist worker (an order-dependent draw failed CI at 1b202b9)."""
    import random

    import numpy as np
    import torch

    random.seed(0)
    np.random.seed(0)
    torch.manual_seed(0)


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory):
    """A session-private cache so tests never read a developer's cache; the xdist workers
    share it (the cache writes atomically and a given key always holds the same bytes, so a
    building or render that two workers build at once is written twice, identically)."""
    return _shared_dir(tmp_path_factory, "navcache")


@pytest.fixture(autouse=True)
def _isolated_cache(cache_dir, monkeypatch):
    monkeypatch.setenv("NAVCOMPARE_CACHE", str(cache_dir))


@pytest.fixture(scope="session")
def world(cache_dir):
    """Building ``WORLD_SEED`` (``tests.seeds``) with its lattice (generated once, then cached)."""
    from sim.cache import Cache
    from sim.world import load_world
    from tests.seeds import WORLD_SEED

    return load_world(WORLD_SEED, cache=Cache(cache_dir))


def smoke_models() -> tuple[str, ...]:
    """The shipped models the suite trains on the smoke preset: all of them but the
    per-setting fine-tunes of the baselines and of the paper's policy on 5 from path and 40
    from env (gru, nearest-neighbor) or 5 and 10 from path (ours-paper), which load as their
    family's base does there (``policy-KIND``; at 40 from env the family model
    ``policy-KIND@env``); every kind keeps a fine-tune on two settings (issue 40: each smoke
    model costs about 20 s of the suite's 10 minutes)."""
    from learned.pretrained import SHIPPED

    skip = {*(f"policy-{k}@{s}" for k in ("gru", "nearest-neighbor") for s in ("5-from-path", "40-from-env")),
            "policy-ours-paper@5-from-path", "policy-ours-paper@10-from-path"}
    return tuple(m for m in SHIPPED if m not in skip)


@pytest.fixture(scope="session")
def smoke_checkpoints(world, cache_dir, tmp_path_factory):
    """The shipped models of :func:`smoke_models` trained on their smoke preset (test building
    0, a few iterations), in a session directory that ``NAVCOMPARE_CHECKPOINTS`` should point
    at (see ``use_smoke_checkpoints``). Under pytest-xdist the workers share one directory and
    split the training: each model is trained once, under its own lock, by whichever worker
    comes to it first; the even workers go through the models from the front, the odd ones
    from the back (a fine-tune after its base, which the other worker may be training)."""
    import torch
    from filelock import FileLock

    from learned.loops import PER_SETTING
    from learned.pretrained import train_shipped
    from sim.cache import Cache

    root = _shared_dir(tmp_path_factory, "smoke_ckpt")
    models = smoke_models()
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    order = models if int(worker.removeprefix("gw") or 0) % 2 == 0 else models[::-1]

    def ensure(m: str) -> None:
        base = PER_SETTING[m].base_model if m in PER_SETTING else None
        if base is not None:
            ensure(base)
        with FileLock(str(root / f"{m}.lock")):
            if (root / f"{m}.trained").exists():
                return
            train_shipped("smoke", root / "checkpoints", workdir=root / "runs",
                          buildings=[world.building.seed], episodes=2, cache=Cache(cache_dir), iterations=4,
                          models=(m,))
            (root / f"{m}.trained").touch()

    n = torch.get_num_threads()
    try:
        for m in order:
            ensure(m)
    finally:
        torch.set_num_threads(n)
    return root / "checkpoints"


@pytest.fixture
def use_smoke_checkpoints(smoke_checkpoints, monkeypatch):
    """Point the suite at the smoke checkpoints for one test."""
    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(smoke_checkpoints))
    return smoke_checkpoints


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(config, items):
    """The tests marked slow first (in their collected order), then the others: under
    pytest-xdist the long tests are dealt out to the workers at the start and the short
    ones fill in behind them, so no worker is left alone with a long test at the end."""
    items[:] = [i for i in items if i.get_closest_marker("slow")] + \
               [i for i in items if not i.get_closest_marker("slow")]
