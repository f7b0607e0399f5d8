"""Lattice, BFS and dynamics against independent oracles."""

from __future__ import annotations

import networkx as nx
import numpy as np
import open3d as o3d
import pytest

from sim.config import ConfigError
from sim.lattice import DIRS, UNREACHABLE, Lattice, LatticeConfig, forward_fail_draws
from sim.testing import box_building
from sim.types import FORWARD, LEFT, RIGHT, STAY


@pytest.fixture(scope="module")
def small():
    b = box_building(8.0, 6.0, walls=((4.0, 0.0, 4.1, 4.5),),
                     boxes=((1.0, 1.0, 0.0, 2.0, 2.0, 0.75, "desk"),
                            (5.5, 3.0, 0.3, 6.5, 4.0, 1.2, "cabinet")))
    return b, Lattice.from_building(b)


def test_obstacles_match_known_geometry(small):
    b, lat = small
    # a lattice node's centre is free iff it is farther than the robot radius from every box
    for ix, iy in np.ndindex(lat.shape[1], lat.shape[0]):
        x, y = lat.node_xy(ix, iy)
        near = False
        for x0, y0, x1, y1 in [(1, 1, 2, 2), (5.5, 3, 6.5, 4), (4.0, 0.0, 4.1, 4.5)]:
            dx = max(x0 - x, 0, x - x1)
            dy = max(y0 - y, 0, y - y1)
            near |= np.hypot(dx, dy) <= 0.15 - 0.04  # rasterization slack: under a cell diagonal
        border = min(x, y, b.width - x, b.depth - y) <= 0.15 - 0.04
        if lat.node_valid[iy, ix]:
            assert not near and not border, (ix, iy, x, y)
        else:
            # a node far from all obstacles must be valid (the room is one component)
            farther = all(
                np.hypot(max(x0 - x, 0, x - x1), max(y0 - y, 0, y - y1)) > 0.15 + 0.08
                for x0, y0, x1, y1 in [(1, 1, 2, 2), (5.5, 3, 6.5, 4), (4.0, 0.0, 4.1, 4.5)]
            )
            assert not farther or min(x, y, b.width - x, b.depth - y) <= 0.15 + 0.08, (ix, iy)


def _nx_graph(lat: Lattice) -> nx.DiGraph:
    """The state graph built from ``Lattice.step`` alone (independent of ``successors``)."""
    g = nx.DiGraph()
    for s in map(tuple, lat.valid_states()):
        g.add_node(s)
        for a in (LEFT, RIGHT, FORWARD):
            t, _ = lat.step(s, a)
            if t != s:
                g.add_edge(s, t)
    return g


def test_bfs_equals_networkx(small):
    _, lat = small
    g = _nx_graph(lat)
    rng = np.random.default_rng(0)
    nodes = np.argwhere(lat.node_valid)
    for k in rng.choice(len(nodes), 4, replace=False):
        gy, gx = nodes[k]
        d = lat.distances((int(gx), int(gy)))
        rev = g.reverse(copy=False)
        ref: dict = {}
        for t in range(4):
            for s, v in nx.single_source_shortest_path_length(rev, (int(gx), int(gy), t)).items():
                ref[s] = min(v, ref.get(s, v))
        for s in map(tuple, lat.valid_states()):
            assert d[lat.index(s)] == ref[s], s


