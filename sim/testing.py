"""Small hand-made buildings with known geometry, for tests and examples.

Not used by the generator: these exist so that renderer, lattice and
pipeline tests can compare against geometry they know exactly.
"""

from __future__ import annotations

import numpy as np

from .geometry import MeshBuilder
from .scene import Building, Room


def box_building(
    width: float = 6.0,
    depth: float = 4.0,
    height: float = 3.0,
    *,
    walls: tuple[tuple[float, float, float, float], ...] = (),
    boxes: tuple[tuple[float, float, float, float, float, float, str], ...] = (),
    tile_px: int = 32,
    seed: int = 0,
    building_id: str = "box",
) -> Building:
    """A closed room ``[0, width] x [0, depth]`` with walls of zero thickness at its border.

    ``walls``: extra full-height walls as axis-aligned footprints
    ``(xmin, ymin, xmax, ymax)``; ``boxes``: obstacles
    ``(xmin, ymin, zmin, xmax, ymax, zmax, class_name)``. Every face gets its own
    random-noise tile (seeded), so images are textured and deterministic.
    """
    rng = np.random.default_rng(seed)
    mb = MeshBuilder()
    n = 0

    def tile() -> int:
        nonlocal n
        n += 1
        return n - 1

    w, d, h = float(width), float(depth), float(height)
    mb.add_quad((0, 0, 0), (w, 0, 0), (w, d, 0), (0, d, 0), "floor", tile())
    mb.add_quad((0, d, h), (w, d, h), (w, 0, h), (0, 0, h), "ceiling", tile())
    # Border walls facing inward.
    mb.add_quad((w, 0, 0), (0, 0, 0), (0, 0, h), (w, 0, h), "wall", tile())  # y = 0
    mb.add_quad((0, d, 0), (w, d, 0), (w, d, h), (0, d, h), "wall", tile())  # y = d
    mb.add_quad((0, 0, 0), (0, d, 0), (0, d, h), (0, 0, h), "wall", tile())  # x = 0
    mb.add_quad((w, d, 0), (w, 0, 0), (w, 0, h), (w, d, h), "wall", tile())  # x = w
    for x0, y0, x1, y1 in walls:
        mb.add_box((x0, y0, 0.0), (x1, y1, h), "wall", [tile() for _ in range(6)])
    for x0, y0, z0, x1, y1, z1, cls in boxes:
        mb.add_box((x0, y0, z0), (x1, y1, z1), cls, [tile() for _ in range(6)])
    arrays = mb.arrays()
    base = rng.integers(40, 216, size=(n, 1, 1, 3))
    noise = rng.integers(-40, 40, size=(n, tile_px, tile_px, 3))
    tiles = np.clip(base + noise, 0, 255).astype(np.uint8)
    return Building(
        building_id=building_id, seed=seed, config={"kind": "box_building"},
        generator_version="testing", tiles=tiles, wall_height=h, width=w, depth=d,
        rooms=(Room("office", 0.0, 0.0, w, d),), doors=(), **arrays,
    )
