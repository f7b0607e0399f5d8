"""The classical system assembled: a mapper, a planner and executors on the sim protocols.

* :class:`ClassicalMapper` — registered images -> SfM sparse map (SIFT, known poses,
  pycolmap triangulation) -> occupancy grid; ``source="rgbd"`` builds the occupancy
  from the rendered depth of the same poses instead (the depth-camera upper bound).
  Maps are cached per reference set (a hash of poses, images and config).
* :class:`OmplGridPlanner` (from :mod:`classical.planning`) plans on the map.
* :class:`ClassicalPathFollower` — an :class:`~sim.types.Executor` for a given plan:
  at ``reset`` it builds (or loads) the map of the registered images, then follows the
  plan with GTSAM pose tracking, PnP fixes and OMPL replanning
  (:class:`classical.executor.ClassicalExecutor`); variants ``open-loop`` and
  ``oracle-loc`` attribute errors.

Nothing here raises on a hard scene: a failed stage leaves ``ok=False`` and a
``reason`` in the map or plan, and the executor falls back (no fix, no replan).
"""

from __future__ import annotations

import hashlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from classical.depth_tracking import DepthTracker, DepthTrackerConfig
from classical.executor import ClassicalExecutor, PoseFix, ReplanConfig
from classical.localization import LocalizerConfig
from classical.occupancy import OccupancyConfig, occupancy_from_depth, occupancy_from_points
from classical.planning import OmplGridPlanner, PlannerConfig
from classical.pnp import PnPConfig, localize
from classical.sfm import SfmConfig, triangulate_known_poses
from classical.threads import one_blas_thread
from classical.tracking import Tracker, TrackerConfig
from classical.types import (
    OccupancyGrid,
    SparseMap,
    _pack,
    _unpack,
    occupancy_from_bytes,
    occupancy_to_bytes,
    sparse_map_from_bytes,
    sparse_map_to_bytes,
)
from sim.cache import Cache
from sim.config import check_choice, json_safe, to_dict
from sim.lattice import LatticeConfig
from sim.render import CameraConfig
from sim.types import MapOutput, Plan, RegisteredImages

MAP_VERSION = "1"
SOURCES = ("sfm", "rgbd")


@dataclass(frozen=True)
class ClassicalConfig:
    """Every setting of the classical pipeline (recorded with every result)."""

    sfm: SfmConfig = field(default_factory=SfmConfig)
    """Features, matching and triangulation."""
    occupancy: OccupancyConfig = field(default_factory=OccupancyConfig)
    """Occupancy grid from points or depth."""
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    """OMPL planning and lattice conversion."""
    pnp: PnPConfig = field(default_factory=PnPConfig)
    """Relocalization by PnP against the sparse map."""
    localizer: LocalizerConfig = field(default_factory=LocalizerConfig)
    """GTSAM pose tracking."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Guided PnP, frame-to-frame motion and the gate of the ``track-replan`` variant."""
    replan: ReplanConfig = field(default_factory=ReplanConfig)
    """When the executor leaves its plan and how it gets back."""
    depth_tracker: DepthTrackerConfig = field(default_factory=DepthTrackerConfig)
    """ICP registration of the ``track-rgbd`` variant (the RGB-D executor)."""
    lattice: LatticeConfig = field(default_factory=LatticeConfig)
    """The robot's action lattice (geometry only)."""
    source: str = "sfm"
    """Occupancy from "sfm" points or from "rgbd" depth of the same poses."""
    depth_stride: int = 2
    """Pixel stride for the RGB-D occupancy."""

    def __post_init__(self) -> None:
        check_choice("ClassicalConfig", "source", self.source, SOURCES)


@dataclass(frozen=True)
class ClassicalMapData:
    """``MapOutput.data`` of the classical mapper."""

    sparse: SparseMap | None
    occupancy: OccupancyGrid | None


