"""SIFT features, view-overlap pair selection, descriptor matching and epipolar filtering.

Conventions (as :mod:`sim.render`): keypoints are (K, 2) float64 pixel coordinates
``(x, y)`` in the frame where pixel ``(u, v)`` has its centre at ``(u + 0.5, v + 0.5)``,
so they pair directly with ``sim.render.intrinsics(res, hfov)`` (``cx = W / 2``).
OpenCV's keypoints put pixel centres at integers and are shifted by +0.5; COLMAP's
already use the half-pixel convention.

Descriptors are (K, 128) float32 **RootSIFT** (L1-normalised, square-rooted, hence unit
L2 norm) for both backends, so ``a @ b`` is a cosine similarity and the squared L2
distance is ``2 - 2 a @ b``.

The default backend is ``"opencv"``: on the CPU it extracts about ten times faster than
pycolmap's SIFT at 224 px (the measurement is in docs/design/classical.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sim.config import check_choice, check_range
from sim.render import CameraConfig, cam_from_world, intrinsics

BACKENDS = ("opencv", "pycolmap")


@dataclass(frozen=True)
class FeatureConfig:
    """SIFT extraction settings."""

    backend: str = "opencv"
    """"opencv" (default, ~10x faster at 224 px) or "pycolmap"."""
    peak_threshold: float = 0.004
    """DoG peak threshold in COLMAP units (COLMAP default 0.0067; small images want
    ~0.002-0.004). OpenCV's ``contrastThreshold`` is ``3 * peak_threshold`` (it divides by
    the 3 octave layers internally)."""
    edge_threshold: float = 10.0
    """Edge response threshold (both backends)."""
    max_features: int = 2000
    """Keep at most this many keypoints per image (strongest first)."""
    resolution: int = 224
    """Image resolution the features are extracted at (``RegisteredImages.rgb[resolution]``)."""

    def __post_init__(self) -> None:
        check_choice("FeatureConfig", "backend", self.backend, BACKENDS)
        check_range("FeatureConfig", "peak_threshold", self.peak_threshold, 1e-5, 0.1)
        check_range("FeatureConfig", "edge_threshold", self.edge_threshold, 1.0, 100.0)
        check_range("FeatureConfig", "max_features", self.max_features, 1, 100_000, integer=True)
        check_range("FeatureConfig", "resolution", self.resolution, 16, 4096, integer=True)


@dataclass(frozen=True)
class Features:
    """Keypoints (K, 2) float64 (half-pixel convention), descriptors (K, 128) float32
    RootSIFT, and per-keypoint ``scale`` (K,) and ``orientation`` (K,) radians."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scale: np.ndarray
    orientation: np.ndarray

    def __len__(self) -> int:
        return int(self.keypoints.shape[0])

    @classmethod
    def empty(cls) -> Features:
        return cls(np.zeros((0, 2)), np.zeros((0, 128), np.float32), np.zeros(0), np.zeros(0))


