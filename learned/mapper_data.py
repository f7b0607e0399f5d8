"""The mappers' training data: on-the-fly samplers over the worlds of :mod:`learned.data`.

* :class:`FreeSpaceBatcher`: N images + poses in a square area and the ground-truth
  free-space grid over it (the mapper);
* :class:`MapPlanBatcher`: N images + poses in a 16 m area, a goal, and the optimal
  action masks at every planner cell and orientation (mapper + planner).

Each is a callable ``batcher(rng, it) -> dict of numpy arrays`` (a function of the
generator's state only); frames as in :mod:`learned.data`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sim.cache import Cache
from sim.lattice import Lattice
from sim.sensing import SensingConfig
from sim.world import World, WorldConfig

from .data import WorldData, WorldPool, _draw_count, _pool


def _choose(rng: np.random.Generator, n_pool: int, n: int) -> np.ndarray:
    return rng.choice(n_pool, size=n, replace=n_pool < n)


def _centre_range(lo: float, hi: float, half: float) -> tuple[float, float]:
    """Centres that keep a window of half-width ``half`` inside [lo, hi] when it fits,
    else keep [lo, hi] inside the window."""
    a, b = lo + half, hi - half
    return (min(a, b), max(a, b))


# ----------------------------------------------------------------------------- free space
class FreeSpaceBatcher:
    """Mapper data: per item a building, a square area (``area_m``, axis-aligned, its
    corner on the 5 cm grid), N random valid states inside it, their images, and the
    free-space fraction of every map cell.

    ``batcher(rng, it)`` / ``batcher.sample(rng)`` returns (B items, N images, M cells,
    R px):

    * ``images`` (B, N, R, R, 3) uint8; ``states`` (B, N, 3) int64 lattice states;
    * ``poses`` (B, N, 3) float32 (x, y, yaw) in the area frame;
    * ``free`` (B, M, M) float32 in [0, 1]: the fraction of the ``lattice.traversable``
      5 cm cells in each map cell that are free (outside the building = not free);
      ``free > 0.5`` is the boolean target;
    * ``area`` (B, 4) float64 world (xmin, ymin, xmax, ymax); ``building`` (B,) int64 seed.

    N is ``n_images`` or drawn per batch from an inclusive ``(lo, hi)``/``range``.
    """

    def __init__(
        self,
        buildings: Sequence[int | World] | WorldPool,
        *,
        area_m: float = 32.0,
        map_cells: int = 64,
        n_images: int | tuple[int, int] | range = 20,
        image_res: int = 64,
        batch_size: int = 4,
        cache: Cache | str | Path | None = None,
        world_config: WorldConfig | None = None,
        world_loader: Callable[[int], World] | None = None,
        max_worlds: int = 4,
        render_cache: bool = True,
        sensing: SensingConfig | None = None,
        variants: int = 2,
    ) -> None:
        self.pool = _pool(buildings, image_res=image_res, cache=cache, world_config=world_config,
                          world_loader=world_loader, max_worlds=max_worlds, render_cache=render_cache,
                          sensing=sensing, variants=variants)
        self.area_m, self.map_cells = float(area_m), int(map_cells)
        self.n_images, self.batch_size = n_images, int(batch_size)
        self.image_res = int(image_res)
        self.cell_m = self.area_m / self.map_cells
        _draw_count(np.random.default_rng(0), n_images)  # validate
        self._assign: dict[float, tuple[np.ndarray, int, float]] = {}

    def _assignment(self, fine_m: float) -> tuple[np.ndarray, int]:
        """(M, nf) fine-cell -> map-cell averaging matrix along one axis."""
        if fine_m not in self._assign:
            nf = int(round(self.area_m / fine_m))
            if abs(nf * fine_m - self.area_m) > 1e-6:
                raise ValueError(f"area_m = {self.area_m} must be a multiple of the {fine_m} m grid")
            centres = (np.arange(nf) + 0.5) * fine_m
            m = np.minimum((centres / self.cell_m).astype(np.int64), self.map_cells - 1)
            a = np.zeros((self.map_cells, nf), np.float64)
            a[m, np.arange(nf)] = 1.0
            a /= a.sum(1, keepdims=True)
            self._assign[fine_m] = (a, nf, fine_m)
        a, nf, _ = self._assign[fine_m]
        return a, nf

    def free_target(self, lat: Lattice, x0: float, y0: float) -> np.ndarray:
        """(M, M) float32 free fraction of the area with world corner ``(x0, y0)`` (on the grid)."""
        cell = lat.config.cell_m
        a, nf = self._assignment(cell)
        j0, i0 = int(round(x0 / cell)), int(round(y0 / cell))
        h, w = lat.traversable.shape
        win = np.zeros((nf, nf), np.float64)
        r0, r1 = max(i0, 0), min(i0 + nf, h)
        c0, c1 = max(j0, 0), min(j0 + nf, w)
        if r1 > r0 and c1 > c0:
            win[r0 - i0 : r1 - i0, c0 - j0 : c1 - j0] = lat.traversable[r0:r1, c0:c1]
        return (a @ win @ a.T).astype(np.float32)

    def sample_area(self, wd: WorldData, rng: np.random.Generator) -> tuple[float, float]:
        """World corner ``(x0, y0)`` of an area around a random valid node, kept inside the
        valid extent (or around it when the building is smaller), snapped to the grid."""
        cell = wd.lattice.config.cell_m
        xy = wd.valid_xy
        lo, hi = xy.min(0), xy.max(0)
        c = xy[rng.integers(len(xy))]
        half = self.area_m / 2
        corner = []
        for k in range(2):
            a, b = _centre_range(lo[k], hi[k], half)
            corner.append(round((float(np.clip(c[k], a, b)) - half) / cell) * cell)
        return corner[0], corner[1]

    def sample(self, rng: np.random.Generator, batch_size: int | None = None,
               n_images: int | None = None) -> dict[str, np.ndarray]:
        bsz = int(batch_size or self.batch_size)
        n = int(n_images) if n_images is not None else _draw_count(rng, self.n_images)
        m, r = self.map_cells, self.image_res
        out = {
            "images": np.empty((bsz, n, r, r, 3), np.uint8),
            "states": np.empty((bsz, n, 3), np.int64),
            "poses": np.empty((bsz, n, 3), np.float32),
            "free": np.empty((bsz, m, m), np.float32),
            "area": np.empty((bsz, 4), np.float64),
            "building": np.empty((bsz,), np.int64),
        }
        for b in range(bsz):
            wd = self.pool.sample(rng)
            x0, y0 = self.sample_area(wd, rng)
            xy = wd.valid_xy
            inside = np.flatnonzero((xy[:, 0] >= x0) & (xy[:, 0] < x0 + self.area_m)
                                    & (xy[:, 1] >= y0) & (xy[:, 1] < y0 + self.area_m))
            rows = inside[_choose(rng, len(inside), n)]
            st = wd.valid[rows]
            out["states"][b] = st
            if wd.sensing.realistic:  # jittered renders with photometric noise, registered where taken
                out["images"][b], pose = wd.sense_rows(rows, rng)
            else:
                out["images"][b] = wd.renders[rows] if wd.render_cache else wd.images(st)
                pose = wd.lattice.pose(st)
            cx, cy = x0 + self.area_m / 2, y0 + self.area_m / 2
            out["poses"][b] = np.stack([pose[:, 0] - cx, pose[:, 1] - cy, pose[:, 2]], -1)
            out["free"][b] = self.free_target(wd.lattice, x0, y0)
            out["area"][b] = (x0, y0, x0 + self.area_m, y0 + self.area_m)
            out["building"][b] = wd.seed
        return out

    def __call__(self, rng: np.random.Generator, it: int = 0) -> dict[str, np.ndarray]:
        return self.sample(rng)


# ----------------------------------------------------------------------------- map + plan
MAP_PLAN_IMAGES = ("window", "path")
"""Where :class:`MapPlanBatcher` lays out an item: ``window`` (the paper's: a random window,
images uniform over it) or ``path`` (as a full-system episode: window centred between start
and goal, images in the 8 m square around the expert path)."""


class MapPlanBatcher:
    """Mapper + planner data: an area of ``map_cells x map_cells`` planner cells, each
    one lattice node (``area_m / map_cells`` must equal the lattice step, 0.4 m), N images
    in it, a goal node in it with a start 1..``max_goal_actions`` actions away, and the
    ground-truth optimal actions at every cell and orientation. ``images="path"``: the item
    is laid out as a full-system episode instead (:data:`MAP_PLAN_IMAGES`; not in the paper).

    Cell ``(row, col)`` is lattice node ``(ix0 + col, iy0 + row)`` (``origin`` = (ix0,
    iy0)); distances are the building's (paths may leave the area). Arrays (B, N, M as above):

    * ``images`` (B, N, R, R, 3) uint8; ``states`` (B, N, 3) int64; ``poses`` (B, N, 3)
      float32 in the area frame;
    * ``goal`` (B, M, M) float32 one-hot; ``goal_cell`` (B, 2) int64 (row, col);
    * ``start_state`` (B, 3) int64; ``start_pose`` (B, 3) float32 (area frame);
      ``start_cell`` (B, 3) int64 (theta, row, col); ``start_distance`` (B,) int32;
    * ``optimal`` (B, 4, 4, M, M) bool ``[theta, action, row, col]`` (actions 0 stay,
      1 left, 2 right, 3 forward); ``valid`` (B, 4, M, M) bool (valid lattice state:
      mask the loss with it); ``distance`` (B, 4, M, M) int32 actions to the goal (-1 where
      invalid); ``node_free`` (B, M, M) bool valid lattice nodes;
    * ``origin`` (B, 2) int64; ``area`` (B, 4) float64 world box; ``building`` (B,) int64.
    """

    def __init__(
        self,
        buildings: Sequence[int | World] | WorldPool,
        *,
        area_m: float = 16.0,
        map_cells: int = 40,
        n_images: int | tuple[int, int] | range = 20,
        max_goal_actions: int = 20,
        image_res: int = 64,
        batch_size: int = 4,
        cache: Cache | str | Path | None = None,
        world_config: WorldConfig | None = None,
        world_loader: Callable[[int], World] | None = None,
        max_worlds: int = 4,
        render_cache: bool = True,
        images: str = "window",
        path_area_m: float = 8.0,
        sensing: SensingConfig | None = None,
        variants: int = 2,
    ) -> None:
        if images not in MAP_PLAN_IMAGES:
            raise ValueError(f"MapPlanBatcher: images {images!r} is not one of {', '.join(MAP_PLAN_IMAGES)}")
        if not 0.4 <= float(path_area_m) <= float(area_m):
            raise ValueError(f"MapPlanBatcher: path_area_m = {path_area_m} must be in [0.4, {area_m}]")
        self.images, self.path_area_m = images, float(path_area_m)
        self.pool = _pool(buildings, image_res=image_res, cache=cache, world_config=world_config,
                          world_loader=world_loader, max_worlds=max_worlds, render_cache=render_cache,
                          sensing=sensing, variants=variants)
        self.area_m, self.map_cells = float(area_m), int(map_cells)
        self.n_images, self.batch_size = n_images, int(batch_size)
        self.max_goal_actions, self.image_res = int(max_goal_actions), int(image_res)
        _draw_count(np.random.default_rng(0), n_images)
        if self.max_goal_actions < 1:
            raise ValueError(f"max_goal_actions = {max_goal_actions} must be at least 1")

    def _check_step(self, lat: Lattice) -> None:
        step = lat.config.step_m
        if abs(self.area_m / self.map_cells - step) > 1e-6:
            raise ValueError(f"MapPlanBatcher: area_m / map_cells = {self.area_m / self.map_cells} m "
                             f"must equal the lattice step {step} m (one planner cell per node)")

    def _origin(self, wd: WorldData, rng) -> tuple[int, int]:
        v = wd.valid
        m = self.map_cells
        c = v[rng.integers(len(v))]
        org = []
        for k in range(2):
            lo, hi = int(v[:, k].min()), int(v[:, k].max())
            a, b = sorted((lo, hi - m + 1))
            org.append(int(np.clip(int(c[k]) - m // 2, a, b)))
        return org[0], org[1]

    def _window_item(self, wd: WorldData, rng, n: int):
        """The paper's item: a random window, a goal in it, a start in it, images uniform over it."""
        m = self.map_cells
        ix0, iy0 = self._origin(wd, rng)
        v = wd.valid
        inside = np.flatnonzero((v[:, 0] >= ix0) & (v[:, 0] < ix0 + m)
                                & (v[:, 1] >= iy0) & (v[:, 1] < iy0 + m))
        nodes = np.unique(v[inside, :2], axis=0)
        for _ in range(100):
            g = nodes[rng.integers(len(nodes))]
            d = wd.distances((int(g[0]), int(g[1])))
            dv = d[wd.valid_idx[inside]]
            cand = inside[(dv >= 1) & (dv <= self.max_goal_actions)]
            if len(cand):
                break
        else:
            raise RuntimeError(f"{wd.lattice.building_id}: no start within {self.max_goal_actions} "
                               f"actions of any goal tried in the area at ({ix0}, {iy0})")
        start = v[cand[rng.integers(len(cand))]]
        return (ix0, iy0), g, d, start, inside[_choose(rng, len(inside), n)]

    def _path_item(self, wd: WorldData, rng, n: int):
        """An item laid out as a full-system episode of ``compare run``: a goal node and a start
        1..``max_goal_actions`` actions from it anywhere in the building, the window centred
        between them (:func:`learned.planner.lattice_plan_window`), and the images random
        states in the ``path_area_m`` square around the expert path (``N-from-env``)."""
        from sim.episodes import path_area_box

        from .planner import lattice_plan_window

        lat, v = wd.lattice, wd.valid
        for _ in range(100):
            g = v[rng.integers(len(v)), :2]
            d = wd.distances((int(g[0]), int(g[1])))
            cand = np.flatnonzero((d[wd.valid_idx] >= 1) & (d[wd.valid_idx] <= self.max_goal_actions))
            if len(cand):
                break
        else:
            raise RuntimeError(f"{lat.building_id}: no start within {self.max_goal_actions} actions of "
                               "any goal tried")
        start = v[cand[rng.integers(len(cand))]]
        path = lat.rollout(tuple(int(x) for x in start), lat.expert_plan(tuple(int(x) for x in start), d))
        x0, y0, x1, y1 = path_area_box(lat, path, self.path_area_m)
        xy = lat.node_xy(v[:, 0], v[:, 1])
        pool = np.flatnonzero((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1))
        origin, _ = lattice_plan_window(lat, start, g, self.map_cells)
        return origin, g, d, start, pool[_choose(rng, len(pool), n)]

    def sample(self, rng: np.random.Generator, batch_size: int | None = None,
               n_images: int | None = None) -> dict[str, np.ndarray]:
        bsz = int(batch_size or self.batch_size)
        n = int(n_images) if n_images is not None else _draw_count(rng, self.n_images)
        m, r = self.map_cells, self.image_res
        out = {
            "images": np.empty((bsz, n, r, r, 3), np.uint8),
            "states": np.empty((bsz, n, 3), np.int64),
            "poses": np.empty((bsz, n, 3), np.float32),
            "goal": np.zeros((bsz, m, m), np.float32),
            "goal_cell": np.empty((bsz, 2), np.int64),
            "start_state": np.empty((bsz, 3), np.int64),
            "start_pose": np.empty((bsz, 3), np.float32),
            "start_cell": np.empty((bsz, 3), np.int64),
            "start_distance": np.empty((bsz,), np.int32),
            "optimal": np.empty((bsz, 4, 4, m, m), bool),
            "valid": np.empty((bsz, 4, m, m), bool),
            "distance": np.empty((bsz, 4, m, m), np.int32),
            "node_free": np.empty((bsz, m, m), bool),
            "origin": np.empty((bsz, 2), np.int64),
            "area": np.empty((bsz, 4), np.float64),
            "building": np.empty((bsz,), np.int64),
        }
        th, rr, cc = np.meshgrid(np.arange(4), np.arange(m), np.arange(m), indexing="ij")
        for b in range(bsz):
            wd = self.pool.sample(rng)
            lat = wd.lattice
            self._check_step(lat)
            item = self._path_item if self.images == "path" else self._window_item
            (ix0, iy0), g, d, start, rows = item(wd, rng, n)
            st = wd.valid[rows]
            # dense grids over the window: (4, M, M) states
            ny, nx = lat.shape
            ix, iy = cc + ix0, rr + iy0
            inb = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            ixc, iyc = np.clip(ix, 0, nx - 1), np.clip(iy, 0, ny - 1)
            valid = inb & lat.node_valid[iyc, ixc]
            idx = (iyc * nx + ixc) * 4 + th
            dist = np.where(valid, d[idx], -1).astype(np.int32)
            opt = wd.optimal(d, idx) & valid[..., None]  # (4, M, M, 4)
            x0 = float(lat.node_xy(ix0, iy0)[0]) - lat.config.step_m / 2
            y0 = float(lat.node_xy(ix0, iy0)[1]) - lat.config.step_m / 2
            cx, cy = x0 + self.area_m / 2, y0 + self.area_m / 2
            pose = lat.pose(st)
            sp = lat.pose(start)
            gr, gc = int(g[1]) - iy0, int(g[0]) - ix0
            if wd.sensing.realistic:  # jittered renders with photometric noise, registered where taken
                out["images"][b], pose = wd.sense_rows(rows, rng)
            else:
                out["images"][b] = wd.renders[rows] if wd.render_cache else wd.images(st)
            out["states"][b] = st
            out["poses"][b] = np.stack([pose[:, 0] - cx, pose[:, 1] - cy, pose[:, 2]], -1)
            out["goal"][b, gr, gc] = 1.0
            out["goal_cell"][b] = (gr, gc)
            out["start_state"][b] = start
            out["start_pose"][b] = (sp[0] - cx, sp[1] - cy, sp[2])
            out["start_cell"][b] = (start[2], start[1] - iy0, start[0] - ix0)
            out["start_distance"][b] = d[lat.index(start)]
            out["optimal"][b] = np.moveaxis(opt, -1, 1)
            out["valid"][b] = valid
            out["distance"][b] = dist
            out["node_free"][b] = valid[0]
            out["origin"][b] = (ix0, iy0)
            out["area"][b] = (x0, y0, x0 + self.area_m, y0 + self.area_m)
            out["building"][b] = wd.seed
        return out

    def __call__(self, rng: np.random.Generator, it: int = 0) -> dict[str, np.ndarray]:
        return self.sample(rng)


__all__ = ["MAP_PLAN_IMAGES", "FreeSpaceBatcher", "MapPlanBatcher"]
