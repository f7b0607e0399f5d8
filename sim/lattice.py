"""Traversability grid, the 40 cm state lattice, geodesic distances and noisy dynamics.

Grids (traversability, obstacles) have 5 cm cells: cell ``(row, col)`` covers
``x in [col * cell, (col + 1) * cell)``, ``y in [row * cell, (row + 1) * cell)``;
rows run along +y (flip for display with ``origin="lower"``).

Lattice node ``(ix, iy)`` sits at the centre of grid cell
``(row, col) = (offset + step * iy, offset + step * ix)`` where ``step`` is the
number of cells per 40 cm. A state is ``(ix, iy, theta)``; its flat index is
``((iy * nx) + ix) * 4 + theta``.

Obstacles follow the CMP environment: every mesh surface between 10 and 150 cm
above the floor, dilated by the robot radius; the traversable space is the
largest connected component. Unlike CMP, a forward move is valid only if every
cell of the swept segment is traversable, not just the destination.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from .config import check_pair, check_range, to_dict
from .scene import CLASS_ID, Building
from .types import FORWARD, LEFT, RIGHT, STAY, State

LATTICE_VERSION = "1"
UNREACHABLE = np.iinfo(np.int32).max
#: unit steps (dx, dy) for theta = 0..3
DIRS = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], dtype=np.int64)


@dataclass(frozen=True)
class LatticeConfig:
    """How the navigable lattice is derived from a building's geometry."""

    cell_m: float = 0.05
    """Traversability grid cell size (metres)."""
    step_m: float = 0.40
    """Forward step and lattice spacing (metres); a multiple of ``cell_m``."""
    robot_radius_m: float = 0.15
    """Obstacles are dilated by this radius (metres)."""
    obstacle_z_m: tuple[float, float] = (0.10, 1.50)
    """Surfaces between these heights above the floor are obstacles (metres)."""

    def __post_init__(self) -> None:
        check_range("LatticeConfig", "cell_m", self.cell_m, 0.01, 0.2)
        check_range("LatticeConfig", "step_m", self.step_m, 0.1, 2.0)
        check_range("LatticeConfig", "robot_radius_m", self.robot_radius_m, 0.0, 1.0)
        check_pair("LatticeConfig", "obstacle_z_m", self.obstacle_z_m, 0.0, 5.0)
        k = self.step_m / self.cell_m
        if abs(k - round(k)) > 1e-6:
            raise ValueError(
                f"LatticeConfig.step_m = {self.step_m} must be a multiple of cell_m = {self.cell_m}"
            )

    @property
    def step_cells(self) -> int:
        return int(round(self.step_m / self.cell_m))

    @property
    def offset_cells(self) -> int:
        """Grid index of lattice node 0 along each axis."""
        return self.step_cells // 2

    def node_xy(self, ix, iy) -> np.ndarray:
        """World (x, y) of lattice node indices (pure geometry: no traversability needed)."""
        ix, iy = np.asarray(ix), np.asarray(iy)
        x = (self.offset_cells + self.step_cells * ix + 0.5) * self.cell_m
        y = (self.offset_cells + self.step_cells * iy + 0.5) * self.cell_m
        return np.stack([x, y], axis=-1)

    def nearest_state(self, pose) -> tuple[int, int, int]:
        """The lattice state nearest a world pose (x, y, yaw); not necessarily free."""
        x, y, yaw = (float(v) for v in pose)
        ix = int(round((x / self.cell_m - 0.5 - self.offset_cells) / self.step_cells))
        iy = int(round((y / self.cell_m - 0.5 - self.offset_cells) / self.step_cells))
        return ix, iy, int(round(yaw / (np.pi / 2))) % 4


