"""Depth registration against the map's cloud: the RGB-D executor, the sensing upper bound.

:class:`DepthTracker` has the interface the executor's ``track-replan`` loop uses
(``observe``, ``motion``, ``guided_fix``, ``relocalize``, ``cfg``) with depth instead of
features: the map is the cloud of the registered images' rendered depth (voxel-downsampled by
Open3D, with Open3D's normals and a k-d tree, built once per tracker); a view's depth is
back-projected and registered to it by point-to-plane ICP over (x, y, yaw) from the predicted
pose (Open3D's 6-DoF ICP rebuilds the target's index at every call, about 0.5 s on this map;
camera height and tilt are known anyway), with correspondences within ``search_sigmas`` of the
prediction's position sigma (at least ``min_corr_m``); or, when tracking is lost, by Open3D's
global registration (FPFH features, RANSAC) and then the same ICP. The fix's covariance is
``sigma^2 (J^T J)^-1`` of the point-to-plane residuals, in the body frame.

Depth is a sensor of an RGB-D robot, not the simulator's state: nothing here reads a true
pose. Failures are :class:`classical.tracking.TrackResult` with a ``reason``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.config import check_range
from sim.render import CameraConfig, intrinsics, world_from_cam

from .occupancy import depth_points
from .pnp import planar_from_world_from_cam
from .tracking import TrackerConfig, TrackResult, body_cov_from_world


@dataclass(frozen=True)
class DepthTrackerConfig:
    """Open3D registration settings of the RGB-D executor (ranges inclusive)."""

    voxel_m: float = 0.05
    """Voxel size of the map cloud and of each view's cloud, metres (0.005-1)."""
    stride: int = 4
    """Pixel stride of a view's back-projection (1-64)."""
    min_corr_m: float = 0.1
    """Smallest ICP correspondence distance, metres (0.01-5)."""
    max_corr_m: float = 0.6
    """Largest ICP correspondence distance, metres (0.05-10)."""
    iterations: int = 30
    """ICP iterations at most (1-1,000)."""
    min_fitness: float = 0.3
    """A fix needs at least this fraction of the view's points matched (0-1)."""
    max_depth_m: float = 8.0
    """View points further than this are dropped, metres (0.5-100)."""
    still_m: float = 0.05
    """Frame-to-frame: a pixel's depth changed when it differs by more than this, metres (0.001-1)."""
    still_fraction: float = 0.02
    """...and the view did not move when fewer than this fraction of its pixels changed (0-1)."""

    def __post_init__(self) -> None:
        o = "DepthTrackerConfig"
        check_range(o, "voxel_m", self.voxel_m, 0.005, 1.0)
        check_range(o, "stride", self.stride, 1, 64, integer=True)
        check_range(o, "min_corr_m", self.min_corr_m, 0.01, 5.0)
        check_range(o, "max_corr_m", self.max_corr_m, 0.05, 10.0)
        check_range(o, "iterations", self.iterations, 1, 1000, integer=True)
        check_range(o, "min_fitness", self.min_fitness, 0.0, 1.0)
        check_range(o, "max_depth_m", self.max_depth_m, 0.5, 100.0)
        check_range(o, "still_m", self.still_m, 0.001, 1.0)
        check_range(o, "still_fraction", self.still_fraction, 0.0, 1.0)


@dataclass(frozen=True)
class DepthFrame:
    """One view for the depth tracker: its voxelised ``cloud`` (camera frame, an Open3D
    PointCloud) and the subsampled per-pixel ``depth`` (NaN where none)."""

    cloud: Any
    depth: np.ndarray


def _cloud(points: np.ndarray, voxel: float, normals: bool):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    pc = pc.voxel_down_sample(voxel)
    if normals:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4 * voxel, max_nn=30))
    return pc


