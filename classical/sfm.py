"""Sparse reconstruction of the registered images with pycolmap.

:func:`triangulate_known_poses` (the classical pipeline's mapper front end) keeps the
GIVEN poses fixed: SIFT (see :mod:`classical.features`), frustum-overlap pair selection,
mutual ratio-test matching, filtering by the fundamental matrix the known poses imply,
then ``pycolmap.triangulate_points`` into a :class:`~classical.types.SparseMap`.

:func:`reconstruct_unknown_poses` never uses the poses to match or verify
(``pycolmap.incremental_mapping`` on pose-free geometric verification); it uses the camera
centres as position priors of the bundle adjustment (``UnknownPoseConfig.pose_prior``) and the
poses to align every model by its own similarity (``UnknownPoseConfig.align_method``), to drop
models that do not fit them, and to merge and score the rest (``UnknownPoseConfig.align``). The
previous behaviour (no prior, the largest model only, Umeyama on the centres) is
:data:`UNKNOWN_PREVIOUS`.

Hard scenes never raise: failures come back as ``SparseMap.empty(..., reason=...)``.
Bad input (no images, poses that do not match the images, no 224 px images) raises
``ValueError``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sim.config import ConfigError, check_choice, check_range
from sim.render import CameraConfig, cam_from_world, intrinsics

from .features import (
    FeatureConfig,
    Features,
    epipolar_filter,
    extract,
    fundamental_from_poses,
    match,
    select_pairs,
)
from .types import SparseMap


@dataclass(frozen=True)
class SfmConfig:
    """Settings of the known-pose triangulation (and the unknown-pose reconstruction)."""

    features: FeatureConfig = field(default_factory=FeatureConfig)
    ratio: float = 0.8
    """Lowe ratio of the descriptor matching."""
    mutual: bool = True
    """Keep only mutual nearest neighbors."""
    pair_max_dist_m: float = 4.0
    """Camera centres of a matched pair at most this far apart."""
    pair_min_overlap: float = 0.15
    """Minimum frustum-overlap fraction of a matched pair (see ``select_pairs``)."""
    max_pairs_per_image: int = 20
    """Each image keeps at most this many best-overlapping partners."""
    epipolar_thresh_px: float = 2.0
    """Sampson distance under the known-pose fundamental matrix, pixels."""
    min_pair_matches: int = 8
    """Pairs with fewer epipolar inliers are dropped."""
    min_track_length: int = 2
    """Points seen by fewer images are dropped from the output."""
    min_tri_angle_deg: float = 1.5
    """Minimum triangulation angle (pycolmap ``triangulation.min_angle`` and filter)."""
    max_reproj_error_px: float = 2.0
    """Maximum reprojection error when creating/merging/filtering points."""
    create_max_angle_error_deg: float = 2.0
    """pycolmap ``triangulation.create_max_angle_error``."""
    num_threads: int = 2
    """pycolmap threads."""
    unknown_pairs: str = "exhaustive"
    """Pairs matched by :func:`reconstruct_unknown_poses` (which must not use the poses):
    "exhaustive" (all pairs) or "sequential" (each image with the next ``sequential_window``).
    N-from-env views are scattered over the building, not a sequence: keep "exhaustive" there."""
    sequential_window: int = 10
    """Partners of each image under ``unknown_pairs="sequential"``, in [1, 10000]."""

    def __post_init__(self) -> None:
        o = "SfmConfig"
        if not isinstance(self.features, FeatureConfig):
            raise ValueError(f"{o}.features must be a FeatureConfig, got {type(self.features).__name__}")
        check_range(o, "ratio", self.ratio, 0.1, 1.0)
        check_range(o, "pair_max_dist_m", self.pair_max_dist_m, 0.1, 100.0)
        check_range(o, "pair_min_overlap", self.pair_min_overlap, 0.0, 1.0)
        check_range(o, "max_pairs_per_image", self.max_pairs_per_image, 1, 10_000, integer=True)
        check_range(o, "epipolar_thresh_px", self.epipolar_thresh_px, 0.05, 50.0)
        check_range(o, "min_pair_matches", self.min_pair_matches, 1, 10_000, integer=True)
        check_range(o, "min_track_length", self.min_track_length, 2, 1000, integer=True)
        check_range(o, "min_tri_angle_deg", self.min_tri_angle_deg, 0.0, 60.0)
        check_range(o, "max_reproj_error_px", self.max_reproj_error_px, 0.1, 50.0)
        check_range(o, "create_max_angle_error_deg", self.create_max_angle_error_deg, 0.1, 20.0)
        check_range(o, "num_threads", self.num_threads, 1, 256, integer=True)
        check_choice(o, "unknown_pairs", self.unknown_pairs, ("exhaustive", "sequential"))
        check_range(o, "sequential_window", self.sequential_window, 1, 10_000, integer=True)


@dataclass(frozen=True)
class UnknownPoseConfig:
    """Settings of :func:`reconstruct_unknown_poses` beyond the matching it shares with
    :class:`SfmConfig` (``ratio``, ``mutual``, ``unknown_pairs``): the position priors, which
    models are kept and how they are aligned. Not part of the classical pipeline's config (the
    pipeline reconstructs with the given poses); :data:`UNKNOWN_PREVIOUS` is the first draft's
    behaviour (no prior, the largest model only, Umeyama on the centres)."""

    pose_prior: bool = True
    """:func:`reconstruct_unknown_poses` attaches each image's given camera centre to the database
    as a pycolmap ``PosePrior`` (CARTESIAN, covariance ``prior_std_m``^2 I) and maps with
    ``use_prior_position``: bundle adjustment pulls the centres toward the priors, so models come
    out in world coordinates and metric. Matching and verification never use the poses. False:
    pose-free mapping, the previous behaviour."""
    prior_std_m: float = 0.1
    """Declared standard deviation (metres, each axis) of the position prior, in [0.001, 10]."""
    align: str = "all"
    """Which models :func:`reconstruct_unknown_poses` keeps: "all" (every model with at least
    ``min_model_images`` images, each aligned to the given centres by its own similarity,
    merged into one map) or "largest" (the largest model only, the previous behaviour)."""
    align_method: str = "centres+rotations"
    """How a model is aligned to the given poses: "centres" (Umeyama on the camera centres; needs
    3 images not on one line, the previous behaviour) or "centres+rotations" (the rotation is the
    mean of the per-image rotations taking the model's camera orientations to the given ones, then
    scale and translation by least squares on the centres; determined from 2 images)."""
    min_model_images: int = 2
    """Smallest model that is aligned and kept (pycolmap ``min_model_size``), in [2, 10000]; 2 only
    with ``align_method="centres+rotations"`` (Umeyama on 2 centres leaves a free rotation).
    On the 40 scattered N-from-env views most models are pairs; 3 was the previous behaviour."""
    max_alignment_rmse_m: float = 0.3
    """A model whose aligned centres are further than this (RMS, metres) from the given ones is
    dropped as wrong (reported in ``models_rejected``), in [0.01, 100]."""
    max_rotation_error_deg: float = 10.0
    """A model whose aligned camera orientations differ from the given ones by more than this
    (median, degrees) is dropped as wrong, in [0.1, 180]."""
    min_inliers: int = 15
    """Two-view verified inliers a pair needs to enter the view graph (pycolmap
    ``TwoViewGeometryOptions.min_num_inliers``; never below ``min_pair_matches``), in [5, 10000]."""
    init_min_inliers: int = 50
    """Inliers of the initial pair of each model (pycolmap ``mapper.init_min_num_inliers``),
    in [5, 10000]."""
    init_min_tri_angle_deg: float = 4.0
    """Triangulation angle of the initial pair (pycolmap ``mapper.init_min_tri_angle``), in
    [0.5, 60]."""

    def __post_init__(self) -> None:
        o = "UnknownPoseConfig"
        if not isinstance(self.pose_prior, bool):
            raise ConfigError(f"{o}.pose_prior = {self.pose_prior!r} must be a bool")
        check_range(o, "prior_std_m", self.prior_std_m, 0.001, 10.0)
        check_choice(o, "align", self.align, ("all", "largest"))
        check_choice(o, "align_method", self.align_method, ("centres", "centres+rotations"))
        check_range(o, "min_model_images", self.min_model_images, 2, 10_000, integer=True)
        if self.min_model_images < 3 and self.align_method == "centres":
            raise ConfigError(f"{o}.min_model_images = {self.min_model_images} needs "
                              f"align_method='centres+rotations' (Umeyama on centres needs 3)")
        check_range(o, "max_alignment_rmse_m", self.max_alignment_rmse_m, 0.01, 100.0)
        check_range(o, "max_rotation_error_deg", self.max_rotation_error_deg, 0.1, 180.0)
        check_range(o, "min_inliers", self.min_inliers, 5, 10_000, integer=True)
        check_range(o, "init_min_inliers", self.init_min_inliers, 5, 10_000, integer=True)
        check_range(o, "init_min_tri_angle_deg", self.init_min_tri_angle_deg, 0.5, 60.0)


UNKNOWN_PREVIOUS = UnknownPoseConfig(pose_prior=False, align="largest", align_method="centres",
                                     min_model_images=3, max_alignment_rmse_m=100.0,
                                     max_rotation_error_deg=180.0)
"""The first draft's unknown-pose reconstruction: pose-free mapping, the largest model aligned
by Umeyama on the camera centres, nothing dropped."""


# --------------------------------------------------------------------------- helpers


@contextlib.contextmanager
def quiet_pycolmap(level: int = 2):
    """Raise glog's ``minloglevel`` (2 = errors only) for the duration, then restore it."""
    import pycolmap

    old = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = level
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = old


