"""OMPL geometric planning on an occupancy grid, converted to lattice actions.

1. The blocked planning grid (:func:`classical.occupancy.planning_grid`, optimistic or
   pessimistic) is the only collision model: OMPL plans in ``RealVectorStateSpace(2)``
   over the grid's extent with a Python validity callback on it (motion checks every
   half cell), and the solution is simplified.
2. The continuous path becomes lattice actions by a breadth-first search over lattice
   states ``(ix, iy, theta)`` (turns and 40 cm forwards, unit cost) restricted to nodes
   within ``corridor_m`` of the OMPL path (widened once if that fails), where a node is
   usable when its cell is free and a forward is allowed only if *every* cell of the
   swept segment is free on the same grid (the simulator's rule). The lattice geometry
   comes from :class:`sim.lattice.LatticeConfig` only, never the ground truth.
3. Every failure is a :meth:`sim.types.Plan.failure` with diagnostics in ``info``.

OMPL's global RNG is reseeded from ``PlannerConfig.seed`` before each query, so the same
inputs give the same plan (for RRT-Connect; RRT* and PRM* run for their whole time
budget, so their result also depends on the machine's speed).
"""

from __future__ import annotations

import heapq
import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from classical.occupancy import MODES, cell_offset, planning_grid
from classical.types import OccupancyGrid
from sim.config import check_choice, check_range
from sim.lattice import DIRS, LatticeConfig, swept_free
from sim.types import FORWARD, LEFT, RIGHT, MapOutput, Plan

PLANNERS = ("rrtconnect", "prmstar", "rrtstar", "lattice-astar")


@dataclass(frozen=True)
class PlannerConfig:
    """OMPL planner settings."""

    planner: str = "rrtconnect"
    """OMPL's "rrtconnect" (stops at the first solution), "prmstar" or "rrtstar" (use the whole
    budget), then the path converted to lattice actions; or "lattice-astar", not OMPL: A* over
    the lattice's states on the same planning grid (unit action costs, the node distance as
    heuristic), the fewest actions there are: an opt-in ablation planner."""
    max_checks: int = 20000
    """OMPL solve budget in state-validity checks: the solve stops after this many, so the
    same seed gives the same plan however busy the machine is (a time budget does not)."""
    time_limit_s: float = 1.0
    """Safety cap on the solve's wall time (seconds); the check budget normally ends it first."""
    simplify: bool = True
    """Simplify the OMPL path (``PathSimplifier.simplifyMax``: vertex reduction, collapsing,
    smoothing until nothing improves; deterministic) before the lattice conversion."""
    mode: str = "pessimistic"
    """Unknown cells are blocked ("pessimistic") or free ("optimistic")."""
    corridor_m: float = 0.6
    """Lattice nodes within this distance of the OMPL path may be used (doubled once on failure)."""
    seed: int = 0
    """Seed of OMPL's RNG (reset before every query)."""
    clear_start_m: float = 0.2
    """If the start node is blocked on the map, cells within this radius of it are taken as
    free for this query (the robot stands there, as costmaps clear the robot footprint)."""
    goal_snap_m: float = 0.4
    """A blocked goal node moves to the nearest free node within this distance (0: never)."""

    def __post_init__(self) -> None:
        check_choice("PlannerConfig", "planner", self.planner, PLANNERS)
        check_range("PlannerConfig", "time_limit_s", self.time_limit_s, 1e-4, 60.0)
        check_range("PlannerConfig", "max_checks", self.max_checks, 100, 10**8, integer=True)
        check_choice("PlannerConfig", "mode", self.mode, MODES)
        check_range("PlannerConfig", "corridor_m", self.corridor_m, 0.0, 100.0)
        check_range("PlannerConfig", "seed", self.seed, 0, 2**31 - 1, integer=True)
        check_range("PlannerConfig", "clear_start_m", self.clear_start_m, 0.0, 5.0)
        check_range("PlannerConfig", "goal_snap_m", self.goal_snap_m, 0.0, 10.0)
        if not isinstance(self.simplify, bool):
            raise ValueError(f"PlannerConfig.simplify = {self.simplify!r} must be a bool")


