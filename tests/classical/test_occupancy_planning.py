"""Occupancy from points/depth, planning grids, free-space AP and OMPL lattice planning."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from classical.occupancy import (
    OccupancyConfig,
    average_precision,
    free_space_ap,
    occupancy_from_depth,
    occupancy_from_points,
    occupancy_from_world_grid,
    planning_grid,
    world_grid_to,
)
from classical.planning import OmplGridPlanner, PlannerConfig
from classical.types import FREE, OCCUPIED, UNKNOWN
from sim.types import FORWARD, MapOutput
from sim.world import registered_images

K3 = np.ones((3, 3), bool)


def _views(world, n, seed):
    vs = world.lattice.valid_states()
    rng = np.random.default_rng(seed)
    return registered_images(world, vs[rng.choice(len(vs), n, replace=False)], (224,), depth=True)


@pytest.fixture(scope="module")
def depth_grid40(world):
    return occupancy_from_depth(_views(world, 40, 0), OccupancyConfig())


@pytest.fixture(scope="module")
def gt_map(world):
    lat = world.lattice
    return MapOutput(data=occupancy_from_world_grid(lat.traversable, lat.config.cell_m, 0.0))


# ----------------------------------------------------------------------------- occupancy


def test_points_synthetic_wall():
    # a wall at x = 2.0 .. 2.05 from z 0.2 to 1.4, camera at (0.5, 1.0, 1.2)
    ys, zs = np.meshgrid(np.linspace(0.5, 1.5, 41), np.linspace(0.2, 1.4, 13))
    pts = np.stack([np.full(ys.size, 2.02), ys.ravel(), zs.ravel()], axis=1)
    cams = np.array([[0.5, 1.0, 1.2]])
    g = occupancy_from_points(pts, cams, [np.arange(len(pts))], OccupancyConfig(margin_m=0.3))
    assert abs(g.origin[0] / 0.05 - round(g.origin[0] / 0.05)) < 1e-9
    r, c = g.world_to_cell(np.array([2.02, 1.0]))
    assert g.state[r, c] == OCCUPIED
    r, c = g.world_to_cell(np.array([1.2, 1.0]))
    assert g.state[r, c] == FREE and g.free_prob[r, c] > 0.5
    r, c = g.world_to_cell(np.array([2.2, 1.0]))  # behind the wall
    assert g.state[r, c] == UNKNOWN and g.free_prob[r, c] == pytest.approx(0.5)
    blocked = planning_grid(g, "optimistic")
    r, c = g.world_to_cell(np.array([1.9, 1.0]))  # within the robot radius of the wall
    assert blocked[r, c]
    r, c = g.world_to_cell(np.array([2.2, 1.0]))
    assert planning_grid(g, "pessimistic")[r, c] and not planning_grid(g, "optimistic")[r, c]


def test_depth_occupancy_matches_ground_truth(world, depth_grid40):
    g = depth_grid40
    lat = world.lattice
    gt_obs = world_grid_to(g, lat.obstacle)
    free, occ = g.state == FREE, g.state == OCCUPIED
    assert free.sum() > 20_000 and occ.sum() > 2_000
    # carved free cells are not true obstacles (occupancy of low furniture seen over is the error)
    assert (free & ~gt_obs).sum() / free.sum() > 0.9
    # occupied cells are true obstacles (one-cell tolerance for faces on cell borders)
    assert (occ & ndimage.binary_dilation(gt_obs, K3)).sum() / occ.sum() > 0.95
    # true obstacle cells bordering the seen free space are mostly found
    border = gt_obs & ndimage.binary_dilation(free, K3)
    assert (border & ndimage.binary_dilation(occ, K3)).sum() / border.sum() > 0.6
    # pessimistic free cells are mostly truly traversable
    ok = ~planning_grid(g, "pessimistic")
    assert (ok & world_grid_to(g, lat.traversable)).sum() / ok.sum() > 0.85


def test_ap_dense_beats_sparse(world):
    aps = {}
    for n in (5, 120):
        g = occupancy_from_depth(_views(world, n, 1), extent=(0, 0, 23.0, 17.5))
        aps[n] = free_space_ap(g, world_grid_to(g, world.lattice.traversable))
    assert aps[120] > aps[5] + 0.05, aps


def test_average_precision_reference():
    assert average_precision(np.array([0.9, 0.8, 0.1]), np.array([1, 1, 0])) == pytest.approx(1.0)
    # sklearn: average_precision_score([1, 0, 1, 0], [0.9, 0.8, 0.7, 0.1]) = 0.8333...
    assert average_precision(np.array([0.9, 0.8, 0.7, 0.1]), np.array([1, 0, 1, 0])) == pytest.approx(5 / 6)
    # ties are one threshold: all equal scores give the base rate
    assert average_precision(np.full(4, 0.5), np.array([1, 0, 0, 0])) == pytest.approx(0.25)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="points"):
        occupancy_from_points(np.zeros((0, 3)), np.zeros((1, 3)), [np.zeros(0, np.int64)])
    with pytest.raises(ValueError, match="image_points"):
        occupancy_from_points(np.ones((2, 3)), np.zeros((1, 3)), [np.array([0, 5])])
    g = occupancy_from_world_grid(np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="sideways"):
        planning_grid(g, "sideways")
    with pytest.raises(ValueError, match="sideways"):
        PlannerConfig(mode="sideways")
    with pytest.raises(ValueError, match="dijkstra"):
        PlannerConfig(planner="dijkstra")
    with pytest.raises(ValueError, match="min_points"):
        OccupancyConfig(min_points=0)
    with pytest.raises(ValueError, match="shape"):
        free_space_ap(g, np.ones((3, 3), bool))


# ----------------------------------------------------------------------------- planning


def test_plans_are_collision_free_on_ground_truth(world, gt_map):
    lat = world.lattice
    planner = OmplGridPlanner(PlannerConfig(seed=3), lat.config)
    vs = lat.valid_states()
    rng = np.random.default_rng(7)
    n_ok = 0
    for _ in range(12):
        a, b = vs[rng.choice(len(vs), 2, replace=False)]
        p = planner.plan(gt_map, lat.pose(a), lat.pose(b))
        assert p.ok, (p.reason, p.info)
        n_ok += 1
        s = tuple(int(v) for v in a)
        for act in p.actions:
            s, collided = lat.step(s, act)
            assert not collided, (a, b, p.info)
        assert s[:2] == (int(b[0]), int(b[1]))
        assert list(lat.rollout(a, p.actions)) == list(p.states)
        assert np.allclose(p.poses, lat.pose(np.array(p.states)))
        assert p.info["path_length_m"] > 0 and "ompl_solve_ms" in p.info
        crow = np.hypot(*(lat.pose(b)[:2] - lat.pose(a)[:2]))
        assert sum(x == FORWARD for x in p.actions) * 0.4 >= crow - 1e-6
    assert n_ok == 12


def test_unreachable_goal_is_a_recorded_failure(world, gt_map):
    lat = world.lattice
    planner = OmplGridPlanner(PlannerConfig(time_limit_s=0.05), lat.config)
    start = lat.pose(lat.valid_states()[0])
    # goal inside an obstacle
    iy, ix = np.nonzero(~lat.node_valid)
    p = planner.plan(gt_map, start, np.array([*lat.node_xy(ix[0], iy[0]), 0.0]))
    assert not p.ok and p.reason == "goal blocked" and p.actions == ()
    # goal in a free pocket disconnected from the start: a free box walled off
    free = np.zeros((80, 120), bool)
    free[5:75, 5:55] = True
    free[5:75, 65:115] = True
    pl2 = OmplGridPlanner(PlannerConfig(time_limit_s=0.05))
    m = MapOutput(data=occupancy_from_world_grid(free))
    p = pl2.plan(m, np.array([1.0, 1.0, 0.0]), np.array([5.0, 2.6, 0.0]))
    assert not p.ok and p.reason in ("approximate solution only", "no solution"), p.reason
    assert "ompl_status" in p.info


def test_same_seed_same_plan(world, gt_map):
    lat = world.lattice
    vs = lat.valid_states()
    a, b = lat.pose(vs[5]), lat.pose(vs[-7])
    p1 = OmplGridPlanner(PlannerConfig(seed=11), lat.config).plan(gt_map, a, b)
    p2 = OmplGridPlanner(PlannerConfig(seed=11), lat.config).plan(gt_map, a, b)
    assert p1.ok and p1.actions == p2.actions
    assert p1.info["path_length_m"] == p2.info["path_length_m"]


def test_optimistic_plans_through_unknown(world):
    free = np.zeros((80, 120), bool)
    free[5:75, 5:115] = True
    state_free = free.copy()
    state_free[:, 40:80] = False  # a band of unknown cells across the room
    g = occupancy_from_world_grid(state_free, occupied=~free)
    m = MapOutput(data=g)
    s, t = np.array([1.0, 1.8, 0.0]), np.array([5.0, 1.8, 0.0])
    assert OmplGridPlanner(PlannerConfig(mode="optimistic")).plan(m, s, t).ok
    assert not OmplGridPlanner(PlannerConfig(mode="pessimistic", time_limit_s=0.02)).plan(m, s, t).ok


def _wall_grid(**cfg):
    ys, zs = np.meshgrid(np.linspace(0.5, 1.5, 41), np.linspace(0.2, 1.4, 13))
    pts = np.stack([np.full(ys.size, 2.02), ys.ravel(), zs.ravel()], axis=1)
    cams = np.array([[0.5, 1.0, 1.2]])
    return occupancy_from_points(pts, cams, [np.arange(len(pts))], OccupancyConfig(margin_m=0.3, **cfg))


def test_camera_footprint_is_free_space():
    """The robot stood at each registered pose: with the footprint rule the camera cell
    stays free after pessimistic dilation; without it, unknown space behind the camera
    blocks the camera's own cell."""
    g = _wall_grid()
    r, c = g.world_to_cell(np.array([0.5, 1.0]))
    assert not planning_grid(g, "pessimistic")[r, c]
    g0 = _wall_grid(footprint_free_m=0.0)
    assert planning_grid(g0, "pessimistic")[r, c]


