"""Procedural texture tiles for building surfaces, generated in vectorized batches.

A *tile* is one square RGB texture, ``(S, S, 3)`` uint8, that covers one surface
panel of about 2 m (a piece of wall face, floor, ceiling or a furniture face).
Tile rows run top to bottom (``v``), columns left to right (``u``), as in
:mod:`sim.scene`.

The generator collects one request per panel in :class:`TextureRequests`
(a tile *kind* such as ``"plaster"`` and a palette *tone*), then
:func:`build_tiles` renders all of them at once, kind by kind, in batches:
noise comes from small random grids upsampled with a fixed cubic
interpolation matrix (``A @ G @ A.T``), shapes from broadcast masks. Nothing
loops over pixels in Python; only whiteboard marker strokes use ``cv2``
drawing, a handful of polylines per whiteboard tile.

Two knobs shape the result (see :func:`build_tiles`):

* ``richness`` in [0, 1]: every tile is ``base + richness * (detail - base)``
  where ``base`` is the tile's constant colour. 0 gives flat paint (each tile
  one constant colour: textureless surfaces), 1 full detail.
* ``repetition`` in [0, 1]: the share of panels (exact, per surface group)
  that reuse one shared, internally repetitive tile (checker, brick or
  stripes), a known failure mode for structure from motion.

All randomness comes from the ``np.random.Generator`` passed in.
"""

from __future__ import annotations

import colorsys
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import cv2
import numpy as np

#: Tile kinds and the palette family each takes its base colour from.
KIND_FAMILY: dict[str, str] = {
    "flat": "hidden",  # constant grey, for surfaces never seen from inside (wall tops)
    "plaster": "wall",  # tinted low-frequency noise, faint spots, fine grain
    "wallpaper": "wall",  # a small motif repeated across the tile
    "poster": "wall",  # plaster with a poster of random coloured shapes
    "whiteboard": "wall",  # plaster with a framed white board and marker strokes
    "wood": "wood",  # warped ring stripes, fibres, planks
    "carpet": "carpet",  # high-frequency noise and flecks
    "floor_tiles": "tile",  # grid of tiles with per-tile tint and grout lines
    "ceiling_tiles": "ceiling",  # acoustic ceiling panels: speckle and a T-bar grid
    "door_frame": "frame",  # wood grain or brushed painted metal
    "fabric": "fabric",  # upholstery: fine weave noise
    "painted": "metal",  # painted metal / laminate: faint noise and scratches
    "cabinet": "metal",  # painted front with drawer seams and handles
    "books": "fabric",  # shelf contents: columns of coloured book spines
    "foliage": "foliage",  # leaves: blobs of greens
    "pot": "pot",  # ceramic / terracotta with bands
    "pattern": "accent",  # the shared repetitive tile (checker, brick, stripes)
}
TILE_KINDS: tuple[str, ...] = tuple(KIND_FAMILY)
#: Request groups exempt from the repetition share (they always get their own tile
#: or, for ``"hidden"``, one flat tile).
EXEMPT_GROUPS: tuple[str, ...] = ("hidden",)


# --------------------------------------------------------------------------- palette
@dataclass(frozen=True)
class Palette:
    """Base colours of one building: family name -> (k, 3) float32 RGB in [0, 1]."""

    colors: dict[str, np.ndarray] = field(default_factory=dict)

    def pick(self, family: str, tone: int) -> np.ndarray:
        c = self.colors[family]
        return c[int(tone) % len(c)]


def _hsv(h: float, s: float, v: float) -> tuple[float, float, float]:
    return colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0))


