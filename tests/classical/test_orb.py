"""ORB descriptors for tracking (``TrackerConfig.track = "orb"``): the descriptors, the level a
map point is compared at (the executor on a rendered building: tests/classical/test_tracking.py)."""

from __future__ import annotations

import numpy as np
import pytest

from classical.features import FeatureConfig, Features
from classical.orb import (
    PATCH_PX,
    OrbIndex,
    OrbSettings,
    describe,
    hamming,
    window_distances,
)
from classical.tracking import Tracker, TrackerConfig
from classical.types import SparseMap
from sim.render import CameraConfig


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