def test_every_valid_state_reachable(world):
    lat = world.lattice
    nodes = np.argwhere(lat.node_valid)
    gy, gx = nodes[len(nodes) // 2]
    d = lat.distances((int(gx), int(gy)))
    dv = d[lat.index(lat.valid_states())]
    assert (dv < UNREACHABLE).all()
    # and invalid states are never reported reachable
    invalid = np.setdiff1d(np.arange(lat.num_states), lat.index(lat.valid_states()))
    assert (d[invalid] == UNREACHABLE).all()


def test_optimal_actions_decrease_distance(world):
    lat = world.lattice
    nodes = np.argwhere(lat.node_valid)
    gy, gx = nodes[0]
    d = lat.distances((int(gx), int(gy)))
    opt = lat.optimal_actions(d)
    nxt = lat.successors()
    idx = lat.index(lat.valid_states())
    for i in idx[:: max(1, len(idx) // 500)]:
        assert opt[i].any()
        for a in np.flatnonzero(opt[i]):
            want = max(d[i] - 1, 0)
            assert d[nxt[i, a]] == want
    # at the goal, staying is optimal
    assert opt[lat.index((int(gx), int(gy), 0)), STAY]


def test_expert_plan_reaches_goal_exactly(world):
    lat = world.lattice
    rng = np.random.default_rng(1)
    states = lat.valid_states()
    for _ in range(10):
        g = states[rng.integers(len(states))]
        s = tuple(states[rng.integers(len(states))])
        d = lat.distances((int(g[0]), int(g[1])))
        plan = lat.expert_plan(s, d)
        assert len(plan) == d[lat.index(s)]
        end = lat.rollout(s, plan)[-1]
        assert end[:2] == (g[0], g[1])


def test_forward_never_crosses_geometry(world):
    """Every allowed forward: rays along the swept segment, at several heights in the
    obstacle band and offset sideways by the robot radius, hit nothing before its end."""
    b, lat = world.building, world.lattice
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(b.vertices), o3d.core.Tensor(b.triangles.astype(np.uint32)))
    iy, ix, th = np.nonzero(lat.forward_ok)
    xy = lat.node_xy(ix, iy)
    d = DIRS[th].astype(np.float64)
    side = np.stack([-d[:, 1], d[:, 0]], 1)
    rays = []
    for z in (0.12, 0.75, 1.45):
        for off in (-0.14, 0.0, 0.14):
            o = np.concatenate([xy + off * side, np.full((len(xy), 1), z)], 1)
            rays.append(np.concatenate([o, np.concatenate([d, np.zeros((len(d), 1))], 1)], 1))
    rays = np.concatenate(rays).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
    assert (t > lat.config.step_m).all(), f"{(t <= lat.config.step_m).sum()} forwards cross geometry"
    # and blocked forwards are counted as collisions without moving
    by, bx, bt = np.nonzero(lat.node_valid[:, :, None] & ~lat.forward_ok)
    s = (int(bx[0]), int(by[0]), int(bt[0]))
    assert lat.step(s, FORWARD) == (s, True)


def test_forward_failure_rate_binomial():
    p, n = 0.2, 20000
    draws = np.concatenate([forward_fail_draws(seed, 20) for seed in range(n // 20)])
    k = int((draws < p).sum())
    sd = np.sqrt(n * p * (1 - p))
    assert abs(k - n * p) < 4 * sd, k
    # fixed by (seed, step): the same seed gives the same draws; another seed does not
    assert np.array_equal(forward_fail_draws(7, 20), forward_fail_draws(7, 20))
    assert not np.array_equal(forward_fail_draws(7, 20), forward_fail_draws(8, 20))
    assert np.array_equal(forward_fail_draws(7, 30)[:20], forward_fail_draws(7, 20))


@pytest.mark.parametrize("field,value", [("cell_m", 0.0), ("robot_radius_m", -1.0),
                                         ("obstacle_z_m", (1.5, 0.1)), ("step_m", 5.0)])
def test_bad_lattice_config(field, value):
    with pytest.raises(ConfigError, match=field):
        LatticeConfig(**{field: value})


def test_roundtrip_bytes(small):
    _, lat = small
    lat2 = Lattice.from_bytes(lat.to_bytes())
    assert np.array_equal(lat.forward_ok, lat2.forward_ok)
    assert lat2.config == lat.config
    with pytest.raises(ValueError):
        Lattice.from_bytes(b"garbage")


def test_bfs_distances_satisfy_bellman_on_a_whole_building(world):
    # Every state of a real building: 0 at the goal node, else one more than the best successor.
    lat = world.lattice
    nodes = np.argwhere(lat.node_valid)
    gy, gx = nodes[-1]
    d = lat.distances((int(gx), int(gy))).astype(np.int64)
    assert d.shape == (lat.num_states,)
    valid = lat.index(lat.valid_states())
    goal = lat.index([(int(gx), int(gy), t) for t in range(4)])
    assert (d[goal] == 0).all()
    rest = np.setdiff1d(valid, goal)
    assert (d[rest] < UNREACHABLE).all()
    assert (d[rest] == 1 + d[lat.successors()[rest]].min(axis=1)).all()


def test_valid_nodes_are_the_distinct_nodes_of_the_valid_states(small):
    _, lat = small
    nodes = lat.valid_nodes()
    ix, iy = np.nonzero(lat.node_valid.T)  # (ix, iy) pairs in ix-major order, as np.unique sorts
    assert np.array_equal(nodes, np.stack([ix, iy], axis=1))
    assert len(nodes) * 4 == len(lat.valid_states())
    assert lat.valid_nodes() is nodes and not nodes.flags.writeable