def test_blocked_start_cleared_and_goal_snapped(world, gt_map):
    """A start node blocked on the map is cleared (the robot stands there); a blocked goal
    moves to the nearest free node within goal_snap_m; with both off, both fail."""
    lat = world.lattice
    occ = gt_map.data
    free = ~planning_grid(occ, "pessimistic")
    # a valid node next to an invalid one: block the valid node's cells in a copy
    vs = lat.valid_states()
    rng = np.random.default_rng(3)
    for s in vs[rng.permutation(len(vs))]:
        ix, iy = int(s[0]), int(s[1])
        if lat.is_valid((ix + 3, iy, 0)) and lat.distances((ix, iy))[lat.index((ix + 3, iy, 0))] < 20:
            break
    state = occ.state.copy()
    r, c = occ.world_to_cell(lat.node_xy(ix, iy))
    state[r - 1 : r + 2, c - 1 : c + 2] = OCCUPIED
    from classical.types import OccupancyGrid

    grid = OccupancyGrid(state, occ.free_prob, occ.origin, occ.cell_m, 0.0)
    m = MapOutput(data=grid)
    assert free[r, c]
    p = OmplGridPlanner(PlannerConfig(), lat.config).plan(m, lat.pose((ix, iy, 0)), lat.pose((ix + 3, iy, 0)))
    assert p.ok and p.info.get("start_cleared"), p.reason
    q = OmplGridPlanner(PlannerConfig(), lat.config).plan(m, lat.pose((ix + 3, iy, 0)), lat.pose((ix, iy, 0)))
    assert q.ok and q.info.get("goal_snapped_from") == (ix, iy), q.reason
    off = PlannerConfig(clear_start_m=0.0, goal_snap_m=0.0)
    assert OmplGridPlanner(off, lat.config).plan(m, lat.pose((ix, iy, 0)), lat.pose((ix + 3, iy, 0))).reason \
        == "start blocked"
    assert OmplGridPlanner(off, lat.config).plan(m, lat.pose((ix + 3, iy, 0)), lat.pose((ix, iy, 0))).reason \
        == "goal blocked"


