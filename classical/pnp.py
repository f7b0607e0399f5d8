"""Localising one query image against a :class:`~classical.types.SparseMap` by PnP.

SIFT (``classical.features``, RootSIFT) of the query against the map's observation
descriptors (``sparse_map.desc``) with a ratio test whose second neighbor must describe
a *different* 3D point (a point seen from several images has several near-identical
descriptors), then ``pycolmap.estimate_and_refine_absolute_pose`` (LO-RANSAC + refinement)
or ``cv2.solvePnPRansac`` (USAC_MAGSAC). The 6-DoF camera pose becomes a planar pose
``(x, y, yaw)``: the optical centre's (x, y) and the heading of the optical axis
projected on the floor.

Failures are data: ``PnPResult(ok=False, reason=...)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from sim.config import check_choice, check_range
from sim.render import CameraConfig, intrinsics

from .features import FeatureConfig, extract_one
from .types import SparseMap


@dataclass(frozen=True)
class PnPConfig:
    features: FeatureConfig = field(default_factory=FeatureConfig)
    ratio: float = 0.85
    """Lowe ratio (L2 distances) against the nearest descriptor of another point."""
    min_inliers: int = 12
    """Accept a pose only with at least this many RANSAC inliers."""
    max_error_px: float = 4.0
    """RANSAC reprojection threshold, pixels."""
    solver: str = "pycolmap"
    """"pycolmap" (estimate_and_refine_absolute_pose) or "opencv" (solvePnPRansac)."""
    max_height_error_m: float = 0.5
    """Reject a pose whose optical centre is further than this from the known camera height."""
    knn: int = 8
    """Neighbors examined to find the second-best *point* for the ratio test."""
    flann_checks: int = 32
    """FLANN leaf checks for maps larger than ``BRUTE_FORCE_MAX`` descriptors."""

    def __post_init__(self) -> None:
        o = "PnPConfig"
        if not isinstance(self.features, FeatureConfig):
            raise ValueError(f"{o}.features must be a FeatureConfig")
        check_range(o, "ratio", self.ratio, 0.1, 1.0)
        check_range(o, "min_inliers", self.min_inliers, 4, 100_000, integer=True)
        check_range(o, "max_error_px", self.max_error_px, 0.1, 100.0)
        check_choice(o, "solver", self.solver, ("pycolmap", "opencv"))
        check_range(o, "max_height_error_m", self.max_height_error_m, 0.0, 100.0)
        check_range(o, "knn", self.knn, 2, 64, integer=True)
        check_range(o, "flann_checks", self.flann_checks, 1, 10_000, integer=True)


@dataclass(frozen=True)
class PnPResult:
    ok: bool
    pose: np.ndarray | None
    """(3,) world (x, y, yaw) or None."""
    inliers: int
    matches: int
    reason: str | None = None
    position_error: float | None = None
    """Filled by callers that know the true pose (planar metres); None here."""
    diagnostics: dict[str, Any] = field(default_factory=dict)
    """``world_from_cam`` (4, 4) when a pose was estimated, timings_s, height_m, ..."""


_INDEX_CACHE: list[tuple[np.ndarray, Any]] = []  # (desc array, FLANN index), most recent last
_INDEX_CACHE_SIZE = 4
BRUTE_FORCE_MAX = 4096
"""Maps with at most this many descriptors are matched by one GEMM; larger ones through a
FLANN k-d forest built once per map (cached on the identity of ``sparse_map.desc``)."""


def _flann(desc: np.ndarray):
    for d, idx in _INDEX_CACHE:
        if d is desc:
            return idx
    # the randomized k-d trees draw from OpenCV's global RNG: seed it, or the index (and every
    # match, fix and replan after it) depends on what ran before in the process
    cv2.setRNGSeed(0)
    idx = cv2.flann_Index(np.ascontiguousarray(desc, np.float32), dict(algorithm=1, trees=4))
    _INDEX_CACHE.append((desc, idx))
    del _INDEX_CACHE[:-_INDEX_CACHE_SIZE]
    return idx


def _knn(q: np.ndarray, desc: np.ndarray, k: int, checks: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(Q, k) neighbor indices sorted by distance and their squared L2 distances."""
    m = len(desc)
    k = min(k, m)
    if m <= BRUTE_FORCE_MAX:
        s = q @ desc.T
        top = np.argpartition(-s, k - 1, axis=1)[:, :k] if k < m else np.tile(np.arange(m), (len(q), 1))
        r = np.arange(len(q))[:, None]
        top = top[r, np.argsort(-s[r, top], axis=1)]
        return top, np.maximum(2.0 - 2.0 * s[r, top], 0.0)
    idx, d2 = _flann(desc).knnSearch(np.ascontiguousarray(q, np.float32), k, params=dict(checks=checks))
    return np.asarray(idx, np.int64).reshape(len(q), k), np.asarray(d2, np.float64).reshape(len(q), k)


