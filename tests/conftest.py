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


@pytest.fixture(scope="session")
def smoke_checkpoints(world, cache_dir, tmp_path_factory):
    """Every shipped model trained on its smoke preset (test building 0, a few iterations),
    in a session directory that ``NAVCOMPARE_CHECKPOINTS`` should point at (see
    ``use_smoke_checkpoints``)."""
    import torch

    from learned.pretrained import train_shipped
    from sim.cache import Cache

    root = tmp_path_factory.mktemp("smoke_ckpt")
    n = torch.get_num_threads()
    try:
        train_shipped("smoke", root / "checkpoints", workdir=root / "runs", buildings=[world.building.seed],
                      episodes=2, cache=Cache(cache_dir), iterations=4)
    finally:
        torch.set_num_threads(n)
    return root / "checkpoints"


@pytest.fixture
def use_smoke_checkpoints(smoke_checkpoints, monkeypatch):
    """Point the suite at the smoke checkpoints for one test."""
    monkeypatch.setenv("NAVCOMPARE_CHECKPOINTS", str(smoke_checkpoints))
    return smoke_checkpoints
