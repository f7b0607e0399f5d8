"""Shared fixtures: an isolated cache and a real generated building, built once per session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory, ):
    """A session-private cache so tests never read a developer's cache."""
    return tmp_path_factory.mktemp("navcache")


@pytest.fixture(autouse=True)
def _isolated_cache(cache_dir, monkeypatch):
    monkeypatch.setenv("NAVCOMPARE_CACHE", str(cache_dir))


@pytest.fixture(scope="session")
def world(cache_dir):
    """Test building 0 with its lattice (generated once, then cached)."""
    from sim.cache import Cache
    from sim.splits import building_seed
    from sim.world import load_world

    return load_world(building_seed("test", 0), cache=Cache(cache_dir))


def smoke_models() -> tuple[str, ...]:
    """The shipped models the suite trains on the smoke preset: all of them but the
    per-setting fine-tunes of the baselines and of the paper's policy on 5 from path and 40
    from env (gru, nearest-neighbor) or 5 and 10 from path (ours-paper), which load as their
    base does there; every kind keeps a fine-tune on two settings (issue 40: each smoke model
    costs about 20 s of the suite's 10 minutes)."""
    from learned.pretrained import SHIPPED

    skip = {*(f"policy-{k}@{s}" for k in ("gru", "nearest-neighbor") for s in ("5-from-path", "40-from-env")),
            "policy-ours-paper@5-from-path", "policy-ours-paper@10-from-path"}
    return tuple(m for m in SHIPPED if m not in skip)


@pytest.fixture(scope="session")
def smoke_checkpoints(world, cache_dir, tmp_path_factory):
    """The shipped models of :func:`smoke_models` trained on their smoke preset (test building
    0, a few iterations), in a session directory that ``NAVCOMPARE_CHECKPOINTS`` should point
    at (see ``use_smoke_checkpoints``)."""
    import torch

    from learned.pretrained import train_shipped
    from sim.cache import Cache

    root = tmp_path_factory.mktemp("smoke_ckpt")
    n = torch.get_num_threads()
    try:
        train_shipped("smoke", root / "checkpoints", workdir=root / "runs", buildings=[world.building.seed],
                      episodes=2, cache=Cache(cache_dir), iterations=4, models=smoke_models())
    finally:
        torch.set_num_threads(n)
    return root / "checkpoints"


@pytest.fixture
def use_smoke_checkpoints(smoke_checkpoints, monkeypatch):
    """Point the suite at the smoke checkpoints for one test."""
    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(smoke_checkpoints))
    return smoke_checkpoints