def sample_palette(rng: np.random.Generator) -> Palette:
    """Sample a building's palette (a few tones per family) from ``rng``."""

    def fam(k, h, s, v):
        return np.array([_hsv(h(), s(), v()) for _ in range(k)], dtype=np.float32)

    u = rng.uniform
    wall_hue = u(0, 1)
    colors = {
        "wall": fam(5, lambda: wall_hue + u(-0.12, 0.12), lambda: u(0.03, 0.22),
                    lambda: u(0.62, 0.85)),
        "accent": fam(3, lambda: u(0, 1), lambda: u(0.35, 0.6), lambda: u(0.45, 0.8)),
        "wood": fam(4, lambda: u(0.05, 0.11), lambda: u(0.35, 0.65), lambda: u(0.35, 0.78)),
        "carpet": fam(4, lambda: u(0, 1), lambda: u(0.12, 0.45), lambda: u(0.25, 0.55)),
        "tile": fam(3, lambda: u(0, 1), lambda: u(0.0, 0.15), lambda: u(0.5, 0.85)),
        "ceiling": fam(2, lambda: u(0, 1), lambda: u(0.0, 0.05), lambda: u(0.84, 0.95)),
        "fabric": fam(5, lambda: u(0, 1), lambda: u(0.2, 0.7), lambda: u(0.2, 0.65)),
        "metal": fam(4, lambda: u(0, 1), lambda: u(0.0, 0.25), lambda: u(0.3, 0.85)),
        "frame": fam(3, lambda: u(0.04, 0.12), lambda: u(0.1, 0.55), lambda: u(0.3, 0.8)),
        "foliage": fam(3, lambda: u(0.22, 0.38), lambda: u(0.45, 0.8), lambda: u(0.25, 0.55)),
        "pot": fam(3, lambda: u(0.02, 0.1), lambda: u(0.0, 0.6), lambda: u(0.35, 0.85)),
        "hidden": np.array([[0.5, 0.5, 0.5]], dtype=np.float32),
    }
    return Palette(colors)


# --------------------------------------------------------------------------- requests
@dataclass
class TextureRequests:
    """One request per surface panel; the index returned by :meth:`add` is a panel id."""

    kinds: list[str] = field(default_factory=list)
    tones: list[int] = field(default_factory=list)
    groups: list[str] = field(default_factory=list)

    def add(self, kind: str, *, group: str, tone: int = -1) -> int:
        """Request one tile of ``kind``; ``tone`` picks the palette tone (-1: random)."""
        if kind not in KIND_FAMILY:
            raise ValueError(f"unknown tile kind {kind!r}; choose one of {', '.join(TILE_KINDS)}")
        self.kinds.append(kind)
        self.tones.append(int(tone))
        self.groups.append(group)
        return len(self.kinds) - 1

    def __len__(self) -> int:
        return len(self.kinds)


# --------------------------------------------------------------------------- noise
@lru_cache(maxsize=64)
def _interp(g: int, s: int) -> tuple[np.ndarray, float]:
    """(s, g) cubic interpolation matrix (column k: a unit impulse at grid node k,
    upsampled) and the mean per-pixel std it gives iid unit-normal grids along one axis."""
    m = cv2.resize(np.eye(g, dtype=np.float32), (g, s), interpolation=cv2.INTER_CUBIC)
    m.setflags(write=False)
    return m, float(np.sqrt(np.mean(np.sum(m.astype(np.float64) ** 2, axis=1))))


def _up(g: np.ndarray, s: int) -> np.ndarray:
    """Cubic upsampling of (..., gh, gw) grids to (..., s, s): ``A_r @ G @ A_c.T``.

    Coarse grids go through one batched matrix product; fine ones through
    ``cv2.resize`` tile by tile (the same cubic kernel, faster there)."""
    *lead, gh, gw = g.shape
    if max(gh, gw) <= 12 or min(gh, gw) < 4:
        return _interp(gh, s)[0] @ g @ _interp(gw, s)[0].T
    flat = g.reshape(-1, gh, gw)
    out = np.empty((len(flat), s, s), np.float32)
    for i in range(len(flat)):
        out[i] = cv2.resize(flat[i], (s, s), interpolation=cv2.INTER_CUBIC)
    return out.reshape(*lead, s, s)


