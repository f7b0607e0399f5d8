"""The mapping sweep: free-space average precision of the learned mapper, SfM and RGB-D
occupancy on one evaluation grid per episode area."""

from __future__ import annotations

import numpy as np

from sim.cache import Cache
from sim.metrics import average_precision

from .common import (
    SweepConfig,
    _bar,
    _classical_config,
    _episodes,
    _order,
    _point,
    _resolutions,
    _subset,
    _torch_inference,
    _Worlds,
)


# ----------------------------------------------------------------------------- mapping
def _area_samples(area, cell_m: float, fine_m: float) -> tuple[int, int, np.ndarray, np.ndarray]:
    """The evaluation grid over ``area``: ``(M, k, xs, ys)``: M x M cells of ``cell_m``, each
    sampled by k x k points ``fine_m`` apart (``xs``, ``ys``: (M * k,) world coordinates)."""
    x0, y0, x1, y1 = (float(v) for v in area)
    m = max(int(round((x1 - x0) / cell_m)), 1)
    k = max(int(round(cell_m / fine_m)), 1)
    off = (np.arange(m * k) + 0.5) * (cell_m / k)
    return m, k, x0 + off, y0 + off


def _sample(grid: np.ndarray, origin, cell: float, xs: np.ndarray, ys: np.ndarray, fill: float) -> np.ndarray:
    """``grid`` (H, W) (rows along +y, cell (0, 0)'s corner at ``origin``) at the points
    ``ys x xs`` (nearest cell; ``fill`` outside)."""
    g = np.asarray(grid, np.float64)
    col = np.floor((xs - origin[0]) / cell).astype(np.int64)
    row = np.floor((ys - origin[1]) / cell).astype(np.int64)
    out = np.full((len(ys), len(xs)), fill, np.float64)
    okc = (col >= 0) & (col < g.shape[1])
    okr = (row >= 0) & (row < g.shape[0])
    if okc.any() and okr.any():
        out[np.ix_(okr, okc)] = g[np.ix_(row[okr], col[okc])]
    return out


def _blocks(a: np.ndarray, m: int, k: int) -> np.ndarray:
    return a.reshape(m, k, m, k).mean(axis=(1, 3))


def _map_scores(free: np.ndarray | None, extent, samples) -> np.ndarray | None:
    """A method's (M, M) cell scores from its free-space grid over ``extent`` (0.5 without a map)."""
    m, k, xs, ys = samples
    if free is None or extent is None:
        return np.full((m, m), 0.5)
    f = np.asarray(free, np.float64)
    cell = (float(extent[2]) - float(extent[0])) / f.shape[1]
    return _blocks(_sample(f, (extent[0], extent[1]), cell, xs, ys, 0.5), m, k)


def _sweep_mapping(cfg: SweepConfig, models, cache: Cache, progress: bool):
    from classical.pipeline import ClassicalMapper
    from sim.world import registered_images

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if m != "learned" or "learned" in models]
    mappers = {"classical": ClassicalMapper(_classical_config("sfm", cfg.sensing), cache=cache),
               "classical-rgbd": ClassicalMapper(_classical_config("rgbd", cfg.sensing), cache=cache)}
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    diag = {m: {"points": np.zeros((nv, ne)), "map_failures": np.zeros((nv, ne))}
            for m in methods if m.startswith("classical")}
    nmax = max(cfg.images)
    bar = _bar(ne, "sweep mapping", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        lat = world.lattice
        refs = e.references["area"][:nmax]
        allim = registered_images(world, refs, res, depth="classical-rgbd" in methods,
                                  sensing=cfg.sensing_config, noise_seed=e.noise_seed)
        samples = _area_samples(e.area, cfg.eval_cell_m, lat.config.cell_m)
        mm, k, xs, ys = samples
        gt = _blocks(_sample(lat.traversable, (0.0, 0.0), lat.config.cell_m, xs, ys, 0.0), mm, k) > 0.5
        cx, cy = (e.area[0] + e.area[2]) / 2, (e.area[1] + e.area[3]) / 2
        for vi, v in enumerate(cfg.values):
            im = _subset(allim, _point(cfg, v)[0])
            for m in methods:
                if m == "learned":
                    with _torch_inference():
                        out = models[m].mapper.build_map(im, origin=(cx, cy))
                    s = _map_scores(out.free_space, out.free_space_extent, samples)
                else:
                    try:
                        out = mappers[m].build_map(im)
                    except ValueError:  # the rgbd source raises on images without depth: a failure
                        out = None
                    ok = out is not None and out.ok and out.free_space is not None
                    diag[m]["map_failures"][vi, ei] = float(not ok)
                    if out is not None:
                        diag[m]["points"][vi, ei] = float(out.info.get("points") or 0)
                    s = _map_scores(out.free_space if out is not None else None,
                                    out.free_space_extent if out is not None else None, samples)
                if gt.any():
                    scores[m][vi, ei] = average_precision(s, gt)
        bar.update(1)
    bar.close()
    # the rgbd variant's occupancy comes from depth: its SfM point count says nothing about it
    counters = {m: ({"points": d["points"].mean(1)} if m == "classical" else {})
                | {"map_failures": d["map_failures"].sum(1)} for m, d in diag.items()}
    return eps, scores, counters, {}
