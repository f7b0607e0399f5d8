"""Visual tracking against a sparse map: guided PnP, frame-to-frame odometry and a gate.

Where :func:`classical.pnp.localize` solves the kidnapped-robot problem at every step (all
of the query's keypoints against every descriptor of the map), a :class:`Tracker` uses the
pose the filter predicts:

* **One descriptor per map point** (the re-normalised mean of its observations' RootSIFT
  descriptors), computed once per map and cached with it (:func:`point_index`; the count
  of builds is :data:`INDEX_BUILDS`).
* **Guided matching** (:meth:`Tracker.guided_fix`): the map points are projected into the
  predicted camera; a query keypoint may only match a point whose projection lies within a
  window of ``search_sigmas`` standard deviations of the prediction (the window grows with
  the position and yaw uncertainty and shrinks with depth), with a ratio test among the
  points of that window.
* **Upright two-point RANSAC** (:func:`upright_ransac`): camera height and tilt are known,
  so two correspondences fix (x, y, yaw) in closed form; at most ``max_trials`` hypotheses
  (about 1,000, all pairs when fewer), scored together, instead of 6-DoF P3P at COLMAP's
  mapping defaults (10,000 trials, confidence 0.99999).
* **Planar refinement and its covariance**: camera height and tilt are known, so the pose is
  refined over (x, y, yaw) only, by Gauss-Newton on the inliers' reprojection errors; the
  fix's covariance is ``sigma_px^2 (J^T J)^-1`` with ``sigma_px`` the inliers' RMS residual
  (floored): many well-spread inliers give a tight fix, a few clustered ones a loose one.
* **A Mahalanobis gate** (:func:`mahalanobis`): a fix is accepted only when its innovation
  against the prediction, under the sum of both covariances, is below ``gate_chi2``.
* **Frame-to-frame odometry** (:meth:`Tracker.motion`): after a forward command the
  previous and the current view are matched; when the median displacement of the matches is
  below ``still_px`` the robot did not move (a failed forward, a between-factor of zero);
  otherwise it moved one step (a between-factor on the translation), and with
  ``motion_geometry`` the essential matrix adds the relative heading and the direction of
  travel (:meth:`Tracker.relative_motion`, scaled to one lattice step).
* **Relocalization from scratch** (:meth:`Tracker.relocalize`) only when tracking is lost:
  every keypoint against every point descriptor, then the same RANSAC and refinement.

Frames as in :mod:`sim.camera`: planar poses are world ``(x, y, yaw)``; covariances of a
pose are in its **body** frame ``(x forward, y left, yaw)``, GTSAM's tangent space of a
``Pose2``. Keypoints use the half-pixel convention of :mod:`classical.features`. Nothing
here raises on a hard scene: every failure is a :class:`TrackResult` with a ``reason``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.config import check_choice, check_range
from sim.render import CameraConfig, intrinsics, world_from_cam
from sim.types import RegisteredImages

from .features import FeatureConfig, Features, detect_one, extract_one
from .features import _gray as gray
from .orb import OrbIndex, OrbSettings, all_distances, orb_features, orb_point_index, window_distances
from .pose_geometry import (
    _inliers,
    body_cov_from_world,
    innovation,
    mahalanobis,
    project,
    project_many,
    refine_attitude,
    refine_planar,
    rotation_parallax_px,
    upright_ransac,
)
from .types import SparseMap


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of guided tracking (see the module docstring); every range is inclusive."""

    first_octave: int = 0
    """SIFT's first octave for the views tracked: 0 (the pyramid starts at the view's resolution)
    or -1 (OpenCV's own: the image doubled first, as for the map's features). On 9 val episodes
    (buildings 100001-100003, 40-from-env) 0 took 5.9 ms a view instead of 21.9 and a step
    16 ms instead of 49 (medians, quiet machine) at the same success (8 of 9) and error
    (0.9 vs 1.1 cm median)."""
    max_features: int = 0
    """Keypoints kept per tracked view, the strongest (0: the map's ``FeatureConfig.max_features``;
    else 20-100,000). SIFT's descriptors are most of a tracked view's cost: at ``first_octave`` 0
    a 224x224 view has about 220 keypoints (val median), and 100 of them took 5.4 ms of one core
    instead of 12.3 (30 views, the machine loaded)."""
    search_sigmas: float = 3.0
    """Matching window around a point's predicted projection, in standard deviations of the
    prediction (1-10)."""
    min_window_px: float = 6.0
    """Smallest matching window radius, pixels (0.5-100): covers keypoint localisation error."""
    max_window_px: float = 48.0
    """Largest matching window radius, pixels (1-1000); past it the prediction is no guide."""
    ratio: float = 0.9
    """Lowe ratio (L2) of the best to the second-best point inside a keypoint's window (0.1-1)."""
    reloc_ratio: float = 0.85
    """Lowe ratio of relocalization from scratch, against every point of the map (0.1-1)."""
    max_trials: int = 1000
    """Upright two-point RANSAC hypotheses at most (10-100,000; all pairs when fewer)."""
    max_error_px: float = 4.0
    """RANSAC inlier threshold, pixels (0.1-100)."""
    ransac_confidence: float = 0.999
    """RANSAC stops once this confidence of having drawn an all-inlier pair is reached
    (0.5-1; 1 scores all ``max_trials`` hypotheses, as before). Tracking's prediction is scored
    first, so a good one ends the search after the first 64 hypotheses."""
    min_inliers: int = 8
    """A fix needs at least this many inliers after refinement (4-100,000); three unknowns and a
    gate against the prediction make fewer than the 6-DoF solver's 12 enough."""
    refine_iterations: int = 5
    """Gauss-Newton iterations of the planar refinement (0-50)."""
    residual_floor_px: float = 0.5
    """Lower bound on the residual sigma that scales the fix covariance, pixels (0.01-100)."""
    fix_cov_scale: float = 4.0
    """Factor on the fix covariance from the solver (1-1000): reprojection errors of one view are
    not independent (the map's own error is common to them), so the raw covariance is too tight."""
    max_fix_sigma_m: float = 0.2
    """A fix whose position standard deviation (largest axis, after ``fix_cov_scale``) exceeds
    this is refused as uninformative, metres (0-100; 0 keeps every fix). Such fixes pass the
    gate because they are loose and carry the wrong ones: on 18 val episodes (6 buildings,
    40-from-env) 3 of the 4 accepted fixes more than 0.5 m off had sigma > 0.14 m, against a
    median of 0.05 m; 0.2 keeps 221 of 228 fixes and 2 of the 4 wrong ones."""
    gate_chi2: float = 16.27
    """Mahalanobis gate on a fix's innovation (3 degrees of freedom; 16.27 is the 99.9% quantile),
    0 disables the gate (0-1e6)."""
    lost_sigma_m: float = 0.6
    """Tracking is lost when the predicted position's standard deviation exceeds this, metres
    (0.05-100)."""
    lost_after_rejections: int = 4
    """...or after this many consecutive gated-out fixes that each had enough inliers (1-1000)."""
    reloc_min_inliers: int = 15
    """Relocalization from scratch is accepted (ungated) with at least this many inliers (4-100,000)."""
    fixes: bool = True
    """Fixes against the map; False leaves odometry and frame-to-frame motion only (the
    ``classical-vo`` ablation)."""
    guided: bool = True
    """Guided, gated fixes from the prediction; False relocalizes every view from scratch and
    accepts it ungated (with ``classical-pnp-only``'s flat odometry: no prior at all)."""
    motion: bool = True
    """Frame-to-frame odometry after forward commands (the failed-forward detector)."""
    motion_ratio: float = 0.8
    """Lowe ratio of the frame-to-frame matching (0.1-1)."""
    motion_min_matches: int = 15
    """Frame-to-frame matches needed to decide moved / still (4-100,000)."""
    still_px: float = 1.0
    """``still_test`` flow: median displacement below which the robot did not move, pixels (0.01-50)."""
    still_test: str = "flow"
    """How a failed forward is told from the images: ``flow`` (the matches' median displacement
    below ``still_px``: a still camera renders the same view) or ``parallax`` (the median
    displacement left once the best-fitting camera rotation is removed, below
    ``still_parallax_px``: a jittered camera turns a little without moving)."""
    still_parallax_px: float = 4.0
    """``still_test`` parallax: median residual displacement below which the robot did not move,
    pixels (0.01-50). A 2 cm shake at 2 m moves points about 2 px, a 40 cm forward 10 px or more
    away from the image centre."""
    attitude_sigma_deg: float = 0.0
    """Standard deviation of the tracked camera's pitch and roll about its mount, degrees (0-10).
    0: the mount is exact (the upright solver's model). Else RANSAC scores with a margin of
    ``f tan(2 sigma)`` pixels and the refinement estimates pitch and roll too, under a Gaussian
    prior of this sigma, before the fix's (x, y, yaw) and covariance are read off."""
    motion_sigma_m: float = 0.02
    """Standard deviation of the frame-to-frame translation factor, metres (1e-4-10)."""
    motion_geometry: bool = False
    """The essential matrix's heading change and direction of travel enter the frame-to-frame
    factor. Off: only whether and how far the robot moved (a lattice forward moves straight; on
    40 random rendered pairs, features with ``first_octave`` -1, the essential matrix's heading
    was off by 0.6 degrees median,
    1.8 p90, its direction by 3.3 and 9 degrees, worse than the lattice's odometry)."""
    motion_sigma_rad: float = 0.03
    """Standard deviation of the essential matrix's heading change, radians (1e-4-3)."""
    motion_sigma_lateral_m: float = 0.06
    """Standard deviation of the essential matrix's sideways travel over one step, metres (1e-4-10)."""
    track: str = "sift"
    """How map points are found in each view: ``sift`` (SIFT of the whole view, matched inside
    the prediction's windows), ``klt`` (the previous fix's inliers followed into the view by
    pyramidal Lucas-Kanade optical flow, SIFT only when fewer than ``klt_min_tracks`` survive) or
    ``orb`` (SIFT's keypoints of the view without its descriptors, upright ORB descriptors at
    them, matched inside the windows against ORB descriptors of the map's points at their
    projections into the registered images, :mod:`classical.orb`; SIFT's descriptors only to
    relocalize from scratch)."""
    klt_min_tracks: int = 30
    """``klt``: tracked points below which the view falls back to SIFT (4-100,000)."""
    klt_window_px: int = 15
    """``klt``: side of the Lucas-Kanade window, pixels (5-101, odd)."""
    klt_levels: int = 3
    """``klt``: pyramid levels above the view (0-6)."""
    klt_fb_px: float = 1.0
    """``klt``: a track is kept when flowing it back lands within this of where it started,
    pixels (0.05-20)."""
    orb_levels: int = 3
    """``orb``: scales each map point is described at, centred on its registered image's own
    (1-9, odd): a point seen nearer or further than there still finds a patch of its size."""
    orb_scale: float = 1.2
    """``orb``: scale between those levels (1.05-2)."""
    orb_max_hamming: int = 64
    """``orb``: a keypoint and a map point match only within this Hamming distance of 256 bits
    (1-256); ``ratio`` and ``motion_ratio`` apply to the Hamming distance."""

    def __post_init__(self) -> None:
        o = "TrackerConfig"
        check_choice(o, "first_octave", self.first_octave, (-1, 0))
        if self.max_features != 0:
            check_range(o, "max_features", self.max_features, 20, 100_000, integer=True)
        check_range(o, "search_sigmas", self.search_sigmas, 1.0, 10.0)
        check_range(o, "min_window_px", self.min_window_px, 0.5, 100.0)
        check_range(o, "max_window_px", self.max_window_px, 1.0, 1000.0)
        if self.max_window_px < self.min_window_px:
            raise ValueError(f"{o}.max_window_px = {self.max_window_px} must be >= min_window_px "
                             f"= {self.min_window_px}")
        for name in ("ratio", "reloc_ratio", "motion_ratio"):
            check_range(o, name, getattr(self, name), 0.1, 1.0)
        check_range(o, "max_trials", self.max_trials, 10, 100_000, integer=True)
        check_range(o, "max_error_px", self.max_error_px, 0.1, 100.0)
        check_range(o, "ransac_confidence", self.ransac_confidence, 0.5, 1.0)
        for name in ("min_inliers", "reloc_min_inliers", "motion_min_matches"):
            check_range(o, name, getattr(self, name), 4, 100_000, integer=True)
        check_range(o, "refine_iterations", self.refine_iterations, 0, 50, integer=True)
        check_range(o, "residual_floor_px", self.residual_floor_px, 0.01, 100.0)
        check_range(o, "fix_cov_scale", self.fix_cov_scale, 1.0, 1000.0)
        check_range(o, "gate_chi2", self.gate_chi2, 0.0, 1e6)
        check_range(o, "max_fix_sigma_m", self.max_fix_sigma_m, 0.0, 100.0)
        check_range(o, "lost_sigma_m", self.lost_sigma_m, 0.05, 100.0)
        check_range(o, "lost_after_rejections", self.lost_after_rejections, 1, 1000, integer=True)
        check_range(o, "still_px", self.still_px, 0.01, 50.0)
        check_choice(o, "still_test", self.still_test, ("flow", "parallax"))
        check_range(o, "still_parallax_px", self.still_parallax_px, 0.01, 50.0)
        check_range(o, "attitude_sigma_deg", self.attitude_sigma_deg, 0.0, 10.0)
        check_range(o, "motion_sigma_m", self.motion_sigma_m, 1e-4, 10.0)
        check_range(o, "motion_sigma_rad", self.motion_sigma_rad, 1e-4, 3.0)
        check_range(o, "motion_sigma_lateral_m", self.motion_sigma_lateral_m, 1e-4, 10.0)
        check_choice(o, "track", self.track, ("sift", "klt", "orb"))
        check_range(o, "klt_min_tracks", self.klt_min_tracks, 4, 100_000, integer=True)
        check_range(o, "klt_window_px", self.klt_window_px, 5, 101, integer=True)
        if self.klt_window_px % 2 == 0:
            raise ValueError(f"{o}.klt_window_px = {self.klt_window_px} must be odd")
        check_range(o, "klt_levels", self.klt_levels, 0, 6, integer=True)
        check_range(o, "klt_fb_px", self.klt_fb_px, 0.05, 20.0)
        check_range(o, "orb_levels", self.orb_levels, 1, 9, integer=True)
        if self.orb_levels % 2 == 0:
            raise ValueError(f"{o}.orb_levels = {self.orb_levels} must be odd")
        check_range(o, "orb_scale", self.orb_scale, 1.05, 2.0)
        check_range(o, "orb_max_hamming", self.orb_max_hamming, 1, 256, integer=True)
        for name in ("fixes", "guided", "motion", "motion_geometry"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{o}.{name} = {getattr(self, name)!r} must be a bool")


@dataclass(frozen=True)
class TrackResult:
    """One fix attempt. ``pose`` (3,) world (x, y, yaw) and ``cov`` (3, 3) in the pose's body
    frame when ``ok``; ``reason`` says why not otherwise."""

    ok: bool
    pose: np.ndarray | None = None
    cov: np.ndarray | None = None
    inliers: int = 0
    matches: int = 0
    reason: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    inlier_uv: np.ndarray | None = None  #: (n, 2) pixels of the fix's inliers (``ok`` only)
    inlier_points: np.ndarray | None = None  #: (n,) their map point indices


@dataclass(frozen=True)
class PointIndex:
    """The map as the tracker matches it: ``points`` (P, 3) world and ``desc`` (P, 128)
    float32, one unit-norm descriptor per point."""

    points: np.ndarray
    desc: np.ndarray


INDEX_BUILDS = [0]
"""How many point indices :func:`point_index` has built in this process (a test counts them)."""
_INDEX_CACHE: list[tuple[str, PointIndex]] = []
_INDEX_CACHE_SIZE = 4


def _map_key(sparse: SparseMap) -> str:
    h = hashlib.sha1()
    for a in (sparse.points, sparse.desc, sparse.desc_point):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def point_index(sparse: SparseMap, key: str | None = None) -> PointIndex:
    """The per-point descriptors of ``sparse``, built once per map (a small cache keyed on the
    map's content, so a map loaded again from the cache for the next episode reuses it)."""
    key = key or _map_key(sparse)
    for k, idx in _INDEX_CACHE:
        if k == key:
            return idx
    n = len(sparse.points)
    acc = np.zeros((n, sparse.desc.shape[1] if sparse.desc.ndim == 2 else 128), np.float64)
    if n and len(sparse.desc):
        np.add.at(acc, np.asarray(sparse.desc_point, np.int64), sparse.desc.astype(np.float64))
    desc = (acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-12)).astype(np.float32)
    idx = PointIndex(np.asarray(sparse.points, np.float64), desc)
    INDEX_BUILDS[0] += 1
    _INDEX_CACHE.append((key, idx))
    del _INDEX_CACHE[:-_INDEX_CACHE_SIZE]
    return idx


