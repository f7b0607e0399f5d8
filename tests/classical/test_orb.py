"""ORB descriptors for tracking (``TrackerConfig.track = "orb"``): the descriptors, the level a
map point is compared at, and the executor on a rendered building."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from classical.features import FeatureConfig, Features
from classical.orb import (
    ORB_INDEX_BUILDS,
    PATCH_PX,
    OrbIndex,
    OrbSettings,
    describe,
    hamming,
    window_distances,
)
from classical.pipeline import ClassicalConfig, ClassicalPathFollower
from classical.tracking import Tracker, TrackerConfig
from classical.types import SparseMap
from sim.cache import Cache
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.render import CameraConfig
from sim.splits import BuildingRef
from sim.types import FORWARD
from sim.world import episode_plan, load_world, registered_images
from tests.seeds import WORLD_SEED


def _texture(seed=0, size=160):
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((size, size)) * 255).astype(np.uint8), (0, 0), 1.5)


def test_descriptors_follow_the_point_and_skip_the_border():
    """The same patch gives the same descriptor wherever it lies in the image (a shifted copy,
    the points shifted with it), different patches give far ones, and points within the
    patch's half-size of the border are left out."""
    s = OrbSettings()
    img = _texture()
    xy = np.array([[60.5, 60.5], [80.5, 90.5], [100.5, 70.5], [5.5, 80.5]])
    j, lev, d = describe(img, xy, [s.own_level], s)
    assert list(j) == [0, 1, 2] and (lev == s.own_level).all() and d.shape == (3, 32)
    shifted = np.roll(img, (7, -4), axis=(0, 1))
    j2, _, d2 = describe(shifted, xy[:3] + [-4, 7], [s.own_level], s)
    w, w2 = d.view(np.uint64), d2.view(np.uint64)
    assert list(j2) == [0, 1, 2] and (hamming(w, w2) == 0).all()
    assert (hamming(w[[0, 1, 2]], w[[1, 2, 0]]) > 64).all()
    j3, lev3, _ = describe(img, xy[:1], [0, 1, 2], s)
    assert list(j3) == [0, 0, 0] and list(lev3) == [0, 1, 2]
    assert describe(img, np.array([[PATCH_PX // 2 - 1.0, 80.0]]), [1], s)[0].size == 0


def test_a_point_is_compared_at_the_level_of_its_predicted_depth():
    """An observation at depth 2 m: a view predicting the point at 2 x 1.2 m compares its
    keypoint with the observation's next coarser level, at 2 m with its own, at 2 / 1.2 m with
    the finer one; past ``max_hamming`` or outside the window nothing matches."""
    s = OrbSettings(levels=3, scale=1.2)
    rng = np.random.default_rng(1)
    desc = rng.integers(0, 2**63, (1, 3, 4), dtype=np.uint64)
    index = OrbIndex(np.zeros((1, 3)), desc, np.ones((1, 3), bool), np.array([2.0]),
                     np.array([0]), np.array([1]))
    for z, level in ((2.4, 2), (2.0, 1), (2.0 / 1.2, 0)):
        q = desc[0, level].view(np.uint8).reshape(1, 32)
        feats = Features(np.zeros((1, 2)), q, np.ones(1), np.zeros(1))
        d = window_distances(feats, index, np.array([0]), np.array([z]), np.ones((1, 1), bool), 256, s)
        assert d[0, 0] == 0.0, (z, level)
        other = (level + 1) % 3  # a keypoint like another level's patch is that far from this one
        q = desc[0, other].view(np.uint8).reshape(1, 32)
        h = int(hamming(desc[0, level][None], desc[0, other][None])[0])
        feats = Features(np.zeros((1, 2)), q, np.ones(1), np.zeros(1))
        d = window_distances(feats, index, np.array([0]), np.array([z]), np.ones((1, 1), bool), 256, s)
        assert d[0, 0] == h * h and h > 64
        d = window_distances(feats, index, np.array([0]), np.array([z]), np.ones((1, 1), bool), h - 1, s)
        assert np.isinf(d[0, 0])
    d = window_distances(feats, index, np.array([0]), np.array([2.0]), np.zeros((1, 1), bool), 256, s)
    assert np.isinf(d).all()


def test_orb_tracking_needs_the_registered_images():
    sparse = SparseMap(np.zeros((1, 3)), np.zeros((1, 128), np.float32), np.zeros(1, np.int64), np.zeros(1),
                       np.zeros((1, 3)), (np.zeros(1, np.int64),))
    with pytest.raises(ValueError, match="registered images"):
        Tracker(sparse, CameraConfig(), FeatureConfig(), TrackerConfig(track="orb"))


@pytest.fixture(scope="module")
def world():
    return load_world(WORLD_SEED)


@pytest.mark.slow
def test_orb_tracking_follows_the_path_and_sees_a_failed_forward(world, tmp_path):
    """``track="orb"`` on all path images: fixes at most steps within 10 cm (median), the map's
    ORB index built once for two episodes on one reference set; with p_fail = 1 the views say
    "still" after every forward."""
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    episodes = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(2)]
    base = ClassicalConfig()
    cfg = dataclasses.replace(base, tracker=dataclasses.replace(base.tracker, track="orb"))
    e = episodes[1]
    images = registered_images(world, e.references["all-from-path"], (224,))
    plan = episode_plan(world, e)
    before = ORB_INDEX_BUILDS[0]
    errs, locs = [], []
    for _ in range(2):
        env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world)
        ex = ClassicalPathFollower(cfg, cache=Cache(tmp_path))
        obs, info = env.reset(options={"episode": 0})
        ex.reset(plan, images)
        for _ in range(e.steps):
            true = info["pose"]
            obs, _, _, _, info = env.step(ex.act(obs))
            errs.append(math.hypot(*(np.asarray(ex.trace[-1]["pose"])[:2] - np.asarray(true)[:2])))
        locs += [r["loc"] for r in ex.trace]
    assert ORB_INDEX_BUILDS[0] - before == 1
    tr = ex._inner.tracker  # relocalization from scratch describes the last view by SIFT
    feats = tr.observe(obs)
    assert feats.descriptors.dtype == np.uint8 and tr.relocalize(feats).ok
    assert np.mean([v == "fix" for v in locs]) >= 0.6, locs
    assert np.median(errs) < 0.1, errs
    e0 = episodes[0]
    plan0 = episode_plan(world, e0)
    env = NavEnv([e0], resolutions=(224,), world_loader=lambda s: world, p_fail=1.0)
    ex = ClassicalPathFollower(cfg, cache=Cache(tmp_path))
    acts = [FORWARD] * 4 if plan0.actions[:4] == (FORWARD,) * 4 else list(plan0.actions[:6])
    obs, _ = env.reset(options={"episode": 0})
    ex.reset(plan0, registered_images(world, e0.references["all-from-path"], (224,)))
    for a in acts:
        ex.act(obs)
        obs, *_ = env.step(a)
    motions = [r["motion"] for r, prev in zip(ex.trace[1:], acts[:-1], strict=True) if prev == FORWARD]
    assert motions and all(m == "still" for m in motions), motions