def _occupancy_of(world_map) -> OccupancyGrid:
    if isinstance(world_map, OccupancyGrid):
        return world_map
    data = getattr(world_map, "data", None)
    if isinstance(data, OccupancyGrid):
        return data
    occ = getattr(data, "occupancy", None)
    if isinstance(occ, OccupancyGrid):
        return occ
    if isinstance(data, dict) and isinstance(data.get("occupancy"), OccupancyGrid):
        return data["occupancy"]
    raise ValueError(f"world_map.data = {type(data).__name__} has no OccupancyGrid "
                     "(expected an OccupancyGrid or an object with .occupancy)")


class _LatticeOnGrid:
    """Lattice nodes and forward moves valid on one blocked grid (vectorized, cached)."""

    def __init__(self, blocked: np.ndarray, grid: OccupancyGrid, lat: LatticeConfig, outside_blocked: bool):
        if abs(grid.cell_m - lat.cell_m) > 1e-9:
            raise ValueError(f"grid cell_m = {grid.cell_m} differs from lattice cell_m = {lat.cell_m}")
        self.blocked = blocked
        h, w = blocked.shape
        r0, c0 = cell_offset(grid)
        s, off = lat.step_cells, lat.offset_cells
        self.s = s
        # lattice indices covering the grid (node cell = off + s * i in world cells)
        self.ix0 = int(math.ceil((c0 - off) / s))
        self.iy0 = int(math.ceil((r0 - off) / s))
        ix1 = int(math.floor((c0 + w - 1 - off) / s))
        iy1 = int(math.floor((r0 + h - 1 - off) / s))
        self.nx, self.ny = max(ix1 - self.ix0 + 1, 0), max(iy1 - self.iy0 + 1, 0)
        cols = off + s * (self.ix0 + np.arange(self.nx)) - c0
        rows = off + s * (self.iy0 + np.arange(self.ny)) - r0
        free = ~blocked
        self.node = free[np.ix_(rows, cols)]
        # leaving the grid is never a valid forward (outside is unknown)
        fwd = swept_free(free, rows, cols, s) & self.node[:, :, None]
        self.fwd = fwd
        self.outside_blocked = outside_blocked

    def node_free(self, ix: int, iy: int) -> bool:
        j, i = iy - self.iy0, ix - self.ix0
        if 0 <= i < self.nx and 0 <= j < self.ny:
            return bool(self.node[j, i])
        return not self.outside_blocked


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P,) distance of points p (P, 2) to the polyline with segments a[k] -> b[k]."""
    ab = b - a  # (S, 2)
    ap = p[:, None, :] - a[None]  # (P, S, 2)
    den = np.maximum((ab**2).sum(-1), 1e-12)
    t = np.clip((ap * ab[None]).sum(-1) / den, 0.0, 1.0)
    d = ap - t[..., None] * ab[None]
    return np.sqrt((d**2).sum(-1)).min(axis=1)


def _backtrack(parent: dict, found: tuple, ox: int, oy: int) -> tuple[list[int], list[tuple[int, int, int]]]:
    """Actions and states from the search's root to ``found`` through ``parent`` (state ->
    (previous state, action) or None at the root), the states shifted by ``(ox, oy)``."""
    actions, states = [], [found]
    st = found
    while parent[st] is not None:
        st, a = parent[st]
        actions.append(a)
        states.append(st)
    actions.reverse()
    states.reverse()
    return actions, [(x + ox, y + oy, th) for x, y, th in states]


class OmplGridPlanner:
    """:class:`sim.types.Planner` on an occupancy map with OMPL (see the module docstring)."""

    def __init__(self, cfg: PlannerConfig | None = None, lattice: LatticeConfig | None = None):
        self.cfg = cfg or PlannerConfig()
        self.lattice = lattice or LatticeConfig()
        self._cache: tuple | None = None  # (grid, mode, blocked, lattice-on-grid)

    # ------------------------------------------------------------------ helpers
    def _prepare(self, grid: OccupancyGrid):
        mode = self.cfg.mode
        if self._cache is not None and self._cache[0] is grid and self._cache[1] == mode:
            return self._cache[2], self._cache[3]
        blocked = planning_grid(grid, mode)
        log = _LatticeOnGrid(blocked, grid, self.lattice, outside_blocked=(mode == "pessimistic"))
        self._cache = (grid, mode, blocked, log)
        return blocked, log

    def _ompl(self, grid: OccupancyGrid, blocked: np.ndarray, a_xy, b_xy):
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_NONE)  # reseeding after the first RNG logs an error
        ou.RNG.setSeed(int(self.cfg.seed) + 1)  # OMPL wants a seed > 0
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        x0, y0, x1, y1 = grid.extent
        cell = grid.cell_m
        h, w = blocked.shape
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, x0)
        bounds.setHigh(0, x1 - 1e-6)
        bounds.setLow(1, y0)
        bounds.setHigh(1, y1 - 1e-6)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        bl = blocked  # closure
        checks = [0]

        def valid(state) -> bool:
            checks[0] += 1
            c = int((state[0] - x0) / cell)
            r = int((state[1] - y0) / cell)
            if c < 0 or r < 0 or c >= w or r >= h:
                return False
            return not bool(bl[r, c])

        ss.setStateValidityChecker(valid)
        si = ss.getSpaceInformation()
        si.setStateValidityCheckingResolution(0.5 * cell / max(space.getMaximumExtent(), cell))
        s, g = space.allocState(), space.allocState()
        s[0], s[1] = float(a_xy[0]), float(a_xy[1])
        g[0], g[1] = float(b_xy[0]), float(b_xy[1])
        ss.setStartAndGoalStates(s, g)
        planner = {"rrtconnect": og.RRTConnect, "prmstar": og.PRMstar, "rrtstar": og.RRTstar}[
            self.cfg.planner](si)
        ss.setPlanner(planner)
        t0 = time.perf_counter()
        budget = int(self.cfg.max_checks)
        ptc = ob.plannerOrTerminationCondition(
            ob.PlannerTerminationCondition(lambda: checks[0] >= budget),
            ob.timedPlannerTerminationCondition(float(self.cfg.time_limit_s)))
        status = ss.solve(ptc)
        solve_ms = 1000.0 * (time.perf_counter() - t0)
        info = {"ompl_status": status.asString(), "ompl_solve_ms": solve_ms,
                "ompl_exact": bool(ss.haveExactSolutionPath()), "ompl_checks": int(checks[0]),
                "ompl_budget_hit": "checks" if checks[0] >= budget else
                ("time" if solve_ms >= 1000.0 * self.cfg.time_limit_s else None)}
        if not ss.haveSolutionPath():
            return None, info
        path = ss.getSolutionPath()
        if ss.haveExactSolutionPath() and self.cfg.simplify:
            t1 = time.perf_counter()
            og.PathSimplifier(si).simplifyMax(path)
            info["ompl_simplify_ms"] = 1000.0 * (time.perf_counter() - t1)
        xy = np.array([[path.getState(i)[0], path.getState(i)[1]] for i in range(path.getStateCount())])
        info["path_length_m"] = float(path.length())
        info["path_states"] = int(len(xy))
        return xy, info

    def _astar(self, log: _LatticeOnGrid, start, goal_node, allowed: np.ndarray):
        """A* over lattice states (unit action costs; heuristic: the Manhattan node distance to
        ``goal_node``, admissible since a forward moves one node): the fewest actions from
        ``start`` to any orientation at ``goal_node``, or None. Ties pop in insertion order."""
        ox, oy = log.ix0, log.iy0
        s0 = (start[0] - ox, start[1] - oy, start[2])
        gx, gy = goal_node[0] - ox, goal_node[1] - oy
        ny, nx = log.ny, log.nx
        fwd = log.fwd
        parent: dict[tuple, tuple | None] = {s0: None}
        cost = {s0: 0}
        heap = [(abs(gx - s0[0]) + abs(gy - s0[1]), 0, 0, s0)]
        count = 1
        found = None
        while heap:
            _, g, _, st = heapq.heappop(heap)
            if g > cost[st]:
                continue
            x, y, th = st
            if x == gx and y == gy:
                found = st
                break
            dx, dy = DIRS[th]
            nbrs = [((x, y, (th + 1) % 4), LEFT), ((x, y, (th - 1) % 4), RIGHT)]
            if fwd[y, x, th]:
                x2, y2 = x + int(dx), y + int(dy)
                if 0 <= x2 < nx and 0 <= y2 < ny and allowed[y2, x2]:
                    nbrs.insert(0, ((x2, y2, th), FORWARD))
            for nb, a in nbrs:
                if g + 1 < cost.get(nb, 1 << 60):
                    cost[nb] = g + 1
                    parent[nb] = (st, a)
                    heapq.heappush(heap, (g + 1 + abs(gx - nb[0]) + abs(gy - nb[1]), g + 1, count, nb))
                    count += 1
        return None if found is None else _backtrack(parent, found, ox, oy)

    def _bfs(self, log: _LatticeOnGrid, start, goal_node, allowed: np.ndarray):
        """Fewest actions from ``start`` (ix, iy, th) to any orientation at ``goal_node``
        over states whose node is ``allowed`` (ny, nx) on ``log``'s grid indices."""
        ox, oy = log.ix0, log.iy0
        sx, sy, sth = start[0] - ox, start[1] - oy, start[2]
        gx, gy = goal_node[0] - ox, goal_node[1] - oy
        ny, nx = log.ny, log.nx
        parent = {(sx, sy, sth): None}
        q = deque([(sx, sy, sth)])
        fwd = log.fwd
        found = None
        while q:
            st = q.popleft()
            x, y, th = st
            if x == gx and y == gy:
                found = st
                break
            dx, dy = DIRS[th]
            nbrs = []
            if fwd[y, x, th]:
                x2, y2 = x + int(dx), y + int(dy)
                if 0 <= x2 < nx and 0 <= y2 < ny and allowed[y2, x2]:
                    nbrs.append(((x2, y2, th), FORWARD))
            nbrs.append(((x, y, (th + 1) % 4), LEFT))
            nbrs.append(((x, y, (th - 1) % 4), RIGHT))
            for nb, a in nbrs:
                if nb not in parent:
                    parent[nb] = (st, a)
                    q.append(nb)
        return None if found is None else _backtrack(parent, found, ox, oy)

    # ------------------------------------------------------------------ plan
    def plan(self, world_map: MapOutput, start: np.ndarray, goal: np.ndarray) -> Plan:
        t_all = time.perf_counter()
        grid = _occupancy_of(world_map)
        start = np.asarray(start, np.float64).reshape(-1)
        goal = np.asarray(goal, np.float64).reshape(-1)
        if start.shape != (3,) or goal.shape != (3,) or not (np.isfinite(start).all()
                                                            and np.isfinite(goal).all()):
            raise ValueError(f"start = {start!r} and goal = {goal!r} must be finite (x, y, yaw)")
        cfg = self.cfg
        base = {"planner": cfg.planner, "mode": cfg.mode, "seed": cfg.seed}
        blocked, log = self._prepare(grid)
        s_state = self.lattice.nearest_state(start)
        g_state = self.lattice.nearest_state(goal)
        base.update(start_state=s_state, goal_node=g_state[:2])

        def done(**info):
            info["total_ms"] = 1000.0 * (time.perf_counter() - t_all)
            return info

        def in_grid(ix, iy):
            return 0 <= ix - log.ix0 < log.nx and 0 <= iy - log.iy0 < log.ny

        if not in_grid(*s_state[:2]):
            return Plan.failure("start blocked", **done(**base))
        if not log.node_free(*s_state[:2]) and cfg.clear_start_m > 0:
            blocked, log = self._cleared(grid, blocked, [self.lattice.node_xy(s_state[0], s_state[1])])
            base["start_cleared"] = True
        if not log.node_free(*s_state[:2]):
            return Plan.failure("start blocked", **done(**base))
        if (not in_grid(*g_state[:2]) or not log.node_free(*g_state[:2])) and cfg.goal_snap_m > 0:
            snapped = self._snap(log, g_state, cfg.goal_snap_m)
            if snapped is not None:
                base["goal_snapped_from"] = g_state[:2]
                g_state = snapped
                base["goal_node"] = g_state[:2]
        if not in_grid(*g_state[:2]) or not log.node_free(*g_state[:2]):
            return Plan.failure("goal blocked", **done(**base))
        a_xy = self.lattice.node_xy(s_state[0], s_state[1])
        b_xy = self.lattice.node_xy(g_state[0], g_state[1])
        if s_state[:2] == g_state[:2]:
            return self._make_plan([], [s_state], done(**base, path_length_m=0.0))

        if cfg.planner == "lattice-astar":
            t_search = time.perf_counter()
            res = self._astar(log, s_state, g_state[:2], log.node)
            base["search_ms"] = 1000.0 * (time.perf_counter() - t_search)
            if res is None:
                return Plan.failure("no solution", **done(**base))
            actions, states = res
            base["lattice_length_m"] = float(sum(a == FORWARD for a in actions) * self.lattice.step_m)
            return self._make_plan(actions, states, done(**base))
        xy, oinfo = self._ompl(grid, blocked, a_xy, b_xy)
        base.update(oinfo)
        if xy is None:
            return Plan.failure("no solution", **done(**base))
        if not oinfo["ompl_exact"]:
            return Plan.failure("approximate solution only", **done(**base))

        t_conv = time.perf_counter()
        iy, ix = np.mgrid[0 : log.ny, 0 : log.nx]
        nodes_xy = self.lattice.node_xy(ix + log.ix0, iy + log.iy0).reshape(-1, 2)
        dist = _seg_dist(nodes_xy, xy[:-1], xy[1:]).reshape(log.ny, log.nx)
        res = None
        corridor = cfg.corridor_m
        for corridor in (cfg.corridor_m, 2.0 * cfg.corridor_m):
            allowed = (dist <= corridor + 1e-9) & log.node
            res = self._bfs(log, s_state, g_state[:2], allowed)
            if res is not None:
                break
        base["convert_ms"] = 1000.0 * (time.perf_counter() - t_conv)
        if res is None:
            return Plan.failure("no lattice conversion", **done(**base, corridor_m=corridor))
        actions, states = res
        base["corridor_m"] = corridor
        base["lattice_length_m"] = float(sum(a == FORWARD for a in actions) * self.lattice.step_m)
        return self._make_plan(actions, states, done(**base))

    def _cleared(self, grid: OccupancyGrid, blocked: np.ndarray, xys) -> tuple[np.ndarray, _LatticeOnGrid]:
        """``blocked`` with the cells within ``clear_start_m`` of each of ``xys`` taken as free."""
        blocked = blocked.copy()
        r0, c0 = cell_offset(grid)
        rad = self.cfg.clear_start_m
        h, w = blocked.shape
        for x, y in xys:  # only the cells of the disc's bounding box
            ca, cb = max(int(math.floor((x - rad) / grid.cell_m)) - c0, 0), min(
                int(math.ceil((x + rad) / grid.cell_m)) - c0 + 1, w)
            ra, rb = max(int(math.floor((y - rad) / grid.cell_m)) - r0, 0), min(
                int(math.ceil((y + rad) / grid.cell_m)) - r0 + 1, h)
            if ca >= cb or ra >= rb:
                continue
            cy, cx = np.mgrid[ra:rb, ca:cb]
            near = np.hypot((cx + c0 + 0.5) * grid.cell_m - x, (cy + r0 + 0.5) * grid.cell_m - y) <= rad
            blocked[ra:rb, ca:cb][near] = False
        outside = self.cfg.mode == "pessimistic"
        return blocked, _LatticeOnGrid(blocked, grid, self.lattice, outside_blocked=outside)

    def rejoin(self, world_map: MapOutput, start: np.ndarray, plan: Plan, from_index: int = 0,
               max_actions: int = 12) -> Plan:
        """The fewest lattice actions from ``start`` back onto a state of ``plan`` (index at least
        ``from_index``; among equally short ways the latest state), then the rest of ``plan``.

        Breadth-first over the lattice on the planning grid (the same forward rule as
        :meth:`plan`), at most ``max_actions`` deep. The cells around the robot and around the
        plan's states still to come are taken as free (``clear_start_m``): the robot stands
        there, and the plan was made on the true map, which a sparse map may have left unknown.
        A failure is a :meth:`Plan.failure` ("start blocked", "no way back onto the plan").
        """
        t0 = time.perf_counter()
        grid = _occupancy_of(world_map)
        blocked, log = self._prepare(grid)
        s = self.lattice.nearest_state(np.asarray(start, np.float64).reshape(3))
        info = {"planner": "rejoin", "start_state": s, "from_index": int(from_index)}
        if self.cfg.clear_start_m > 0:
            keep = [self.lattice.node_xy(s[0], s[1])]
            keep += [self.lattice.node_xy(st[0], st[1]) for st in plan.states[max(int(from_index), 0):]]
            blocked, log = self._cleared(grid, blocked, keep)
        ox, oy = log.ix0, log.iy0
        x0, y0, th0 = s[0] - ox, s[1] - oy, s[2]
        if not (0 <= x0 < log.nx and 0 <= y0 < log.ny) or not log.node[y0, x0]:
            return Plan.failure("start blocked", **info, total_ms=1000.0 * (time.perf_counter() - t0))
        targets: dict[tuple[int, int, int], int] = {}
        for k in range(max(int(from_index), 0), len(plan.states)):
            ix, iy, th = plan.states[k]
            targets[(ix - ox, iy - oy, th)] = k  # the latest index of a state wins
        parent: dict[tuple[int, int, int], tuple | None] = {(x0, y0, th0): None}
        frontier = [(x0, y0, th0)]
        found = None
        for _depth in range(max_actions + 1):
            hits = [targets[st] for st in frontier if st in targets]
            if hits:
                k = max(hits)
                found = next(st for st in frontier if targets.get(st) == k)
                break
            nxt = []
            for st in frontier:
                x, y, th = st
                dx, dy = DIRS[th]
                nbrs = [((x, y, (th + 1) % 4), LEFT), ((x, y, (th - 1) % 4), RIGHT)]
                if log.fwd[y, x, th]:
                    x2, y2 = x + int(dx), y + int(dy)
                    if 0 <= x2 < log.nx and 0 <= y2 < log.ny and log.node[y2, x2]:
                        nbrs.insert(0, ((x2, y2, th), FORWARD))
                for nb, a in nbrs:
                    if nb not in parent:
                        parent[nb] = (st, a)
                        nxt.append(nb)
            frontier = nxt
            if not frontier:
                break
        info["total_ms"] = 1000.0 * (time.perf_counter() - t0)
        if found is None:
            return Plan.failure("no way back onto the plan", **info)
        k = targets[found]
        actions, states = [], [found]
        st = found
        while parent[st] is not None:
            st, a = parent[st]
            actions.append(a)
            states.append(st)
        actions.reverse()
        states.reverse()
        states = [(x + ox, y + oy, th) for x, y, th in states]
        info.update(rejoin_index=k, rejoin_actions=len(actions))
        return self._make_plan(actions + [int(a) for a in plan.actions[k:]],
                               states + [tuple(int(v) for v in st) for st in plan.states[k + 1:]], info)

    def _snap(self, log: _LatticeOnGrid, state, radius_m: float):
        """The free lattice node nearest ``state``'s node within ``radius_m`` (ties: row-major)."""
        k = int(radius_m / self.lattice.step_m + 1e-9)
        best = None
        for dj in range(-k, k + 1):
            for di in range(-k, k + 1):
                d = math.hypot(di, dj) * self.lattice.step_m
                if d > radius_m + 1e-9 or (di == 0 and dj == 0):
                    continue
                ix, iy = state[0] + di, state[1] + dj
                j, i = iy - log.iy0, ix - log.ix0
                if 0 <= i < log.nx and 0 <= j < log.ny and log.node[j, i]:
                    if best is None or d < best[0] - 1e-12:
                        best = (d, (ix, iy, state[2]))
        return None if best is None else best[1]

    def _make_plan(self, actions, states, info) -> Plan:
        st = np.array(states, dtype=np.int64).reshape(-1, 3)
        xy = self.lattice.node_xy(st[:, 0], st[:, 1]).reshape(-1, 2)
        poses = np.concatenate([xy, (st[:, 2:3] * (np.pi / 2)).astype(np.float64)], axis=1)
        info["n_actions"] = len(actions)
        return Plan(tuple(int(a) for a in actions), tuple(tuple(int(v) for v in s) for s in states),
                    poses, ok=True, info=info)


__all__ = ["PLANNERS", "OmplGridPlanner", "PlannerConfig"]
