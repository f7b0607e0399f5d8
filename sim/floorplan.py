"""Floor plan and doors of a generated office building (the first stages of :mod:`sim.building`).

Frames and units as in :mod:`sim.scene`: metres, x east, y north, building in
``[0, width] x [0, depth]``. Rectangles are ``(x0, y0, x1, y1)``.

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

Doors. Doors (:class:`~sim.scene.Door`) are openings of clear width
``door_width_m`` placed on the walls between spaces, with thin jambs
(``FRAME_W``) *outside* the clear opening. Every room gets one door towards
the corridors (directly or through a neighboring room), lobbies, conference
rooms and open areas may get a second one, so the door graph is a connected
tree plus a few loops. Where a branch corridor meets the spine there is no
wall: that junction is recorded as a door whose ``width`` is the branch's clear
width and that has no frame (both its rooms are corridors).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .building_config import FRAME_W, MIN_ROOM_SIDE, BuildingConfig

#: Rooms of one side of the spine deeper than this get branch corridors (m).
MAX_SINGLE_DEPTH = 7.5
ROOM_KINDS = ("office", "conference", "open_area", "storage", "lobby", "corridor")

_EPS = 1e-6
Rect = tuple[float, float, float, float]  # (x0, y0, x1, y1), metres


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
