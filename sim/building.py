"""Procedurally generated office buildings: floor plan, walls, doors, furniture, textures.

:func:`generate_building` turns a seed and a :class:`BuildingConfig` into a
:class:`~sim.scene.Building` (frames and units as in :mod:`sim.scene`: metres,
x east, y north, z up, floor at z = 0, building in ``[0, width] x [0, depth]``).

Floor plan. The footprint's sides are sampled from ``footprint_m``. A *spine*
corridor runs along the long axis; where the rooms on one side of it would be
deeper than about 7.5 m, *branch* corridors leave the spine at right angles,
about ``branch_spacing_m`` apart, up to the exterior wall. The blocks between
corridors are cut into rooms by a randomized guillotine (BSP) split that
prefers cuts keeping every room on a corridor: offices (about
``office_size_m`` a side), conference rooms, open areas, storage rooms and
one lobby on the spine. Every space, corridors included, is a
:class:`~sim.scene.Room` whose rectangle is its *clear floor* (inside the
walls); a branch corridor's rectangle reaches across the spine's wall line to
the spine's clear edge, so corridor rectangles touch but never overlap.

Walls and doors. Walls are centred on the lines between spaces (exterior walls
lie inside the footprint), ``wall_thickness_m`` thick, from the floor to the
ceiling at ``wall_height`` (one height per building). Their solid is computed
as a union of rectangles on a compressed grid, so corners and T-junctions have
no overlapping or coplanar faces; faces are emitted where solid meets free
space, split into panels of at most ``panel_m``. Doors (:class:`~sim.scene.Door`)
are openings of clear width ``door_width_m`` and height ``door_height_m`` with a
lintel above and thin ``door_frame`` jambs and head that sit *outside* the
clear opening. Every room gets one door towards the corridors (directly or
through a neighbouring room), lobbies, conference rooms and open areas may get
a second one, so the door graph is a connected tree plus a few loops. Where a
branch corridor meets the spine there is no wall: that junction is recorded as
a :class:`~sim.scene.Door` whose ``width`` is the branch's clear width and that
has no frame (both its rooms are corridors).

Furniture (class names from :data:`~sim.scene.SEMANTIC_CLASSES`) is placed per
room kind, the expected number of items scaled by ``clutter``: along walls
(desks with chairs, shelves, cabinets, sofas, plants in corners) and in room
centres (tables with chairs, desk clusters). No item (nor its chairs) comes
within ``door_clearance_m`` of a door opening on either side
(:func:`door_clear_zone`), items keep ``walk_clearance_m`` from each other, and
centre items keep it from the walls; wall items either touch a side wall or
keep that clearance from it. Corridors only get slim items along walls that
leave at least ``CORRIDOR_CLEAR_M`` free.

Textures. Every visible panel (a piece of wall face of at most ``panel_m``, a
floor or ceiling panel, a large furniture face, otherwise a whole furniture
item) requests its own tile from :mod:`sim.textures`; see
``texture_richness`` and ``texture_repetition``. Wall tops (hidden under the
ceiling) and the wall faces inside door openings (hidden behind the jambs)
share one flat tile.

Determinism: one ``np.random.SeedSequence(seed)`` spawns a child generator per
stage; same seed and config give identical bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import ConfigError, check_pair, check_range, to_dict
from .geometry import MeshBuilder
from .scene import Building, Door, Room
from .textures import TextureRequests, build_tiles, sample_palette

#: Bump whenever the generator's output for a given seed and config changes.
GENERATOR_VERSION = "1"

#: Door jamb thickness along the wall (m), outside the clear opening.
FRAME_W = 0.05
#: Door head thickness (m), above the clear opening height.
FRAME_H = 0.05
#: How far the door frame stands out of each wall face (m).
FRAME_PROUD = 0.015
#: Free width a corridor keeps next to slim items along its walls (m).
CORRIDOR_CLEAR_M = 1.2
#: Smallest room side (m).
MIN_ROOM_SIDE = 2.4
#: Rooms of one side of the spine deeper than this get branch corridors (m).
MAX_SINGLE_DEPTH = 7.5
#: Faces of furniture larger than this (m^2) get their own tile; smaller ones
#: share their item's tile.
BIG_FACE_M2 = 0.4
ROOM_KINDS = ("office", "conference", "open_area", "storage", "lobby", "corridor")

_EPS = 1e-6
Rect = tuple[float, float, float, float]  # (x0, y0, x1, y1), metres


@dataclass(frozen=True)
class BuildingConfig:
    """Everything that shapes a generated building (see the module docstring)."""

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


def door_clear_zone(door: Door, wall_thickness: float, clearance: float) -> Rect:
    """``(xmin, ymin, xmax, ymax)`` that furniture stays out of: the door's opening
    (clear width plus jambs, through the wall) grown by ``clearance`` on every side."""
    half = door.width / 2 + FRAME_W + clearance
    across = wall_thickness / 2 + clearance
    if door.axis == "x":
        return (door.x - half, door.y - across, door.x + half, door.y + across)
    return (door.x - across, door.y - half, door.x + across, door.y + half)


# =========================================================================== plan


def _r2(v: float) -> float:
    return round(float(v), 2)


@dataclass
class _Space:
    kind: str
    rect: Rect  #: partition rectangle: wall centre lines (or the footprint border)
    touch: frozenset = frozenset()  #: canonical sides lying on a corridor (plan stage only)


def _bsp(rng, rect: Rect, touch: frozenset, cfg: BuildingConfig) -> list[_Space]:
    """Randomized guillotine split of a block into rooms (canonical coordinates)."""
    lo, hi = cfg.office_size_m
    out: list[_Space] = []
    stack = [(rect, touch)]
    while stack:
        r, tch = stack.pop()
        w, h = r[2] - r[0], r[3] - r[1]
        big, small = max(w, h), min(w, h)
        if big <= rng.uniform(lo, hi) + 0.5 and small >= MIN_ROOM_SIDE:
            out.append(_Space("", r, tch))
            continue
        if 4.5 <= small and big <= 9.0 and big / small <= 2.0 and rng.random() < 0.25:
            out.append(_Space("conference", r, tch))
            continue
        if 6.0 <= small and big <= 16.0 and big / small <= 2.5 and rng.random() < 0.3:
            out.append(_Space("open_area", r, tch))
            continue
        cuts = []  # (axis, children touches, length)
        if w >= 2 * MIN_ROOM_SIDE:
            cuts.append(("x", (tch - {"E"}, tch - {"W"}), w))
        if h >= 2 * MIN_ROOM_SIDE:
            cuts.append(("y", (tch - {"N"}, tch - {"S"}), h))
        good = [c for c in cuts if not tch or (c[1][0] and c[1][1])]
        if good:
            cuts = good
        elif big <= 9.0:
            cuts = []
        if not cuts:
            out.append(_Space("", r, tch))
            continue
        cuts.sort(key=lambda c: -c[2])  # across the longer side first
        axis, (t0, t1), length = cuts[0] if len(cuts) == 1 or rng.random() < 0.85 else cuts[1]
        if rng.random() < 0.7 and length - hi >= MIN_ROOM_SIDE:
            cut = rng.uniform(lo, min(hi, length - MIN_ROOM_SIDE))
            if rng.random() < 0.5:
                cut = length - cut
        else:
            cut = rng.uniform(MIN_ROOM_SIDE, length - MIN_ROOM_SIDE)
        if axis == "x":
            c = _r2(r[0] + cut)
            stack += [((r[0], r[1], c, r[3]), t0), ((c, r[1], r[2], r[3]), t1)]
        else:
            c = _r2(r[1] + cut)
            stack += [((r[0], r[1], r[2], c), t0), ((r[0], c, r[2], r[3]), t1)]
    for s in out:
        if not s.kind:
            w, h = s.rect[2] - s.rect[0], s.rect[3] - s.rect[1]
            big, small, area = max(w, h), min(w, h), w * h
            if area < 7.5 or (small < 2.6 and area < 12.0):
                s.kind = "storage"
            elif big <= 6.0:
                s.kind = "storage" if rng.random() < 0.08 else "office"
            elif area <= 70.0 and big / small <= 2.2:
                s.kind = "conference"
            else:
                s.kind = "open_area"
    return out


def _shared(a: Rect, b: Rect) -> tuple[str, float, float, float] | None:
    """Shared boundary of two partition rectangles: ``(axis, c, s0, s1)`` with ``axis`` the
    direction the wall runs ("x": the line y = c, "y": the line x = c)."""
    for ia, ib in ((2, 0), (0, 2)):
        if abs(a[ia] - b[ib]) < _EPS:  # vertical line x = c
            s0, s1 = max(a[1], b[1]), min(a[3], b[3])
            if s1 - s0 > _EPS:
                return ("y", a[ia], s0, s1)
    for ia, ib in ((3, 1), (1, 3)):
        if abs(a[ia] - b[ib]) < _EPS:  # horizontal line y = c
            s0, s1 = max(a[0], b[0]), min(a[2], b[2])
            if s1 - s0 > _EPS:
                return ("x", a[ia], s0, s1)
    return None


def _door_need(w: float, t: float) -> float:
    """Shortest shared wall that can hold a door of clear width ``w``."""
    return w + 2 * FRAME_W + t + 0.2


def _block_ok(rooms: list[_Space], corridors: list[Rect], need: float) -> bool:
    """Every room of a block reaches a corridor through walls long enough for a door."""
    n = len(rooms)
    reached = [any((s := _shared(r.rect, c)) is not None and s[3] - s[2] >= need for c in corridors)
               for r in rooms]
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if reached[i]:
                continue
            for j in range(n):
                s = _shared(rooms[i].rect, rooms[j].rect) if reached[j] else None
                if s is not None and s[3] - s[2] >= need:
                    reached[i] = changed = True
                    break
    return all(reached)


@dataclass
class _Plan:
    width: float
    depth: float
    t: float
    height: float
    spaces: list[_Space]
    junctions: list[tuple[int, int]]  #: (spine, branch) space indices


def _plan(rng, cfg: BuildingConfig) -> _Plan:
    """Floor plan in the canonical frame (u along the long side L, v across, M), then
    mapped to the world with random flips."""
    wx = _r2(rng.uniform(*cfg.footprint_m))
    wy = _r2(rng.uniform(*cfg.footprint_m))
    t = _r2(rng.uniform(*cfg.wall_thickness_m))
    height = _r2(rng.uniform(*cfg.wall_height_m))
    swap = wy > wx
    L, M = (wy, wx) if swap else (wx, wy)
    need = _door_need(cfg.door_width_m[1], t)

    spaces: list[_Space] = []
    corridors: list[Rect] = []
    junctions: list[tuple[int, int]] = []
    cw = _r2(rng.uniform(*cfg.corridor_width_m))
    avail = M - (cw + t)
    if avail < 2 * 3.2:  # single-loaded: spine along one exterior wall
        if rng.random() < 0.5:
            v0, v1 = 0.0, _r2(cw + 1.5 * t)
        else:
            v0, v1 = _r2(M - cw - 1.5 * t), M
    else:
        south = float(np.clip(rng.uniform(0.35, 0.65) * avail, 3.2, avail - 3.2))
        v0 = _r2(south)
        v1 = _r2(v0 + cw + t)
    spaces.append(_Space("corridor", (0.0, v0, L, v1)))
    corridors.append(spaces[0].rect)

    sides = []  # (v range, spine side letter)
    if v0 > 0:
        sides.append(((0.0, v0), "N"))
    if v1 < M:
        sides.append(((v1, M), "S"))
    blocks: list[tuple[Rect, frozenset]] = []
    for (a, b), spine_side in sides:
        depth = b - a
        if depth <= MAX_SINGLE_DEPTH:
            blocks.append(((0.0, a, L, b), frozenset({spine_side})))
            continue
        u = 0.0
        first = _r2(rng.uniform(4.5, 9.0))
        edges = []  # block u-ranges
        while True:
            bw = _r2(rng.uniform(*cfg.corridor_width_m) + t)
            if L - (u + first) - bw < 4.5:
                break
            edges.append((u, _r2(u + first)))
            ub0, ub1 = _r2(u + first), _r2(u + first + bw)
            spaces.append(_Space("corridor", (ub0, a, ub1, b)))
            corridors.append(spaces[-1].rect)
            junctions.append((0, len(spaces) - 1))
            u = ub1
            first = _r2(rng.uniform(*cfg.branch_spacing_m))
        edges.append((u, L))
        for k, (u0, u1) in enumerate(edges):
            tch = {spine_side}
            if k > 0:
                tch.add("W")
            if k < len(edges) - 1:
                tch.add("E")
            blocks.append(((u0, a, u1, b), frozenset(tch)))

    for rect, tch in blocks:
        for _ in range(12):
            rooms = _bsp(rng, rect, tch, cfg)
            if _block_ok(rooms, corridors, need):
                break
        else:
            rooms = [_Space("open_area", rect, tch)]
        spaces.extend(rooms)

    # One lobby: the largest room on the spine (up to 100 m^2 when there is a choice).
    on_spine = []
    for i, s in enumerate(spaces):
        if s.kind == "corridor":
            continue
        sh = _shared(s.rect, spaces[0].rect)
        if sh and sh[3] - sh[2] >= need:
            w, h = s.rect[2] - s.rect[0], s.rect[3] - s.rect[1]
            on_spine.append((w * h <= 100.0, w * h, -i))
    if on_spine:
        spaces[-max(on_spine)[2]].kind = "lobby"

    # Canonical -> world: random flips, then the swap that puts u along the long side.
    fu, fv = rng.random() < 0.5, rng.random() < 0.5

    def tf(r: Rect) -> Rect:
        u0, v0_, u1, v1_ = r
        if fu:
            u0, u1 = _r2(L - u1), _r2(L - u0)
        if fv:
            v0_, v1_ = _r2(M - v1_), _r2(M - v0_)
        return (v0_, u0, v1_, u1) if swap else (u0, v0_, u1, v1_)

    for s in spaces:
        s.rect = tf(s.rect)
        s.touch = frozenset()
    return _Plan(wx, wy, t, height, spaces, junctions)


def _clear_rects(plan: _Plan) -> list[Rect]:
    """Clear floor rectangle of each space (inside its walls); a branch corridor reaches
    across the junction wall line to the spine's clear edge."""
    W, D, t = plan.width, plan.depth, plan.t
    out = []
    for s in plan.spaces:
        x0, y0, x1, y1 = s.rect
        out.append([x0 + (t if x0 <= _EPS else t / 2), y0 + (t if y0 <= _EPS else t / 2),
                    x1 - (t if x1 >= W - _EPS else t / 2), y1 - (t if y1 >= D - _EPS else t / 2)])
    for sp, br in plan.junctions:
        axis, c, _, _ = _shared(plan.spaces[sp].rect, plan.spaces[br].rect)
        r = out[br]
        if axis == "x":  # horizontal line y = c
            if r[1] > c:
                r[1] = c - t / 2
            else:
                r[3] = c + t / 2
        else:
            if r[0] > c:
                r[0] = c - t / 2
            else:
                r[2] = c + t / 2
    return [tuple(round(v, 6) for v in r) for r in out]