def root_sift(desc: np.ndarray) -> np.ndarray:
    """(K, 128) raw SIFT -> RootSIFT float32 (unit L2 norm)."""
    d = np.asarray(desc, np.float32)
    d = d / np.maximum(np.abs(d).sum(axis=1, keepdims=True), 1e-12)
    d = np.sqrt(d)
    return (d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def _gray(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim == 2:
        return img.astype(np.uint8, copy=False)
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(np.ascontiguousarray(img, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"images must be (H, W, 3) or (H, W) uint8, got shape {img.shape}")


_OPENCV_CACHE: dict[tuple, cv2.SIFT] = {}
_COLMAP_CACHE: dict[tuple, object] = {}


def _opencv_sift(cfg: FeatureConfig):
    key = (cfg.peak_threshold, cfg.edge_threshold, cfg.max_features)
    if key not in _OPENCV_CACHE:
        _OPENCV_CACHE[key] = cv2.SIFT_create(nfeatures=cfg.max_features,
                                             contrastThreshold=3.0 * cfg.peak_threshold,
                                             edgeThreshold=cfg.edge_threshold)
    return _OPENCV_CACHE[key]


def _colmap_extractor(cfg: FeatureConfig):
    import pycolmap

    key = (cfg.peak_threshold, cfg.edge_threshold, cfg.max_features)
    if key not in _COLMAP_CACHE:
        o = pycolmap.FeatureExtractionOptions()
        o.sift.peak_threshold = cfg.peak_threshold
        o.sift.edge_threshold = cfg.edge_threshold
        o.sift.max_num_features = cfg.max_features
        o.num_threads = 1
        _COLMAP_CACHE[key] = pycolmap.FeatureExtractor.create(o, pycolmap.Device.cpu)
    return _COLMAP_CACHE[key]


def extract_one(img: np.ndarray, cfg: FeatureConfig | None = None) -> Features:
    """SIFT features of one (H, W, 3) uint8 RGB (or (H, W) gray) image."""
    cfg = cfg or FeatureConfig()
    g = _gray(img)
    if cfg.backend == "opencv":
        kps, desc = _opencv_sift(cfg).detectAndCompute(g, None)
        if not kps or desc is None:
            return Features.empty()
        kps, desc = kps[: cfg.max_features], desc[: cfg.max_features]
        xy = np.array([k.pt for k in kps], np.float64) + 0.5
        scale = np.array([k.size for k in kps], np.float64) / 2.0
        ori = np.radians(np.array([k.angle for k in kps], np.float64))
        return Features(xy, root_sift(desc), scale, ori)
    kp, desc = _colmap_extractor(cfg).extract_from_uint8_array(g)
    if len(kp) == 0:
        return Features.empty()
    xy = np.array([[k.x, k.y] for k in kp], np.float64)
    scale = np.array([k.compute_scale() for k in kp], np.float64)
    ori = np.array([k.compute_orientation() for k in kp], np.float64)
    d = np.asarray(desc.data, np.float32).reshape(-1, 128)
    return Features(xy, root_sift(d), scale, ori)


def detect_one(img: np.ndarray, cfg: FeatureConfig | None = None) -> tuple[np.ndarray, np.ndarray]:
    """SIFT's keypoints of one image without descriptors (OpenCV's detector): ``(xy (K, 2)
    half-pixel, scale (K,))``, the strongest ``max_features``."""
    cfg = cfg or FeatureConfig()
    if cfg.backend != "opencv":
        raise ValueError(f"detect_one: backend {cfg.backend!r} has no separate detector; use 'opencv'")
    kps = _opencv_sift(cfg).detect(_gray(img), None)[: cfg.max_features]
    if not kps:
        return np.zeros((0, 2)), np.zeros(0)
    xy = np.array([k.pt for k in kps], np.float64) + 0.5
    return xy, np.array([k.size for k in kps], np.float64) / 2.0


def extract(images: np.ndarray, cfg: FeatureConfig | None = None) -> list[Features]:
    """SIFT features of each of (N, H, W, 3) uint8 images."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3:
        raise ValueError(f"extract: images must be (N, H, W, 3) uint8, got shape {images.shape}")
    return [extract_one(im, cfg) for im in images]


# --------------------------------------------------------------------------- pairs


def _camera(camera: CameraConfig | dict | None) -> CameraConfig:
    if camera is None:
        return CameraConfig()
    if isinstance(camera, CameraConfig):
        return camera
    return CameraConfig(**camera)


def select_pairs(
    poses: np.ndarray,
    camera: CameraConfig | dict | None = None,
    *,
    max_dist_m: float = 4.0,
    max_depth_m: float = 5.0,
    min_overlap: float = 0.15,
    max_pairs_per_image: int = 20,
    resolution: int = 224,
) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, whose view frusta overlap.

    Camera centres must be within ``max_dist_m``; then a fixed grid of sample points in
    front of each camera (5 x 5 image positions at depths 0.75 .. ``max_depth_m``, no
    occlusion) is projected into the other camera and the symmetric visible fraction
    must reach ``min_overlap``. Each image keeps its ``max_pairs_per_image`` best
    partners (a pair survives if either end keeps it), so the count grows ~linearly in N.
    """
    poses = np.asarray(poses, np.float64).reshape(-1, 3)
    n = len(poses)
    if n < 2:
        return []
    cam = _camera(camera)
    K = intrinsics(resolution, cam.hfov_deg)
    T = cam_from_world(poses, cam)  # (N, 4, 4)
    R_wc = np.swapaxes(T[:, :3, :3], 1, 2)
    C = np.einsum("nij,nj->ni", R_wc, -T[:, :3, 3])
    g = (np.arange(5) + 0.5) / 5 * resolution
    uu, vv = np.meshgrid(g, g)
    rays = np.linalg.solve(K, np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]))  # (3, 25)
    depths = np.array([0.75, 1.5, 2.5, max_depth_m * 0.7, max_depth_m])
    pc = (rays[:, None, :] * depths[None, :, None]).reshape(3, -1)  # (3, S) camera frame
    Pw = np.einsum("nij,js->nis", R_wc, pc) + C[:, :, None]  # (N, 3, S)

    from scipy.spatial import cKDTree

    cand = np.array(sorted(cKDTree(C[:, :2]).query_pairs(max_dist_m)), np.int64).reshape(-1, 2)
    if len(cand) == 0:
        return []

    def vis(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        X = np.einsum("pij,pjs->pis", T[b, :3, :3], Pw[a]) + T[b, :3, 3][:, :, None]
        z = X[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * X[:, 0] / z + K[0, 2]
            v = K[1, 1] * X[:, 1] / z + K[1, 2]
        ok = (z > 0.1) & (u >= 0) & (u < resolution) & (v >= 0) & (v < resolution)
        return ok.mean(axis=1)

    ov = np.zeros(len(cand))
    for s in range(0, len(cand), 4096):
        c = cand[s:s + 4096]
        ov[s:s + 4096] = 0.5 * (vis(c[:, 0], c[:, 1]) + vis(c[:, 1], c[:, 0]))
    keep = ov >= min_overlap
    cand, ov = cand[keep], ov[keep]
    chosen = np.zeros(len(cand), bool)
    order = np.argsort(-ov, kind="stable")
    count = np.zeros(n, np.int64)
    for k in order:  # greedy by overlap, per-image cap (either end with room keeps it)
        i, j = cand[k]
        if count[i] < max_pairs_per_image or count[j] < max_pairs_per_image:
            chosen[k] = True
            count[i] += 1
            count[j] += 1
    return [(int(i), int(j)) for i, j in cand[chosen]]


# --------------------------------------------------------------------------- matching


def match(
    f_i: Features, f_j: Features, *, ratio: float = 0.8, mutual: bool = True
) -> np.ndarray:
    """(M, 2) int64 indices ``(k_i, k_j)``: Lowe's ratio test (on L2 distance) from i to j,
    optionally kept only where the match is also j's nearest neighbor in i."""
    a, b = f_i.descriptors, f_j.descriptors
    if len(a) < 1 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    s = a @ b.T  # cosine similarity of unit RootSIFT; d^2 = 2 - 2 s
    r = np.arange(len(a))
    first = np.argmax(s, axis=1)
    back = np.argmax(s, axis=0) if mutual else None
    best = s[r, first].copy()
    s[r, first] = -np.inf
    second = s.max(axis=1)
    d_best = np.maximum(2.0 - 2.0 * best, 0.0)
    d_second = np.maximum(2.0 - 2.0 * second, 0.0)
    ok = d_best < (ratio * ratio) * d_second
    if mutual:
        ok &= back[first] == r
    idx = np.nonzero(ok)[0]
    return np.stack([idx, first[idx]], axis=1).astype(np.int64)


def skew(t: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def fundamental_from_poses(K_i: np.ndarray, cw_i: np.ndarray, K_j: np.ndarray,
                           cw_j: np.ndarray) -> np.ndarray:
    """F with ``x_j^T F x_i = 0`` from 4x4 ``cam_from_world`` extrinsics and intrinsics,
    scaled to unit Frobenius norm; all zeros when the centres coincide (no epipolar geometry)."""
    T = cw_j @ np.linalg.inv(cw_i)  # cam_j from cam_i
    E = skew(T[:3, 3]) @ T[:3, :3]
    F = np.linalg.inv(K_j).T @ E @ np.linalg.inv(K_i)
    nrm = np.linalg.norm(F)
    return F / nrm if nrm > 0 else F


def sampson_distance(F: np.ndarray, x_i: np.ndarray, x_j: np.ndarray) -> np.ndarray:
    """(M,) first-order geometric (Sampson) distance in pixels of correspondences
    ``x_i`` (M, 2) <-> ``x_j`` (M, 2) under ``x_j^T F x_i = 0`` (vectorised)."""
    x_i = np.asarray(x_i, np.float64).reshape(-1, 2)
    x_j = np.asarray(x_j, np.float64).reshape(-1, 2)
    hi = np.concatenate([x_i, np.ones((len(x_i), 1))], axis=1)
    hj = np.concatenate([x_j, np.ones((len(x_j), 1))], axis=1)
    Fx = hi @ F.T  # (M, 3) = F x_i
    Ftx = hj @ F  # (M, 3) = F^T x_j
    num = np.einsum("mi,mi->m", hj, Fx)
    den = Fx[:, 0] ** 2 + Fx[:, 1] ** 2 + Ftx[:, 0] ** 2 + Ftx[:, 1] ** 2
    out = np.full(len(num), np.inf)
    good = den > 1e-24  # F == 0 (no baseline): undefined, nothing is consistent
    out[good] = np.abs(num[good]) / np.sqrt(den[good])
    return out


def epipolar_filter(
    kp_i: np.ndarray, kp_j: np.ndarray, matches: np.ndarray, F: np.ndarray, thresh_px: float = 2.0
) -> np.ndarray:
    """The rows of ``matches`` (M, 2) whose Sampson distance under F (``x_j^T F x_i = 0``,
    e.g. :func:`fundamental_from_poses`) is below ``thresh_px``."""
    matches = np.asarray(matches, np.int64).reshape(-1, 2)
    if len(matches) == 0:
        return matches
    d = sampson_distance(F, kp_i[matches[:, 0]], kp_j[matches[:, 1]])
    return matches[d < thresh_px]


def baseline_and_angle(pose_i: np.ndarray, pose_j: np.ndarray) -> tuple[float, float]:
    """Planar distance (m) and absolute yaw difference (deg) of two poses."""
    d = float(np.hypot(pose_i[0] - pose_j[0], pose_i[1] - pose_j[1]))
    a = abs((pose_i[2] - pose_j[2] + math.pi) % (2 * math.pi) - math.pi)
    return d, math.degrees(a)