def _validate(images: Any, res: int) -> tuple[np.ndarray, np.ndarray, CameraConfig]:
    """(poses (N, 3), rgb (N, res, res, 3), camera) or ValueError with a clear message."""
    poses = getattr(images, "poses", None)
    rgb_all = getattr(images, "rgb", None)
    if poses is None or rgb_all is None:
        raise ValueError("images must be a RegisteredImages (with .poses, .rgb, .camera)")
    poses = np.asarray(poses, np.float64)
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"images.poses must be (N, 3) (x, y, yaw), got shape {poses.shape}")
    if len(poses) == 0:
        raise ValueError("no images: need at least 2 registered images to triangulate")
    if res not in rgb_all:
        raise ValueError(f"images.rgb has no {res} px images (resolutions present: "
                         f"{sorted(rgb_all)}); render the registered images at {res}")
    rgb = np.asarray(rgb_all[res])
    if rgb.ndim != 4 or rgb.shape[1:] != (res, res, 3) or rgb.dtype != np.uint8:
        raise ValueError(f"images.rgb[{res}] must be uint8 (N, {res}, {res}, 3), got {rgb.dtype} {rgb.shape}")
    if len(rgb) != len(poses):
        raise ValueError(f"images.poses has {len(poses)} poses but images.rgb[{res}] has "
                         f"{len(rgb)} images; they must match one to one")
    if not np.all(np.isfinite(poses)):
        raise ValueError("images.poses contains non-finite values")
    cam = getattr(images, "camera", None) or {}
    camera = cam if isinstance(cam, CameraConfig) else CameraConfig(**dict(cam))
    return poses, rgb, camera


