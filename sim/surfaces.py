"""Walls, floors, ceilings and door frames of a generated office building, with the
texture tile each panel requests (a stage of :mod:`sim.building`).

Walls are centred on the lines between spaces (exterior walls lie inside the
footprint), ``wall_thickness_m`` thick, from the floor to the ceiling at
``wall_height`` (one height per building). Their solid is computed as a union
of rectangles on a compressed grid, so corners and T-junctions have no
overlapping or coplanar faces; faces are emitted where solid meets free space,
split into panels of at most ``panel_m``. Door openings have height
``door_height_m`` with a lintel above and thin ``door_frame`` jambs and head
(``FRAME_W``, ``FRAME_H``, standing ``FRAME_PROUD`` out of each wall face) that
sit *outside* the clear opening; a threshold floor quad fills the opening.

Textures. Every visible panel (a piece of wall face of at most ``panel_m``, a
floor or ceiling panel) requests its own tile from :mod:`sim.textures` (see
``texture_richness`` and ``texture_repetition``); furniture does the same in
:mod:`sim.furniture`. Wall tops (hidden under the ceiling) and the wall faces
inside door openings (hidden behind the jambs) share one flat tile.
"""

from __future__ import annotations

import math

import numpy as np

from .building_config import FRAME_H, FRAME_PROUD, FRAME_W, BuildingConfig
from .floorplan import Rect, _DoorSpec, _Plan, _shared, _Space
from .geometry import MeshBuilder
from .textures import TextureRequests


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

    # Tops: per column runs of solid cells, merged across identical neighboring columns.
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
