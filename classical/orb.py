"""Binary features for tracking: upright ORB in the view, ORB descriptors of the map's points.

The SfM map is triangulated from SIFT (:mod:`classical.sfm`); SIFT of a tracked view is most of
a tracking step's time. With ``TrackerConfig.track = "orb"`` a view is described by ORB instead
(OpenCV's FAST detector on a scale pyramid, BRIEF descriptors of 256 bits), and each map point
gets ORB descriptors of its own, computed once per map at the point's projections into the
registered images that observe it:

* **Upright**: the camera's height, pitch and roll are fixed on this robot, so no descriptor is
  steered by the patch's orientation (one fixed angle in the view and in the map): the
  orientation estimate's noise costs matches and buys no invariance the robot needs.
* **A descriptor per observation and scale**: each observing image describes the point at
  ``orb_levels`` patch sizes around its own; a view compares its keypoint with the one whose
  patch covers what its own patch covers at the point's predicted depth (a point seen nearer
  or further than in the registered image finds a patch of its size), and a keypoint's distance
  to a point is the smallest over the point's observations.
* **Matching by pairs**: only the (keypoint, point) pairs inside the prediction's windows are
  compared (numpy's ``bitwise_count`` on 64-bit words), with the same ratio test and one
  keypoint per point as SIFT's guided matching.

Keypoints use the half-pixel convention of :mod:`classical.features`; :class:`Features` holds
ORB's (K, 32) uint8 descriptors and each keypoint's pyramid level as its ``scale``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from sim.render import CameraConfig, intrinsics

from .features import Features, _gray
from .sfm import registered_cam_from_world
from .types import SparseMap

PATCH_PX = 31
"""ORB's patch side at the view's own scale, pixels (OpenCV's default)."""


@dataclass(frozen=True)
class OrbSettings:
    """ORB's descriptor pyramid (``TrackerConfig``'s ``orb_levels`` and ``orb_scale``): the
    view's keypoints are described at its own scale, the map points' at ``levels`` scales
    centred on it (``scale`` apart)."""

    levels: int = 3
    scale: float = 1.2

    @property
    def own_level(self) -> int:
        """The pyramid level that is the image itself (OpenCV's ``firstLevel``)."""
        return self.levels // 2


@dataclass(frozen=True)
class OrbIndex:
    """The map's points as ORB matches them, one row per observation (a point seen in one
    registered image): ``points`` (P, 3) world; ``desc`` (O, L, 4) uint64, the observation's
    256-bit descriptor at each of the L levels (``valid`` (O, L) where the patch fits in the
    image); ``depth`` (O,) the point's depth in that image, metres; ``start`` / ``count`` (P,)
    each point's run of observations."""

    points: np.ndarray
    desc: np.ndarray
    valid: np.ndarray
    depth: np.ndarray
    start: np.ndarray
    count: np.ndarray


_DESCRIBERS: dict[OrbSettings, Any] = {}
ORB_INDEX_BUILDS = [0]
"""How many ORB point indices :func:`orb_point_index` has built in this process (a test counts them)."""
_ORB_CACHE: list[tuple[str, OrbIndex]] = []
_ORB_CACHE_SIZE = 4


def _describer(s: OrbSettings):
    if s not in _DESCRIBERS:
        _DESCRIBERS[s] = cv2.ORB_create(nfeatures=1, scaleFactor=s.scale, nlevels=s.levels,
                                        edgeThreshold=PATCH_PX // 2, firstLevel=s.own_level, WTA_K=2,
                                        patchSize=PATCH_PX)
    return _DESCRIBERS[s]


def describe(gray: np.ndarray, xy: np.ndarray, levels: list[int], s: OrbSettings
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Upright ORB descriptors of the (n, 2) half-pixel points ``xy`` of ``gray`` at each
    pyramid level in ``levels``: ``(point index (m,), level (m,), descriptors (m, 32) uint8)``
    for those at least ``PATCH_PX // 2 + 1`` pixels from the border."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2) - 0.5  # OpenCV's pixel centres are integers
    b, (h, w) = PATCH_PX // 2 + 1, gray.shape[:2]
    j = np.flatnonzero((xy[:, 0] >= b) & (xy[:, 1] >= b) & (xy[:, 0] < w - b) & (xy[:, 1] < h - b))
    if len(j) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 32), np.uint8)
    pts = np.ascontiguousarray(xy[j], np.float32)
    idx, lev, out = [], [], []
    for level in levels:  # KeyPoint.convert builds them in C++; its fixed angle (-1) is the same everywhere
        kps = cv2.KeyPoint.convert(pts, PATCH_PX * s.scale ** (level - s.own_level), 0.0, int(level), 0)
        kept, d = _describer(s).compute(gray, kps)
        if d is None or not kept:
            continue
        jj = j
        if len(kept) != len(pts):  # a point on the border's edge dropped: find the others
            at = {(float(x), float(y)): i for i, (x, y) in enumerate(pts)}
            jj = j[np.array([at[k.pt] for k in kept], np.int64)]
        idx.append(jj)
        lev.append(np.full(len(jj), level, np.int64))
        out.append(d)
    if not out:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 32), np.uint8)
    return np.concatenate(idx), np.concatenate(lev), np.ascontiguousarray(np.concatenate(out), np.uint8)