def registered_cam_from_world(images: Any, poses: np.ndarray, camera: CameraConfig) -> np.ndarray:
    """(N, 4, 4) ``cam_from_world`` of the registered cameras: their full poses when the images
    carry them (``RegisteredImages.world_from_cam``: realistic sensing jitters height, pitch and
    roll), else the planar ``poses`` with ``camera``'s mount."""
    wc = getattr(images, "world_from_cam", None)
    if wc is None:
        return cam_from_world(poses, camera)
    wc = np.asarray(wc, np.float64).reshape(-1, 4, 4)
    out = np.zeros_like(wc)
    r = np.swapaxes(wc[:, :3, :3], 1, 2)
    out[:, :3, :3] = r
    out[:, :3, 3] = -np.einsum("nij,nj->ni", r, wc[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def _pycolmap_camera(res: int, camera: CameraConfig, camera_id: int = 1):
    import pycolmap

    K = intrinsics(res, camera.hfov_deg)
    return pycolmap.Camera(model="PINHOLE", width=res, height=res,
                           params=[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], camera_id=camera_id)


def _write_database(db_path: Path, cam, feats: list[Features]):
    """Database with one camera, a trivial rig, one frame per image (image_id = i + 1) and
    the keypoints; returns the open database."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    db.write_camera(cam, use_camera_id=True)
    rig = pycolmap.Rig(rig_id=cam.camera_id)
    rig.add_ref_sensor(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam.camera_id))
    db.write_rig(rig, use_rig_id=True)
    for i, f in enumerate(feats):
        iid = i + 1
        img = pycolmap.Image(name=f"{i:06d}.png", camera_id=cam.camera_id, image_id=iid)
        db.write_image(img, use_image_id=True)
        fr = pycolmap.Frame(frame_id=iid, rig_id=cam.camera_id)
        fr.add_data_id(pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam.camera_id), iid))
        db.write_frame(fr, use_frame_id=True)
        db.write_keypoints(iid, np.asarray(f.keypoints, np.float32).reshape(-1, 2))
    return db


def _triangulation_options(cfg: SfmConfig):
    import pycolmap

    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = cfg.num_threads
    o.random_seed = 0
    o.min_num_matches = cfg.min_pair_matches
    o.extract_colors = False
    t = o.triangulation
    t.ignore_two_view_tracks = False
    t.min_angle = cfg.min_tri_angle_deg
    t.create_max_angle_error = cfg.create_max_angle_error_deg
    t.continue_max_angle_error = cfg.create_max_angle_error_deg
    t.merge_max_reproj_error = cfg.max_reproj_error_px
    t.complete_max_reproj_error = cfg.max_reproj_error_px
    t.random_seed = 0
    o.mapper.filter_max_reproj_error = cfg.max_reproj_error_px
    o.mapper.filter_min_tri_angle = cfg.min_tri_angle_deg
    o.mapper.random_seed = 0
    o.mapper.num_threads = cfg.num_threads
    return o


def _sparse_map_from_reconstruction(rec, feats: list[Features], n_images: int, cfg: SfmConfig,
                                    image_index: dict[int, int], diagnostics: dict,
                                    sim: tuple[float, np.ndarray, np.ndarray] | None = None
                                    ) -> SparseMap:
    """SparseMap of ``rec`` (image_id -> input index via ``image_index``); ``sim`` = (s, R, t)
    maps reconstruction coordinates to the world (None: already world)."""
    pts, err, tracks = [], [], []
    for _, p3d in rec.points3D.items():
        els = [(int(e.image_id), int(e.point2D_idx)) for e in p3d.track.elements]
        if len({i for i, _ in els}) < cfg.min_track_length:
            continue
        pts.append(np.asarray(p3d.xyz, np.float64))
        err.append(float(p3d.error))
        tracks.append(els)
    if not pts:
        return SparseMap.empty(n_images, "no points triangulated", **diagnostics)
    P = np.array(pts)
    if sim is not None:
        s, R, t = sim
        P = s * P @ R.T + t
    desc, dpt = [], []
    per_image: list[list[int]] = [[] for _ in range(n_images)]
    for k, els in enumerate(tracks):
        seen = set()
        for iid, p2 in els:
            i = image_index.get(iid)
            if i is None:
                continue
            desc.append(feats[i].descriptors[p2])
            dpt.append(k)
            if i not in seen:
                per_image[i].append(k)
                seen.add(i)
    centers = np.full((n_images, 3), np.nan)
    for iid, img in rec.images.items():
        i = image_index.get(int(iid))
        if i is None or not img.has_pose:
            continue
        c = np.asarray(img.projection_center(), np.float64)
        if sim is not None:
            s, R, t = sim
            c = s * R @ c + t
        centers[i] = c
    track_len = np.array([len({i for i, _ in els}) for els in tracks])
    diagnostics = dict(diagnostics, points=int(len(P)), mean_track_length=float(track_len.mean()),
                       observations=int(len(dpt)), mean_reproj_error_px=float(np.mean(err)))
    return SparseMap(points=P, desc=np.array(desc, np.float32).reshape(-1, 128),
                     desc_point=np.array(dpt, np.int64), point_error=np.array(err),
                     camera_centers=centers,
                     image_points=tuple(np.array(v, np.int64) for v in per_image),
                     ok=True, reason=None, diagnostics=diagnostics)


# --------------------------------------------------------------------------- known poses


def triangulate_known_poses(images: Any, cfg: SfmConfig | None = None,
                            workdir: Path | None = None) -> SparseMap:
    """Triangulate SIFT tracks of ``images`` (a :class:`sim.types.RegisteredImages`) at
    their GIVEN poses. ``workdir``: where the pycolmap database goes (default: a temporary
    directory, removed afterwards). Never raises on a hard scene; ValueError on bad input."""
    cfg = cfg or SfmConfig()
    res = cfg.features.resolution
    poses, rgb, camera = _validate(images, res)
    n = len(poses)
    timings: dict[str, float] = {}
    diag: dict[str, Any] = {"images": n, "pairs": 0, "raw_matches": 0, "inlier_matches": 0,
                            "points": 0, "mean_track_length": 0.0, "timings_s": timings}
    t0 = time.perf_counter()
    feats = extract(rgb, cfg.features)
    timings["extract"] = time.perf_counter() - t0
    diag["keypoints"] = int(sum(len(f) for f in feats))
    if n < 2:
        return SparseMap.empty(n, "need at least 2 images to triangulate", **diag)

    t0 = time.perf_counter()
    pairs = select_pairs(poses, camera, max_dist_m=cfg.pair_max_dist_m, min_overlap=cfg.pair_min_overlap,
                         max_pairs_per_image=cfg.max_pairs_per_image, resolution=res)
    timings["pairs"] = time.perf_counter() - t0
    diag["pairs"] = len(pairs)
    K = intrinsics(res, camera.hfov_deg)
    T = registered_cam_from_world(images, poses, camera)
    t0 = time.perf_counter()
    verified: dict[tuple[int, int], np.ndarray] = {}
    raw_total = inl_total = 0
    for i, j in pairs:
        m = match(feats[i], feats[j], ratio=cfg.ratio, mutual=cfg.mutual)
        raw_total += len(m)
        if len(m) == 0:
            continue
        F = fundamental_from_poses(K, T[i], K, T[j])
        mi = epipolar_filter(feats[i].keypoints, feats[j].keypoints, m, F, cfg.epipolar_thresh_px)
        if len(mi) >= cfg.min_pair_matches:
            verified[(i, j)] = mi
            inl_total += len(mi)
    timings["match"] = time.perf_counter() - t0
    diag.update(raw_matches=int(raw_total), inlier_matches=int(inl_total), verified_pairs=len(verified))
    if not verified:
        return SparseMap.empty(n, "no image pair has enough epipolar-consistent matches", **diag)

    tmp = None
    if workdir is None:
        tmp = tempfile.mkdtemp(prefix="sfm-known-")
        work = Path(tmp)
    else:
        work = Path(workdir)
        work.mkdir(parents=True, exist_ok=True)
    try:
        import pycolmap

        t0 = time.perf_counter()
        (work / "images").mkdir(exist_ok=True)
        (work / "out").mkdir(exist_ok=True)
        db_path = work / "database.db"
        if db_path.exists():
            db_path.unlink()
        cam = _pycolmap_camera(res, camera)
        db = _write_database(db_path, cam, feats)
        for (i, j), mi in verified.items():
            mm = mi.astype(np.uint32)
            db.write_matches(i + 1, j + 1, mm)
            F = fundamental_from_poses(K, T[i], K, T[j])
            rel = T[j] @ np.linalg.inv(T[i])
            tvg = pycolmap.TwoViewGeometry()
            tvg.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
            tvg.inlier_matches = mm
            tvg.F = F
            tvg.E = K.T @ F @ K
            tvg.cam2_from_cam1 = pycolmap.Rigid3d(pycolmap.Rotation3d(rel[:3, :3]), rel[:3, 3])
            db.write_two_view_geometry(i + 1, j + 1, tvg)
        db.close()
        rec = pycolmap.Reconstruction()
        rec.add_camera_with_trivial_rig(cam)
        for i in range(n):
            img = pycolmap.Image(name=f"{i:06d}.png", camera_id=cam.camera_id, image_id=i + 1)
            img.points2D = pycolmap.Point2DList(
                [pycolmap.Point2D(np.asarray(p, np.float64)) for p in feats[i].keypoints])
            rec.add_image_with_trivial_frame(
                img, pycolmap.Rigid3d(pycolmap.Rotation3d(T[i][:3, :3]), T[i][:3, 3]))
        timings["database"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        with quiet_pycolmap():
            rec = pycolmap.triangulate_points(rec, str(db_path), str(work / "images"), str(work / "out"),
                                              options=_triangulation_options(cfg))
        timings["triangulate"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        out = _sparse_map_from_reconstruction(rec, feats, n, cfg, {i + 1: i for i in range(n)}, diag)
        timings["fill"] = time.perf_counter() - t0
        return out
    except Exception as e:  # hard scene or pycolmap failure: report, never raise
        return SparseMap.empty(n, f"pycolmap triangulation failed: {type(e).__name__}: {e}", **diag)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


# --------------------------------------------------------------------------- unknown poses


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising ``|| dst - (s R src + t) ||^2`` (Umeyama 1991)."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var = (xs ** 2).sum() / len(src)
    s = float(np.trace(np.diag(D) @ S) / var) if var > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def _merge_sparse_maps(maps: list[SparseMap], n_images: int, diagnostics: dict) -> SparseMap:
    """One SparseMap of several (already in world coordinates): points and observations
    concatenated; an image registered in more than one map keeps its centre from the first."""
    maps = [m for m in maps if m.ok]
    if not maps:
        return SparseMap.empty(n_images, "no points triangulated", **diagnostics)
    if len(maps) == 1:
        return dataclasses.replace(maps[0], diagnostics=diagnostics)
    offs = [int(o) for o in np.cumsum([0] + [len(m.points) for m in maps])[:-1]]
    shifted = list(zip(maps, offs, strict=True))
    centers = np.full((n_images, 3), np.nan)
    for m in maps:
        fill = np.isnan(centers[:, 0]) & ~np.isnan(m.camera_centers[:, 0])
        centers[fill] = m.camera_centers[fill]
    image_points = tuple(np.concatenate([m.image_points[i] + o for m, o in shifted]).astype(np.int64)
                         for i in range(n_images))
    return SparseMap(points=np.concatenate([m.points for m in maps]),
                     desc=np.concatenate([m.desc for m in maps]).astype(np.float32),
                     desc_point=np.concatenate([m.desc_point + o for m, o in shifted]).astype(np.int64),
                     point_error=np.concatenate([m.point_error for m in maps]),
                     camera_centers=centers, image_points=image_points, ok=True, reason=None,
                     diagnostics=diagnostics)


def _write_position_priors(db, cam, centers: np.ndarray, std_m: float) -> None:
    """One CARTESIAN position prior (covariance std^2 I) per image (image_id = i + 1)."""
    import pycolmap

    cov = np.eye(3) * std_m ** 2
    for i, c in enumerate(centers):
        db.write_pose_prior(pycolmap.PosePrior(
            corr_data_id=pycolmap.data_t(pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam.camera_id), i + 1),
            position=np.asarray(c, np.float64), position_covariance=cov,
            coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN))


def align_model(est_centres: np.ndarray, est_cam_from_world_R: np.ndarray, centres: np.ndarray,
                cam_from_world_R: np.ndarray, method: str = "centres+rotations"
                ) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) taking a model's camera centres (N, 3) to the given ones (world =
    s R model + t). "centres": Umeyama on the centres. "centres+rotations": R is the rotation
    nearest the mean of ``R_i = R_world_cam_i R_cam_model_i`` (the given world-from-camera times
    the model's camera-from-world), then s and t by least squares on the centres given R (scale 1
    when the centres coincide)."""
    est, dst = np.asarray(est_centres, np.float64), np.asarray(centres, np.float64)
    if method == "centres":
        return umeyama(est, dst)
    M = np.einsum("nji,njk->ik", np.asarray(cam_from_world_R, np.float64),
                  np.asarray(est_cam_from_world_R, np.float64))  # sum of R_cw_true^T R_cw_est
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    xs, xd = (est - est.mean(0)) @ R.T, dst - dst.mean(0)
    var = float((xs ** 2).sum())
    s = float((xs * xd).sum() / var) if var > 1e-12 else 1.0
    return s, R, dst.mean(0) - s * R @ est.mean(0)


def rotation_errors_deg(R: np.ndarray, est_cam_from_world_R: np.ndarray, cam_from_world_R: np.ndarray
                        ) -> np.ndarray:
    """(N,) angle (degrees) between the aligned model orientations and the given ones."""
    dR = np.einsum("nij,jk->nik", np.asarray(est_cam_from_world_R), R.T)  # aligned camera-from-world
    dR = np.einsum("nij,nkj->nik", dR, np.asarray(cam_from_world_R))
    c = (np.trace(dR, axis1=1, axis2=2) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def reconstruct_unknown_poses(images: Any, cfg: SfmConfig | None = None,
                              workdir: Path | None = None, *,
                              unknown: UnknownPoseConfig | None = None) -> tuple[SparseMap, dict]:
    """Incremental SfM (``pycolmap.incremental_mapping``) on pose-free matching and two-view
    verification (``cfg.unknown_pairs``). The given camera centres enter as position priors of
    the bundle adjustment (``unknown.pose_prior``, :class:`UnknownPoseConfig`), and every model
    with at least ``unknown.min_model_images`` images (``unknown.align="all"``; "largest": only
    the largest) is aligned to the given poses by its own similarity (``unknown.align_method``:
    Umeyama on the centres, or rotation from the camera orientations and scale/translation from
    the centres) and merged; models that do not fit the given poses are dropped.

    Returns (SparseMap in world coordinates, info). ``info``: ``registered_images`` (images with
    a pose in a kept model) and ``registered_fraction``, ``models`` / ``model_sizes`` (every
    model pycolmap made, largest first), ``models_aligned``, ``models_rejected`` (alignment worse
    than ``unknown.max_alignment_rmse_m`` or ``max_rotation_error_deg``), ``model_fit``
    ([images, rmse m, median rotation error deg(, "rejected")] per model tried),
    ``alignment_rmse_m`` / ``alignment_median_m``
    (aligned centres against the given ones over the kept models' images), ``alignment_scale``
    (of the largest kept model), ``rotation_error_deg_median`` (aligned camera orientations
    against the given ones), ``prior_used``, ``verified_pairs``, ``timings_s``. Failures come
    back as data (``ok=False`` with a reason); bad input raises ValueError."""
    cfg = cfg or SfmConfig()
    unk = unknown or UnknownPoseConfig()
    res = cfg.features.resolution
    poses, rgb, camera = _validate(images, res)
    n = len(poses)
    timings: dict[str, float] = {}
    info: dict[str, Any] = {"images": n, "registered_images": 0, "registered_fraction": 0.0, "models": 0,
                            "model_sizes": [], "models_aligned": 0, "models_rejected": 0,
                            "alignment_rmse_m": None, "prior_used": unk.pose_prior,
                            "align": unk.align, "timings_s": timings}
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    feats = extract(rgb, cfg.features)
    timings["extract"] = time.perf_counter() - t0
    if n < 3:
        return SparseMap.empty(n, "need at least 3 images", **info), info
    if cfg.unknown_pairs == "exhaustive":
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    else:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + cfg.sequential_window))]
    T_true = registered_cam_from_world(images, poses, camera)  # only to align and score, never to match
    true_centres = np.c_[poses[:, :2], np.full(n, camera.height_m)]
    tmp = None
    if workdir is None:
        tmp = tempfile.mkdtemp(prefix="sfm-unknown-")
        work = Path(tmp)
    else:
        work = Path(workdir)
        work.mkdir(parents=True, exist_ok=True)
    try:
        import pycolmap

        cam = _pycolmap_camera(res, camera)
        t0 = time.perf_counter()
        (work / "images").mkdir(exist_ok=True)
        out_dir = work / "out"
        shutil.rmtree(out_dir, ignore_errors=True)
        out_dir.mkdir()
        db_path = work / "database.db"
        if db_path.exists():
            db_path.unlink()
        db = _write_database(db_path, cam, feats)
        if unk.pose_prior:
            _write_position_priors(db, cam, true_centres, unk.prior_std_m)
        tvo = pycolmap.TwoViewGeometryOptions()
        tvo.ransac.max_error = 2.0
        tvo.ransac.random_seed = 0
        tvo.min_num_inliers = max(cfg.min_pair_matches, unk.min_inliers)
        raw = inl = verified = 0
        for i, j in pairs:
            m = match(feats[i], feats[j], ratio=cfg.ratio, mutual=cfg.mutual)
            raw += len(m)
            if len(m) < tvo.min_num_inliers:
                continue
            mm = m.astype(np.uint32)
            db.write_matches(i + 1, j + 1, mm)
            tvg = pycolmap.estimate_two_view_geometry(cam, feats[i].keypoints, cam, feats[j].keypoints,
                                                      mm, tvo)
            if len(tvg.inlier_matches) >= tvo.min_num_inliers:
                db.write_two_view_geometry(i + 1, j + 1, tvg)
                inl += len(tvg.inlier_matches)
                verified += 1
        db.close()
        timings["match_verify"] = time.perf_counter() - t0
        info.update(pairs=len(pairs), raw_matches=int(raw), inlier_matches=int(inl), verified_pairs=verified)
        if verified == 0:
            return SparseMap.empty(n, "no verified image pair", **info), info
        o = _triangulation_options(cfg)
        # one thread: pycolmap's parallel initial-pair search marks pairs that a losing thread
        # evaluated as tried, so with two threads the models depend on timing (measured)
        o.num_threads = o.mapper.num_threads = 1
        o.min_num_matches = tvo.min_num_inliers
        o.min_model_size = unk.min_model_images
        o.mapper.init_min_num_inliers = unk.init_min_inliers
        o.mapper.abs_pose_min_num_inliers = 15
        o.mapper.init_min_tri_angle = unk.init_min_tri_angle_deg
        o.ba_refine_focal_length = False
        o.ba_refine_extra_params = False
        o.ba_refine_principal_point = False
        o.mapper.abs_pose_refine_focal_length = False
        o.mapper.abs_pose_refine_extra_params = False
        if unk.pose_prior:
            o.use_prior_position = True
            o.use_robust_loss_on_prior_position = True
        t0 = time.perf_counter()
        with quiet_pycolmap():
            models = pycolmap.incremental_mapping(str(db_path), str(work / "images"), str(out_dir), o)
        timings["mapping"] = time.perf_counter() - t0
        recs = sorted(models.values(), key=lambda r: -r.num_reg_images())
        info["models"] = len(recs)
        info["model_sizes"] = [int(r.num_reg_images()) for r in recs]
        if not recs:
            return SparseMap.empty(n, "incremental mapping produced no model", **info), info
        if unk.align == "largest":
            recs = recs[:1]
        t0 = time.perf_counter()
        kept, resid_all, rot_err, scales = [], [], [], []
        model_fit: list[list] = []  # per aligned model: images, rmse m, median rotation error deg
        info["model_fit"] = model_fit
        registered: set[int] = set()
        for rec in recs:
            ids = [int(i) for i in rec.reg_image_ids()]
            if len(ids) < unk.min_model_images:
                continue
            idx = [i - 1 for i in ids]
            est = np.array([np.asarray(rec.images[i].projection_center(), np.float64) for i in ids])
            R_est = np.array([np.asarray(rec.images[i].cam_from_world().rotation.matrix()) for i in ids])
            R_true = T_true[idx, :3, :3]
            s, R, t = align_model(est, R_est, true_centres[idx], R_true, unk.align_method)
            resid = np.linalg.norm(s * est @ R.T + t - true_centres[idx], axis=1)
            rerr = rotation_errors_deg(R, R_est, R_true)
            rmse = float(np.sqrt(np.mean(resid ** 2)))
            model_fit.append([len(ids), round(rmse, 4), round(float(np.median(rerr)), 3)])
            if (not np.isfinite(rmse) or rmse > unk.max_alignment_rmse_m
                    or not np.median(rerr) <= unk.max_rotation_error_deg):
                info["models_rejected"] += 1
                model_fit[-1].append("rejected")
                continue
            keep = np.array([i not in registered for i in idx])
            resid_all.extend(resid[keep].tolist())
            rot_err.extend(rerr[keep].tolist())
            registered.update(idx)
            scales.append(s)
            kept.append((rec, (s, R, t)))
        timings["align"] = time.perf_counter() - t0
        info.update(models_aligned=len(kept), registered_images=len(registered),
                    registered_fraction=len(registered) / n, largest_model_images=info["model_sizes"][0])
        if not kept:
            reason = (f"largest model has only {info['model_sizes'][0]} images"
                      if info["model_sizes"][0] < unk.min_model_images
                      else "no model aligns to the given camera centres")
            return SparseMap.empty(n, reason, **info), info
        r = np.array(resid_all)
        info.update(alignment_rmse_m=float(np.sqrt(np.mean(r ** 2))), alignment_median_m=float(np.median(r)),
                    alignment_scale=float(scales[0]), rotation_error_deg_median=float(np.median(rot_err)))
        maps = [_sparse_map_from_reconstruction(rec, feats, n, cfg, {i + 1: i for i in range(n)}, {}, sim=sim)
                for rec, sim in kept]
        timings["total"] = time.perf_counter() - t_all
        points = sum(len(m.points) for m in maps if m.ok)
        return _merge_sparse_maps(maps, n, dict(info, points=int(points))), info
    except Exception as e:
        info["error"] = f"{type(e).__name__}: {e}"
        return SparseMap.empty(n, f"pycolmap mapping failed: {type(e).__name__}: {e}", **info), info
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


def points_world_error(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(P,) unsigned distance of ``points`` to the mesh (Open3D RaycastingScene)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                        o3d.core.Tensor(np.asarray(triangles, np.uint32)))
    q = o3d.core.Tensor(np.asarray(points, np.float32).reshape(-1, 3))
    return scene.compute_distance(q).numpy().astype(np.float64)

