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
