"""Meshes the scan-import tests build: two rooms joined by a door, textured, any frame and unit."""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: The texture: four solid quadrants (rows 0-31 / 32-63, columns 0-31 / 32-63), RGB.
QUADRANTS = {"red": (200, 40, 40), "green": (40, 180, 60), "blue": (40, 60, 200), "white": (230, 230, 230)}
_UV = {"red": (0.0, 0.0), "green": (0.5, 0.0), "blue": (0.0, 0.5), "white": (0.5, 0.5)}  # (u0, v0), v down


def texture(px: int = 64) -> np.ndarray:
    im = np.empty((px, px, 3), np.uint8)
    h = px // 2
    im[:h, :h], im[:h, h:] = QUADRANTS["red"], QUADRANTS["green"]
    im[h:, :h], im[h:, h:] = QUADRANTS["blue"], QUADRANTS["white"]
    return im


def two_rooms(width: float = 10.0, depth: float = 5.0, height: float = 2.5, door: tuple = (2.0, 3.0)):
    """(vertices (V, 3) metres z up, faces (F, 3), uv (V, 2) with v = 0 at the image's first
    row): a floor facing up, a ceiling facing down, four outer walls facing in (the east wall
    red, the others green), a dividing wall at x = width / 2 (blue) with a door between
    ``door`` (y, metres); the floor white."""
    verts, faces, uvs = [], [], []

    def quad(p, colour, flip=False):
        u0, v0 = _UV[colour]
        e = 0.05  # inside the quadrant, clear of the bilinear/mip border
        q = [(u0 + e, v0 + e), (u0 + 0.5 - e, v0 + e), (u0 + 0.5 - e, v0 + 0.5 - e), (u0 + e, v0 + 0.5 - e)]
        k = len(verts)
        verts.extend(p)
        uvs.extend(q)
        f = [(k, k + 1, k + 2), (k, k + 2, k + 3)]
        faces.extend([(a, c, b) for a, b, c in f] if flip else f)

    w, d, h = width, depth, height
    quad([(0, 0, 0), (w, 0, 0), (w, d, 0), (0, d, 0)], "white")  # floor, normal +z
    quad([(0, 0, h), (w, 0, h), (w, d, h), (0, d, h)], "white", flip=True)  # ceiling, normal -z
    quad([(w, 0, 0), (w, d, 0), (w, d, h), (w, 0, h)], "red")  # east
    quad([(0, 0, 0), (0, d, 0), (0, d, h), (0, 0, h)], "green", flip=True)  # west
    quad([(0, 0, 0), (w, 0, 0), (w, 0, h), (0, 0, h)], "green")  # south
    quad([(0, d, 0), (w, d, 0), (w, d, h), (0, d, h)], "green", flip=True)  # north
    x = w / 2
    for y0, y1 in ((0.0, door[0]), (door[1], d)):
        quad([(x, y0, 0), (x, y1, 0), (x, y1, h), (x, y0, h)], "blue")
        quad([(x, y0, 0), (x, y1, 0), (x, y1, h), (x, y0, h)], "blue", flip=True)
    return np.array(verts, float), np.array(faces, np.int64), np.array(uvs, float)


def write_mesh(path: Path, verts, faces, uv=None, *, up: str = "z", scale: float = 1.0,
               vertex_colors=None, image: np.ndarray | None = None) -> Path:
    """Write a mesh through trimesh in ``up`` (z, or y: ``(x, y, z) -> (x, z, -y)``) and
    ``scale`` units per metre; ``uv`` with v = 0 at the image's first row."""
    import trimesh
    from PIL import Image

    v = np.asarray(verts, float) * scale
    if up == "y":
        v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)
    if uv is not None:
        tuv = np.asarray(uv, float).copy()
        tuv[:, 1] = 1.0 - tuv[:, 1]  # trimesh keeps OBJ's v (0 at the image's last row)
        visual = trimesh.visual.TextureVisuals(uv=tuv, image=Image.fromarray(image if image is not None
                                                                             else texture()))
        m = trimesh.Trimesh(v, faces, visual=visual, process=False)
    else:
        m = trimesh.Trimesh(v, faces, vertex_colors=vertex_colors, process=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    m.export(str(path))
    return path
