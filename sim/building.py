"""Procedurally generated office buildings: floor plan, walls, doors, furniture, textures.

:func:`generate_building` turns a seed and a :class:`BuildingConfig` into a
:class:`~sim.scene.Building` (frames and units as in :mod:`sim.scene`: metres,
x east, y north, z up, floor at z = 0, building in ``[0, width] x [0, depth]``).

The stages live in their own modules; this one runs them in order and
re-exports their public names:

* :mod:`sim.building_config`: :class:`BuildingConfig` and the door frame
  dimensions (``FRAME_W``, ``FRAME_H``, ``FRAME_PROUD``);
* :mod:`sim.floorplan`: the footprint, spine and branch corridors, rooms by a
  randomized guillotine split, and the doors between them;
* :mod:`sim.surfaces`: walls (a union of rectangles on a compressed grid),
  floors, ceilings, door frames, and the texture tile of every panel;
* :mod:`sim.furniture`: furniture per room kind, away from doors
  (:func:`door_clear_zone`) and from each other;
* :mod:`sim.textures`: the tiles themselves.

Determinism: one ``np.random.SeedSequence(seed)`` spawns a child generator per
stage (plan, doors, surface styles, furniture, textures); same seed and config
give identical bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .building_config import FRAME_H, FRAME_PROUD, FRAME_W, MIN_ROOM_SIDE, BuildingConfig
from .config import to_dict
from .floorplan import MAX_SINGLE_DEPTH, ROOM_KINDS, Rect, _clear_rects, _place_doors, _plan
from .furniture import (
    BIG_FACE_M2,
    CORRIDOR_CLEAR_M,
    FurnitureItem,
    _Furnisher,
    _overlap,
    door_clear_zone,
)
from .geometry import MeshBuilder
from .scene import Building, Door, Room
from .surfaces import _door_frames, _floors_ceilings, _Styles, _walls
from .textures import TextureRequests, build_tiles, sample_palette

__all__ = [
    "BIG_FACE_M2",
    "CORRIDOR_CLEAR_M",
    "FRAME_H",
    "FRAME_PROUD",
    "FRAME_W",
    "GENERATOR_VERSION",
    "MAX_SINGLE_DEPTH",
    "MIN_ROOM_SIDE",
    "ROOM_KINDS",
    "BuildingConfig",
    "FurnitureItem",
    "Layout",
    "Rect",
    "door_clear_zone",
    "generate_building",
    "generate_building_and_layout",
]

#: Bump whenever the generator's output for a given seed and config changes.
GENERATOR_VERSION = "1"


@dataclass(frozen=True)
class Layout:
    """Plan-level facts of a generated building beyond what :class:`Building` stores."""

    wall_thickness: float  #: metres
    door_height: float  #: clear height of door openings, metres
    door_clearance: float  #: the furniture-free margin around door openings, metres
    furniture: tuple[FurnitureItem, ...] = field(default_factory=tuple)
    #: index into Building.tiles of the one flat tile shared by surfaces never seen from
    #: inside (wall tops, wall faces behind door jambs)
    hidden_tile: int = -1

    def door_clear_zones(self, doors: tuple[Door, ...]) -> list[tuple[float, float, float, float]]:
        return [door_clear_zone(d, self.wall_thickness, self.door_clearance) for d in doors]


def generate_building_and_layout(
    seed: int, config: BuildingConfig | None = None, *, building_id: str | None = None,
) -> tuple[Building, Layout]:
    """Like :func:`generate_building`, also returning the :class:`Layout` (furniture
    footprints, wall thickness, door clearance) that tests and tools use."""
    cfg = config if config is not None else BuildingConfig()
    if not isinstance(cfg, BuildingConfig):
        raise TypeError(f"config must be a BuildingConfig, got {type(cfg).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or int(seed) < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    r_plan, r_door, r_style, r_furn, r_tex = (np.random.default_rng(s)
                                              for s in np.random.SeedSequence(seed).spawn(5))
    plan = _plan(r_plan, cfg)
    doors = _place_doors(r_door, plan, cfg)
    clear = _clear_rects(plan)

    mb = MeshBuilder()
    req = TextureRequests()
    hidden = req.add("flat", group="hidden")
    styles = _Styles(r_style, plan.spaces)
    _walls(mb, req, r_style, plan, clear, doors, styles, cfg, hidden)
    _floors_ceilings(mb, req, plan, clear, styles, cfg)
    _door_frames(mb, req, plan, doors, cfg)

    fur = _Furnisher(mb, req, r_furn, cfg)
    zones = [door_clear_zone(Door(d.x, d.y, d.width, d.axis, d.rooms), plan.t, cfg.door_clearance_m)
             for d in doors]
    for k, s in enumerate(plan.spaces):
        # Every zone reaching into the room, also of doors in a neighboring wall.
        mine = [z for z in zones if _overlap(z, clear[k])]
        fur.furnish(k, s.kind, clear[k], mine)

    arrays = mb.arrays()
    r_pal, r_tiles = r_tex.spawn(2)
    tiles, panel_to_tile = build_tiles(
        req, r_tiles, size=cfg.texture_px, richness=cfg.texture_richness,
        repetition=cfg.texture_repetition, palette=sample_palette(r_pal))
    arrays["tri_tile"] = panel_to_tile[arrays["tri_tile"]]

    rooms = tuple(Room(s.kind, *clear[k]) for k, s in enumerate(plan.spaces))
    bdoors = tuple(Door(d.x, d.y, d.width, d.axis, d.rooms) for d in doors)
    b = Building(
        building_id=building_id if building_id is not None else f"b{seed:06d}",
        seed=seed, config=to_dict(cfg), generator_version=GENERATOR_VERSION,
        tiles=tiles, wall_height=plan.height, width=plan.width, depth=plan.depth,
        rooms=rooms, doors=bdoors, **arrays,
    )
    layout = Layout(plan.t, cfg.door_height_m, cfg.door_clearance_m, tuple(fur.items),
                    int(panel_to_tile[hidden]))
    return b, layout


def generate_building(
    seed: int, config: BuildingConfig | None = None, *, building_id: str | None = None,
) -> Building:
    """Generate office building ``seed`` (see the module docstring).

    Same ``seed`` and ``config``: identical bytes (:meth:`Building.mesh_sha256`).
    ``building_id`` defaults to ``f"b{seed:06d}"``.
    """
    return generate_building_and_layout(seed, config, building_id=building_id)[0]