def reference_key(images: RegisteredImages, cfg: ClassicalConfig) -> str:
    """Hash of the reference set (poses, images at the SfM resolution) and the settings the map
    depends on (SfM, occupancy, source)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(images.poses, np.float64).tobytes())
    if getattr(images, "world_from_cam", None) is not None:
        h.update(np.ascontiguousarray(images.world_from_cam, np.float64).tobytes())
    res = cfg.sfm.features.resolution
    if res in images.rgb:
        h.update(np.ascontiguousarray(images.rgb[res]).tobytes())
    if cfg.source == "rgbd" and res in images.depth:
        h.update(np.ascontiguousarray(images.depth[res]).tobytes())
    h.update(repr(sorted(images.camera.items())).encode())
    # only what the map depends on: tracking, planning and replanning settings share maps
    h.update(repr(json_safe({"sfm": to_dict(cfg.sfm), "occupancy": to_dict(cfg.occupancy),
                             "source": cfg.source, "depth_stride": cfg.depth_stride})).encode())
    h.update(MAP_VERSION.encode())
    return h.hexdigest()[:24]


def _map_to_bytes(m: MapOutput) -> bytes:
    d: ClassicalMapData = m.data

    def blob(obj, dump) -> np.ndarray:
        return np.frombuffer(dump(obj), np.uint8) if obj is not None else np.zeros(0, np.uint8)

    parts = {"sparse": blob(d.sparse, sparse_map_to_bytes), "occ": blob(d.occupancy, occupancy_to_bytes)}
    return _pack(parts, {"ok": m.ok, "reason": m.reason, "info": json_safe(m.info)}, compress=False)


def _map_from_bytes(data: bytes) -> MapOutput:
    a, meta = _unpack(data)
    sparse = sparse_map_from_bytes(a["sparse"].tobytes()) if a["sparse"].size else None
    occ = occupancy_from_bytes(a["occ"].tobytes()) if a["occ"].size else None
    return _map_output(ClassicalMapData(sparse, occ), meta["ok"], meta["reason"], meta["info"])


def _map_output(data: ClassicalMapData, ok: bool, reason: str | None, info: dict) -> MapOutput:
    occ = data.occupancy
    return MapOutput(data=data, free_space=None if occ is None else occ.free_prob,
                     free_space_extent=None if occ is None else occ.extent, ok=bool(ok),
                     reason=reason, info=info)


class ClassicalMapper:
    """:class:`sim.types.Mapper`: registered images -> sparse map + occupancy grid."""

    def __init__(self, cfg: ClassicalConfig | None = None, *, cache: Cache | None = None) -> None:
        self.cfg = cfg or ClassicalConfig()
        self.cache = cache

    def build_map(self, images: RegisteredImages) -> MapOutput:
        if len(images) == 0:
            raise ValueError("ClassicalMapper.build_map: no registered images")
        if self.cache is None:
            return self._build(images)
        name = f"classical-map-{self.cfg.source}-{reference_key(images, self.cfg)}.npz"
        return self.cache.get_or_build(name, lambda: self._build(images), _map_to_bytes, _map_from_bytes,
                                       evictable=True)  # one episode's map: the cache's LRU part

    def _build(self, images: RegisteredImages) -> MapOutput:
        with one_blas_thread():  # the matcher's products are small (classical.threads)
            return self._build_map(images)

    def _build_map(self, images: RegisteredImages) -> MapOutput:
        cfg = self.cfg
        t0 = time.perf_counter()
        info: dict[str, Any] = {"source": cfg.source, "images": len(images)}
        # the sparse map also serves PnP relocalization in the RGB-D variant
        sparse = triangulate_known_poses(images, cfg.sfm)
        info["sfm"] = sparse.diagnostics
        info["points"] = int(len(sparse.points))
        t1 = time.perf_counter()
        occ, reason = None, None
        try:
            if cfg.source == "rgbd":
                res = cfg.sfm.features.resolution
                if res not in images.depth:
                    raise ValueError(f"the rgbd source needs depth at {res} px in the registered images")
                occ = occupancy_from_depth(images, cfg.occupancy, res, stride=cfg.depth_stride)
            elif sparse.ok and len(sparse.points):
                occ = occupancy_from_points(sparse.points, sparse.camera_centers, sparse.image_points,
                                            cfg.occupancy)
            else:
                reason = f"no occupancy: {sparse.reason}"
        except ValueError as e:
            if cfg.source == "rgbd":
                raise
            reason = f"occupancy failed: {e}"
        t2 = time.perf_counter()
        info["timings_s"] = {"sfm": t1 - t0, "occupancy": t2 - t1, "total": t2 - t0}
        if occ is not None:
            info["occupancy"] = occ.diagnostics
            state = occ.state
            info["coverage"] = float((state != -1).mean())
        ok = occ is not None
        if ok and cfg.source == "sfm" and not sparse.ok:
            ok, reason = False, sparse.reason
        return _map_output(ClassicalMapData(sparse, occ), ok, reason, info)


def make_relocalizer(sparse: SparseMap | None, camera: CameraConfig, cfg: PnPConfig):
    """A ``relocalize(rgb) -> PoseFix | None`` function over ``sparse`` (None if no map)."""
    if sparse is None or len(sparse.points) == 0:
        return None

    def relocalize(rgb: np.ndarray) -> PoseFix | None:
        r = localize(sparse, rgb, camera, cfg)
        return PoseFix(np.asarray(r.pose, np.float64), int(r.inliers)) if r.ok else None

    return relocalize


def make_replanner(world_map: MapOutput, planner: OmplGridPlanner):
    """A ``replan(start, goal) -> Plan`` function on ``world_map`` (None if it has no grid)."""
    if world_map.data is None or world_map.data.occupancy is None:
        return None
    return lambda start, goal: planner.plan(world_map, start, goal)


def make_rejoiner(world_map: MapOutput, planner: OmplGridPlanner, max_actions: int = 12):
    """A ``rejoin(start, plan, from_index) -> Plan`` function on ``world_map`` (None if no grid)."""
    if world_map.data is None or world_map.data.occupancy is None:
        return None
    return lambda start, plan, k: planner.rejoin(world_map, start, plan, k, max_actions=max_actions)


class ClassicalPathFollower:
    """:class:`sim.types.Executor` for a given plan with the classical control loop.

    ``variant``: ``track-replan`` (the classical loop: guided tracking, rejoin, replanning),
    ``track-rgbd`` (the same with depth registered by ICP: needs ``cfg.source = "rgbd"``-style
    depth in the registered images and ``NavEnv(depth=True)``),
    ``relocalize-replan`` (PnP against the whole map at every step: the first draft),
    ``open-loop`` (replay), ``oracle-loc`` (true pose from ``observation["pose"]``, same
    planner). ``replanning=False`` keeps the plan whatever the estimate says (re-entered where
    the estimate is, when it is on it). ``map_s`` is the last ``reset``'s time building or
    loading the map.
    """

    def __init__(self, cfg: ClassicalConfig | None = None, *, variant: str = "track-replan",
                 cache: Cache | None = None, replanning: bool = True) -> None:
        self.cfg = cfg or ClassicalConfig()
        self.variant = variant
        self.replanning = bool(replanning)
        self.mapper = ClassicalMapper(self.cfg, cache=cache)
        self.planner = OmplGridPlanner(self.cfg.planner, self.cfg.lattice)
        self.world_map: MapOutput | None = None
        self.map_s: float | None = None
        self._inner: ClassicalExecutor | None = None

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        needs_map = self.variant != "open-loop"
        t0 = time.perf_counter()
        self.world_map = self.mapper.build_map(images) if needs_map else None
        camera = CameraConfig(**images.camera)
        data = None if self.world_map is None else self.world_map.data
        reloc = tracker = None
        res = self.cfg.sfm.features.resolution
        if self.variant == "track-rgbd":
            if res not in images.depth:
                raise ValueError(f"the track-rgbd variant needs depth at {res} px in the registered images")
            tracker = DepthTracker(images, camera, res, self.cfg.depth_tracker, self.cfg.tracker)
        elif data is not None and data.sparse is not None and len(data.sparse.points):
            if self.variant == "track-replan":
                tracker = Tracker(data.sparse, camera, self.cfg.sfm.features, self.cfg.tracker,
                                  step_m=self.cfg.localizer.step_m, images=images)
            else:
                reloc = make_relocalizer(data.sparse, camera, self.cfg.pnp)
        self.map_s = time.perf_counter() - t0  # the map and what the tracker derives from it once
        replan = rejoin = None
        if self.world_map is not None and self.replanning:
            replan = make_replanner(self.world_map, self.planner)
            if self.variant != "relocalize-replan":  # the first draft had no way back
                rejoin = make_rejoiner(self.world_map, self.planner, self.cfg.replan.rejoin_max_actions)
        self._inner = ClassicalExecutor(
            lattice=self.cfg.lattice, relocalize=reloc, replan=replan, tracker=tracker, rejoin=rejoin,
            variant=self.variant, localizer_cfg=self.cfg.localizer,
            image_key=f"rgb_{self.cfg.sfm.features.resolution}", **self.cfg.replan.executor_kwargs())
        self._inner.reset(plan, images, seed=seed)

    def act(self, observation: dict[str, np.ndarray]) -> int:
        if self._inner is None:
            raise RuntimeError("call reset() before act()")
        return self._inner.act(observation)

    @property
    def trace(self) -> list[dict[str, Any]]:
        """Per-step records of the last episode: estimated pose, covariance diagonal, PnP
        inliers (None when relocalization failed), replans and reasons."""
        return [] if self._inner is None else self._inner.trace

    @property
    def diagnostics(self) -> dict[str, Any]:
        """Counters of the last episode plus the map's stage diagnostics."""
        e = self._inner
        out: dict[str, Any] = {}
        if e is not None:
            out.update(fixes=e.fixes, fix_failures=e.fix_failures, replans=e.replans,
                       replan_failures=e.replan_failures, resyncs=e.resyncs, rejoins=e.rejoins,
                       gated=e.gated, relocalizations=e.relocalizations, lost=e.lost,
                       motion_still=e.motion_still, motion_moved=e.motion_moved)
        if self.world_map is not None:
            info = self.world_map.info
            sfm = info.get("sfm") or {}
            per_view = (float(sfm["keypoints"]) / int(sfm["images"])
                        if sfm.get("keypoints") is not None and sfm.get("images") else None)
            out.update(map_ok=self.world_map.ok, map_reason=self.world_map.reason,
                       points=info.get("points"), coverage=info.get("coverage"),
                       keypoints_per_view=per_view)
        return out


def localization_errors(trace: list[dict[str, Any]], true_poses: np.ndarray) -> dict[str, np.ndarray]:
    """Per-step localization error of an executor ``trace`` against the true poses the
    environment reported at the same steps (``info["pose"]`` before each ``act``):
    ``position_m`` (T,) and ``yaw_rad`` (T,) (wrapped to [0, pi])."""
    true = np.asarray(true_poses, np.float64).reshape(-1, 3)
    if len(true) != len(trace):
        raise ValueError(f"{len(true)} true poses for a trace of {len(trace)} steps")
    est = np.array([t["pose"] for t in trace], np.float64).reshape(-1, 3)
    dyaw = np.abs((est[:, 2] - true[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    return {"position_m": np.hypot(*(est[:, :2] - true[:, :2]).T), "yaw_rad": dyaw}
