"""Configuration of the office generator (:mod:`sim.building`) and the door frame
dimensions its checks depend on (metres)."""

from __future__ import annotations

from dataclasses import dataclass

from .config import ConfigError, check_pair, check_range

#: Door jamb thickness along the wall (m), outside the clear opening.
FRAME_W = 0.05
#: Door head thickness (m), above the clear opening height.
FRAME_H = 0.05
#: How far the door frame stands out of each wall face (m).
FRAME_PROUD = 0.015
#: Smallest room side (m).
MIN_ROOM_SIDE = 2.4


@dataclass(frozen=True)
class BuildingConfig:
    """Everything that shapes a generated building (the stages are described in :mod:`sim.building`)."""

    #: Range of each footprint side's length, sampled per building (m); allowed 8..80.
    footprint_m: tuple[float, float] = (15.0, 40.0)
    #: Range of the wall (and ceiling) height, one per building (m); allowed 2.3..5.
    wall_height_m: tuple[float, float] = (2.7, 3.2)
    #: Range of the wall thickness, one per building (m); allowed 0.05..0.3.
    wall_thickness_m: tuple[float, float] = (0.10, 0.15)
    #: Range of a door's clear opening width, per door (m); allowed 0.6..2.
    door_width_m: tuple[float, float] = (0.8, 1.2)
    #: Clear height of door openings (m); allowed 1.8..2.6, below the lowest ceiling.
    door_height_m: float = 2.1
    #: Range of a corridor's clear width, per corridor (m); allowed 1.0..4.
    corridor_width_m: tuple[float, float] = (1.6, 2.4)
    #: Range of an office's side length (m); allowed 2.5..8.
    office_size_m: tuple[float, float] = (3.0, 5.0)
    #: Range of the spacing between branch corridors (m); allowed 5..30.
    branch_spacing_m: tuple[float, float] = (8.0, 13.0)
    #: Furniture amount: 0 = empty rooms, 1 = typical, 2 = crowded; allowed 0..2.
    clutter: float = 1.0
    #: No furniture within this distance of a door opening, both sides (m); allowed 0.3..2.
    door_clearance_m: float = 1.0
    #: Free space kept between furniture items and between centre items and walls (m);
    #: allowed 0.6..2.
    walk_clearance_m: float = 0.9
    #: Texture detail: 0 = flat paint (one constant colour per tile), 1 = full detail.
    texture_richness: float = 1.0
    #: Share of panels (per surface group) that reuse one shared repetitive tile; 0..1.
    texture_repetition: float = 0.0
    #: Largest surface panel (one texture tile) side (m); allowed 0.5..10.
    panel_m: float = 2.0
    #: Texture tile side in pixels (one tile covers up to ``panel_m``); allowed 16..512.
    texture_px: int = 96

    def __post_init__(self) -> None:
        n = "BuildingConfig"
        check_pair(n, "footprint_m", self.footprint_m, 8.0, 80.0)
        check_pair(n, "wall_height_m", self.wall_height_m, 2.3, 5.0)
        check_pair(n, "wall_thickness_m", self.wall_thickness_m, 0.05, 0.3)
        check_pair(n, "door_width_m", self.door_width_m, 0.6, 2.0)
        check_range(n, "door_height_m", self.door_height_m, 1.8, 2.6)
        check_pair(n, "corridor_width_m", self.corridor_width_m, 1.0, 4.0)
        check_pair(n, "office_size_m", self.office_size_m, 2.5, 8.0)
        check_pair(n, "branch_spacing_m", self.branch_spacing_m, 5.0, 30.0)
        check_range(n, "clutter", self.clutter, 0.0, 2.0)
        check_range(n, "door_clearance_m", self.door_clearance_m, 0.3, 2.0)
        check_range(n, "walk_clearance_m", self.walk_clearance_m, 0.6, 2.0)
        check_range(n, "texture_richness", self.texture_richness, 0.0, 1.0)
        check_range(n, "texture_repetition", self.texture_repetition, 0.0, 1.0)
        check_range(n, "panel_m", self.panel_m, 0.5, 10.0)
        check_range(n, "texture_px", self.texture_px, 16, 512, integer=True)
        top = self.wall_height_m[0] - 0.2 - FRAME_H
        if self.door_height_m > top:
            raise ConfigError(
                f"{n}.door_height_m = {self.door_height_m!r} must be <= {top:.2f} "
                f"(the lowest wall height {self.wall_height_m[0]} minus 0.25 for frame and lintel)"
            )
        smallest_room = min(self.office_size_m[0], MIN_ROOM_SIDE + 0.6)
        need = self.door_width_m[1] + 2 * FRAME_W + self.wall_thickness_m[1] + 0.3
        if need > smallest_room:
            raise ConfigError(
                f"{n}.door_width_m = {self.door_width_m!r}: the widest door needs a {need:.2f} m "
                f"wall, more than the smallest room side {smallest_room:.2f} m allows"
            )