def test_cleared_frees_exactly_the_discs(world):
    """The windowed clearing equals the brute-force disc over the whole grid, at the border too."""
    from classical.occupancy import cell_offset
    from classical.types import OccupancyGrid

    lat = world.lattice
    rng = np.random.default_rng(5)
    h, w = 80, 120
    cell = lat.config.cell_m
    grid = OccupancyGrid(np.full((h, w), OCCUPIED, np.int8), np.zeros((h, w), np.float32),
                         (21 * cell, -8 * cell), cell, 0.0)
    blocked = rng.random((h, w)) < 0.7
    x0, y0 = grid.origin
    xys = [(x0 + w * cell * rng.random(), y0 + h * cell * rng.random()) for _ in range(12)]
    # at the borders, and outside
    xys += [(x0 - 0.1, y0 + 1.0), (x0 + w * cell - 0.05, y0 + h * cell - 0.1), (x0 - 5.0, y0 - 5.0)]
    planner = OmplGridPlanner(PlannerConfig(clear_start_m=0.25), lat.config)
    got, _ = planner._cleared(grid, blocked, xys)
    r0, c0 = cell_offset(grid)
    rows, cols = np.mgrid[0:h, 0:w]
    cx, cy = (cols + c0 + 0.5) * grid.cell_m, (rows + r0 + 0.5) * grid.cell_m
    want = blocked.copy()
    for x, y in xys:
        want[np.hypot(cx - x, cy - y) <= 0.25] = False  # the former whole-grid loop
    assert (got == want).all()
    assert (got != blocked).sum() > 20  # something was cleared


def test_lattice_astar_plans_the_fewest_actions(world, gt_map):
    """The opt-in "lattice-astar" planner on the true map's grid: as many actions as the true
    lattice's shortest way (a breadth-first search of the simulator), every state valid, the
    goal reached; a goal the grid cannot reach gives "no solution"."""
    lat = world.lattice
    vs = lat.valid_states()
    rng = np.random.default_rng(7)
    planner = OmplGridPlanner(PlannerConfig(planner="lattice-astar"), lat.config)
    checked = 0
    for _ in range(40):
        s, g = vs[rng.choice(len(vs), 2, replace=False)]
        d = lat.distances((int(g[0]), int(g[1])))[lat.index(tuple(int(v) for v in s))]
        if d >= 10**6 or d < 4:
            continue
        p = planner.plan(gt_map, lat.pose(s), lat.pose(g))
        assert p.ok, p.reason
        assert len(p.actions) == d, (len(p.actions), d)
        assert all(lat.is_valid(st) for st in p.states) and tuple(p.states[-1][:2]) == (int(g[0]), int(g[1]))
        checked += 1
    assert checked >= 10
