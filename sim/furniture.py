"""Furniture of a generated office building (the last geometry stage of :mod:`sim.building`).

Furniture (class names from :data:`~sim.scene.SEMANTIC_CLASSES`) is placed per
room kind, the expected number of items scaled by ``clutter``: along walls
(desks with chairs, shelves, cabinets, sofas, plants in corners) and in room
centres (tables with chairs, desk clusters). No item (nor its chairs) comes
within ``door_clearance_m`` of a door opening on either side
(:func:`door_clear_zone`), items keep ``walk_clearance_m`` from each other, and
centre items keep it from the walls; wall items either touch a side wall or
keep that clearance from it. Corridors only get slim items along walls that
leave at least ``CORRIDOR_CLEAR_M`` free.

Each placed item requests its texture tiles from :mod:`sim.textures`: faces
larger than ``BIG_FACE_M2`` get their own tile, smaller ones share the item's.
A room's plan lists how many of each item kind to try; :data:`_PLACERS` maps an
item kind to the function that finds it a free footprint and emits it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from .building_config import FRAME_W, BuildingConfig
from .floorplan import _EPS, Rect
from .scene import Door

#: Free width a corridor keeps next to slim items along its walls (m).
CORRIDOR_CLEAR_M = 1.2
#: Faces of furniture larger than this (m^2) get their own tile; smaller ones
#: share their item's tile.
BIG_FACE_M2 = 0.4


@dataclass(frozen=True)
class FurnitureItem:
    """One placed piece of furniture: its class, room and axis-aligned footprint (m)."""

    kind: str  #: a furniture class of SEMANTIC_CLASSES
    room: int  #: index into Building.rooms
    xmin: float
    ymin: float
    xmax: float
    ymax: float
    zmax: float  #: top height above the floor


def door_clear_zone(door: Door, wall_thickness: float, clearance: float) -> Rect:
    """``(xmin, ymin, xmax, ymax)`` that furniture stays out of: the door's opening
    (clear width plus jambs, through the wall) grown by ``clearance`` on every side."""
    half = door.width / 2 + FRAME_W + clearance
    across = wall_thickness / 2 + clearance
    if door.axis == "x":
        return (door.x - half, door.y - across, door.x + half, door.y + across)
    return (door.x - across, door.y - half, door.x + across, door.y + half)


_OPP = {"S": "N", "N": "S", "W": "E", "E": "W"}
#: add_box face order (x-, x+, y-, y+, z-, z+): the face pointing away from each back side.
_FRONT_FACE = {"S": 3, "N": 2, "W": 1, "E": 0}


def _to_world(rect: Rect, side: str, a0, b0, a1, b1) -> Rect:
    """Local (a along the back wall, b away from it) rectangle -> world rectangle within
    ``rect``, whose back lies on ``side``."""
    x0, y0, x1, y1 = rect
    if side == "S":
        pts = [(x0 + a0, y0 + b0), (x0 + a1, y0 + b1)]
    elif side == "N":
        pts = [(x1 - a0, y1 - b0), (x1 - a1, y1 - b1)]
    elif side == "W":
        pts = [(x0 + b0, y1 - a0), (x0 + b1, y1 - a1)]
    else:
        pts = [(x1 - b0, y0 + a0), (x1 - b1, y0 + a1)]
    (p, q), (r, s) = pts
    return (min(p, r), min(q, s), max(p, r), max(q, s))


def _overlap(a: Rect, b: Rect) -> bool:
    return a[0] < b[2] - _EPS and b[0] < a[2] - _EPS and a[1] < b[3] - _EPS and b[1] < a[3] - _EPS


def _dist(a: Rect, b: Rect) -> float:
    dx = max(0.0, a[0] - b[2], b[0] - a[2])
    dy = max(0.0, a[1] - b[3], b[1] - a[3])
    return math.hypot(dx, dy)


class _Furnisher:
    def __init__(self, mb, req, rng, cfg: BuildingConfig):
        self.mb, self.req, self.rng, self.cfg = mb, req, rng, cfg
        self.items: list[FurnitureItem] = []
        self.gap = cfg.walk_clearance_m
        self.desk_kind = "wood" if rng.random() < 0.6 else "painted"

    # ------------------------------------------------------------- emission
    def box(self, lo, hi, cls, kind, item_tile, front: int | None = None, front_kind=None,
            own: bool = True) -> None:
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
        areas = (dy * dz, dy * dz, dx * dz, dx * dz, 0.0, dx * dy)
        tiles = [item_tile] * 6
        for f, ar in enumerate(areas):
            if f == front and front_kind is not None:
                tiles[f] = self.req.add(front_kind, group="furniture")
            elif own and ar >= BIG_FACE_M2:
                tiles[f] = self.req.add(kind, group="furniture")
        self.mb.add_box(lo, hi, cls, tiles)

    def local_box(self, rect, side, a0, b0, z0, a1, b1, z1, cls, kind, tile, front_kind=None,
                  own=True):
        x0, y0, x1, y1 = _to_world(rect, side, a0, b0, a1, b1)
        self.box((x0, y0, z0), (x1, y1, z1), cls, kind, tile,
                 _FRONT_FACE[side] if front_kind else None, front_kind, own)

    def record(self, cls, room, r: Rect, zmax) -> None:
        self.items.append(FurnitureItem(cls, room, *(round(v, 6) for v in r), round(zmax, 6)))

    # ------------------------------------------------------------- items (rect: footprint)
    def desk(self, room, rect, side, h=None):
        rng = self.rng
        h = h or rng.uniform(0.72, 0.76)
        w = rect[2] - rect[0] if side in "SN" else rect[3] - rect[1]
        d = rect[3] - rect[1] if side in "SN" else rect[2] - rect[0]
        kind = self.desk_kind
        tile = self.req.add(kind, group="furniture")
        self.local_box(rect, side, 0, 0, h - 0.03, w, d, h, "desk", kind, tile)
        for a0 in (0.0, w - 0.03):
            self.local_box(rect, side, a0, 0, 0, a0 + 0.03, d, h - 0.03, "desk", kind, tile)
        self.local_box(rect, side, 0.03, 0.01, 0.3, w - 0.03, 0.03, h - 0.03, "desk", kind, tile)
        self.record("desk", room, rect, h)

    def chair(self, room, rect, side):
        """``side``: where the chair's back is."""
        w = rect[2] - rect[0] if side in "SN" else rect[3] - rect[1]
        d = rect[3] - rect[1] if side in "SN" else rect[2] - rect[0]
        tile = self.req.add("fabric", group="furniture")
        lb = self.local_box
        lb(rect, side, 0.03, 0.03, 0.42, w - 0.03, d - 0.03, 0.48, "chair", "fabric", tile)
        lb(rect, side, 0.03, 0.0, 0.48, w - 0.03, 0.07, 0.92, "chair", "fabric", tile)
        cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
        self.mb.add_cylinder(cx, cy, 0.03, 0.06, 0.42, "chair", tile, segments=6)
        self.mb.add_cylinder(cx, cy, 0.45 * min(w, d), 0.0, 0.06, "chair", tile, segments=8)
        self.record("chair", room, rect, 0.92)

    def table(self, room, rect, h=None):
        h = h or self.rng.uniform(0.72, 0.76)
        x0, y0, x1, y1 = rect
        tile = self.req.add("wood", group="furniture")
        self.box((x0, y0, h - 0.04), (x1, y1, h), "table", "wood", tile)
        for lx, ly in ((x0 + 0.05, y0 + 0.05), (x1 - 0.11, y0 + 0.05), (x0 + 0.05, y1 - 0.11),
                       (x1 - 0.11, y1 - 0.11)):
            self.box((lx, ly, 0.0), (lx + 0.06, ly + 0.06, h - 0.04), "table", "wood", tile)
        self.record("table", room, rect, h)

    def shelf(self, room, rect, side):
        rng = self.rng
        w = rect[2] - rect[0] if side in "SN" else rect[3] - rect[1]
        d = rect[3] - rect[1] if side in "SN" else rect[2] - rect[0]
        h = rng.uniform(1.7, 2.0)
        kind = "wood" if rng.random() < 0.6 else "painted"
        tile = self.req.add(kind, group="furniture")
        self.local_box(rect, side, 0, 0, 0, w, 0.02, h, "shelf", kind, tile, front_kind="books")
        for a0 in (0.0, w - 0.02):
            self.local_box(rect, side, a0, 0, 0, a0 + 0.02, d, h, "shelf", kind, tile)
        z = 0.05
        while z < h - 0.05:
            self.local_box(rect, side, 0.02, 0.02, z, w - 0.02, d, z + 0.025, "shelf", kind, tile,
                           own=False)
            z += rng.uniform(0.33, 0.42)
        self.local_box(rect, side, 0.02, 0.02, h - 0.025, w - 0.02, d, h, "shelf", kind, tile,
                       own=False)
        self.record("shelf", room, rect, h)

    def cabinet(self, room, rect, side, h=None):
        h = h or self.rng.uniform(0.75, 1.3)
        tile = self.req.add("painted", group="furniture")
        x0, y0, x1, y1 = rect
        self.box((x0, y0, 0.0), (x1, y1, h), "cabinet", "painted", tile,
                 _FRONT_FACE[side], "cabinet")
        self.record("cabinet", room, rect, h)

    def sofa(self, room, rect, side):
        w = rect[2] - rect[0] if side in "SN" else rect[3] - rect[1]
        d = rect[3] - rect[1] if side in "SN" else rect[2] - rect[0]
        tile = self.req.add("fabric", group="furniture")
        lb = self.local_box
        lb(rect, side, 0, 0, 0.1, w, d, 0.42, "sofa", "fabric", tile)
        lb(rect, side, 0, 0, 0.42, w, 0.22, 0.85, "sofa", "fabric", tile)
        lb(rect, side, 0, 0.22, 0.42, 0.18, d, 0.62, "sofa", "fabric", tile)
        lb(rect, side, w - 0.18, 0.22, 0.42, w, d, 0.62, "sofa", "fabric", tile)
        for a0, b0 in ((0.03, 0.03), (w - 0.08, 0.03), (0.03, d - 0.08), (w - 0.08, d - 0.08)):
            lb(rect, side, a0, b0, 0.0, a0 + 0.05, b0 + 0.05, 0.1, "sofa", "fabric", tile)
        self.record("sofa", room, rect, 0.85)

    def plant(self, room, rect):
        rng = self.rng
        cx, cy = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
        r = min(rect[2] - rect[0], rect[3] - rect[1]) / 2 - 0.01
        ph = rng.uniform(0.3, 0.45)
        top = rng.uniform(1.0, 1.6)
        pot = self.req.add("pot", group="furniture")
        leaves = self.req.add("foliage", group="furniture")
        self.mb.add_cylinder(cx, cy, min(0.2, 0.6 * r), 0.0, ph, "plant", pot, segments=10)
        self.mb.add_cylinder(cx, cy, r, ph, top, "plant", leaves, segments=12)
        self.record("plant", room, rect, top)

    # ------------------------------------------------------------- placement
    def _ok(self, r: Rect, room: Rect, zones, placed, centre: bool) -> bool:
        if (r[0] < room[0] - _EPS or r[1] < room[1] - _EPS
                or r[2] > room[2] + _EPS or r[3] > room[3] + _EPS):
            return False
        if centre and (r[0] - room[0] < self.gap or r[1] - room[1] < self.gap
                       or room[2] - r[2] < self.gap or room[3] - r[3] < self.gap):
            return False
        if any(_overlap(r, z) for z in zones):
            return False
        return all(_dist(r, p) >= self.gap for p in placed)

    def wall_slot(self, room: Rect, zones, placed, w, d, corner=False, sides="SNWE", clear=None):
        """A footprint of ``w`` along a wall and ``d`` deep against one of ``sides``:
        ``(rect, side)`` or None."""
        rng = self.rng
        e = 0.01
        x0, y0, x1, y1 = room
        for _ in range(12):
            side = sides[int(rng.integers(0, len(sides)))]
            lo, hi = (x0 + e, x1 - e - w) if side in "SN" else (y0 + e, y1 - e - w)
            across = (y1 - y0) if side in "SN" else (x1 - x0)
            if hi < lo or across - d < (clear if clear is not None else self.gap):
                continue
            pos = (lo if rng.random() < 0.5 else hi) if corner else rng.uniform(lo, hi)
            if pos - lo < self.gap:
                pos = lo
            if hi - pos < self.gap:
                pos = hi
            r = {"S": (pos, y0 + e, pos + w, y0 + e + d),
                 "N": (pos, y1 - e - d, pos + w, y1 - e),
                 "W": (x0 + e, pos, x0 + e + d, pos + w),
                 "E": (x1 - e - d, pos, x1 - e, pos + w)}[side]
            if self._ok(r, room, zones, placed, False):
                return r, side
        return None

    def centre_slot(self, room: Rect, zones, placed, w, d):
        rng = self.rng
        x0, y0, x1, y1 = room
        for _ in range(12):
            side = "S" if rng.random() < 0.5 else "W"
            fx, fy = (w, d) if side == "S" else (d, w)
            lx, hx = x0 + self.gap, x1 - self.gap - fx
            ly, hy = y0 + self.gap, y1 - self.gap - fy
            if hx < lx or hy < ly:
                continue
            px, py = rng.uniform(lx, hx), rng.uniform(ly, hy)
            r = (px, py, px + fx, py + fy)
            if self._ok(r, room, zones, placed, True):
                return r, side
        return None

    def furnish(self, k: int, kind: str, room: Rect, zones: list[Rect]) -> None:
        rng, cfg = self.rng, self.cfg
        if cfg.clutter <= 0.0:
            return
        placed: list[Rect] = []
        w_room, h_room = room[2] - room[0], room[3] - room[1]
        area = w_room * h_room

        def count(lam):
            return int(rng.poisson(lam * cfg.clutter))

        U = rng.uniform
        if kind == "corridor":
            width = min(w_room, h_room)
            length = max(w_room, h_room)
            sides = "SN" if w_room >= h_room else "WE"
            for _ in range(count(length / 14)):
                s = U(0.4, 0.55)
                if width - s < CORRIDOR_CLEAR_M:
                    break
                got = self.wall_slot(room, zones, placed, s, s, sides=sides, clear=CORRIDOR_CLEAR_M)
                if got:
                    placed.append(got[0])
                    self.plant(k, got[0])
            for _ in range(count(length / 25)):
                w, d = U(0.8, 1.2), U(0.35, 0.45)
                if width - d < CORRIDOR_CLEAR_M:
                    break
                got = self.wall_slot(room, zones, placed, w, d, sides=sides, clear=CORRIDOR_CLEAR_M)
                if got:
                    placed.append(got[0])
                    self.cabinet(k, got[0], got[1], h=U(0.75, 1.1))
            return

        plan: list[tuple[str, int]] = []
        if kind == "office":
            plan = [("desk_group", max(1, count(1.3))), ("cabinet", count(0.6)),
                    ("shelf", count(0.6)),
                    ("plant", count(0.5)), ("chair", count(0.3))]
        elif kind == "conference":
            plan = [("table_group", 1), ("cabinet", count(0.4)), ("plant", count(0.7)),
                    ("shelf", count(0.3))]
        elif kind == "open_area":
            plan = [("desk_cluster", count(area / 22)), ("desk_group", count(area / 35)),
                    ("shelf", count(1.0)), ("cabinet", count(1.0)), ("sofa", count(0.3)),
                    ("plant", count(1.2))]
        elif kind == "storage":
            plan = [("shelf", count(2.5)), ("cabinet", count(1.0))]
        elif kind == "lobby":
            plan = [("sofa", count(2.0)), ("coffee_table", count(1.0)), ("plant", count(2.0)),
                    ("desk_group", count(0.5))]
        for item, n in plan:
            for _ in range(n):
                _PLACERS[item](self, k, room, zones, placed)


