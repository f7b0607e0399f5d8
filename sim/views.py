"""Pictures of a whole :class:`~sim.scene.Building` for docs and figures: views from above.

* **Top-down images** (:func:`topdown_semantic`, :func:`topdown_rgb`): cell
  ``[j, i]`` is the column of space above ``x = (i + 0.5) * cell_m``,
  ``y = (j + 0.5) * cell_m``; **row index increases with y** (north), so show
  them with ``imshow(..., origin="lower")``.
* **Oblique overview** (:func:`overview_image`): a perspective view from above
  and outside the building, ceiling removed, optionally cut away at a height.

All of them cast rays through a :class:`~sim.renderer.Renderer` of the building
without its ceiling (frames and units as in :mod:`sim.camera`).
"""

from __future__ import annotations

import math

import numpy as np

from .config import check_range
from .renderer import Renderer, _without_classes
from .scene import CLASS_ID, Building


def _topdown_grid(building: Building, cell_m: float) -> tuple[np.ndarray, int, int]:
    check_range("topdown", "cell_m", cell_m, 1e-3, 10.0)
    nw = max(1, int(math.ceil(building.width / cell_m - 1e-9)))
    nh = max(1, int(math.ceil(building.depth / cell_m - 1e-9)))
    keep = building.tri_class != CLASS_ID["ceiling"]
    used = np.unique(building.triangles[keep])
    ztop = float(building.vertices[used, 2].max()) if used.size else building.wall_height
    x = (np.arange(nw) + 0.5) * cell_m
    y = (np.arange(nh) + 0.5) * cell_m
    xx, yy = np.meshgrid(x, y)  # row index j <-> y
    rays = np.zeros((nh, nw, 6), np.float32)
    rays[..., 0], rays[..., 1], rays[..., 2] = xx, yy, ztop + 0.05
    rays[..., 5] = -1.0
    return rays, nh, nw


def topdown_semantic(building: Building, cell_m: float = 0.05) -> np.ndarray:
    """(H, W) uint8 class map: the first non-ceiling surface seen looking straight down
    at each cell centre (wall tops, furniture tops, floor; 0 where nothing is hit).

    Rays start just above the highest non-ceiling vertex with the ceiling removed,
    i.e. the view from under a transparent ceiling. Row ``j`` is ``y = (j + 0.5) *
    cell_m`` (row index increases with y: plot with ``origin="lower"``).
    """
    rays, _, _ = _topdown_grid(building, cell_m)
    r = Renderer(_without_classes(building, ("ceiling",)))
    _, _, sem = r.shade_rays(rays, rgb=False, depth=False, semantic=True)
    return sem


def topdown_rgb(building: Building, cell_m: float = 0.05, *, shadows: bool = True) -> np.ndarray:
    """(H, W, 3) uint8 shaded, textured orthographic view from above without the ceiling
    (same grid and row convention as :func:`topdown_semantic`); ``shadows`` adds cast
    shadows of the fixed light."""
    rays, _, _ = _topdown_grid(building, cell_m)
    r = Renderer(_without_classes(building, ("ceiling",)), bilinear=True)
    rgb, _, _ = r.shade_rays(rays, rgb=True, depth=False, shadows=shadows, pixel_m=cell_m)
    return rgb


def look_at_rays(eye, target, width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(H, W, 6) float32 pinhole rays of a camera at ``eye`` looking at ``target`` with
    world +z up in the image (z-depth directions as in :meth:`Renderer.rays`)."""
    eye = np.asarray(eye, np.float64)
    fwd = np.asarray(target, np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    c = (np.arange(width) + 0.5 - width / 2.0) / f
    r = (np.arange(height) + 0.5 - height / 2.0) / f
    cc, rr = np.meshgrid(c, r)
    d = cc[..., None] * right + rr[..., None] * down + fwd
    rays = np.empty((height, width, 6), np.float32)
    rays[..., :3] = eye
    rays[..., 3:] = d
    return rays


def overview_image(
    building: Building,
    size: int | tuple[int, int] = (960, 640),
    *,
    elevation_deg: float = 55.0,
    azimuth_deg: float = -60.0,
    hfov_deg: float = 40.0,
    supersample: int = 2,
    shadows: bool = True,
    cut_m: float | None = None,
) -> np.ndarray:
    """(H, W, 3) uint8 oblique perspective view of the whole building from above, ceiling
    removed, with cast shadows (a picture for docs). ``size``: W or (W, H);
    ``cut_m``: a dollhouse cutaway, everything above this height is removed and cut
    solids show :data:`~sim.renderer.CAP_COLOUR` (None: 0.6 x wall height; ``math.inf``: no cut);
    the camera looks at the building centre from the direction ``azimuth_deg`` (CCW from
    +x; the default -60 puts it south-south-east of the building) and ``elevation_deg``
    above the horizon, far enough back that the bounding box fits in view."""
    w, h = (int(size), int(size)) if np.isscalar(size) else (int(size[0]), int(size[1]))
    check_range("overview_image", "elevation_deg", elevation_deg, 5.0, 90.0)
    check_range("overview_image", "supersample", supersample, 1, 4, integer=True)
    sub = _without_classes(building, ("ceiling",))
    lo = sub.vertices[np.unique(sub.triangles)].min(axis=0).astype(np.float64)
    hi = sub.vertices[np.unique(sub.triangles)].max(axis=0).astype(np.float64)
    zmax = 0.6 * building.wall_height if cut_m is None else float(cut_m)
    if not math.isinf(zmax):
        hi[2] = min(hi[2], zmax)
    centre = (lo + hi) / 2.0
    el, az = math.radians(elevation_deg), math.radians(azimuth_deg)
    back = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    if elevation_deg >= 89.9:
        back = np.array([0.0, -1e-6, 1.0])  # straight down: north up, east right
    fwd = -back / np.linalg.norm(back)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - centre
    tx = math.tan(math.radians(hfov_deg) / 2.0)
    ty = tx * h / w

    def fits(dist: float) -> bool:  # all bbox corners inside 94 % of the frame
        zc = corners @ fwd + dist
        if (zc <= 0).any():
            return False
        return bool((np.abs(corners @ right) / zc <= 0.94 * tx).all()
                    and (np.abs(corners @ down) / zc <= 0.94 * ty).all())

    lo_d, hi_d = 0.0, 1.0 + 10.0 * float(np.linalg.norm(hi - lo)) / min(tx, ty)
    for _ in range(40):
        mid = 0.5 * (lo_d + hi_d)
        lo_d, hi_d = (lo_d, mid) if fits(mid) else (mid, hi_d)
    eye = centre + hi_d * back
    k = int(supersample)
    rays = look_at_rays(eye, centre, w * k, h * k, hfov_deg)
    r = Renderer(sub, bilinear=True)
    fpx = (w * k / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    rgb, _, sem = r.shade_rays(rays, rgb=True, depth=False, semantic=True, shadows=shadows,
                               pixel_angle=1.0 / fpx,
                               zmax=None if math.isinf(zmax) else zmax)
    rgb[sem == 0] = (245, 245, 245)  # light background instead of black
    if k > 1:
        s = rgb.reshape(h, k, w, k, 3).sum(axis=(1, 3), dtype=np.uint32)
        rgb = ((s + (k * k) // 2) // (k * k)).astype(np.uint8)
    return rgb