def match_to_map(q_desc: np.ndarray, map_desc: np.ndarray, desc_point: np.ndarray,
                 ratio: float = 0.85, knn: int = 8, checks: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """(query keypoint indices, point indices) passing the ratio test against the nearest
    descriptor of a *different* point among the ``knn`` nearest; one query per point."""
    if len(q_desc) == 0 or len(map_desc) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    top, d2 = _knn(q_desc, map_desc, knn, checks)
    pts = np.asarray(desc_point)[top]
    other = pts != pts[:, :1]
    has = other.any(axis=1)
    j2 = np.argmax(other, axis=1)
    d_second = np.where(has, d2[np.arange(len(top)), j2], 4.0)  # none among k: max distance
    ok = d2[:, 0] < (ratio * ratio) * d_second
    qi = np.nonzero(ok)[0]
    pi = pts[qi, 0]
    if len(qi):  # one query keypoint per point: keep the closest
        best = np.lexsort((d2[qi, 0], pi))
        keep = np.ones(len(best), bool)
        keep[1:] = pi[best][1:] != pi[best][:-1]
        qi, pi = qi[best][keep], pi[best][keep]
    return qi.astype(np.int64), pi.astype(np.int64)


def planar_from_world_from_cam(wc: np.ndarray) -> np.ndarray:
    """(x, y, yaw) of a 4x4 world_from_cam: centre (x, y) and the floor heading of the
    optical axis (camera z); falls back to the camera's -y (up) axis if looking straight down."""
    fwd = wc[:3, 2]
    if math.hypot(fwd[0], fwd[1]) < 1e-6:
        fwd = -wc[:3, 1]
    return np.array([wc[0, 3], wc[1, 3], math.atan2(fwd[1], fwd[0])])


def _solve(p2: np.ndarray, p3: np.ndarray, K: np.ndarray, res: int, cfg: PnPConfig):
    """(cam_from_world 4x4, inlier mask) or (None, reason)."""
    if cfg.solver == "pycolmap":
        import pycolmap

        cam = pycolmap.Camera(model="PINHOLE", width=res, height=res,
                              params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=1)
        est = pycolmap.AbsolutePoseEstimationOptions()
        est.ransac.max_error = cfg.max_error_px
        est.ransac.random_seed = 0
        ref = pycolmap.AbsolutePoseRefinementOptions()
        out = pycolmap.estimate_and_refine_absolute_pose(p2, p3, cam, est, ref)
        if out is None:
            return None, "pycolmap absolute pose estimation failed"
        T = np.eye(4)
        T[:3, :] = np.asarray(out["cam_from_world"].matrix())
        return T, np.asarray(out["inlier_mask"], bool)
    cv2.setRNGSeed(0)  # RANSAC draws from OpenCV's global RNG
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        p3.astype(np.float64), (p2 - 0.5).astype(np.float64), K, None,
        reprojectionError=cfg.max_error_px, confidence=0.9999, iterationsCount=2000,
        flags=cv2.USAC_MAGSAC)
    if not ok or inl is None:
        return None, "cv2.solvePnPRansac failed"
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    mask = np.zeros(len(p2), bool)
    mask[np.asarray(inl).ravel()] = True
    return T, mask


def localize(sparse_map: SparseMap, rgb: np.ndarray, camera: CameraConfig | dict | None = None,
             cfg: PnPConfig | None = None) -> PnPResult:
    """Planar pose of the query image ``rgb`` (res, res, 3) uint8 in the map's world frame."""
    cfg = cfg or PnPConfig()
    cam = camera if isinstance(camera, CameraConfig) else CameraConfig(**(camera or {}))
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
        raise ValueError(f"localize: rgb must be a square (res, res, 3) uint8 image, got {rgb.shape}")
    res = rgb.shape[0]
    timings: dict[str, float] = {}
    diag: dict[str, Any] = {"timings_s": timings}
    if len(sparse_map.points) == 0 or len(sparse_map.desc) == 0:
        return PnPResult(False, None, 0, 0, "empty sparse map", diagnostics=diag)
    t0 = time.perf_counter()
    f = extract_one(rgb, cfg.features)
    timings["extract"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    qi, pi = match_to_map(f.descriptors, sparse_map.desc, sparse_map.desc_point, cfg.ratio, cfg.knn,
                          cfg.flann_checks)
    timings["match"] = time.perf_counter() - t0
    diag["keypoints"] = len(f)
    nm = int(len(qi))
    if nm < max(cfg.min_inliers, 4):
        return PnPResult(False, None, 0, nm, f"too few matches ({nm} < {cfg.min_inliers})", diagnostics=diag)
    K = intrinsics(res, cam.hfov_deg)
    t0 = time.perf_counter()
    try:
        T, mask = _solve(f.keypoints[qi].astype(np.float64), sparse_map.points[pi].astype(np.float64),
                         K, res, cfg)
    except Exception as e:  # solver failure is data
        T, mask = None, f"PnP solver error: {type(e).__name__}: {e}"
    timings["pnp"] = time.perf_counter() - t0
    if T is None:
        return PnPResult(False, None, 0, nm, str(mask), diagnostics=diag)
    ninl = int(mask.sum())
    wc = np.linalg.inv(T)
    diag["world_from_cam"] = wc
    diag["height_m"] = float(wc[2, 3])
    pose = planar_from_world_from_cam(wc)
    if ninl < cfg.min_inliers:
        return PnPResult(False, None, ninl, nm, f"too few inliers ({ninl} < {cfg.min_inliers})",
                         diagnostics=diag)
    if abs(wc[2, 3] - cam.height_m) > cfg.max_height_error_m:
        return PnPResult(False, None, ninl, nm,
                         f"implausible camera height {wc[2, 3]:.2f} m (expected {cam.height_m:.2f})",
                         diagnostics=diag)
    return PnPResult(True, pose, ninl, nm, None, diagnostics=diag)