# ------------------------------------------------------------- placement of one item kind
# Each takes the furnisher, the room index ``k``, its clear rectangle, the door zones
# reaching into it and the footprints placed so far, draws its sizes from the
# furnisher's generator, and emits the item (with its chairs) if a free slot is found.


def _place_desk_group(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    w, d = U(1.2, 1.6), U(0.6, 0.75)
    got = fur.wall_slot(room, zones, placed, w, d + 0.75)
    if got:
        r, side = got
        placed.append(r)
        fur.desk(k, _to_world(r, side, 0, 0, w, d), side)
        seat = _to_world(r, side, w / 2 - 0.25, d + 0.15, w / 2 + 0.25, d + 0.65)
        fur.chair(k, seat, _OPP[side])


def _place_desk_cluster(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    pairs = 2 if fur.rng.random() < 0.6 else 1
    w, d = U(1.2, 1.5), U(0.65, 0.75)
    got = fur.centre_slot(room, zones, placed, pairs * w, 2 * d + 1.3)
    if got:
        r, side = got
        placed.append(r)
        for p in range(pairs):
            a0 = p * w
            fur.desk(k, _to_world(r, side, a0, 0.65, a0 + w, 0.65 + d), _OPP[side])
            fur.desk(k, _to_world(r, side, a0, 0.65 + d, a0 + w, 0.65 + 2 * d), side)
            c = a0 + w / 2
            fur.chair(k, _to_world(r, side, c - 0.25, 0.05, c + 0.25, 0.55), side)
            far = _to_world(r, side, c - 0.25, 0.75 + 2 * d, c + 0.25, 1.25 + 2 * d)
            fur.chair(k, far, _OPP[side])


def _place_table_group(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    span = max(room[2] - room[0], room[3] - room[1]) - 2 * fur.gap
    w = min(U(1.6, 3.2), span)
    d = U(0.9, 1.2)
    m = int((w - 0.2) // 0.7)
    if w < 1.2 or m < 1:
        return
    got = fur.centre_slot(room, zones, placed, w, d + 1.3)
    if got:
        r, side = got
        placed.append(r)
        fur.table(k, _to_world(r, side, 0, 0.65, w, 0.65 + d))
        for q in range(m):
            c = w * (q + 0.5) / m
            fur.chair(k, _to_world(r, side, c - 0.25, 0.05, c + 0.25, 0.55), side)
            far = _to_world(r, side, c - 0.25, 0.75 + d, c + 0.25, 1.25 + d)
            fur.chair(k, far, _OPP[side])


def _place_coffee_table(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    got = fur.centre_slot(room, zones, placed, U(0.8, 1.2), U(0.5, 0.7))
    if got:
        placed.append(got[0])
        fur.table(k, got[0], h=U(0.4, 0.45))


def _place_shelf(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    got = fur.wall_slot(room, zones, placed, U(0.8, 1.2), U(0.3, 0.4))
    if got:
        placed.append(got[0])
        fur.shelf(k, *got)


def _place_cabinet(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    got = fur.wall_slot(room, zones, placed, U(0.8, 1.2), U(0.45, 0.6))
    if got:
        placed.append(got[0])
        fur.cabinet(k, *got)


def _place_sofa(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    got = fur.wall_slot(room, zones, placed, U(1.6, 2.2), U(0.8, 0.9))
    if got:
        placed.append(got[0])
        fur.sofa(k, *got)


def _place_chair(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    got = fur.wall_slot(room, zones, placed, 0.5, 0.5)
    if got:
        placed.append(got[0])
        fur.chair(k, got[0], got[1])


def _place_plant(fur: _Furnisher, k: int, room: Rect, zones, placed) -> None:
    U = fur.rng.uniform
    s = U(0.5, 0.8)
    got = fur.wall_slot(room, zones, placed, s, s, corner=True)
    if got:
        placed.append(got[0])
        fur.plant(k, got[0])


#: Item kind of a room's plan -> the function that places one item of it.
_PLACERS: dict[str, Callable[[_Furnisher, int, Rect, list[Rect], list[Rect]], None]] = {
    "desk_group": _place_desk_group,
    "desk_cluster": _place_desk_cluster,
    "table_group": _place_table_group,
    "coffee_table": _place_coffee_table,
    "shelf": _place_shelf,
    "cabinet": _place_cabinet,
    "sofa": _place_sofa,
    "chair": _place_chair,
    "plant": _place_plant,
}
