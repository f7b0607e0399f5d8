"""Mesh building blocks: quads, boxes and cylinders with per-triangle class, tile and UVs.

All coordinates are world metres (x east, y north, z up). Every primitive is
emitted with outward-facing counter-clockwise triangles; the renderer shades
two-sided, so winding only matters for normals' sign.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .scene import CLASS_ID


@dataclass
class MeshBuilder:
    """Accumulates triangles; :meth:`arrays` returns the arrays a :class:`~sim.scene.Building` holds."""

    _verts: list[np.ndarray] = field(default_factory=list)
    _tris: list[np.ndarray] = field(default_factory=list)
    _cls: list[np.ndarray] = field(default_factory=list)
    _tile: list[np.ndarray] = field(default_factory=list)
    _uv: list[np.ndarray] = field(default_factory=list)
    _nv: int = 0

    def add_quad(
        self,
        p0, p1, p2, p3,
        cls: str | int,
        tile: int,
        uv: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0),
    ) -> None:
        """Quad p0-p1-p2-p3 (counter-clockwise seen from its front) as two triangles.

        ``uv = (u0, v0, u1, v1)``: p0 gets (u0, v1), p1 (u1, v1), p2 (u1, v0), p3 (u0, v0),
        i.e. the tile's top row maps to the p3-p2 edge.
        """
        c = CLASS_ID[cls] if isinstance(cls, str) else int(cls)
        v = np.asarray([p0, p1, p2, p3], dtype=np.float64)
        u0, v0, u1, v1 = uv
        quv = np.array([[u0, v1], [u1, v1], [u1, v0], [u0, v0]], dtype=np.float32)
        base = self._nv
        self._verts.append(v)
        self._tris.append(np.array([[base, base + 1, base + 2], [base, base + 2, base + 3]]))
        self._uv.append(np.stack([quv[[0, 1, 2]], quv[[0, 2, 3]]]))
        self._cls.append(np.full(2, c))
        self._tile.append(np.full(2, int(tile)))
        self._nv += 4

    def add_box(self, lo, hi, cls: str | int, tiles, *, skip_bottom: bool = True) -> None:
        """Axis-aligned box ``lo..hi`` (3-vectors). ``tiles``: one tile for all faces or
        a sequence of 6 (x-, x+, y-, y+, z-, z+). UVs span the whole tile on each face."""
        x0, y0, z0 = map(float, lo)
        x1, y1, z1 = map(float, hi)
        t = [int(tiles)] * 6 if np.isscalar(tiles) else [int(v) for v in tiles]
        self.add_quad((x0, y1, z0), (x0, y0, z0), (x0, y0, z1), (x0, y1, z1), cls, t[0])
        self.add_quad((x1, y0, z0), (x1, y1, z0), (x1, y1, z1), (x1, y0, z1), cls, t[1])
        self.add_quad((x0, y0, z0), (x1, y0, z0), (x1, y0, z1), (x0, y0, z1), cls, t[2])
        self.add_quad((x1, y1, z0), (x0, y1, z0), (x0, y1, z1), (x1, y1, z1), cls, t[3])
        if not skip_bottom:
            self.add_quad((x0, y1, z0), (x1, y1, z0), (x1, y0, z0), (x0, y0, z0), cls, t[4])
        self.add_quad((x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1), cls, t[5])

    def add_cylinder(
        self, cx: float, cy: float, radius: float, z0: float, z1: float,
        cls: str | int, tile: int, segments: int = 12,
    ) -> None:
        """Vertical cylinder with a top cap (no bottom)."""
        a = np.linspace(0.0, 2 * np.pi, segments + 1)
        xs, ys = cx + radius * np.cos(a), cy + radius * np.sin(a)
        for k in range(segments):
            u0, u1 = k / segments, (k + 1) / segments
            self.add_quad((xs[k], ys[k], z0), (xs[k + 1], ys[k + 1], z0),
                          (xs[k + 1], ys[k + 1], z1), (xs[k], ys[k], z1), cls, tile,
                          (u0, 0.0, u1, 1.0))
        c = CLASS_ID[cls] if isinstance(cls, str) else int(cls)
        base = self._nv
        ring = np.stack([xs[:-1], ys[:-1], np.full(segments, z1)], axis=1)
        self._verts.append(np.vstack([[cx, cy, z1], ring]))
        idx = np.arange(segments)
        self._tris.append(np.stack([np.full(segments, base), base + 1 + idx,
                                    base + 1 + (idx + 1) % segments], axis=1))
        ruv = 0.5 + 0.5 * np.stack([np.cos(a[:-1]), np.sin(a[:-1])], axis=1)
        self._uv.append(np.stack([np.tile([0.5, 0.5], (segments, 1)), ruv,
                                  ruv[(idx + 1) % segments]], axis=1).astype(np.float32))
        self._cls.append(np.full(segments, c))
        self._tile.append(np.full(segments, int(tile)))
        self._nv += segments + 1

    def arrays(self) -> dict[str, np.ndarray]:
        """``vertices, triangles, tri_class, tri_tile, tri_uv`` with the Building dtypes."""
        if not self._tris:
            raise ValueError("MeshBuilder is empty")
        return {
            "vertices": np.vstack(self._verts).astype(np.float32),
            "triangles": np.vstack(self._tris).astype(np.int32),
            "tri_class": np.concatenate(self._cls).astype(np.uint8),
            "tri_tile": np.concatenate(self._tile).astype(np.int32),
            "tri_uv": np.concatenate(self._uv).astype(np.float32),
        }