class DepthTracker:
    """Register each view's depth to the map cloud (see the module docstring)."""

    def __init__(self, images, camera: CameraConfig, resolution: int, cfg: DepthTrackerConfig | None = None,
                 tracker_cfg: TrackerConfig | None = None) -> None:
        self.depth_cfg = cfg or DepthTrackerConfig()
        # the gate, the lost rule and the flags of the feature tracker
        self.cfg = tracker_cfg or TrackerConfig()
        self.camera = camera
        self.res = int(resolution)
        self.key = f"depth_{self.res}"
        _, per, _ = depth_points(images, self.res, stride=2)
        pts = np.concatenate(per) if per else np.zeros((0, 3))
        self.map = _cloud(pts, self.depth_cfg.voxel_m, normals=True)
        self._map_pts = np.asarray(self.map.points, np.float64)
        self._map_normals = np.asarray(self.map.normals, np.float64)
        from scipy.spatial import cKDTree

        self._tree = cKDTree(self._map_pts if len(self._map_pts) else np.zeros((1, 3)))
        self._r0 = world_from_cam(np.zeros(3), camera)[:3, :3]
        self._map_fpfh = None
        K = intrinsics(self.res, camera.hfov_deg)
        vv, uu = np.mgrid[0:self.res:self.depth_cfg.stride, 0:self.res:self.depth_cfg.stride]
        self._rays = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1],
                               np.ones(uu.shape)], axis=-1).reshape(-1, 3)

    def observe(self, observation: dict[str, np.ndarray]) -> DepthFrame:
        """The view's cloud in the camera frame and its subsampled depth."""
        if self.key not in observation:
            raise ValueError(f"DepthTracker needs {self.key!r} in the observation (NavEnv(depth=True))")
        s = self.depth_cfg.stride
        z = np.asarray(observation[self.key], np.float64)[::s, ::s].reshape(-1)
        ok = np.isfinite(z) & (z > 0) & (z < self.depth_cfg.max_depth_m)
        return DepthFrame(_cloud(self._rays[ok] * z[ok, None], self.depth_cfg.voxel_m, normals=False),
                          np.where(ok, z, np.nan))

    def motion(self, prev: DepthFrame, cur: DepthFrame) -> tuple[str | None, dict[str, Any]]:
        """``"still"`` when (almost) no pixel's depth changed by more than ``still_m``, else
        ``"moved"``: a failed forward seen by the depth camera. Per pixel, not per point: along
        a corridor the side walls and the floor look the same after a step forward, only what
        lies ahead changes."""
        both = np.isfinite(prev.depth) & np.isfinite(cur.depth)
        if both.sum() < 20:
            return None, {"pixels": int(both.sum())}
        changed = float(np.mean(np.abs(cur.depth[both] - prev.depth[both]) > self.depth_cfg.still_m))
        return ("still" if changed < self.depth_cfg.still_fraction else "moved"), {"changed": changed}

    def _icp(self, frame: DepthFrame, init: np.ndarray, corr: float,
             timings: dict[str, float]) -> TrackResult:
        """Point-to-plane ICP over (x, y, yaw) only (height and tilt are known) from the planar
        pose ``init``: correspondences by the map's k-d tree (built once), normals from Open3D,
        Gauss-Newton on the point-to-plane residuals; covariance ``sigma^2 (J^T J)^-1``."""
        cfg = self.depth_cfg
        pts = np.asarray(frame.cloud.points, np.float64)
        if len(pts) < 20 or len(self.map.points) < 20:
            return TrackResult(False, reason=f"too few points ({len(pts)} in the view)")
        t0 = time.perf_counter()
        b = pts @ self._r0.T  # camera points in the yaw-0 world frame
        pose = np.asarray(init, np.float64).copy()
        J = r = None
        inl = np.zeros(len(pts), bool)
        fine = max(3.0 * cfg.voxel_m, cfg.min_corr_m)
        for it in range(cfg.iterations):
            # coarse to fine: the correspondence distance shrinks from ``corr`` to a few voxels
            dist = max(fine, corr * (fine / corr) ** min(it / max(cfg.iterations // 2, 1), 1.0))
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pw = np.stack([pose[0] + c * b[:, 0] - s * b[:, 1], pose[1] + s * b[:, 0] + c * b[:, 1],
                           self.camera.height_m + b[:, 2]], axis=1)
            d, j = self._tree.query(pw, distance_upper_bound=dist)
            inl = np.isfinite(d)
            if inl.sum() < 20:
                break
            q, n = self._map_pts[j[inl]], self._map_normals[j[inl]]
            r = np.einsum("ij,ij->i", n, pw[inl] - q)
            dyaw = np.stack([-s * b[inl, 0] - c * b[inl, 1], c * b[inl, 0] - s * b[inl, 1]], axis=1)
            J = np.stack([n[:, 0], n[:, 1], np.einsum("ij,ij->i", n[:, :2], dyaw)], axis=1)
            k = cfg.voxel_m  # Huber weights on the point-to-plane residuals
            wgt = np.minimum(1.0, k / np.maximum(np.abs(r), 1e-12))
            try:
                step = np.linalg.solve((J * wgt[:, None]).T @ J + 1e-9 * np.eye(3), -(J * wgt[:, None]).T @ r)
            except np.linalg.LinAlgError:
                break
            pose = pose + step
            if dist <= fine and np.abs(step[:2]).max() < 1e-4 and abs(step[2]) < 1e-4:
                break
        timings["icp"] = time.perf_counter() - t0
        fitness = float(inl.mean())
        diag = {"fitness": fitness, "corr_m": corr, "points": len(pts)}
        if J is None or fitness < cfg.min_fitness:
            return TrackResult(False, diagnostics=diag,
                               reason=f"ICP fitness {fitness:.2f} < {cfg.min_fitness}")
        rms = math.sqrt(float(r @ r) / max(len(r) - 3, 1))
        diag["inlier_rmse_m"] = rms
        try:
            cov_w = max(rms, 0.005) ** 2 * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            return TrackResult(False, diagnostics=diag, reason="degenerate ICP geometry")
        pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
        cov = self.cfg.fix_cov_scale * body_cov_from_world(cov_w, float(pose[2]))
        cov += np.diag([1e-4, 1e-4, 1e-5])  # the map's own error: 1 cm, 0.2 degrees
        return TrackResult(True, pose, cov, int(inl.sum()), len(pts), None, diag)

    def guided_fix(self, frame: DepthFrame, pred: np.ndarray, pred_cov: np.ndarray) -> TrackResult:
        cov = np.asarray(pred_cov, np.float64)
        sig_p = math.sqrt(max(float(np.linalg.eigvalsh(cov[:2, :2]).max()), 0.0))
        dc = self.depth_cfg
        corr = float(np.clip(self.cfg.search_sigmas * sig_p, dc.min_corr_m, dc.max_corr_m))
        timings: dict[str, float] = {}
        r = self._icp(frame, np.asarray(pred, np.float64), corr, timings)
        r.diagnostics["timings_s"] = timings
        return r

    def relocalize(self, frame: DepthFrame) -> TrackResult:
        """Global registration (FPFH + RANSAC, Open3D), then ICP."""
        import open3d as o3d

        reg = o3d.pipelines.registration
        v = self.depth_cfg.voxel_m * 2
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        view = frame.cloud
        if len(view.points) < 20 or len(self.map.points) < 20:
            return TrackResult(False, reason=f"too few points ({len(view.points)} in the view)")
        src = o3d.geometry.PointCloud(view)
        near = o3d.geometry.KDTreeSearchParamHybrid(radius=4 * self.depth_cfg.voxel_m, max_nn=30)
        src.estimate_normals(near)
        feat = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * v, max_nn=100)
        if self._map_fpfh is None:
            self._map_fpfh = reg.compute_fpfh_feature(self.map, feat)
        f_src = reg.compute_fpfh_feature(src, feat)
        o3d.utility.random.seed(0)
        g = reg.registration_ransac_based_on_feature_matching(
            src, self.map, f_src, self._map_fpfh, True, 1.5 * v,
            reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
             reg.CorrespondenceCheckerBasedOnDistance(1.5 * v)],
            reg.RANSACConvergenceCriteria(100_000, 0.999))
        timings["global"] = time.perf_counter() - t0
        init = planar_from_world_from_cam(np.asarray(g.transformation))
        r = self._icp(frame, init, self.depth_cfg.max_corr_m / 2, timings)
        r.diagnostics["timings_s"] = timings
        return r


__all__ = ["DepthFrame", "DepthTracker", "DepthTrackerConfig"]