def _noise(rng, shape, s: int, grid) -> np.ndarray:
    """Smooth noise, ``shape + (s, s)`` float32 of about unit std, from a ``grid``
    (int or (rows, cols)) of unit normals, cubic-upsampled."""
    gh, gw = (grid, grid) if np.isscalar(grid) else grid
    g = rng.standard_normal((*shape, int(gh), int(gw)), dtype=np.float32)
    g *= np.float32(1.0 / (_interp(int(gh), s)[1] * _interp(int(gw), s)[1]))
    return _up(g, s)


def _fbm(rng, n: int, s: int, grids: Sequence[int], amps: Sequence[float]) -> np.ndarray:
    """Sum of noise octaves of std ``amps`` on ``grids``, (n, s, s). The octaves are summed
    on the finest grid and upsampled once, so an fbm costs one full-resolution product."""
    gmax = max(grids)
    acc = np.zeros((n, gmax, gmax), np.float32)
    for g, a in zip(grids, amps, strict=True):
        z = rng.standard_normal((n, g, g), dtype=np.float32)
        if g != gmax:
            z = _up(z, gmax) * np.float32(1.0 / _interp(g, gmax)[1] ** 2)
        acc += np.float32(a) * z
    acc *= np.float32(1.0 / _interp(gmax, s)[1] ** 2)
    return _up(acc, s)


def _grain(rng, *shape: int) -> np.ndarray:
    """Per-pixel white noise of unit std (uniform, from random bytes: fast)."""
    b = np.frombuffer(rng.bytes(int(np.prod(shape))), dtype=np.int8).reshape(shape)
    return b.astype(np.float32) * np.float32(1.0 / 73.9)


def _coords(s: int) -> tuple[np.ndarray, np.ndarray]:
    """Row (v) and column (u) pixel-centre coordinates in [0, 1), each (s, s) float32."""
    r = (np.arange(s, dtype=np.float32) + 0.5) / s
    return np.meshgrid(r, r, indexing="ij")


def _rand_colors(rng, n: int, sat=(0.4, 0.95), val=(0.2, 0.95)) -> np.ndarray:
    """(n, 3) random colours (vectorized HSV -> RGB), float32 in [0, 1]."""
    h = rng.uniform(0, 1, n)
    s = rng.uniform(*sat, n)
    v = rng.uniform(*val, n)
    k = (np.array([5.0, 3.0, 1.0])[None, :] + h[:, None] * 6.0) % 6.0
    rgb = v[:, None] - v[:, None] * s[:, None] * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return rgb.astype(np.float32)


def _spots(rng, lum: np.ndarray, count: int, rmin: float, rmax: float, amp: float) -> None:
    """Draw ``count`` filled ellipses per (s, s) map of ``lum`` (n, s, s), in place; each
    takes the value under its centre times a random factor in [1 - amp, 1 + amp]."""
    n, s = lum.shape[:2]
    c = rng.integers(0, s, (n, count, 2))
    r = np.maximum(1, rng.uniform(rmin * s, rmax * s, (n, count, 2))).astype(np.int64)
    ang = rng.uniform(0, 180, (n, count))
    f = rng.uniform(1 - amp, 1 + amp, (n, count))
    for i in range(n):
        im = lum[i]
        for k in range(count):
            x, y = int(c[i, k, 0]), int(c[i, k, 1])
            cv2.ellipse(im, (x, y), (int(r[i, k, 0]), int(r[i, k, 1])), float(ang[i, k]), 0, 360,
                        float(im[y, x] * f[i, k]), -1)


def _speckle(rng, n: int, s: int, amp: float, grid: int, thr: float = 1.5) -> np.ndarray:
    """(n, s, s) small light and dark blobs: +-amp where smooth noise exceeds +-thr."""
    z = _noise(rng, (n,), s, grid)
    return np.float32(amp) * ((z > thr).astype(np.float32) - (z < -thr))


