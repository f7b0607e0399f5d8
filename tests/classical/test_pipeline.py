"""The assembled classical system on simulator episodes."""

from __future__ import annotations

import numpy as np
import pytest

from classical.pipeline import ClassicalConfig, ClassicalMapper, ClassicalPathFollower, localization_errors
from sim.cache import LRU_DIR, Cache
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.executors import OpenLoopExecutor, check_executor
from sim.splits import BuildingRef
from sim.world import episode_plan, registered_images


@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("test", 0, world.building.seed)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(4)]


def _run(env, ex, plan, images, i, steps, poses=None):
    obs, info = env.reset(options={"episode": i})
    ex.reset(plan, images)
    for _ in range(steps):
        if poses is not None:
            poses.append(info["pose"])
        obs, _, _, _, info = env.step(ex.act(obs))
    return info["distance"]


@pytest.mark.slow
def test_closed_loop_reaches_goal_with_dense_references(world, episodes):
    """All path images registered, p_fail = 0.2: the classical loop beats open-loop replay
    on the same noise draws and reaches the goal (<= 3 actions) in most episodes."""
    env = NavEnv(episodes, resolutions=(224,), world_loader=lambda s: world)
    closed, opened = [], []
    for i, e in enumerate(episodes):
        images = registered_images(world, e.references["all-from-path"], (224,))
        plan = episode_plan(world, e)
        ex = ClassicalPathFollower()
        poses: list = []
        closed.append(_run(env, ex, plan, images, i, e.steps, poses))
        assert ex.diagnostics["map_ok"] and ex.diagnostics["fixes"] > 0
        err = localization_errors(ex.trace, np.array(poses))
        assert np.median(err["position_m"]) < 0.2 and np.median(err["yaw_rad"]) < 0.1, err
        opened.append(_run(env, OpenLoopExecutor(), plan, images, i, e.steps))
    assert np.mean(np.array(closed) <= 3) >= 0.75, closed
    assert np.mean(closed) < np.mean(opened), (closed, opened)


@pytest.mark.slow
def test_sparse_views_degrade_without_crashing(world, episodes, tmp_path):
    """5 views: the map is degraded or failed (recorded), and the executor still acts."""
    e = episodes[0]
    images = registered_images(world, e.references["5-from-path"], (224,))
    m = ClassicalMapper().build_map(images)
    assert (not m.ok and m.reason) or m.info["points"] < 2000
    env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world)
    acts = check_executor(ClassicalPathFollower(), env, episode_plan(world, e), images, episode=0)
    assert len(acts) == e.steps


@pytest.mark.slow
def test_map_cache_per_reference_set(world, episodes, tmp_path):
    e = episodes[1]
    images = registered_images(world, e.references["10-from-path"], (224,))
    mapper = ClassicalMapper(cache=Cache(tmp_path))
    maps = tmp_path / LRU_DIR  # one episode's map: an evictable entry
    a = mapper.build_map(images)
    files = list(maps.iterdir())
    assert len(files) == 1
    b = mapper.build_map(images)
    assert np.array_equal(a.data.sparse.points, b.data.sparse.points)
    assert np.array_equal(a.data.occupancy.state, b.data.occupancy.state)
    assert a.ok == b.ok and a.reason == b.reason
    other = registered_images(world, e.references["5-from-path"], (224,))
    mapper.build_map(other)
    assert len(list(maps.iterdir())) == 2
    # tracking and replanning settings share the map; SfM settings do not
    import dataclasses

    from classical.tracking import TrackerConfig

    cfg = ClassicalConfig(tracker=TrackerConfig(min_inliers=6))
    ClassicalMapper(cfg, cache=Cache(tmp_path)).build_map(images)
    assert len(list(maps.iterdir())) == 2
    cfg = dataclasses.replace(cfg, sfm=dataclasses.replace(cfg.sfm, ratio=0.7))
    ClassicalMapper(cfg, cache=Cache(tmp_path)).build_map(images)
    assert len(list(maps.iterdir())) == 3


@pytest.mark.slow
def test_rgbd_source_needs_depth_and_builds_grid(world, episodes):
    e = episodes[2]
    cfg = ClassicalConfig(source="rgbd")
    no_depth = registered_images(world, e.references["40-from-env"], (224,))
    with pytest.raises(ValueError, match="depth"):
        ClassicalMapper(cfg).build_map(no_depth)
    images = registered_images(world, e.references["40-from-env"], (224,), depth=True)
    m = ClassicalMapper(cfg).build_map(images)
    assert m.ok and m.free_space is not None and m.info["coverage"] > 0.05


def test_bad_inputs():
    from sim.config import ConfigError

    with pytest.raises(ConfigError, match="source"):
        ClassicalConfig(source="lidar")