def orb_features(gray: np.ndarray, keypoints: np.ndarray, scale: np.ndarray, s: OrbSettings) -> Features:
    """:class:`Features` of a view whose ``keypoints`` (K, 2) were detected already (SIFT's), with
    upright ORB descriptors (K', 32) uint8 at the view's own scale (points near the border are
    dropped)."""
    j, _, d = describe(gray, keypoints, [s.own_level], s)
    xy, sc = np.asarray(keypoints, np.float64)[j], np.asarray(scale, np.float64)[j]
    return Features(xy, d, sc, np.zeros(len(j)))


def empty_orb() -> Features:
    return Features(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros(0), np.zeros(0))


def _images_key(sparse_key: str, images: Any, res: int, s: OrbSettings) -> str:
    h = hashlib.sha1(sparse_key.encode())
    h.update(np.ascontiguousarray(images.poses, np.float64).tobytes())
    if getattr(images, "world_from_cam", None) is not None:
        h.update(np.ascontiguousarray(images.world_from_cam, np.float64).tobytes())
    h.update(np.ascontiguousarray(images.rgb[res]).tobytes())
    h.update(repr(s).encode())
    return h.hexdigest()


def orb_point_index(sparse: SparseMap, sparse_key: str, images: Any, camera: CameraConfig, res: int,
                    s: OrbSettings) -> OrbIndex:
    """ORB descriptors of ``sparse``'s points at their projections into the registered
    ``images`` that observe them (``sparse.image_points``), at every pyramid level of ``s``;
    built once per map and reference set (a small cache keyed on both)."""
    if res not in images.rgb:
        raise ValueError(f"ORB tracking needs the registered images at {res} px")
    key = _images_key(sparse_key, images, res, s)
    for k, idx in _ORB_CACHE:
        if k == key:
            return idx
    pts = np.asarray(sparse.points, np.float64)
    K = intrinsics(res, camera.hfov_deg)
    T = registered_cam_from_world(images, np.asarray(images.poses, np.float64), camera)
    rows, n_obs = [], 0
    for i, seen in enumerate(sparse.image_points):
        seen = np.asarray(seen, np.int64)
        if i >= len(images.rgb[res]) or len(seen) == 0:
            continue
        xc = pts[seen] @ T[i, :3, :3].T + T[i, :3, 3]
        front = xc[:, 2] > 1e-6
        seen, xc = seen[front], xc[front]
        uv = np.stack([K[0, 0] * xc[:, 0] / xc[:, 2] + K[0, 2], K[1, 1] * xc[:, 1] / xc[:, 2] + K[1, 2]], 1)
        j, lev, d = describe(_gray(images.rgb[res][i]), uv, list(range(s.levels)), s)
        rows.append((seen, xc[:, 2], n_obs + j, lev, d))
        n_obs += len(seen)
    n = len(pts)
    owner = np.concatenate([r[0] for r in rows]) if rows else np.zeros(0, np.int64)
    depth = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0)
    desc = np.zeros((n_obs, s.levels, 4), np.uint64)
    valid = np.zeros((n_obs, s.levels), bool)
    for _, _, o, lev, d in rows:
        desc[o, lev] = d.view(np.uint64)
        valid[o, lev] = True
    keep = valid.any(axis=1)
    order = np.flatnonzero(keep)[np.argsort(owner[keep], kind="stable")]
    owner, depth, desc, valid = owner[order], depth[order], desc[order], valid[order]
    count = np.bincount(owner, minlength=n).astype(np.int64)
    start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
    idx = OrbIndex(pts, np.ascontiguousarray(desc), valid, depth, start, count)
    ORB_INDEX_BUILDS[0] += 1
    _ORB_CACHE.append((key, idx))
    del _ORB_CACHE[:-_ORB_CACHE_SIZE]
    return idx


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamming distances of (n, 4) uint64 words ``a`` and ``b``."""
    return np.bitwise_count(a ^ b).sum(axis=1, dtype=np.int64)


def window_distances(feats: Features, index: OrbIndex, vis: np.ndarray, z: np.ndarray, inside: np.ndarray,
                     max_hamming: int, s: OrbSettings) -> np.ndarray:
    """(K, V) float: each keypoint's smallest Hamming distance to the observations of each
    visible point ``vis`` (predicted depth ``z`` (V,)) whose window holds it (``inside`` (K, V)
    bool), squared (so the ratio test of :func:`classical.tracking._ratio_unique` reads
    distances); inf outside the windows and past ``max_hamming``. Each observation is compared
    at the level whose patch covers what the view's own-scale patch covers at depth ``z``."""
    out = np.full(inside.shape, np.inf)
    kq, vj = np.nonzero(inside)
    cnt = index.count[vis[vj]]
    has = cnt > 0
    kq, vj, cnt = kq[has], vj[has], cnt[has]
    if len(kq) == 0:
        return out
    off = np.cumsum(cnt) - cnt
    pair = np.repeat(np.arange(len(kq)), cnt)
    o = index.start[vis[vj]][pair] + (np.arange(len(pair)) - off[pair])
    # level l's patch spans scale^(l - own) of the registered image's pixels, that is
    # scale^(l - own) depth_o / f metres; the view's own patch spans z / f
    lev = s.own_level + np.rint(np.log(np.maximum(z[vj][pair], 1e-3) / index.depth[o])
                                / math.log(s.scale)).astype(np.int64)
    lev = np.clip(lev, 0, s.levels - 1)
    ok = index.valid[o, lev]
    h = np.full(len(o), 1 << 20, np.int64)
    q = np.ascontiguousarray(feats.descriptors).view(np.uint64)
    h[ok] = hamming(q[kq[pair[ok]]], index.desc[o[ok], lev[ok]])
    h = np.minimum.reduceat(h, off)
    ok = h <= max_hamming
    out[kq[ok], vj[ok]] = h[ok].astype(np.float64) ** 2
    return out


def all_distances(a: Features, b: Features) -> np.ndarray:
    """(Ka, Kb) float squared Hamming distances of two views' ORB descriptors."""
    qa = np.ascontiguousarray(a.descriptors).view(np.uint64)
    qb = np.ascontiguousarray(b.descriptors).view(np.uint64)
    h = np.zeros((len(qa), len(qb)), np.int64)
    for w in range(qa.shape[1]):  # a word at a time: (Ka, Kb) temporaries, not (Ka, Kb, 4)
        h += np.bitwise_count(qa[:, w:w + 1] ^ qb[None, :, w])
    return h.astype(np.float64) ** 2


__all__ = ["ORB_INDEX_BUILDS", "OrbIndex", "OrbSettings", "all_distances", "describe", "empty_orb",
           "hamming", "orb_features", "orb_point_index", "window_distances"]