class Tracker:
    """Guided PnP, relocalization and frame-to-frame motion against one sparse map."""

    def __init__(self, sparse: SparseMap, camera: CameraConfig, features: FeatureConfig,
                 cfg: TrackerConfig | None = None, *, step_m: float = 0.4,
                 images: RegisteredImages | None = None) -> None:
        """``images``: the registered images the map was built from; ``track="orb"`` needs them
        (its map descriptors are computed in them)."""
        self.cfg = cfg or TrackerConfig()
        self.camera = camera
        self.features_cfg = (features if not self.cfg.max_features
                             else dataclasses.replace(features, max_features=self.cfg.max_features))
        key = _map_key(sparse)
        self.index = point_index(sparse, key)
        self.res = int(features.resolution)
        self.K = intrinsics(self.res, camera.hfov_deg)
        self.step_m = float(step_m)
        self.orb: OrbSettings | None = None
        self.orb_index: OrbIndex | None = None
        self._last_view: np.ndarray | None = None
        if self.cfg.track == "orb":
            if images is None:
                raise ValueError("Tracker: track='orb' needs the registered images (images=...)")
            self.orb = OrbSettings(self.cfg.orb_levels, self.cfg.orb_scale)
            self.orb_index = orb_point_index(sparse, key, images, camera, self.res, self.orb)

    # ------------------------------------------------------------------ features
    def observe(self, observation: dict[str, np.ndarray]) -> Features:
        """Features of the observation's ``rgb_{resolution}`` view: ORB with ``track="orb"``,
        else SIFT."""
        rgb = self._view(observation)
        if self.orb is None:
            return self.extract(rgb)
        self._last_view = rgb  # relocalization from scratch describes it by SIFT
        return self.extract(rgb, descriptors="orb")

    def _view(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        key = f"rgb_{self.res}"
        if key not in observation:
            raise ValueError(f"Tracker needs {key!r} in the observation")
        rgb = np.asarray(observation[key])
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
            raise ValueError(f"Tracker: rgb must be a square (res, res, 3) uint8 image, got {rgb.shape}")
        return rgb

    def extract(self, rgb: np.ndarray, descriptors: str = "sift") -> Features:
        """SIFT keypoints of one (res, res, 3) uint8 view with SIFT's descriptors, or with upright
        ORB descriptors (``descriptors="orb"``: SIFT's detector only, :mod:`classical.orb`)."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.shape[0] != rgb.shape[1]:
            raise ValueError(f"Tracker: rgb must be a square (res, res, 3) uint8 image, got {rgb.shape}")
        orb = descriptors == "orb"
        if self.cfg.first_octave == -1:
            if not orb:
                return extract_one(rgb, self.features_cfg)
            xy, scale = detect_one(rgb, self.features_cfg)
            return orb_features(gray(rgb), xy, scale, self.orb)
        # OpenCV's SIFT always starts one octave below the image (it doubles it first): the
        # half-size view, doubled inside, starts the pyramid at the view's own resolution
        import cv2

        half = cv2.resize(np.ascontiguousarray(rgb), (rgb.shape[1] // 2, rgb.shape[0] // 2),
                          interpolation=cv2.INTER_AREA)
        s = np.array([rgb.shape[1] / half.shape[1], rgb.shape[0] / half.shape[0]])
        if orb:
            xy, scale = detect_one(half, self.features_cfg)
            return orb_features(gray(rgb), xy * s, scale * s[0], self.orb)
        f = extract_one(half, self.features_cfg)
        return Features(f.keypoints * s, f.descriptors, f.scale * s[0], f.orientation)

    # ------------------------------------------------------------------ matching
    def _windows(self, pred: np.ndarray, pred_cov: np.ndarray):
        """Visible points: (indices, uv, radius px, depth m) for the prediction and its covariance."""
        cfg = self.cfg
        uv, z = project(self.index.points, pred, self.camera, self.K)
        cov = np.asarray(pred_cov, np.float64)
        sig_p = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2]).max()), 0.0))
        sig_y = math.sqrt(max(float(cov[2, 2]), 0.0))
        f = float(self.K[0, 0])
        c = np.array([self.K[0, 2], self.K[1, 2]])
        front = z > 0.1
        zf = np.where(front, z, 1.0)
        off = np.linalg.norm(uv - c, axis=1)
        r = cfg.search_sigmas * (f * sig_y + (f + off) * sig_p / zf)
        r = np.clip(r, cfg.min_window_px, cfg.max_window_px)
        inside = (front & (uv[:, 0] > -r) & (uv[:, 0] < self.res + r)
                  & (uv[:, 1] > -r) & (uv[:, 1] < self.res + r))
        vis = np.flatnonzero(inside)
        return vis, uv[vis], r[vis], z[vis]

    def _guided_matches(self, feats: Features, vis, uv, r, z):
        """Keypoint-point pairs whose keypoint lies in the point's window, the ratio test among
        each keypoint's candidates, one keypoint per point (the closest).

        Dense over (keypoints x visible points): a view has a few hundred of each, so one GEMM
        and one mask cost less than any spatial index built per view."""
        if len(feats) == 0 or len(vis) == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        kp = feats.keypoints
        du = kp[:, 0:1] - uv[None, :, 0]
        dv = kp[:, 1:2] - uv[None, :, 1]
        inside = du * du + dv * dv <= (r * r)[None, :]
        if not inside.any():
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if feats.descriptors.dtype == np.uint8:  # ORB against the map points' ORB descriptors
            d2 = window_distances(feats, self.orb_index, vis, z, inside, self.cfg.orb_max_hamming, self.orb)
        else:
            sim = feats.descriptors @ self.index.desc[vis].T
            d2 = np.where(inside, np.maximum(2.0 - 2.0 * sim, 0.0), np.inf)
        return _ratio_unique(d2, self.cfg.ratio, vis)

    def _solve(self, feats: Features, qi: np.ndarray, pi: np.ndarray, init: np.ndarray | None,
               timings: dict[str, float]) -> TrackResult:
        return self._solve_points(feats.keypoints[qi], pi, init, timings)

    def _solve_points(self, uv: np.ndarray, pi: np.ndarray, init: np.ndarray | None,
                      timings: dict[str, float]) -> TrackResult:
        """A fix from pixels ``uv`` (n, 2) of map points ``pi`` (n,)."""
        cfg = self.cfg
        nm = int(len(pi))
        if nm < cfg.min_inliers:
            return TrackResult(False, matches=nm, reason=f"too few matches ({nm} < {cfg.min_inliers})")
        p2 = np.asarray(uv, np.float64)
        p3 = self.index.points[pi].astype(np.float64)
        t0 = time.perf_counter()
        att = math.radians(cfg.attitude_sigma_deg)
        margin = float(self.K[0, 0]) * math.tan(2.0 * att) if att > 0 else 0.0
        pose0, n0 = upright_ransac(p2, p3, self.camera, self.K, max_error_px=cfg.max_error_px + margin,
                                   max_trials=cfg.max_trials, init=init,
                                   confidence=cfg.ransac_confidence)
        timings["ransac"] = time.perf_counter() - t0
        if pose0 is None:
            return TrackResult(False, matches=nm, reason="RANSAC found no pose")
        t0 = time.perf_counter()
        pose, inl = pose0, _inliers(pose0, p2, p3, self.camera, self.K, cfg.max_error_px + margin)
        cov_w, rms = np.full((3, 3), np.inf), math.inf
        for _ in range(3 if att > 0 else 2):  # refine on the inliers, then on the refined pose's
            if inl.sum() < (5 if att > 0 else 3):
                break
            if att > 0:  # pitch and roll too, then the inliers at the plain threshold
                pose, cov_w, rms = refine_attitude(pose, p3[inl], p2[inl], self.camera, self.K,
                                                   cfg.refine_iterations, cfg.residual_floor_px, att)
            else:
                pose, cov_w, rms = refine_planar(pose, p3[inl], p2[inl], self.camera, self.K,
                                                 cfg.refine_iterations, cfg.residual_floor_px)
            new = _inliers(pose, p2, p3, self.camera, self.K, cfg.max_error_px)
            if (new == inl).all():
                break
            inl = new
        if att > 0:
            diag_att = {"dpitch_deg": math.degrees(float(pose[3])), "droll_deg": math.degrees(float(pose[4]))}
            pose = np.asarray(pose[:3], np.float64)
        timings["refine"] = time.perf_counter() - t0
        n_inl = int(inl.sum())
        diag = {"rms_px": rms, "ransac_inliers": int(n0), **(diag_att if att > 0 else {})}
        if n_inl < cfg.min_inliers:
            return TrackResult(False, inliers=n_inl, matches=nm, diagnostics=diag,
                               reason=f"too few inliers ({n_inl} < {cfg.min_inliers})")
        cov = cfg.fix_cov_scale * body_cov_from_world(cov_w, float(pose[2]))
        if not np.isfinite(cov).all():
            return TrackResult(False, inliers=n_inl, matches=nm, diagnostics=diag,
                               reason="degenerate fix geometry")
        sig = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2]).max()), 0.0))
        diag["sigma_m"] = sig
        if cfg.max_fix_sigma_m > 0 and sig > cfg.max_fix_sigma_m:
            return TrackResult(False, inliers=n_inl, matches=nm, diagnostics=diag,
                               reason=f"uninformative fix (position sigma {sig:.2f} m > "
                                      f"{cfg.max_fix_sigma_m:g})")
        return TrackResult(True, pose, cov, n_inl, nm, None, diag, inlier_uv=p2[inl].copy(),
                           inlier_points=np.asarray(pi)[inl].copy())

    # ------------------------------------------------------------------ public
    def guided_fix(self, feats: Features, pred: np.ndarray, pred_cov: np.ndarray) -> TrackResult:
        """A fix from matches inside the prediction's windows, refined and with its covariance
        (not gated: see :func:`mahalanobis`)."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        vis, uv, r, z = self._windows(pred, pred_cov)
        qi, pi = self._guided_matches(feats, vis, uv, r, z)
        timings["match"] = time.perf_counter() - t0
        res = self._solve(feats, qi, pi, pred, timings)
        res.diagnostics.update(visible=int(len(vis)), timings_s=timings,
                               window_px=float(np.median(r)) if len(r) else None)
        return res

    def flow(self, prev_gray: np.ndarray, gray: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(uv_now (n, 2), kept (n,) bool)``: pixels ``uv`` of ``prev_gray`` followed into
        ``gray`` by pyramidal Lucas-Kanade, kept where the flow back lands within ``klt_fb_px``
        and inside the view."""
        import cv2

        cfg = self.cfg
        if len(uv) == 0:
            return np.zeros((0, 2)), np.zeros(0, bool)
        # OpenCV's pixel (0, 0) is centred at 0; the suite's at 0.5
        p0 = (np.asarray(uv, np.float32) - 0.5).reshape(-1, 1, 2)
        lk = dict(winSize=(cfg.klt_window_px, cfg.klt_window_px), maxLevel=cfg.klt_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03))
        p1, st, _ = cv2.calcOpticalFlowPyrLK(prev_gray, gray, p0, None, **lk)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray, prev_gray, p1, None, **lk)
        fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
        now = p1.reshape(-1, 2).astype(np.float64) + 0.5
        inside = (now >= 0).all(axis=1) & (now < self.res).all(axis=1)
        kept = (st.reshape(-1) == 1) & (st2.reshape(-1) == 1) & (fb <= cfg.klt_fb_px) & inside
        return now, kept

    def flow_motion(self, uv_prev: np.ndarray, uv_now: np.ndarray) -> tuple[str | None, dict[str, Any]]:
        """:meth:`motion`'s decision from points followed between two views (:meth:`flow`)."""
        n = int(len(uv_now))
        if n < self.cfg.motion_min_matches:
            return None, {"matches": n}
        return self._decide_motion(np.asarray(uv_prev, np.float64), np.asarray(uv_now, np.float64))

    def tracked_fix(self, uv: np.ndarray, points: np.ndarray, pred: np.ndarray) -> TrackResult:
        """A fix from map points followed into the view (:meth:`flow`), refined and with its
        covariance (not gated: see :func:`mahalanobis`)."""
        timings: dict[str, float] = {}
        res = self._solve_points(uv, np.asarray(points, np.int64), pred, timings)
        res.diagnostics.update(timings_s=timings, tracked=int(len(points)))
        return res

    def relocalize(self, feats: Features) -> TrackResult:
        """A fix from scratch: every keypoint against every point of the map (SIFT: ORB
        features of the last view observed are replaced by its SIFT features)."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        if feats.descriptors.dtype == np.uint8:
            feats = self.extract(self._last_view)
        if len(feats) == 0 or len(self.index.points) == 0:
            qi = pi = np.zeros(0, np.int64)
        else:
            d2 = np.maximum(2.0 - 2.0 * (feats.descriptors @ self.index.desc.T), 0.0)
            qi, pi = _ratio_unique(d2, self.cfg.reloc_ratio, np.arange(len(self.index.points)))
        timings["match"] = time.perf_counter() - t0
        res = self._solve(feats, qi, pi, None, timings)
        res.diagnostics.update(timings_s=timings)
        if res.ok and res.inliers < self.cfg.reloc_min_inliers:
            return TrackResult(False, inliers=res.inliers, matches=res.matches, diagnostics=res.diagnostics,
                               reason=f"relocalization: too few inliers ({res.inliers} < "
                                      f"{self.cfg.reloc_min_inliers})")
        return res

    def motion(self, prev: Features, cur: Features) -> tuple[str | None, dict[str, Any]]:
        """``("moved" | "still" | None, diagnostics)`` between two consecutive views."""
        cfg = self.cfg
        if len(prev) == 0 or len(cur) == 0:
            return None, {"matches": 0}
        if prev.descriptors.dtype != cur.descriptors.dtype:
            return None, {"matches": 0}
        if cur.descriptors.dtype == np.uint8:
            d2 = all_distances(prev, cur)
            d2[d2 > float(cfg.orb_max_hamming) ** 2] = np.inf
        else:
            d2 = np.maximum(2.0 - 2.0 * (prev.descriptors @ cur.descriptors.T), 0.0)
        qi, ci = _ratio_unique(d2, cfg.motion_ratio, np.arange(len(cur)))
        # mutual: each current keypoint's best previous one is the one that chose it
        if len(qi):
            back = np.argmin(d2[:, ci], axis=0)
            keep = back == qi
            qi, ci = qi[keep], ci[keep]
        n = int(len(qi))
        if n < cfg.motion_min_matches:
            return None, {"matches": n}
        return self._decide_motion(prev.keypoints[qi], cur.keypoints[ci])

    def _decide_motion(self, a: np.ndarray, b: np.ndarray) -> tuple[str, dict[str, Any]]:
        """Still or moved from matched pixels ``a`` (earlier view) and ``b`` (this one)."""
        cfg = self.cfg
        flow = float(np.median(np.linalg.norm(b - a, axis=1)))
        diag: dict[str, Any] = {"matches": int(len(a)), "median_flow_px": flow}
        if cfg.still_test == "parallax":
            par = rotation_parallax_px(a, b, self.K)
            diag["parallax_px"] = par
            if par < cfg.still_parallax_px:
                return "still", diag
        elif flow < cfg.still_px:
            return "still", diag
        if cfg.motion_geometry:
            rel = self.relative_motion(a, b)
            if rel is not None:
                diag["delta"], diag["essential_inliers"] = rel
        return "moved", diag

    def relative_motion(self, uv_prev: np.ndarray, uv_cur: np.ndarray):
        """``((forward, left, dyaw), inliers)`` of the current view relative to the previous one, in
        the previous pose's body frame, from the essential matrix (OpenCV's five-point RANSAC and
        ``recoverPose``); the translation's direction is the images', its length one lattice step
        (a monocular pair has no scale). None when too few points agree."""
        import cv2

        if len(uv_prev) < max(self.cfg.motion_min_matches, 8):
            return None
        a, b = np.ascontiguousarray(uv_prev, np.float64), np.ascontiguousarray(uv_cur, np.float64)
        E, mask = cv2.findEssentialMat(a, b, self.K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
        if E is None or E.shape != (3, 3):
            return None
        n_inl, R, t, _ = cv2.recoverPose(E, a, b, self.K, mask=mask)
        if n_inl < self.cfg.motion_min_matches:
            return None
        r0 = world_from_cam(np.zeros(3), self.camera)[:3, :3]  # camera axes in the yaw-0 body frame
        direction = r0 @ (-R.T @ np.asarray(t, np.float64).reshape(3))  # the new centre, body frame
        h = math.hypot(direction[0], direction[1])
        if h < 1e-6:
            return None
        rb = r0 @ R.T @ r0.T
        dyaw = math.atan2(rb[1, 0], rb[0, 0])
        delta = (self.step_m * direction[0] / h, self.step_m * direction[1] / h, dyaw)
        return tuple(float(v) for v in delta), int(n_inl)


def _ratio_unique(d2: np.ndarray, ratio: float, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows passing the ratio test of their best over second-best column (inf: none), one row
    per column (the closest); returns (row indices, ``cols`` of their matches)."""
    if d2.shape[0] == 0 or d2.shape[1] == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    rows = np.arange(len(d2))
    best = np.argmin(d2, axis=1)  # two linear passes: far faster than argpartition on (Q, P)
    d1 = d2[rows, best]
    if d2.shape[1] == 1:
        dsec = np.full(len(d2), np.inf)
    else:
        d2 = d2.copy()
        d2[rows, best] = np.inf
        dsec = d2.min(axis=1)
    ok = np.isfinite(d1) & (d1 < ratio * ratio * dsec)
    qi = np.flatnonzero(ok)
    cj = best[qi]
    if len(qi):
        o = np.lexsort((d1[qi], cj))
        keep = np.ones(len(o), bool)
        keep[1:] = cj[o][1:] != cj[o][:-1]
        qi, cj = qi[o][keep], cj[o][keep]
    return qi.astype(np.int64), np.asarray(cols, np.int64)[cj]


__all__ = ["INDEX_BUILDS", "PointIndex", "TrackResult", "Tracker", "TrackerConfig", "body_cov_from_world",
           "innovation", "mahalanobis", "point_index", "project", "project_many", "refine_attitude",
           "refine_planar", "rotation_parallax_px", "upright_ransac"]