def rasterize_obstacles(
    building: Building, cfg: LatticeConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``(obstacle, floor)`` boolean grids (H, W) from the mesh.

    Obstacle: every non-floor, non-ceiling triangle whose z-range meets the
    obstacle slab; vertical triangles mark the segment they project to,
    others their projected area (exact for the vertical and horizontal faces the
    generator emits). Floor: the projection of floor triangles.
    """
    cell = cfg.cell_m
    h = int(np.ceil(building.depth / cell - 1e-9))
    w = int(np.ceil(building.width / cell - 1e-9))
    shift = 4
    scale = (1 << shift) / cell
    tri = building.vertices[building.triangles].astype(np.float64)  # (T, 3, 3)
    # OpenCV draws pixel (c, r) centred at integer coords: x / cell - 0.5.
    xy = np.round((tri[:, :, :2] - 0.5 * cell) * scale).astype(np.int32)  # (T, 3, 2) (col, row)
    zmin, zmax = tri[:, :, 2].min(1), tri[:, :, 2].max(1)
    cls = building.tri_class
    lo, hi = cfg.obstacle_z_m
    solid = (cls != CLASS_ID["floor"]) & (cls != CLASS_ID["ceiling"]) & (zmax >= lo) & (zmin <= hi)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    nz = np.abs(np.cross(e1, e2)[:, 2])
    vertical = nz < 1e-9

    obstacle = np.zeros((h, w), np.uint8)
    flat = np.flatnonzero(solid & ~vertical)
    for t in flat:
        cv2.fillConvexPoly(obstacle, xy[t], 1, lineType=cv2.LINE_8, shift=shift)
    vert = np.flatnonzero(solid & vertical)
    if vert.size:
        segs = []
        for t in vert:
            p = xy[t]
            # the projected segment: the two corners farthest apart
            d = ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1)
            i, j = np.unravel_index(np.argmax(d), d.shape)
            segs.append(np.stack([p[i], p[j]]))
        cv2.polylines(obstacle, segs, False, 1, lineType=cv2.LINE_8, shift=shift)

    floor = np.zeros((h, w), np.uint8)
    for t in np.flatnonzero(cls == CLASS_ID["floor"]):
        cv2.fillConvexPoly(floor, xy[t], 1, lineType=cv2.LINE_8, shift=shift)
    return obstacle.astype(bool), floor.astype(bool)


def swept_free(free: np.ndarray, rows: np.ndarray, cols: np.ndarray, step: int) -> np.ndarray:
    """(len(rows), len(cols), 4) bool: for lattice nodes at grid cells ``(rows[j],
    cols[i])``, whether all ``step + 1`` cells of the forward segment in each orientation
    are ``free`` and inside the grid (windowed counts via cumulative sums). Shared by the
    simulator's lattice and any planner that converts paths to lattice moves."""
    h, w = free.shape
    fx = np.zeros((h, w + 1), np.int32)
    fx[:, 1:] = np.cumsum(free, axis=1)
    fy = np.zeros((h + 1, w), np.int32)
    fy[1:, :] = np.cumsum(free, axis=0)
    out = np.zeros((len(rows), len(cols), 4), bool)
    R, C = np.meshgrid(rows, cols, indexing="ij")
    for th, (dx, dy) in enumerate(DIRS):
        c2, r2 = C + dx * step, R + dy * step
        inside = (c2 >= 0) & (c2 < w) & (r2 >= 0) & (r2 < h)
        c2c, r2c = np.clip(c2, 0, w - 1), np.clip(r2, 0, h - 1)
        if dx:
            a, b = np.minimum(C, c2c), np.maximum(C, c2c)
            cnt = fx[R, b + 1] - fx[R, a]
        else:
            a, b = np.minimum(R, r2c), np.maximum(R, r2c)
            cnt = fy[b + 1, C] - fy[a, C]
        out[:, :, th] = inside & (cnt == step + 1)
    return out


def _disk(radius_cells: float) -> np.ndarray:
    r = int(np.floor(radius_cells))
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return (xx**2 + yy**2 <= radius_cells**2 + 1e-9).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class Lattice:
    """The navigable world of one building: grids, lattice nodes and their dynamics."""

    building_id: str
    config: LatticeConfig
    obstacle: np.ndarray  #: (H, W) bool, raw obstacle surfaces
    traversable: np.ndarray  #: (H, W) bool, free after dilation, largest component
    node_valid: np.ndarray  #: (ny, nx) bool, lattice nodes in the largest lattice component
    forward_ok: np.ndarray  #: (ny, nx, 4) bool, forward from (ix, iy, theta) sweeps free cells only
    offset: int  #: grid index of lattice node 0 along each axis

    # ------------------------------------------------------------------ build
    @classmethod
    def from_building(cls, building: Building, config: LatticeConfig | None = None) -> Lattice:
        cfg = config or LatticeConfig()
        obstacle, floor = rasterize_obstacles(building, cfg)
        r = cfg.robot_radius_m / cfg.cell_m + 1e-6  # 0.15 / 0.05 is 2.9999999999999996
        blocked = cv2.dilate(obstacle.astype(np.uint8), _disk(r)).astype(bool) if r > 0 else obstacle
        free = floor & ~blocked
        lab, n = ndimage.label(free)  # 4-connectivity
        if n == 0:
            raise ValueError(f"building {building.building_id} has no traversable space")
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        free = lab == int(np.argmax(sizes))

        s = cfg.step_cells
        off = cfg.offset_cells
        h, w = free.shape
        nx = (w - 1 - off) // s + 1
        ny = (h - 1 - off) // s + 1
        rows = off + s * np.arange(ny)
        cols = off + s * np.arange(nx)
        node = free[np.ix_(rows, cols)]
        fwd = swept_free(free, rows, cols, s) & node[:, :, None]
        # Largest strongly connected set of nodes (moves are reversible, so weak == strong).
        lat = cls(building.building_id, cfg, obstacle, free, node, fwd, off)
        ncomp, labels = connected_components(lat._graph(), directed=True, connection="strong")
        labels = labels.reshape(ny, nx, 4)[:, :, 0]
        valid_labels = labels[node]
        if valid_labels.size == 0:
            raise ValueError(f"building {building.building_id} has no lattice node on free space")
        best = np.bincount(valid_labels).argmax()
        node = node & (labels == best)
        fwd = fwd & node[:, :, None]
        # a forward into a dropped node cannot happen: dropped nodes are unreachable
        return cls(building.building_id, cfg, obstacle, free, node, fwd, off)

    # ------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) lattice nodes."""
        return self.node_valid.shape  # type: ignore[return-value]

    @property
    def num_states(self) -> int:
        ny, nx = self.shape
        return ny * nx * 4

    @property
    def num_valid_states(self) -> int:
        return int(self.node_valid.sum()) * 4

    def node_xy(self, ix, iy) -> np.ndarray:
        """World (x, y) of lattice nodes (metres; cell centres)."""
        return self.config.node_xy(ix, iy)

    def pose(self, states) -> np.ndarray:
        """World poses (..., 3) = (x, y, yaw) of lattice states (..., 3)."""
        s = np.asarray(states)
        xy = self.node_xy(s[..., 0], s[..., 1])
        return np.concatenate([xy, (s[..., 2:3] * (np.pi / 2)).astype(np.float64)], axis=-1)

    def nearest_state(self, pose) -> State:
        """The lattice state nearest a world pose (x, y, yaw); not necessarily valid."""
        return self.config.nearest_state(pose)

    def is_valid(self, state) -> bool:
        ix, iy, th = state
        ny, nx = self.shape
        return 0 <= ix < nx and 0 <= iy < ny and 0 <= th < 4 and bool(self.node_valid[iy, ix])

    def index(self, states) -> np.ndarray:
        """Flat state indices of (..., 3) states."""
        s = np.asarray(states, dtype=np.int64)
        nx = self.shape[1]
        return (s[..., 1] * nx + s[..., 0]) * 4 + s[..., 2]

    def state_of(self, idx) -> np.ndarray:
        """Inverse of :meth:`index`: (..., 3) int64 states."""
        idx = np.asarray(idx, dtype=np.int64)
        nx = self.shape[1]
        th, node = idx % 4, idx // 4
        return np.stack([node % nx, node // nx, th], axis=-1)

    def valid_states(self) -> np.ndarray:
        """(M, 3) all valid states, in flat-index order (read-only, computed once)."""
        return self._valid_states

    def valid_nodes(self) -> np.ndarray:
        """(N, 2) the distinct ``(ix, iy)`` of the valid states, sorted by ``ix`` then ``iy``
        (``np.unique(valid_states()[:, :2], axis=0)``; read-only, computed once)."""
        return self._valid_nodes

    @cached_property
    def _valid_nodes(self) -> np.ndarray:
        n = np.unique(self._valid_states[:, :2], axis=0)
        n.flags.writeable = False
        return n

    @cached_property
    def _valid_states(self) -> np.ndarray:
        iy, ix = np.nonzero(self.node_valid)
        s = np.stack([np.repeat(ix, 4), np.repeat(iy, 4), np.tile(np.arange(4), ix.size)], axis=1)
        s = s[np.argsort(self.index(s), kind="stable")]
        s.flags.writeable = False
        return s

    @cached_property
    def _valid_node_xy(self) -> np.ndarray:
        return self.node_xy(self._valid_nodes[:, 0], self._valid_nodes[:, 1])

    def nearest_valid_state(self, pose) -> State:
        """The valid lattice state nearest a world pose ``(x, y, yaw)``: the valid node nearest
        ``(x, y)`` (Euclidean; ties to the lower flat index) and the orientation nearest ``yaw``."""
        x, y, yaw = (float(v) for v in np.asarray(pose, np.float64).reshape(3))
        th = int(round(yaw / (np.pi / 2))) % 4
        ix, iy, _ = self.config.nearest_state((x, y, yaw))
        if self.is_valid((ix, iy, th)):
            return ix, iy, th
        d2 = ((self._valid_node_xy - np.array([x, y])) ** 2).sum(axis=1)
        n = self._valid_nodes[int(np.argmin(d2))]
        return int(n[0]), int(n[1]), th

    def sweep(self, start_xy, end_xy) -> tuple[np.ndarray, bool]:
        """Move the robot's centre along the segment ``start_xy -> end_xy`` (world metres) while
        it stays on traversable cells (obstacles dilated by the robot's radius), sampled every
        quarter cell. Returns ``(xy reached, blocked)``: the last free sample and whether the
        segment was cut short."""
        a = np.asarray(start_xy, np.float64).reshape(2)
        b = np.asarray(end_xy, np.float64).reshape(2)
        cell = self.config.cell_m
        n = max(int(np.ceil(np.linalg.norm(b - a) / (0.25 * cell))), 1)
        pts = a + (b - a) * (np.arange(1, n + 1) / n)[:, None]
        h, w = self.traversable.shape
        c = np.floor(pts[:, 0] / cell).astype(np.int64)
        r = np.floor(pts[:, 1] / cell).astype(np.int64)
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        ok[ok] = self.traversable[r[ok], c[ok]]
        if ok.all():
            return b, False
        k = int(np.argmin(ok))
        return (a if k == 0 else pts[k - 1]), True

    # ------------------------------------------------------------- dynamics
    def successors(self) -> np.ndarray:
        """(S, 4) flat index of the state each action leads to (a blocked forward stays).
        Computed once per lattice; do not modify the returned array."""
        return self._successors

    @cached_property
    def _successors(self) -> np.ndarray:
        ny, nx = self.shape
        idx = np.arange(ny * nx * 4)
        th = idx % 4
        node = idx // 4
        nxt = np.empty((idx.size, 4), np.int64)
        nxt[:, STAY] = idx
        nxt[:, LEFT] = node * 4 + (th + 1) % 4
        nxt[:, RIGHT] = node * 4 + (th - 1) % 4
        ok = self.forward_ok.reshape(-1)
        step = DIRS[th, 0] + DIRS[th, 1] * nx
        nxt[:, FORWARD] = np.where(ok, (node + step) * 4 + th, idx)
        nxt.flags.writeable = False
        return nxt

    @cached_property
    def _reverse_graph(self) -> csr_matrix:
        return self._graph().T.tocsr()

    def _graph(self) -> csr_matrix:
        nxt = self._successors
        n = nxt.shape[0]
        src = np.repeat(np.arange(n), 3)
        dst = nxt[:, 1:].reshape(-1)
        keep = src != dst
        return csr_matrix((np.ones(int(keep.sum()), np.float32), (src[keep], dst[keep])), shape=(n, n))

    def step(self, state: State, action: int, *, fail: bool = False) -> tuple[State, bool]:
        """Apply ``action``; returns ``(next_state, collided)``.

        A forward that fails (``fail=True``, actuation noise) leaves the agent in
        place without a collision; a forward into a blocked segment leaves it in
        place and counts as a collision.
        """
        if action not in (STAY, LEFT, RIGHT, FORWARD):
            raise ValueError(f"action {action!r} is not one of 0 stay, 1 left, 2 right, 3 forward")
        ix, iy, th = (int(v) for v in state)
        if action == LEFT:
            return (ix, iy, (th + 1) % 4), False
        if action == RIGHT:
            return (ix, iy, (th - 1) % 4), False
        if action == STAY or fail:
            return (ix, iy, th), False
        if not self.forward_ok[iy, ix, th]:
            return (ix, iy, th), True
        dx, dy = DIRS[th]
        return (ix + int(dx), iy + int(dy), th), False

    # ------------------------------------------------------------- distances
    def distances(self, goal_xy_index: tuple[int, int]) -> np.ndarray:
        """(S,) int32 geodesic distance in actions from every state to the goal node
        (any orientation), by BFS from the goal over the reversed state graph.
        Unreachable or invalid states get :data:`UNREACHABLE`."""
        gx, gy = goal_xy_index
        if not self.is_valid((gx, gy, 0)):
            raise ValueError(f"goal node ({gx}, {gy}) is not a valid lattice node")
        goals = self.index([(gx, gy, t) for t in range(4)])
        d = dijkstra(self._reverse_graph, directed=True, indices=goals, min_only=True)
        out = np.full(d.shape, UNREACHABLE, np.int32)
        fin = np.isfinite(d)
        out[fin] = d[fin].astype(np.int32)
        return out

    def optimal_actions(self, dist: np.ndarray) -> np.ndarray:
        """(S, 4) bool multi-hot: actions whose successor has the minimum distance.
        At the goal, stay (and turning in place) is optimal."""
        nd = dist[self.successors()].astype(np.int64)
        return nd == nd.min(axis=1, keepdims=True)

    def expert_plan(self, start: State, dist: np.ndarray, max_len: int = 10_000) -> list[int]:
        """Optimal actions from ``start`` to the goal (no noise). Ties break towards
        forward, then left, then right."""
        nxt = self.successors()
        s = int(self.index(start))
        if dist[s] >= UNREACHABLE:
            raise ValueError(f"state {tuple(start)} cannot reach the goal")
        actions: list[int] = []
        prefer = (FORWARD, LEFT, RIGHT)
        while dist[s] > 0:
            for a in prefer:
                if dist[nxt[s, a]] == dist[s] - 1:
                    actions.append(a)
                    s = int(nxt[s, a])
                    break
            if len(actions) > max_len:
                raise RuntimeError("expert plan did not terminate")
        return actions

    def rollout(self, start: State, actions) -> list[State]:
        """States visited by applying ``actions`` without noise (len(actions) + 1)."""
        states = [tuple(int(v) for v in start)]
        for a in actions:
            states.append(self.step(states[-1], int(a))[0])
        return states

    # ------------------------------------------------------------- io
    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        meta = json.dumps({"building_id": self.building_id, "config": to_dict(self.config),
                           "offset": self.offset, "version": LATTICE_VERSION})
        np.savez_compressed(buf, meta=np.frombuffer(meta.encode(), np.uint8),
                            obstacle=self.obstacle, traversable=self.traversable,
                            node_valid=self.node_valid, forward_ok=self.forward_ok)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Lattice:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                meta = json.loads(z["meta"].tobytes().decode())
                arr = {k: z[k] for k in ("obstacle", "traversable", "node_valid", "forward_ok")}
        except Exception as e:
            raise ValueError(f"malformed lattice payload: {e}") from e
        c = meta["config"]
        cfg = LatticeConfig(**{**c, "obstacle_z_m": tuple(c["obstacle_z_m"])})
        return cls(meta["building_id"], cfg, offset=int(meta["offset"]), **arr)


def forward_fail_draws(noise_seed: int, steps: int) -> np.ndarray:
    """(steps,) uniform draws in [0, 1): step ``t``'s forward fails iff ``draws[t] < p_fail``.

    A function of the episode's noise seed and the step index only, so every
    method meets the same failures at the same steps (common random numbers).
    """
    return np.random.default_rng(np.random.SeedSequence([int(noise_seed), 0x6E6F6973])).random(steps)


__all__ = [
    "DIRS", "LATTICE_VERSION", "Lattice", "LatticeConfig", "UNREACHABLE",
    "forward_fail_draws", "rasterize_obstacles", "swept_free",
]
