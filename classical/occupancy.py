"""2D occupancy from 3D points: obstacle counting, free-space carving, planning grids, AP.

Frames and grids as in :mod:`classical.types`: world metres, floor z = 0, cell
``(row, col)`` covers ``x in [x0 + col * cell, ...)``, rows along +y. Grid origins
are multiples of ``cell_m`` from the world origin, so with ``cell_m = 0.05`` our
cells coincide with the simulator's traversability cells (:mod:`sim.lattice`):
our ``(row, col)`` is the simulator's ``(row + r0, col + c0)`` with
``(c0, r0) = round(origin / cell_m)`` (see :func:`cell_offset`, :func:`world_grid_to`).

* **Obstacles**: points whose height is inside ``obstacle_z_m`` (the CMP slab the
  simulator uses) vote for their cell; a cell with ``>= min_points`` votes is OCCUPIED.
* **Free space**: every observation is a 3D ray from its camera centre to the point.
  The part of the ray inside the obstacle slab is projected to 2D and carved free,
  stopping one cell short of the point when the ray ends inside the slab (a ray
  that leaves the slab, e.g. towards the ceiling, says nothing about the cells
  below where it leaves). Occupied wins over free.
* ``free_prob = (1 + n_free) / (2 + n_free + n_occ)``, counts in *views* (a camera
  that carves a cell counts once; a camera that sees obstacle points in a cell counts
  once), i.e. a Beta(1, 1) prior: unknown cells are 0.5.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from classical.types import FREE, OCCUPIED, UNKNOWN, OccupancyGrid
from sim.config import check_choice, check_pair, check_range

MODES = ("optimistic", "pessimistic")


@dataclass(frozen=True)
class OccupancyConfig:
    """How points become a 2D occupancy grid."""

    cell_m: float = 0.05
    """Cell size (metres); keep it equal to the simulator's ``LatticeConfig.cell_m``."""
    obstacle_z_m: tuple[float, float] = (0.10, 1.50)
    """Points between these heights above the floor are obstacles (metres)."""
    min_points: int = 2
    """A cell is OCCUPIED when at least this many obstacle points fall in it."""
    robot_radius_m: float = 0.15
    """Obstacles (and, pessimistically, unknown cells) are dilated by this radius."""
    margin_m: float = 0.5
    """The grid is the bounding box of points and cameras plus this margin."""
    carve: bool = True
    """Carve free space along the camera-to-point rays (else no cell is FREE)."""
    max_ray_m: float = 12.0
    """Rays longer than this (2D, metres) are not carved (obstacle votes still count)."""
    footprint_free_m: float = 0.25
    """Cells within this radius of each camera centre are FREE (the robot stood there when
    it took the image) unless points mark them OCCUPIED; 0 disables."""

    def __post_init__(self) -> None:
        check_range("OccupancyConfig", "cell_m", self.cell_m, 0.005, 1.0)
        check_pair("OccupancyConfig", "obstacle_z_m", self.obstacle_z_m, -1.0, 10.0)
        check_range("OccupancyConfig", "min_points", self.min_points, 1, 1_000_000, integer=True)
        check_range("OccupancyConfig", "robot_radius_m", self.robot_radius_m, 0.0, 2.0)
        check_range("OccupancyConfig", "margin_m", self.margin_m, 0.0, 100.0)
        check_range("OccupancyConfig", "max_ray_m", self.max_ray_m, 0.01, 1000.0)
        check_range("OccupancyConfig", "footprint_free_m", self.footprint_free_m, 0.0, 5.0)
        if not isinstance(self.carve, bool):
            raise ValueError(f"OccupancyConfig.carve = {self.carve!r} must be a bool")


# ----------------------------------------------------------------------------- helpers


