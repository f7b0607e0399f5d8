"""Compiled (numba) texture kernels of :class:`sim.renderer.Renderer` where numpy's gathers
cost too much: the bilinear magnification filter (``Renderer(magnify="linear")``)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def magnify_bilinear(ids, b0, b1, t, dens, u0, du1, du2, v0, dv1, dv2, base, atlas, th, tw, rgb):
    """Overwrite ``rgb[i]`` (uint8 (M, 3)) with the bilinear level-0 texel of every hit whose
    footprint ``dens[ids[i]] * t[i]`` is under one texel (clamped at the tile's borders);
    ``ids`` int32 triangle ids (-1, a miss, reads the tables' last row), ``b0, b1`` barycentrics,
    the tables as :meth:`sim.renderer.Renderer._prepare_tables` builds them."""
    for i in range(ids.shape[0]):
        k = ids[i]
        if k < 0:
            k = dens.shape[0] - 1
        if not (dens[k] * t[i] < 1.0):
            continue
        col = u0[k] + b0[i] * du1[k] + b1[i] * du2[k] - 0.5
        row = v0[k] + b0[i] * dv1[k] + b1[i] * dv2[k] - 0.5
        c0f = math.floor(col)
        r0f = math.floor(row)
        fc = col - c0f
        fr = row - r0f
        c0 = int(c0f)
        r0 = int(r0f)
        c1 = min(max(c0 + 1, 0), tw - 1)
        r1 = min(max(r0 + 1, 0), th - 1)
        c0 = min(max(c0, 0), tw - 1)
        r0 = min(max(r0, 0), th - 1)
        bk = np.int64(base[k])
        i00, i01 = bk + r0 * tw + c0, bk + r0 * tw + c1
        i10, i11 = bk + r1 * tw + c0, bk + r1 * tw + c1
        for ch in range(3):
            top = atlas[i00, ch] * (1.0 - fc) + atlas[i01, ch] * fc
            bot = atlas[i10, ch] * (1.0 - fc) + atlas[i11, ch] * fc
            v = top * (1.0 - fr) + bot * fr
            rgb[i, ch] = min(int(v + 0.5), 255)
