"""Data the classical stages exchange. Every stage reports ``ok``, a ``reason`` and
diagnostics instead of raising on a hard scene: failures are data.

Frames as in :mod:`sim.scene`: world metres, x east, y north, z up, floor z = 0.
Grids: cell ``(row, col)`` covers ``x in [x0 + col * cell, x0 + (col + 1) * cell)``,
``y in [y0 + row * cell, ...)``; rows run along +y.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

UNKNOWN, FREE, OCCUPIED = -1, 0, 1


@dataclass(frozen=True)
class SparseMap:
    """Triangulated points with the descriptors that observed them (for PnP).

    ``points`` (P, 3) float64 world; ``desc`` (M, 128) float32 SIFT descriptors of
    the observations of those points and ``desc_point`` (M,) int64 the point each
    describes; ``point_error`` (P,) reprojection error in pixels; ``camera_centers``
    (N, 3) world positions of the registered images; ``image_points`` per image the
    indices of the points it observes (for free-space carving).
    """

    points: np.ndarray
    desc: np.ndarray
    desc_point: np.ndarray
    point_error: np.ndarray
    camera_centers: np.ndarray
    image_points: tuple[np.ndarray, ...]
    ok: bool = True
    reason: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def empty(cls, n_images: int, reason: str, **diagnostics: Any) -> SparseMap:
        z = np.zeros((0, 3))
        return cls(z, np.zeros((0, 128), np.float32), np.zeros(0, np.int64), np.zeros(0), z,
                   tuple(np.zeros(0, np.int64) for _ in range(n_images)), ok=False, reason=reason,
                   diagnostics=dict(diagnostics))


@dataclass(frozen=True)
class OccupancyGrid:
    """A 2D grid with ``state`` (H, W) int8 in {UNKNOWN, FREE, OCCUPIED} before dilation,
    ``free_prob`` (H, W) float32 free-space probability, ``origin`` (x0, y0) metres of
    cell (0, 0)'s corner and ``cell_m``. ``blocked(mode)`` gives the planning grid."""

    state: np.ndarray
    free_prob: np.ndarray
    origin: tuple[float, float]
    cell_m: float
    robot_radius_m: float
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        h, w = self.state.shape
        x0, y0 = self.origin
        return (x0, y0, x0 + w * self.cell_m, y0 + h * self.cell_m)

    def world_to_cell(self, xy: np.ndarray) -> np.ndarray:
        """(..., 2) metres -> (..., 2) int (row, col); may fall outside the grid."""
        xy = np.asarray(xy, np.float64)
        col = np.floor((xy[..., 0] - self.origin[0]) / self.cell_m).astype(np.int64)
        row = np.floor((xy[..., 1] - self.origin[1]) / self.cell_m).astype(np.int64)
        return np.stack([row, col], axis=-1)


def _pack(arrays: dict[str, np.ndarray], meta: dict[str, Any], *, compress: bool = True) -> bytes:
    """``.npz`` bytes of ``arrays`` and ``meta`` (JSON); ``compress=False`` for a container of
    parts that are compressed already (deflating them again doubles the time and saves nothing)."""
    import io
    import json

    buf = io.BytesIO()
    save = np.savez_compressed if compress else np.savez
    save(buf, __meta__=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
    return buf.getvalue()


def _unpack(data: bytes) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    import io
    import json

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files if k != "__meta__"}
            meta = json.loads(z["__meta__"].tobytes().decode())
    except Exception as e:
        raise ValueError(f"malformed classical map payload: {e}") from e
    return arrays, meta


def sparse_map_to_bytes(m: SparseMap) -> bytes:
    """Serialize a :class:`SparseMap` (for the per-reference-set map cache)."""
    from sim.config import json_safe

    lens = np.array([len(p) for p in m.image_points], np.int64)
    flat = np.concatenate(m.image_points) if len(m.image_points) else np.zeros(0, np.int64)
    arrays = {"points": m.points, "desc": m.desc, "desc_point": m.desc_point,
              "point_error": m.point_error, "camera_centers": m.camera_centers,
              "image_points_len": lens, "image_points_flat": flat.astype(np.int64)}
    return _pack(arrays, {"ok": m.ok, "reason": m.reason, "diagnostics": json_safe(m.diagnostics)})


def sparse_map_from_bytes(data: bytes) -> SparseMap:
    a, meta = _unpack(data)
    splits = np.cumsum(a["image_points_len"])[:-1]
    parts = tuple(np.split(a["image_points_flat"], splits)) if len(a["image_points_len"]) else ()
    return SparseMap(a["points"], a["desc"], a["desc_point"], a["point_error"], a["camera_centers"],
                     parts, ok=bool(meta["ok"]), reason=meta["reason"], diagnostics=meta["diagnostics"])


def occupancy_to_bytes(g: OccupancyGrid) -> bytes:
    from sim.config import json_safe

    return _pack({"state": g.state, "free_prob": g.free_prob},
                 {"origin": list(g.origin), "cell_m": g.cell_m, "robot_radius_m": g.robot_radius_m,
                  "diagnostics": json_safe(g.diagnostics)})


def occupancy_from_bytes(data: bytes) -> OccupancyGrid:
    a, meta = _unpack(data)
    return OccupancyGrid(a["state"], a["free_prob"], tuple(meta["origin"]), float(meta["cell_m"]),
                         float(meta["robot_radius_m"]), meta["diagnostics"])