@dataclass
class _DoorSpec:
    x: float
    y: float
    width: float
    axis: str
    rooms: tuple[int, int]
    line: float
    along: float  #: centre coordinate along the wall
    framed: bool


def _place_doors(rng, plan: _Plan, cfg: BuildingConfig) -> list[_DoorSpec]:
    spaces, t = plan.spaces, plan.t
    n = len(spaces)
    is_corr = [s.kind == "corridor" for s in spaces]
    adj: list[list[tuple[int, tuple]]] = [[] for _ in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            sh = _shared(spaces[i].rect, spaces[j].rect)
            if sh is not None:
                adj[i].append((j, sh))
                adj[j].append((i, sh))

    doors: list[_DoorSpec] = []
    on_line: dict[tuple[str, float], list[tuple[float, float]]] = {}

    def add(i, j, sh, width, framed, centre):
        axis, c, _, _ = sh
        x, y = (centre, c) if axis == "x" else (c, centre)
        doors.append(_DoorSpec(round(x, 6), round(y, 6), width, axis, (i, j), c, centre, framed))
        on_line.setdefault((axis, round(c, 6)), []).append((centre, width / 2 + FRAME_W))

    for sp, br in plan.junctions:  # open corridor junctions
        sh = _shared(spaces[sp].rect, spaces[br].rect)
        w = round(sh[3] - sh[2] - t, 6)
        add(sp, br, sh, w, False, round((sh[2] + sh[3]) / 2, 6))

    def try_door(i, j, sh, prefer_end: bool) -> bool:
        axis, c, s0, s1 = sh
        w = _r2(rng.uniform(*cfg.door_width_m))
        half = w / 2 + FRAME_W
        lo, hi = s0 + t / 2 + 0.1 + half, s1 - t / 2 - 0.1 - half
        if hi < lo:
            return False
        taken = on_line.get((axis, round(c, 6)), [])
        for k in range(20):
            if prefer_end and k < 10:
                off = rng.uniform(0.0, 0.3)
                centre = lo + off if rng.random() < 0.5 else hi - off
            else:
                centre = rng.uniform(lo, hi)
            centre = round(min(max(centre, lo), hi), 3)
            if all(abs(centre - oc) >= half + oh + 0.4 for oc, oh in taken):
                add(i, j, sh, w, True, centre)
                return True
        return False

    need = _door_need(cfg.door_width_m[1], t)
    connected = [is_corr[i] for i in range(n)]
    partner: list[set[int]] = [set() for _ in range(n)]
    progress = True
    while progress and not all(connected):
        progress = False
        for i in range(n):
            if connected[i]:
                continue
            cands = [(j, sh) for j, sh in adj[i] if connected[j] and sh[3] - sh[2] >= need]
            if not cands:
                continue
            corr = [c for c in cands if is_corr[c[0]]]
            pool = corr or cands
            if rng.random() < 0.5:
                pool = [max(pool, key=lambda c: c[1][3] - c[1][2])]
            order = rng.permutation(len(pool))
            for k in order:
                j, sh = pool[int(k)]
                if try_door(i, j, sh, spaces[i].kind in ("office", "storage")):
                    connected[i] = progress = True
                    partner[i].add(j)
                    partner[j].add(i)
                    break
    if not all(connected):
        bad = [i for i in range(n) if not connected[i]]
        raise RuntimeError(f"floor plan bug: rooms {bad} cannot be reached")

    for i in range(n):  # second doors make loops
        kind = spaces[i].kind
        p = {"lobby": 1.0, "conference": 0.5, "open_area": 0.6}.get(kind, 0.0)
        if p == 0.0 or rng.random() >= p:
            continue
        cands = [(j, sh) for j, sh in adj[i] if sh[3] - sh[2] >= need
                 and (j not in partner[i] or kind == "lobby")
                 and (is_corr[j] or spaces[j].kind in ("open_area", "lobby", "conference"))]
        for k in rng.permutation(len(cands)):
            j, sh = cands[int(k)]
            if try_door(i, j, sh, False):
                partner[i].add(j)
                partner[j].add(i)
                break
    return doors


# =========================================================================== geometry
def _panels(a: float, b: float, panel: float) -> list[tuple[float, float]]:
    n = max(1, math.ceil((b - a) / panel - 1e-6))
    e = np.linspace(a, b, n + 1)
    return [(float(e[k]), float(e[k + 1])) for k in range(n)]


def _vpanels(z0: float, z1: float, panel: float) -> list[tuple[float, float]]:
    n = max(1, math.ceil((z1 - z0) / panel - 0.25))
    e = np.linspace(z0, z1, n + 1)
    return [(float(e[k]), float(e[k + 1])) for k in range(n)]


class _Styles:
    """Per-room surface styles (texture kinds and tones)."""

    def __init__(self, rng, spaces: list[_Space]):
        self.wall, self.floor, self.ceiling, self.tone = [], [], [], []
        for s in spaces:
            k = s.kind
            self.tone.append(int(rng.integers(0, 1 << 16)))
            paper = k in ("office", "conference", "lobby") and rng.random() < 0.2
            self.wall.append("wallpaper" if paper else "plaster")
            floors = {
                "office": (("carpet", 0.7), ("wood", 0.3)),
                "conference": (("carpet", 0.6), ("wood", 0.4)),
                "open_area": (("carpet", 0.6), ("floor_tiles", 0.4)),
                "storage": (("floor_tiles", 1.0),),
                "lobby": (("floor_tiles", 0.6), ("wood", 0.4)),
                "corridor": (("floor_tiles", 0.6), ("carpet", 0.4)),
            }[k]
            kinds, p = zip(*floors, strict=True)
            self.floor.append(str(kinds[int(rng.choice(len(kinds), p=p))]))
            plain = k == "lobby" or rng.random() < 0.15
            self.ceiling.append("plaster" if plain else "ceiling_tiles")


def _walls(mb: MeshBuilder, req: TextureRequests, rng, plan: _Plan, clear: list[Rect],
           doors: list[_DoorSpec], styles: _Styles, cfg: BuildingConfig, hidden: int) -> None:
    """Wall solid on a compressed grid; emit its faces (panels) and tops."""
    W, D, t, H = plan.width, plan.depth, plan.t, plan.height
    hd = cfg.door_height_m + FRAME_H  # top of the rough opening
    spaces = plan.spaces
    solid: list[Rect] = [(0, 0, W, t), (0, D - t, W, D), (0, 0, t, D), (W - t, 0, W, D)]
    n = len(spaces)
    for i in range(n):
        for j in range(i + 1, n):
            if spaces[i].kind == "corridor" and spaces[j].kind == "corridor":
                continue
            sh = _shared(spaces[i].rect, spaces[j].rect)
            if sh is None:
                continue
            axis, c, s0, s1 = sh
            if axis == "x":
                solid.append((s0 - t / 2, c - t / 2, s1 + t / 2, c + t / 2))
            else:
                solid.append((c - t / 2, s0 - t / 2, c + t / 2, s1 + t / 2))
    holes: list[Rect] = []
    for d in doors:
        if not d.framed:
            continue
        half = d.width / 2 + FRAME_W
        if d.axis == "x":
            holes.append((d.along - half, d.line - t / 2, d.along + half, d.line + t / 2))
        else:
            holes.append((d.line - t / 2, d.along - half, d.line + t / 2, d.along + half))

    allr = solid + holes + list(clear)
    xs = np.unique(np.round([v for r in allr for v in (r[0], r[2])] + [0.0, W], 6))
    ys = np.unique(np.round([v for r in allr for v in (r[1], r[3])] + [0.0, D], 6))
    xs = xs[(xs >= 0) & (xs <= W)]
    ys = ys[(ys >= 0) & (ys <= D)]

    def idx(r):
        r = np.round(r, 6)
        return (int(np.searchsorted(xs, max(r[0], 0.0))), int(np.searchsorted(ys, max(r[1], 0.0))),
                int(np.searchsorted(xs, min(r[2], W))), int(np.searchsorted(ys, min(r[3], D))))

    up = np.zeros((len(xs) - 1, len(ys) - 1), bool)
    for r in solid:
        i0, j0, i1, j1 = idx(r)
        up[i0:i1, j0:j1] = True
    low = up.copy()
    for r in holes:
        i0, j0, i1, j1 = idx(r)
        low[i0:i1, j0:j1] = False
    sid = np.full(up.shape, -1, np.int64)
    for k, r in enumerate(clear):
        i0, j0, i1, j1 = idx(r)
        sid[i0:i1, j0:j1] = k

    # Per-room wall panel tiles: posters and whiteboards now and then.
    def wall_tile(space: int, full: bool) -> int:
        if space < 0:
            return hidden
        kind = styles.wall[space]
        if full:
            room = spaces[space].kind
            pb = {"conference": 0.2, "office": 0.06, "open_area": 0.08}.get(room, 0.0)
            pp = {"corridor": 0.12, "lobby": 0.15, "storage": 0.0}.get(room, 0.08)
            r = rng.random()
            kind = "whiteboard" if r < pb else "poster" if r < pb + pp else kind
        return req.add(kind, group="wall", tone=styles.tone[space])

    # Vertical faces: along grid lines between columns (x = const) and rows (y = const).
    for axis in ("y", "x"):
        U, Lw, S = (up, low, sid) if axis == "y" else (up.T, low.T, sid.T)
        coords, along = (xs, ys) if axis == "y" else (ys, xs)
        fu = U[:-1].astype(np.int8) - U[1:].astype(np.int8)  # +1: free on the + side
        fl = Lw[:-1].astype(np.int8) - Lw[1:].astype(np.int8)
        typ = np.where((fu != 0) & (fl != 0), 1, np.where(fl != 0, 2, np.where(fu != 0, 3, 0)))
        if np.any((fu != 0) & (fl != 0) & (fu != fl)):
            raise RuntimeError("wall geometry bug: opposite faces in the two layers")
        orient = np.where(fl != 0, fl, fu)
        free_sid = np.where(orient > 0, S[1:], S[:-1])
        key = np.where(typ > 0, typ * 4 + (orient + 1), 0)
        for li in range(key.shape[0]):
            row = key[li]
            if not row.any():
                continue
            c = float(coords[li + 1])
            ids = free_sid[li]
            brk = np.flatnonzero((row[1:] != row[:-1]) | (ids[1:] != ids[:-1])) + 1
            starts = np.concatenate([[0], brk])
            ends = np.concatenate([brk, [len(row)]])
            for a, b in zip(starts, ends, strict=True):
                if row[a] == 0:
                    continue
                ty, o, space = int(typ[li, a]), int(orient[li, a]), int(ids[a])
                z0, z1 = {1: (0.0, H), 2: (0.0, hd), 3: (hd, H)}[ty]
                s0, s1 = float(along[a]), float(along[b])
                for p0, p1 in _panels(s0, s1, cfg.panel_m):
                    for q0, q1 in _vpanels(z0, z1, cfg.panel_m):
                        tile = wall_tile(space, ty == 1)
                        _vquad(mb, axis, c, p0, p1, q0, q1, o, "wall", tile)

    # Tops: per column runs of solid cells, merged across identical neighbouring columns.
    open_runs: dict[tuple[int, int], int] = {}
    tops: list[tuple[int, int, int, int]] = []
    for i in range(up.shape[0] + 1):
        runs = set()
        if i < up.shape[0]:
            col = np.concatenate([[False], up[i], [False]])
            dd = np.flatnonzero(col[1:] != col[:-1])
            runs = {(int(dd[k]), int(dd[k + 1])) for k in range(0, len(dd), 2)}
        for r in sorted(set(open_runs) - runs):
            tops.append((open_runs.pop(r), r[0], i, r[1]))
        for r in sorted(runs - set(open_runs)):
            open_runs[r] = i
    for i0, j0, i1, j1 in tops:
        x0, x1, y0, y1 = float(xs[i0]), float(xs[i1]), float(ys[j0]), float(ys[j1])
        mb.add_quad((x0, y0, H), (x1, y0, H), (x1, y1, H), (x0, y1, H), "wall", hidden)


def _vquad(mb, axis, c, s0, s1, z0, z1, orient, cls, tile) -> None:
    """Vertical quad on the line (axis "y": x = c, running along y; "x": y = c) facing
    the + side of the line if ``orient > 0``, counter-clockwise seen from its front."""
    if axis == "y":
        if orient > 0:
            mb.add_quad((c, s0, z0), (c, s1, z0), (c, s1, z1), (c, s0, z1), cls, tile)
        else:
            mb.add_quad((c, s1, z0), (c, s0, z0), (c, s0, z1), (c, s1, z1), cls, tile)
    else:
        if orient > 0:
            mb.add_quad((s1, c, z0), (s0, c, z0), (s0, c, z1), (s1, c, z1), cls, tile)
        else:
            mb.add_quad((s0, c, z0), (s1, c, z0), (s1, c, z1), (s0, c, z1), cls, tile)


def _floors_ceilings(mb, req, plan: _Plan, clear: list[Rect], styles: _Styles, cfg) -> None:
    H = plan.height
    for k, (x0, y0, x1, y1) in enumerate(clear):
        for a0, a1 in _panels(x0, x1, cfg.panel_m):
            for b0, b1 in _panels(y0, y1, cfg.panel_m):
                f = req.add(styles.floor[k], group="floor", tone=styles.tone[k])
                mb.add_quad((a0, b0, 0.0), (a1, b0, 0.0), (a1, b1, 0.0), (a0, b1, 0.0), "floor", f)
                c = req.add(styles.ceiling[k], group="ceiling", tone=styles.tone[k] // 7)
                mb.add_quad((a0, b1, H), (a1, b1, H), (a1, b0, H), (a0, b0, H), "ceiling", c)


def _door_frames(mb, req, plan: _Plan, doors: list[_DoorSpec], cfg) -> None:
    t = plan.t
    dh = cfg.door_height_m
    for d in doors:
        if not d.framed:
            continue
        tile = req.add("door_frame", group="door_frame")
        h = d.width / 2
        a, n0, n1 = d.along, d.line - t / 2 - FRAME_PROUD, d.line + t / 2 + FRAME_PROUD
        top = dh + FRAME_H
        parts = [(a - h - FRAME_W, a - h, 0.0, top), (a + h, a + h + FRAME_W, 0.0, top),
                 (a - h, a + h, dh, dh + FRAME_H)]
        for s0, s1, z0, z1 in parts:
            if d.axis == "x":
                mb.add_box((s0, n0, z0), (s1, n1, z1), "door_frame", tile)
            else:
                mb.add_box((n0, s0, z0), (n1, s1, z1), "door_frame", tile)
        # Threshold: the floor through the wall opening.
        s0, s1 = a - h - FRAME_W, a + h + FRAME_W
        m0, m1 = d.line - t / 2, d.line + t / 2
        if d.axis == "x":
            mb.add_quad((s0, m0, 0.0), (s1, m0, 0.0), (s1, m1, 0.0), (s0, m1, 0.0), "floor", tile)
        else:
            mb.add_quad((m0, s0, 0.0), (m1, s0, 0.0), (m1, s1, 0.0), (m0, s1, 0.0), "floor", tile)


# =========================================================================== furniture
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
                self._place(item, k, room, zones, placed)

    def _place(self, item: str, k: int, room: Rect, zones, placed) -> None:
        U = self.rng.uniform
        if item == "desk_group":
            w, d = U(1.2, 1.6), U(0.6, 0.75)
            got = self.wall_slot(room, zones, placed, w, d + 0.75)
            if got:
                r, side = got
                placed.append(r)
                self.desk(k, _to_world(r, side, 0, 0, w, d), side)
                seat = _to_world(r, side, w / 2 - 0.25, d + 0.15, w / 2 + 0.25, d + 0.65)
                self.chair(k, seat, _OPP[side])
        elif item == "desk_cluster":
            pairs = 2 if self.rng.random() < 0.6 else 1
            w, d = U(1.2, 1.5), U(0.65, 0.75)
            got = self.centre_slot(room, zones, placed, pairs * w, 2 * d + 1.3)
            if got:
                r, side = got
                placed.append(r)
                for p in range(pairs):
                    a0 = p * w
                    self.desk(k, _to_world(r, side, a0, 0.65, a0 + w, 0.65 + d), _OPP[side])
                    self.desk(k, _to_world(r, side, a0, 0.65 + d, a0 + w, 0.65 + 2 * d), side)
                    c = a0 + w / 2
                    self.chair(k, _to_world(r, side, c - 0.25, 0.05, c + 0.25, 0.55), side)
                    far = _to_world(r, side, c - 0.25, 0.75 + 2 * d, c + 0.25, 1.25 + 2 * d)
                    self.chair(k, far, _OPP[side])
        elif item == "table_group":
            span = max(room[2] - room[0], room[3] - room[1]) - 2 * self.gap
            w = min(U(1.6, 3.2), span)
            d = U(0.9, 1.2)
            m = int((w - 0.2) // 0.7)
            if w < 1.2 or m < 1:
                return
            got = self.centre_slot(room, zones, placed, w, d + 1.3)
            if got:
                r, side = got
                placed.append(r)
                self.table(k, _to_world(r, side, 0, 0.65, w, 0.65 + d))
                for q in range(m):
                    c = w * (q + 0.5) / m
                    self.chair(k, _to_world(r, side, c - 0.25, 0.05, c + 0.25, 0.55), side)
                    far = _to_world(r, side, c - 0.25, 0.75 + d, c + 0.25, 1.25 + d)
                    self.chair(k, far, _OPP[side])
        elif item == "coffee_table":
            got = self.centre_slot(room, zones, placed, U(0.8, 1.2), U(0.5, 0.7))
            if got:
                placed.append(got[0])
                self.table(k, got[0], h=U(0.4, 0.45))
        elif item == "shelf":
            got = self.wall_slot(room, zones, placed, U(0.8, 1.2), U(0.3, 0.4))
            if got:
                placed.append(got[0])
                self.shelf(k, *got)
        elif item == "cabinet":
            got = self.wall_slot(room, zones, placed, U(0.8, 1.2), U(0.45, 0.6))
            if got:
                placed.append(got[0])
                self.cabinet(k, *got)
        elif item == "sofa":
            got = self.wall_slot(room, zones, placed, U(1.6, 2.2), U(0.8, 0.9))
            if got:
                placed.append(got[0])
                self.sofa(k, *got)
        elif item == "chair":
            got = self.wall_slot(room, zones, placed, 0.5, 0.5)
            if got:
                placed.append(got[0])
                self.chair(k, got[0], got[1])
        elif item == "plant":
            s = U(0.5, 0.8)
            got = self.wall_slot(room, zones, placed, s, s, corner=True)
            if got:
                placed.append(got[0])
                self.plant(k, got[0])


# =========================================================================== entry points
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
        # Every zone reaching into the room, also of doors in a neighbouring wall.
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