def disk(radius_cells: float) -> np.ndarray:
    """(2r+1, 2r+1) uint8 disk, the same footprint the simulator dilates with."""
    r = int(np.floor(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx**2 + yy**2 <= radius_cells**2 + 1e-9).astype(np.uint8)


def cell_offset(grid: OccupancyGrid) -> tuple[int, int]:
    """``(r0, c0)``: the world-origin-aligned index of the grid's cell (0, 0)."""
    return (int(round(grid.origin[1] / grid.cell_m)), int(round(grid.origin[0] / grid.cell_m)))


def world_grid_to(grid: OccupancyGrid, arr: np.ndarray, fill=False) -> np.ndarray:
    """Crop/pad a world-origin grid ``arr`` (H', W') with the same cell size (e.g. the
    simulator's ``lattice.traversable``) onto ``grid``'s cells; ``fill`` outside it."""
    arr = np.asarray(arr)
    h, w = grid.state.shape
    r0, c0 = cell_offset(grid)
    out = np.full((h, w), fill, dtype=arr.dtype)
    rs, cs = max(r0, 0), max(c0, 0)
    re, ce = min(r0 + h, arr.shape[0]), min(c0 + w, arr.shape[1])
    if re > rs and ce > cs:
        out[rs - r0 : re - r0, cs - c0 : ce - c0] = arr[rs:re, cs:ce]
    return out


def _aligned_extent(xmin, ymin, xmax, ymax, cell):
    c0 = int(np.floor(xmin / cell + 1e-9))
    r0 = int(np.floor(ymin / cell + 1e-9))
    c1 = int(np.ceil(xmax / cell - 1e-9))
    r1 = int(np.ceil(ymax / cell - 1e-9))
    return r0, c0, max(r1 - r0, 1), max(c1 - c0, 1)


def _check_points(name: str, pts, ncols: int = 3) -> np.ndarray:
    a = np.asarray(pts, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != ncols:
        raise ValueError(f"{name} must be (N, {ncols}), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _integrate(
    cams: np.ndarray,
    obstacle_pts: np.ndarray,
    rays: list[np.ndarray],
    cfg: OccupancyConfig,
    extent,
    diagnostics: dict,
    fans: list[np.ndarray] | None = None,
) -> OccupancyGrid:
    """Core: ``cams`` (N, 3), all distinct points once (obstacle votes), ``rays[i]`` the
    (Pi, 3) points image i observes (carving and per-view occupied counts). ``fans[i]``
    (dense depth only): (W, 2) world endpoints of the free extent of each image column,
    carved as one fan polygon per view instead of sampling the rays."""
    import cv2

    t0 = time.perf_counter()
    cell = cfg.cell_m
    if extent is None:
        allp = np.concatenate([obstacle_pts[:, :2], cams[:, :2]], axis=0)
        lo, hi = allp.min(0) - cfg.margin_m, allp.max(0) + cfg.margin_m
        extent = (lo[0], lo[1], hi[0], hi[1])
    else:
        extent = tuple(float(v) for v in extent)
        if len(extent) != 4 or not (extent[2] > extent[0] and extent[3] > extent[1]):
            raise ValueError(f"extent = {extent!r} must be (xmin, ymin, xmax, ymax) with max > min")
    r0, c0, h, w = _aligned_extent(*extent, cell)
    if h * w > 50_000_000:
        raise ValueError(f"extent = {extent!r} gives a {h}x{w} grid, too large")
    origin = (c0 * cell, r0 * cell)
    zlo, zhi = cfg.obstacle_z_m

    def flat_cells(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        col = np.floor(xy[:, 0] / cell).astype(np.int64) - c0
        row = np.floor(xy[:, 1] / cell).astype(np.int64) - r0
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        return row * w + col, inside

    # obstacle votes (each point once)
    in_slab = (obstacle_pts[:, 2] >= zlo) & (obstacle_pts[:, 2] <= zhi)
    idx, inside = flat_cells(obstacle_pts[in_slab, :2])
    n_pts = np.bincount(idx[inside], minlength=h * w)
    occupied = n_pts >= cfg.min_points

    n_free = np.zeros(h * w, np.int32)
    n_occ = np.zeros(h * w, np.int32)
    mark = np.zeros(h * w, bool)
    n_rays = n_samples = 0
    half = 0.5 * cell  # dedupe resolution
    step = 0.75 * cell  # carving sample spacing
    fan_img = np.zeros((h, w), np.uint8) if fans is not None else None
    for i, (cam, pts) in enumerate(zip(cams, rays, strict=True)):
        if len(pts) == 0:
            continue
        # per-view occupied count
        sl = (pts[:, 2] >= zlo) & (pts[:, 2] <= zhi)
        oi, ok = flat_cells(pts[sl, :2])
        mark[:] = False
        mark[oi[ok]] = True
        n_occ += mark
        if not cfg.carve:
            continue
        if fans is not None:
            poly = np.concatenate([cam[None, :2], fans[i]], axis=0)
            pix = np.round((poly / cell - np.array([c0, r0]) - 0.5) * 16).astype(np.int32)
            fan_img[:] = 0
            cv2.fillPoly(fan_img, [pix], 1, lineType=cv2.LINE_8, shift=4)
            n_free += fan_img.reshape(-1)
            n_rays += len(fans[i])
            continue
        # the part of the 3D ray inside the slab: t in [ta, tb] of cam + t (p - cam)
        dz = pts[:, 2] - cam[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = np.where(dz != 0, (zlo - cam[2]) / dz, np.where(zlo <= cam[2], -np.inf, np.inf))
            t_hi = np.where(dz != 0, (zhi - cam[2]) / dz, np.where(cam[2] <= zhi, np.inf, -np.inf))
        ta = np.clip(np.minimum(t_lo, t_hi), 0.0, 1.0)
        tb = np.clip(np.maximum(t_lo, t_hi), 0.0, 1.0)
        d2 = pts[:, :2] - cam[None, :2]
        L = np.hypot(d2[:, 0], d2[:, 1])
        # ends inside the slab (tb == 1): stop one cell short of the point
        stop = np.where(tb >= 1.0, np.maximum(L - cell, 0.0), tb * L)
        start = ta * L
        keep = (stop > start) & (L > 1e-9) & (L <= cfg.max_ray_m)
        if not keep.any():
            continue
        u = d2[keep] / L[keep, None]
        start, stop = start[keep], stop[keep]
        # dedupe rays that end in the same cell with the same start (dense depth)
        end_xy = cam[None, :2] + u * stop[:, None]
        key = np.stack([np.floor(end_xy[:, 0] / half), np.floor(end_xy[:, 1] / half),
                        np.round(start / half)], axis=1)
        _, first = np.unique(key, axis=0, return_index=True)
        u, start, stop = u[first], start[first], stop[first]
        n = np.floor((stop - start) / step).astype(np.int64) + 1
        tot = int(n.sum())
        ray_of = np.repeat(np.arange(len(n)), n)
        k = np.arange(tot) - np.repeat(np.cumsum(n) - n, n)
        dist = np.minimum(start[ray_of] + k * step, stop[ray_of])
        xy = cam[None, :2] + u[ray_of] * dist[:, None]
        fi, ok = flat_cells(xy)
        mark[:] = False
        mark[fi[ok]] = True
        n_free += mark
        n_rays += len(n)
        n_samples += tot

    if cfg.footprint_free_m > 0 and len(cams):
        # the robot's footprint at every registered pose is known free space
        rr = int(np.ceil(cfg.footprint_free_m / cell))
        dy, dx = np.mgrid[-rr : rr + 1, -rr : rr + 1]
        cc = np.floor(cams[:, :2] / cell).astype(np.int64) - np.array([c0, r0])
        ccol = cc[:, 0, None] + dx.reshape(1, -1)
        crow = cc[:, 1, None] + dy.reshape(1, -1)
        cx = (ccol + c0 + 0.5) * cell - cams[:, 0, None]
        cy = (crow + r0 + 0.5) * cell - cams[:, 1, None]
        ok = (np.hypot(cx, cy) <= cfg.footprint_free_m) & (ccol >= 0) & (ccol < w) & (crow >= 0) & (crow < h)
        fp = np.unique((crow * w + ccol)[ok])
        n_free[fp] += 1
    state = np.full(h * w, UNKNOWN, np.int8)
    state[n_free > 0] = FREE
    state[occupied] = OCCUPIED
    free_prob = ((1.0 + n_free) / (2.0 + n_free + n_occ)).astype(np.float32)
    diagnostics.update(
        n_cells_free=int((state == FREE).sum()),
        n_cells_occupied=int((state == OCCUPIED).sum()),
        n_cells_unknown=int((state == UNKNOWN).sum()),
        n_rays_carved=int(n_rays),
        n_ray_samples=int(n_samples),
        n_obstacle_points=int(in_slab.sum()),
        integrate_ms=1000.0 * (time.perf_counter() - t0),
    )
    return OccupancyGrid(state.reshape(h, w), free_prob.reshape(h, w), origin, cell,
                         cfg.robot_radius_m, diagnostics)


# ----------------------------------------------------------------------------- builders


def occupancy_from_points(
    points,
    camera_centers,
    image_points,
    cfg: OccupancyConfig | None = None,
    extent=None,
) -> OccupancyGrid:
    """Occupancy from triangulated ``points`` (P, 3) world, ``camera_centers`` (N, 3) and
    ``image_points[i]`` the indices of the points image ``i`` observes.

    ``extent`` (xmin, ymin, xmax, ymax) metres fixes the grid (aligned outwards to
    ``cell_m``); default: bounding box of points and cameras plus ``margin_m``.
    Raises ValueError on empty or malformed input.
    """
    cfg = cfg or OccupancyConfig()
    pts = _check_points("points", points)
    if len(pts) == 0:
        raise ValueError(f"points is empty (shape {pts.shape}): nothing to build occupancy from")
    cams = _check_points("camera_centers", camera_centers)
    if len(image_points) != len(cams):
        raise ValueError(f"image_points has {len(image_points)} entries but camera_centers has "
                         f"{len(cams)} rows")
    rays = []
    for i, ip in enumerate(image_points):
        ip = np.asarray(ip, dtype=np.int64).reshape(-1)
        if ip.size and (ip.min() < 0 or ip.max() >= len(pts)):
            raise ValueError(f"image_points[{i}] indexes outside points (0..{len(pts) - 1})")
        rays.append(pts[ip])
    diag = {"source": "points", "n_points": len(pts), "n_images": len(cams)}
    return _integrate(cams, pts, rays, cfg, extent, diag)


def depth_points(images, resolution: int = 224, stride: int = 1, *, cfg: OccupancyConfig | None = None,
                 fans: bool = False) -> tuple[np.ndarray, list, list | None]:
    """Back-project ``images.depth[resolution]`` (z-depth) to world points.
    Returns camera centres (N, 3), per image an (Pi, 3) array (misses dropped) and, when
    ``fans``, per image the (W', 2) world end of each column's free extent: the farthest
    slab-clipped ray end of the column (one cell short of a point inside the slab)."""
    cfg = cfg or OccupancyConfig()
    from sim.render import CameraConfig, intrinsics, world_from_cam

    if resolution not in images.depth:
        raise ValueError(f"resolution = {resolution!r} has no depth in images "
                         f"(have {sorted(images.depth)})")
    if not isinstance(stride, int) or stride < 1:
        raise ValueError(f"stride = {stride!r} must be a positive integer")
    cam_cfg = CameraConfig(**{k: v for k, v in dict(images.camera).items()
                              if k in ("hfov_deg", "height_m", "tilt_deg")})
    depth = np.asarray(images.depth[resolution])
    K = intrinsics(resolution, cam_cfg.hfov_deg)
    vv, uu = np.mgrid[0:resolution:stride, 0:resolution:stride]
    rays = np.stack([(uu + 0.5 - K[0, 2]) / K[0, 0], (vv + 0.5 - K[1, 2]) / K[1, 1],
                     np.ones(uu.shape)], axis=-1).reshape(-1, 3)
    wc = getattr(images, "world_from_cam", None)  # the full poses of realistic sensing, when given
    if wc is None:
        wc = world_from_cam(np.asarray(images.poses, np.float64).reshape(-1, 3), cam_cfg)
    wc = np.asarray(wc, np.float64).reshape(-1, 4, 4)
    per, fan_list = [], ([] if fans else None)
    zlo, zhi = cfg.obstacle_z_m
    for i in range(len(images)):
        z = depth[i, ::stride, ::stride].reshape(-1).astype(np.float64)
        ok = np.isfinite(z) & (z > 0)
        pc = rays[ok] * z[ok, None]
        pw = pc @ wc[i, :3, :3].T + wc[i, :3, 3]
        per.append(pw)
        if fans:
            cam = wc[i, :3, 3]
            d = np.full((uu.size, 3), np.nan)
            d[ok] = pw - cam
            L = np.hypot(d[:, 0], d[:, 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                tz = np.where(d[:, 2] > 0, (zhi - cam[2]) / d[:, 2],
                              np.where(d[:, 2] < 0, (zlo - cam[2]) / d[:, 2], np.inf))
                stop = np.where(tz >= 1.0, L - cfg.cell_m, tz * L)
                stop = np.where(ok & (L <= cfg.max_ray_m), np.clip(stop, 0.0, None), 0.0)
                u2 = d[:, :2] / L[:, None]
            stop = stop.reshape(uu.shape)
            best = np.argmax(stop, axis=0)  # per column
            cols = np.arange(uu.shape[1])
            s_best = stop[best, cols]
            u_best = u2.reshape(uu.shape + (2,))[best, cols]
            # columns without a hit: the camera's own azimuth for that column, zero length
            u_best = np.where(np.isfinite(u_best), u_best, 0.0)
            fan_list.append(cam[None, :2] + u_best * s_best[:, None])
    return wc[:, :3, 3].copy(), per, fan_list


def occupancy_from_depth(
    images,
    cfg: OccupancyConfig | None = None,
    resolution: int = 224,
    *,
    stride: int = 2,
    extent=None,
    fan: bool = True,
) -> OccupancyGrid:
    """The RGB-D upper bound: back-project the rendered depth of the registered images
    (``images.depth[resolution]``; every ``stride``-th pixel) and integrate as points.
    ``fan``: carve each view as the fan of its per-column free extents (dense, no gaps
    between far rays) instead of sampling individual rays."""
    cfg = cfg or OccupancyConfig()
    t0 = time.perf_counter()
    cams, per, fans = depth_points(images, resolution, stride, cfg=cfg, fans=fan)
    pts = np.concatenate(per, axis=0) if per else np.zeros((0, 3))
    if len(pts) == 0:
        raise ValueError(f"images (N = {len(images)}) give no finite depth: points is empty")
    diag = {"source": "depth", "n_points": len(pts), "n_images": len(cams),
            "resolution": int(resolution), "stride": int(stride), "fan": bool(fan),
            "backproject_ms": 1000.0 * (time.perf_counter() - t0)}
    return _integrate(cams, pts, per, cfg, extent, diag, fans=fans)


def occupancy_from_world_grid(
    free: np.ndarray,
    cell_m: float = 0.05,
    robot_radius_m: float = 0.0,
    occupied: np.ndarray | None = None,
) -> OccupancyGrid:
    """An OccupancyGrid over a world-origin grid (e.g. the simulator's ``traversable``):
    FREE where ``free``, OCCUPIED where ``occupied`` (default: everywhere else), else
    UNKNOWN. With ``robot_radius_m = 0`` and a dilated ``free`` this is exact ground truth."""
    free = np.asarray(free, bool)
    occ = ~free if occupied is None else np.asarray(occupied, bool)
    state = np.full(free.shape, UNKNOWN, np.int8)
    state[free] = FREE
    state[occ & ~free] = OCCUPIED
    prob = np.where(state == FREE, 1.0, np.where(state == OCCUPIED, 0.0, 0.5)).astype(np.float32)
    return OccupancyGrid(state, prob, (0.0, 0.0), float(cell_m), float(robot_radius_m),
                         {"source": "world_grid"})


# ----------------------------------------------------------------------------- planning grid


def planning_grid(grid: OccupancyGrid, mode: str = "pessimistic") -> np.ndarray:
    """(H, W) bool blocked cells for planning: OCCUPIED, plus UNKNOWN when ``mode`` is
    "pessimistic" ("optimistic": unknown is free), dilated by ``grid.robot_radius_m``
    with a disk. Outside the grid counts as unknown (so pessimistic dilation blocks a
    robot-radius band along the border)."""
    import cv2

    check_choice("planning_grid", "mode", mode, MODES)
    st = np.asarray(grid.state)
    blocked = st == OCCUPIED
    if mode == "pessimistic":
        blocked |= st == UNKNOWN
    r = grid.robot_radius_m / grid.cell_m + 1e-6
    if r < 1.0:
        return blocked.copy()
    k = disk(r)
    pad = k.shape[0] // 2
    border = 1 if mode == "pessimistic" else 0
    padded = np.pad(blocked.astype(np.uint8), pad, constant_values=border)
    out = cv2.dilate(padded, k)[pad:-pad, pad:-pad]
    return out.astype(bool)


# ----------------------------------------------------------------------------- evaluation


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """:func:`sim.metrics.average_precision` (ties grouped, as sklearn's), refusing
    labels without a positive."""
    from sim.metrics import average_precision as ap

    if not np.asarray(labels, bool).any():
        raise ValueError("labels has no positive: average precision is undefined")
    return ap(scores, labels)


def free_space_ap(grid: OccupancyGrid, gt_free: np.ndarray, mask: np.ndarray | None = None) -> float:
    """AP of ``grid.free_prob`` against ``gt_free`` (H, W) bool over the same cells
    (optionally only where ``mask``). See :func:`world_grid_to` to crop ground truth."""
    gt = np.asarray(gt_free)
    if gt.shape != grid.free_prob.shape:
        raise ValueError(f"gt_free shape {gt.shape} differs from the grid {grid.free_prob.shape}")
    if mask is None:
        return average_precision(grid.free_prob, gt.astype(bool))
    m = np.asarray(mask, bool)
    return average_precision(grid.free_prob[m], gt.astype(bool)[m])


__all__ = [
    "MODES", "OccupancyConfig", "average_precision", "cell_offset", "depth_points", "disk",
    "free_space_ap", "occupancy_from_depth", "occupancy_from_points",
    "occupancy_from_world_grid", "planning_grid", "world_grid_to",
]