def _shapes(rng, img: np.ndarray, box: tuple[int, int, int, int], count: int) -> None:
    """Paint ``count`` random rectangles, ellipses and blob polygons (random colours)
    inside ``box = (x0, y0, x1, y1)`` pixels of one (s, s, 3) image, in place."""
    x0, y0, x1, y1 = box
    w, h = max(2, x1 - x0), max(2, y1 - y0)
    cols = _rand_colors(rng, count)
    for k in range(count):
        col = tuple(float(v) for v in cols[k])
        kind = k % 3
        cx, cy = int(rng.integers(x0, x0 + w)), int(rng.integers(y0, y0 + h))
        if kind == 0:
            a, b = int(rng.integers(2, max(3, w // 2))), int(rng.integers(2, max(3, h // 2)))
            cv2.rectangle(img, (cx - a // 2, cy - b // 2), (cx + a // 2, cy + b // 2), col, -1)
        elif kind == 1:
            a, b = int(rng.integers(2, max(3, w // 4))), int(rng.integers(2, max(3, h // 4)))
            cv2.ellipse(img, (cx, cy), (a, b), float(rng.uniform(0, 180)), 0, 360, col, -1)
        else:
            m = int(rng.integers(5, 10))
            ang = np.sort(rng.uniform(0, 2 * np.pi, m))
            rad = rng.uniform(0.05, 0.25, m) * min(w, h)
            pts = np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], 1)
            cv2.fillPoly(img, [np.round(pts).astype(np.int32)], col)


def _cells(s: int, k: int) -> np.ndarray:
    """(s, s) index of the k x k cell each pixel lies in."""
    i = np.minimum(np.arange(s) * k // s, k - 1)
    return i[:, None] * k + i[None, :]


def _grid_lines(s: int, k: int) -> np.ndarray:
    """(s, s) bool: the pixel rows/columns of a k x k grid's lines."""
    line = np.zeros(s, bool)
    line[(np.arange(k) * s) // k] = True
    return line[:, None] | line[None, :]


# --------------------------------------------------------------------------- kinds
# Each kind maps (rng, base (n, 3), s) either to a luminance factor (n, s, s) that
# multiplies the base colour, or to a full colour image (n, s, s, 3) in [0, 1].
def _k_flat(rng, base, s):
    return np.ones((len(base), s, s), np.float32)


def _k_plaster(rng, base, s):
    n = len(base)
    lum = _fbm(rng, n, s, (3, 6, 12, 24, 48), (0.07, 0.04, 0.05, 0.05, 0.05))
    lum += _speckle(rng, n, s, 0.1, max(4, s // 4))
    lum += 0.03 * _grain(rng, n, s, s)
    lum += 1.0
    _spots(rng, lum, 4, 0.03, 0.1, 0.08)
    return lum


def _k_wallpaper(rng, base, s):
    n = len(base)
    p = max(4, s // 8)  # motif period: 8 repeats per tile side
    motif = _noise(rng, (n,), p, 3) > rng.uniform(-0.3, 0.6, n)[:, None, None].astype(np.float32)
    reps = -(-s // p)
    pat = np.tile(motif, (1, reps, reps))[:, :s, :s]
    f = rng.uniform(0.6, 0.85, (n, 1, 1)).astype(np.float32)
    lum = np.where(pat, f, np.float32(1.0))
    lum *= 1.0 + _fbm(rng, n, s, (4, 16), (0.04, 0.02)) + 0.02 * _grain(rng, n, s, s)
    return lum


def _colour(lum: np.ndarray, base: np.ndarray) -> np.ndarray:
    return lum[..., None] * base[:, None, None, :]


def _k_poster(rng, base, s):
    img = _colour(_k_plaster(rng, base, s), base)
    for i in range(len(base)):
        pw, ph = int(s * rng.uniform(0.4, 0.75)), int(s * rng.uniform(0.45, 0.8))
        x0 = int(rng.integers(s // 20, s - pw - s // 20))
        y0 = int(rng.integers(s // 20, s - ph - s // 20))
        x1, y1 = x0 + pw, y0 + ph
        paper = _rand_colors(rng, 1, sat=(0.0, 0.5), val=(0.6, 1.0))[0]
        poster = np.empty((s, s, 3), np.float32)
        poster[:] = paper
        _shapes(rng, poster, (x0, y0, x1, y1), int(rng.integers(8, 14)))
        img[i, y0:y1, x0:x1] = poster[y0:y1, x0:x1]
    return img


_INK = ((0.05, 0.05, 0.08), (0.1, 0.2, 0.7), (0.75, 0.1, 0.1), (0.1, 0.5, 0.15))


def _k_whiteboard(rng, base, s):
    img = _colour(_k_plaster(rng, base, s), base)
    f = max(1, s // 64)
    for i in range(len(base)):
        bw, bh = int(s * rng.uniform(0.6, 0.85)), int(s * rng.uniform(0.4, 0.6))
        x0 = int(rng.integers(s // 20, s - bw - s // 20))
        y0 = int(rng.integers(s // 10, s - bh - s // 20))
        x1, y1 = x0 + bw, y0 + bh
        img[i, y0:y1, x0:x1] = 0.62
        img[i, y0 + f:y1 - f, x0 + f:x1 - f] = float(rng.uniform(0.9, 0.97))
        canvas = np.ascontiguousarray(img[i])
        for _ in range(int(rng.integers(4, 9))):
            k = int(rng.integers(3, 9))
            px = np.sort(rng.uniform(x0 + 3 * f, x1 - 3 * f, k))
            walk = rng.uniform(y0 + 3 * f, y1 - 3 * f) + np.cumsum(rng.normal(0, 0.04 * s, k))
            py = np.clip(walk, y0 + 3 * f, y1 - 3 * f)
            pts = np.round(np.stack([px, py], 1)).astype(np.int32)
            ink = _INK[int(rng.integers(0, len(_INK)))]
            cv2.polylines(canvas, [pts], False, ink, int(rng.integers(1, 3)) * f, cv2.LINE_8)
        img[i] = canvas
    return img


def _k_wood(rng, base, s):
    n = len(base)
    yy, _ = _coords(s)
    period = rng.uniform(0.04, 0.1, (n, 1, 1)).astype(np.float32)
    warp = _fbm(rng, n, s, (3, 6), (0.04, 0.02))
    warp += yy
    rings = 0.5 + 0.5 * np.sin(np.float32(2 * np.pi) * warp / period)
    rings **= rng.uniform(1.0, 3.0, (n, 1, 1)).astype(np.float32)
    lum = 0.82 + 0.2 * rings
    lum += 0.07 * _noise(rng, (n,), s, (max(4, s // 2), 6))  # fibres: fast across rows
    lum += 0.03 * _grain(rng, n, s, s)
    planks = int(rng.integers(3, 7))
    row = np.minimum((yy[:, 0] * planks).astype(np.int64), planks - 1)  # (s,)
    ptint = 1.0 + 0.12 * rng.standard_normal((n, planks), dtype=np.float32)
    lum *= ptint[:, row][:, :, None]
    seam = ((yy[:, 0] * planks) % 1.0) < (planks / s)
    lum[:, seam, :] *= 0.55
    flip = rng.random(n) < 0.5  # grain along rows or along columns
    lum[flip] = lum[flip].transpose(0, 2, 1)
    return lum


def _k_carpet(rng, base, s):
    n = len(base)
    lum = _fbm(rng, n, s, (6, 12, max(6, s // 2)), (0.06, 0.05, 0.1))
    lum += 0.16 * _grain(rng, n, s, s)
    lum += 1.0
    g = _grain(rng, n, s, s)
    lum[g > 1.66] *= 1.7  # light and dark flecks, about 2 % each
    lum[g < -1.66] *= 0.5
    return lum


def _k_floor_tiles(rng, base, s):
    n = len(base)
    k = int(rng.choice([2, 4, 4]))
    tint = 1.0 + 0.1 * rng.standard_normal((n, k * k), dtype=np.float32)
    lum = tint[:, _cells(s, k)]
    lum *= 1.0 + _fbm(rng, n, s, (8, 24), (0.05, 0.04)) + _speckle(rng, n, s, 0.12, max(4, s // 3))
    lum[:, _grid_lines(s, k)] = 0.55
    return lum


def _k_ceiling_tiles(rng, base, s):
    n = len(base)
    k = int(rng.choice([2, 3]))
    lum = _fbm(rng, n, s, (4, 16), (0.04, 0.025)) + 0.05 * _grain(rng, n, s, s) + 1.0
    lum -= 0.18 * (_noise(rng, (n,), s, max(4, s // 3)) < -1.4)  # fissures of acoustic tiles
    lum *= (1.0 + 0.04 * rng.standard_normal((n, k * k), dtype=np.float32))[:, _cells(s, k)]
    lum[:, _grid_lines(s, k)] = 0.75
    return lum


def _k_painted(rng, base, s):
    n = len(base)
    lum = _fbm(rng, n, s, (4, 16, 32), (0.05, 0.035, 0.025)) + 0.03 * _grain(rng, n, s, s) + 1.0
    r = rng.uniform(0.02, 0.12, (n, 3, 2)) * s
    c = rng.uniform(0, s, (n, 3, 2))
    f = rng.uniform(0.7, 1.2, (n, 3))
    for i in range(n):  # dents and labels
        for j in range(3):
            p0 = (int(c[i, j, 0] - r[i, j, 0]), int(c[i, j, 1] - r[i, j, 1]))
            p1 = (int(c[i, j, 0] + r[i, j, 0]), int(c[i, j, 1] + r[i, j, 1]))
            cv2.rectangle(lum[i], p0, p1, float(f[i, j]), -1)
    return lum


def _k_cabinet(rng, base, s):
    lum = _k_painted(rng, base, s)
    k = int(rng.integers(2, 5))  # drawers / doors
    rows = (np.arange(k) * s) // k
    w = max(1, s // 96)
    for r0 in rows[1:]:
        lum[:, r0:r0 + w, :] *= 0.45
    hw = max(1, s // 128)
    for r0 in rows:
        hr = r0 + s // (4 * k)
        lum[:, hr:hr + hw + 1, int(0.4 * s):int(0.6 * s)] = 0.2
    return lum


def _k_fabric(rng, base, s):
    n = len(base)
    i = np.arange(s)
    checker = ((i[:, None] // 2) + (i[None, :] // 2)) % 2 == 0
    weave = np.where(checker, 0.06, -0.06).astype(np.float32)
    lum = _fbm(rng, n, s, (6, 24), (0.1, 0.08)) + 0.1 * _grain(rng, n, s, s) + 1.0
    lum += weave
    return lum


def _k_books(rng, base, s):
    n = len(base)
    cols = int(rng.integers(14, 28))
    cut = np.sort(rng.uniform(0, s, (n, cols)), axis=1)
    idx = (np.arange(s)[None, :, None] >= cut[:, None, :]).sum(-1)  # (n, s): book per column
    colors = _rand_colors(rng, n * (cols + 1), sat=(0.2, 0.8), val=(0.15, 0.85))
    colors = colors.reshape(n, cols + 1, 3)
    spine = np.take_along_axis(colors, idx[..., None].repeat(3, -1), axis=1)  # (n, s, 3)
    height = np.take_along_axis(rng.uniform(0.55, 1.0, (n, cols + 1)), idx, axis=1)  # (n, s)
    shelf = ((np.arange(s) + 0.5) * 5.0 / s) % 1.0  # 5 shelf rows: position within a row
    book = shelf[None, :, None] >= (1.0 - height[:, None, :]) * 0.9
    img = np.where(book[..., None], spine[:, None, :, :], (base * 0.35)[:, None, None, :])
    img = img.astype(np.float32)
    img *= (1.0 + 0.05 * _grain(rng, n, s, s))[..., None]
    return img


def _k_door_frame(rng, base, s):
    n = len(base)
    wood = rng.random(n) < 0.5
    lum = _k_painted(rng, base, s)
    if wood.any():
        lum[wood] = _k_wood(rng, base[wood], s)
    return lum


def _k_foliage(rng, base, s):
    n = len(base)
    lum = _fbm(rng, n, s, (8, 32), (0.15, 0.15)) + 1.0
    lum += _speckle(rng, n, s, 0.35, max(4, s // 6), 1.2)
    _spots(rng, lum, 6, 0.03, 0.12, 0.5)
    lum *= 1.0 + 0.12 * _grain(rng, n, s, s)
    return lum


def _k_pot(rng, base, s):
    n = len(base)
    yy, _ = _coords(s)
    k = float(rng.integers(2, 6))
    bands = (1.0 + 0.12 * np.sign(np.sin(2 * np.pi * yy * k))).astype(np.float32)
    lum = _fbm(rng, n, s, (4, 16), (0.04, 0.025)) + 0.03 * _grain(rng, n, s, s) + 1.0
    lum *= bands
    return lum


def _k_pattern(rng, base, s):
    """One internally repetitive tile (checker, brick or stripes) per row of ``base``."""
    yy, xx = _coords(s)
    kind = int(rng.integers(0, 3))
    p = 16  # repeats per tile side
    if kind == 0:
        m = ((np.floor(yy * p) + np.floor(xx * p)) % 2).astype(bool)
    elif kind == 1:
        shift = (np.floor(yy * p) % 2) * (1.0 / p)
        m = (((yy * p) % 1.0) < 0.15) | ((((xx + shift) * p / 2) % 1.0) < 0.08)
    else:
        m = ((xx * p) % 1.0) < 0.5
    lum = np.where(m, np.float32(0.5), np.float32(1.0))
    return np.broadcast_to(lum, (len(base), s, s)).copy()


_KIND_FN = {
    "flat": _k_flat, "plaster": _k_plaster, "wallpaper": _k_wallpaper, "poster": _k_poster,
    "whiteboard": _k_whiteboard, "wood": _k_wood, "carpet": _k_carpet,
    "floor_tiles": _k_floor_tiles, "ceiling_tiles": _k_ceiling_tiles,
    "door_frame": _k_door_frame, "fabric": _k_fabric, "painted": _k_painted,
    "cabinet": _k_cabinet, "books": _k_books, "foliage": _k_foliage, "pot": _k_pot,
    "pattern": _k_pattern,
}
assert set(_KIND_FN) == set(KIND_FAMILY)


def render_kind(
    kind: str, base: np.ndarray, rng: np.random.Generator, *, size: int, richness: float = 1.0,
) -> np.ndarray:
    """Tiles of one ``kind`` for base colours ``base`` (n, 3) in [0, 1] -> (n, size, size, 3) uint8.

    Each tile is ``base + richness * (detail - base)``; ``richness = 0`` returns every
    tile filled with its base colour (rounded to uint8) exactly.
    """
    base = np.asarray(base, dtype=np.float32).reshape(-1, 3)
    n, s = len(base), int(size)
    out = np.empty((n, s, s, 3), np.uint8)
    img = _k_flat(rng, base, s) if richness <= 0.0 else _KIND_FN[kind](rng, base, s)
    r = np.float32(richness)
    if img.ndim == 3:  # luminance factor around 1
        if richness < 1.0:
            img -= 1.0
            img *= r
            img += 1.0
        np.maximum(img, 0.0, out=img)
        for i in range(n):
            m = (base[i] * np.float32(255.0)).reshape(3, 1)
            out[i] = cv2.convertScaleAbs(cv2.transform(img[i], m))
    else:
        if richness < 1.0:
            b = base[:, None, None, :]
            img -= b
            img *= r
            img += b
        np.maximum(img, 0.0, out=img)
        out[:] = cv2.convertScaleAbs(img.reshape(n * s, s * 3), alpha=255.0).reshape(n, s, s, 3)
    return out


def build_tiles(
    requests: TextureRequests,
    rng: np.random.Generator,
    *,
    size: int = 128,
    richness: float = 1.0,
    repetition: float = 0.0,
    palette: Palette | None = None,
    batch: int = 96,
) -> tuple[np.ndarray, np.ndarray]:
    """Render all requested tiles.

    Returns ``(tiles, panel_to_tile)``: ``tiles`` (N, size, size, 3) uint8 and
    ``panel_to_tile`` (len(requests),) int32 mapping each panel id to its tile.

    Repetition: within each request group (``"wall"``, ``"floor"``, ...) except
    :data:`EXEMPT_GROUPS`, exactly ``round(repetition * n_group)`` panels,
    chosen at random, map to tile 0, one shared repetitive ``"pattern"`` tile;
    every other panel gets its own tile. Requests of the ``"hidden"`` group
    all share one flat tile.
    """
    r_pal, r_sel, r_col, r_tex, r_pat = rng.spawn(5)
    palette = palette if palette is not None else sample_palette(r_pal)
    n = len(requests)
    kinds = np.array(requests.kinds, dtype=object)
    groups = np.array(requests.groups, dtype=object)
    tones = np.array(requests.tones, dtype=np.int64)

    shared = np.zeros(n, dtype=bool)
    hidden = groups == "hidden"
    for g in sorted(set(requests.groups) - set(EXEMPT_GROUPS)):
        idx = np.flatnonzero(groups == g)
        k = int(round(repetition * len(idx)))
        if k:
            shared[r_sel.permutation(idx)[:k]] = True

    own = np.flatnonzero(~shared & ~hidden)
    panel_to_tile = np.zeros(n, dtype=np.int32)
    n_tiles = 0
    parts: list[tuple[int, np.ndarray]] = []  # (first tile index, tiles)
    if shared.any():
        base = palette.pick("accent", int(r_pat.integers(0, 1 << 16)))[None, :]
        parts.append((n_tiles, render_kind("pattern", base, r_pat, size=size, richness=richness)))
        panel_to_tile[shared] = n_tiles
        n_tiles += 1
    if hidden.any():
        parts.append((n_tiles, render_kind("flat", palette.colors["hidden"][:1], r_pat,
                                           size=size, richness=richness)))
        panel_to_tile[hidden] = n_tiles
        n_tiles += 1
    panel_to_tile[own] = n_tiles + np.arange(len(own), dtype=np.int32)

    # Base colours: palette tone (random where -1) plus a small per-tile jitter.
    rand_tone = r_col.integers(0, 1 << 16, n)
    tone = np.where(tones >= 0, tones, rand_tone)
    jitter = r_col.normal(0.0, 0.025, (n, 3)).astype(np.float32)
    base_all = np.empty((n, 3), np.float32)
    for i in range(n):
        base_all[i] = palette.pick(KIND_FAMILY[kinds[i]], tone[i])
    base_all = np.clip(base_all + jitter, 0.02, 0.98)

    tiles = np.empty((n_tiles + len(own), size, size, 3), dtype=np.uint8)
    for first, t in parts:
        tiles[first:first + len(t)] = t
    own_kinds = kinds[own]
    for kind in TILE_KINDS:  # fixed order: deterministic
        sel = own[own_kinds == kind]
        for k0 in range(0, len(sel), batch):
            chunk = sel[k0:k0 + batch]
            tiles[panel_to_tile[chunk]] = render_kind(
                kind, base_all[chunk], r_tex, size=size, richness=richness)
    return tiles, panel_to_tile
