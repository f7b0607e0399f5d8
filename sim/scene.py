"""The building data type every part of the suite exchanges.

Frames and units (all metres, radians):

* **world**: x east, y north, z up; the floor is the plane z = 0 and the
  building occupies ``[0, width] x [0, depth]``.
* A planar pose ``(x, y, yaw)``: position on the floor and heading, yaw
  measured counter-clockwise from +x. Lattice orientation ``theta`` in
  {0, 1, 2, 3} is ``yaw = theta * pi / 2``.

A :class:`Building` is a triangle mesh with, per triangle, a semantic class
and a texture: ``tri_tile[t]`` indexes ``tiles`` (one square RGB texture per
surface panel) and ``tri_uv[t]`` holds the (u, v) in [0, 1] of its three
corners within that tile (u along tile columns, v along tile rows). A mesh a user
brings (:mod:`sim.scans`) may instead carry ``vertex_rgb``, colours at the vertices that the
renderer interpolates (its tiles are then unused).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Semantic class names; the index is the value stored in ``tri_class`` and in
#: rendered semantic images. 0 is "void" (a ray that hit nothing).
SEMANTIC_CLASSES: tuple[str, ...] = (
    "void",
    "wall",
    "floor",
    "ceiling",
    "door_frame",
    "desk",
    "chair",
    "table",
    "shelf",
    "cabinet",
    "sofa",
    "plant",
)
CLASS_ID: dict[str, int] = {name: i for i, name in enumerate(SEMANTIC_CLASSES)}
#: Classes that are furniture (clutter).
FURNITURE_CLASSES: tuple[str, ...] = SEMANTIC_CLASSES[5:]


@dataclass(frozen=True)
class Room:
    """An axis-aligned room of the floor plan (metres, world frame)."""

    kind: str  #: one of office, conference, open_area, storage, lobby, corridor
    xmin: float
    ymin: float
    xmax: float
    ymax: float

    @property
    def area(self) -> float:
        return (self.xmax - self.xmin) * (self.ymax - self.ymin)


@dataclass(frozen=True)
class Door:
    """A doorway: an opening of ``width`` metres centred at (x, y) in a wall.

    ``axis`` is the direction the wall runs: ``"x"`` (wall parallel to x) or ``"y"``.
    ``rooms`` are the indices (into ``Building.rooms``) of the two spaces it joins.
    """

    x: float
    y: float
    width: float
    axis: str
    rooms: tuple[int, int]


@dataclass(frozen=True, eq=False)
class Building:
    """A generated office building: mesh, per-triangle semantics and textures, plan metadata."""

    building_id: str
    seed: int
    config: dict[str, Any]  #: the resolved generator config as plain data
    generator_version: str
    vertices: np.ndarray  #: (V, 3) float32 world metres
    triangles: np.ndarray  #: (T, 3) int32 vertex indices, counter-clockwise seen from outside
    tri_class: np.ndarray  #: (T,) uint8 index into SEMANTIC_CLASSES
    tri_tile: np.ndarray  #: (T,) int32 index into ``tiles``
    tri_uv: np.ndarray  #: (T, 3, 2) float32 (u, v) in [0, 1] of each corner
    tiles: np.ndarray  #: (N, S, S, 3) uint8 texture tiles
    wall_height: float
    width: float  #: extent along x (metres)
    depth: float  #: extent along y (metres)
    rooms: tuple[Room, ...] = field(default_factory=tuple)
    doors: tuple[Door, ...] = field(default_factory=tuple)
    vertex_rgb: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    """(V, 3) uint8 colours at the vertices (interpolated across each triangle), or (0, 3):
    the tiles colour the mesh. Only imported scans (:mod:`sim.scans`) have them."""

    _ARRAYS = ("vertices", "triangles", "tri_class", "tri_tile", "tri_uv", "tiles")

    def __post_init__(self) -> None:
        t = self.triangles.shape[0]
        expect = {
            "vertices": ((-1, 3), np.float32),
            "triangles": ((t, 3), np.int32),
            "tri_class": ((t,), np.uint8),
            "tri_tile": ((t,), np.int32),
            "tri_uv": ((t, 3, 2), np.float32),
        }
        for name, (shape, dtype) in expect.items():
            a = getattr(self, name)
            if a.dtype != dtype or a.ndim != len(shape) or any(
                s != -1 and s != d for s, d in zip(shape, a.shape, strict=True)
            ):
                raise ValueError(f"Building.{name}: expected {dtype} {shape}, got {a.dtype} {a.shape}")
        if self.tiles.dtype != np.uint8 or self.tiles.ndim != 4 or self.tiles.shape[3] != 3:
            raise ValueError(f"Building.tiles: expected uint8 (N, S, S, 3), got {self.tiles.shape}")
        vc = self.vertex_rgb
        if vc.dtype != np.uint8 or vc.shape not in ((0, 3), (self.vertices.shape[0], 3)):
            raise ValueError(f"Building.vertex_rgb: expected uint8 (0, 3) or (V, 3), "
                             f"got {vc.dtype} {vc.shape}")

    @property
    def vertex_coloured(self) -> bool:
        """Whether the vertices' colours (not the tiles) colour the mesh."""
        return self.vertex_rgb.shape[0] > 0

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def _arrays(self) -> tuple[str, ...]:
        # vertex colours only where there are any: a generated building's hash and payload
        # are what they were before imported scans existed
        return (*self._ARRAYS, "vertex_rgb") if self.vertex_coloured else self._ARRAYS

    def mesh_sha256(self) -> str:
        """SHA-256 over geometry, semantics and textures: same seed and config, same hash."""
        h = hashlib.sha256()
        for name in self._arrays():
            a = np.ascontiguousarray(getattr(self, name))
            h.update(name.encode())
            h.update(str(a.shape).encode())
            h.update(a.tobytes())
        return h.hexdigest()

    def meta(self) -> dict[str, Any]:
        """Plain-data metadata (everything but the arrays)."""
        return {
            "building_id": self.building_id,
            "seed": self.seed,
            "config": self.config,
            "generator_version": self.generator_version,
            "wall_height": self.wall_height,
            "width": self.width,
            "depth": self.depth,
            "rooms": [dataclasses.asdict(r) for r in self.rooms],
            "doors": [dataclasses.asdict(d) for d in self.doors],
        }

    def to_bytes(self) -> bytes:
        """Serialize to an ``.npz`` payload (arrays plus JSON metadata)."""
        buf = io.BytesIO()
        meta = json.dumps(self.meta(), sort_keys=True)
        np.savez(buf, meta=np.frombuffer(meta.encode(), dtype=np.uint8),
                 **{n: getattr(self, n) for n in self._arrays()})
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Building:
        """Inverse of :meth:`to_bytes`; raises ``ValueError`` on a malformed payload."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                arrays = {n: z[n] for n in cls._ARRAYS}
                if "vertex_rgb" in z.files:
                    arrays["vertex_rgb"] = z["vertex_rgb"]
        except Exception as e:  # zipfile.BadZipFile, KeyError, JSON errors, ...
            raise ValueError(f"malformed building payload: {e}") from e
        rooms = tuple(Room(**r) for r in meta.pop("rooms"))
        doors = tuple(Door(**{**d, "rooms": tuple(d["rooms"])}) for d in meta.pop("doors"))
        return cls(**meta, **arrays, rooms=rooms, doors=doors)
