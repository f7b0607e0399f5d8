"""Learned mapper (spatial transformer, fusion) and value-iteration planner."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
import torch

from learned.encoder import EncoderConfig, to_tensor
from learned.mapper import GROUND_SUPERSAMPLE, Mapper, MapperConfig, ground_grid, place
from learned.planner import (
    DIRS_RC,
    PlannerConfig,
    ValueIterationPlanner,
    blocked_from_grid,
    forward_gate_from_free,
    handset_reward,
    lattice_plan_window,
    lattice_window,
    multi_hot_nll,
    node_mask_blocked,
    optimal_action_mask,
    read_plan,
    value_iteration_bfs_check,
    vi_core,
)
from sim.config import ConfigError
from sim.lattice import UNREACHABLE, Lattice, LatticeConfig
from sim.types import FORWARD, LEFT, RIGHT, STAY

torch.set_num_threads(1)

SMALL_ENC = EncoderConfig(resolution=32, channels=(8, 8, 8, 8, 8), feature_dim=32)


def small_mapper(**kw) -> Mapper:
    cfg = dict(encoder=SMALL_ENC, ego_size=8, ego_hidden=8, map_size=16, cell_m=0.4, channels=4)
    cfg.update(kw)
    torch.manual_seed(0)
    return Mapper(MapperConfig(**cfg))


def small_planner(**kw) -> ValueIterationPlanner:
    cfg = dict(map_size=16, in_channels=4, hidden=8, iterations=10)
    cfg.update(kw)
    torch.manual_seed(0)
    return ValueIterationPlanner(PlannerConfig(**cfg))


# --------------------------------------------------------------------- configs


def test_bad_configs_raise():
    with pytest.raises(ConfigError):
        MapperConfig(ego_size=10)
    with pytest.raises(ConfigError):
        MapperConfig(map_size=41, upsample=2)
    with pytest.raises(ConfigError):
        MapperConfig(upsample=3)
    with pytest.raises(ConfigError):
        PlannerConfig(iterations=0)
    with pytest.raises(ConfigError):
        PlannerConfig(reward_kernel=2)
    with pytest.raises(ConfigError, match="reward"):
        PlannerConfig(reward="profit")


def test_bad_inputs_raise():
    m = small_mapper()
    with pytest.raises(ValueError):
        m(torch.rand(1, 2, 3, 64, 64), torch.zeros(1, 2, 3))
    with pytest.raises(ValueError):
        m(torch.rand(1, 2, 3, 32, 32), torch.zeros(1, 3, 3))
    p = small_planner()
    with pytest.raises(ValueError):
        p(torch.rand(1, 4, 16, 16), torch.tensor([[16, 0]]))
    with pytest.raises(ValueError):
        p(torch.rand(1, 5, 16, 16), torch.tensor([[1, 0]]))


# --------------------------------------------------------------------- shapes


@pytest.mark.parametrize("b", [1, 2, 5])
@pytest.mark.parametrize("n", [1, 3, 7])
def test_shapes(b, n):
    m, p = small_mapper(chunk=4), small_planner()
    im = torch.rand(b, n, 3, 32, 32)
    po = torch.randn(b, n, 3)
    out = m(im, po)
    assert out.shape == (b, 4, 16, 16)
    assert m.free_space_logits(out).shape == (b, 1, 16, 16)
    goal = torch.randint(0, 16, (b, 2))
    lg = p(out, goal)
    assert lg.shape == (b, 4, 4, 16, 16)
    assert torch.isfinite(lg).all()
    mask = torch.rand(b, 4, 4, 16, 16) < 0.3
    loss = multi_hot_nll(lg, mask)
    loss.backward()
    assert loss.ndim == 0 and torch.isfinite(loss)
    assert all(q.grad is not None for q in m.psi.parameters())


def test_free_space_head_off():
    m = small_mapper(free_space_head=False)
    with pytest.raises(RuntimeError):
        m.free_space_logits(torch.zeros(1, 4, 16, 16))


# --------------------------------------------------------------------- spatial transformer


@pytest.mark.parametrize("theta", [0, 1, 2, 3])
def test_place_one_hot_lands_on_the_right_cell(theta):
    m_size, cell, e = 20, 0.4, 8
    r0, c0 = 11, 13  # robot cell
    x = (c0 + 0.5) * cell - m_size * cell / 2
    y = (r0 + 0.5) * cell - m_size * cell / 2
    ego = torch.zeros(1, 1, e, e, dtype=torch.float64)
    er, ec = 2, 6  # 2 cells ahead, 2 cells to the right
    ego[0, 0, er, ec] = 1.0
    out = place(ego, torch.tensor([[x, y, theta * math.pi / 2]], dtype=torch.float64), m_size, cell)
    fwd = DIRS_RC[theta]
    right = DIRS_RC[(theta - 1) % 4]  # right of heading theta = heading theta - 1
    ahead, side = er, ec - e // 2
    want = (r0 + ahead * fwd[0] + side * right[0], c0 + ahead * fwd[1] + side * right[1])
    nz = (out[0, 0] > 1e-6).nonzero().tolist()
    assert nz == [list(want)]
    assert out[0, 0, want[0], want[1]].item() == pytest.approx(1.0, abs=1e-9)
    # the robot's own cell is ego (0, E // 2)
    ego2 = torch.zeros_like(ego)
    ego2[0, 0, 0, e // 2] = 1.0
    out2 = place(ego2, torch.tensor([[x, y, theta * math.pi / 2]], dtype=torch.float64), m_size, cell)
    assert (out2[0, 0] > 1e-6).nonzero().tolist() == [[r0, c0]]


def test_place_gradcheck():
    torch.manual_seed(1)
    ego = torch.rand(2, 2, 4, 4, dtype=torch.float64, requires_grad=True)
    poses = torch.tensor([[0.13, -0.21, 0.3], [-0.37, 0.11, 2.1]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: place(a, b, 6, 0.5, 0.45), (ego, poses), eps=1e-6, atol=1e-5)


# --------------------------------------------------------------------- fusion


def test_mapper_is_invariant_to_image_order():
    m = small_mapper(chunk=3)
    torch.manual_seed(2)
    im = torch.rand(2, 7, 3, 32, 32)
    po = torch.randn(2, 7, 3)
    with torch.no_grad():
        a = m(im, po)
        perm = torch.randperm(7)
        b = m(im[:, perm], po[:, perm])
    assert a.abs().max() > 0
    assert torch.allclose(a, b, atol=1e-5)


def test_ground_grid_is_where_the_renderers_camera_sees_the_floor():
    """Every floor sample of the "ground" projection lands on the pixel where
    :mod:`sim.render`'s camera (pose, height, field of view, OpenCV frame) projects that
    floor point; samples behind the camera, above the horizon or outside the image are out."""
    from sim.render import CameraConfig, cam_from_world, intrinsics

    cam, res, e, cell = CameraConfig(), 64, 16, 0.4
    grid, inside = ground_grid(res, e, cell, cam.height_m, cam.hfov_deg)
    s = e * GROUND_SUPERSAMPLE
    assert grid.shape == (1, s, s, 2) and inside.shape == (1, 1, s, s)
    pose = np.array([3.0, -2.0, 0.7])
    k = (np.arange(s) + 0.5) / GROUND_SUPERSAMPLE - 0.5
    fwd, right = np.meshgrid(k * cell, (k - e // 2) * cell, indexing="ij")
    c, si = math.cos(pose[2]), math.sin(pose[2])
    world = np.stack([pose[0] + fwd * c + right * si, pose[1] + fwd * si - right * c,
                      np.zeros_like(fwd), np.ones_like(fwd)], -1)
    pc = world @ cam_from_world(pose, cam).T
    uvw = pc[..., :3] @ intrinsics(res, cam.hfov_deg).T
    z = pc[..., 2]
    u, v = uvw[..., 0] / np.where(z > 0, z, 1), uvw[..., 1] / np.where(z > 0, z, 1)
    seen = (z > 1e-6) & (u >= 0) & (u <= res) & (v >= 0) & (v <= res)
    got = inside[0, 0].numpy() > 0
    assert np.array_equal(got, seen) and 0.2 < seen.mean() < 0.6
    g = grid[0].numpy()
    np.testing.assert_allclose((g[..., 0][seen] + 1) * res / 2, u[seen], atol=1e-3)
    np.testing.assert_allclose((g[..., 1][seen] + 1) * res / 2, v[seen], atol=1e-3)
    assert (v[seen] >= res / 2).all()  # the floor is below the horizon (tilt 0)
    near = cam.height_m * intrinsics(res)[0, 0] / (res / 2)  # the nearest floor the image shows
    assert not got[fwd < near - 1e-6].any() and got[(fwd > near + 0.1) & (np.abs(right) < 0.1)].all()


def test_ground_projection_starts_as_the_papers_mapper_and_reads_the_floor_pixels():
    """An untrained "ground" mapper gives the paper's mapper's output with the same weights
    (its last convolution is zero); once trained, an ego cell's output depends on the
    image pixels where its floor appears, not on the pixels above the horizon."""
    plain = small_mapper()
    ground = small_mapper(ego_projection="ground")
    assert set(plain.state_dict()) < set(ground.state_dict())
    missing = ground.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("ground.") for k in missing)
    assert not any(k.startswith("ground_") for k in ground.state_dict())  # rebuilt, not stored
    # the precomputed matrices are grid_sample at the floor points, averaged per cell
    grid, _ = ground_grid(32, 8, 0.4, 1.2, 60.0)
    maps = [torch.rand(3, 8, 16, 16), torch.rand(3, 8, 8, 8)]
    got = ground.ground_features(maps)
    for k, m in enumerate(maps):
        ref = torch.nn.functional.grid_sample(m, grid.expand(3, -1, -1, -1), align_corners=False)
        torch.testing.assert_close(got[:, 8 * k : 8 * k + 8], torch.nn.functional.avg_pool2d(ref, 4))
    torch.manual_seed(4)
    im, po = torch.rand(2, 3, 3, 32, 32), torch.randn(2, 3, 3)
    with torch.no_grad():
        assert torch.equal(plain(im, po), ground(im, po))
        torch.nn.init.normal_(ground.ground[-1].weight, std=0.3)
        assert not torch.equal(plain(im, po), ground(im, po))
    # through the ground path only: ego cell 6 ahead (2.4 m) on the axis
    ground.g[0].weight.data.zero_()
    ground.g[0].bias.data.zero_()
    x = torch.rand(1, 3, 32, 32, requires_grad=True)
    feat, _ = ground.egocentric(x)
    feat[0, :, 6, 4].sum().backward()
    rows = torch.nonzero(x.grad.abs().sum((0, 1, 3)) > 0).flatten()
    # cells 5-7 ahead (the 3 x 3 convolutions) have their floor at rows 28-32 of 32; with the
    # encoder stages' receptive field, nothing above row 20 (the horizon is row 16) is read
    assert len(rows) and rows.min() >= 20 and rows.max() == 31
    with pytest.raises(ConfigError, match="ego_projection"):
        MapperConfig(ego_projection="depth")


def test_fuse_blocks_start_as_the_identity_and_then_see_neighboring_cells():
    """An untrained refinement is the paper's mapper with the same weights; once its zero
    convolutions move, one fused cell's output depends on cells 2 blocks x 2 cells away."""
    plain = small_mapper()
    deep = small_mapper(fuse_blocks=2)
    assert sum(p.numel() for p in plain.refine.parameters()) == 0  # the paper's: no new weights
    assert set(plain.state_dict()) < set(deep.state_dict())
    missing = deep.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("refine.") for k in missing)
    torch.manual_seed(4)
    im, po = torch.rand(2, 3, 3, 32, 32), torch.randn(2, 3, 3)
    with torch.no_grad():
        assert torch.equal(plain(im, po), deep(im, po))
        for blk in deep.refine:
            torch.nn.init.normal_(blk.conv2.weight, std=0.3)
    # the view on the fused grid: 2 blocks of two 3 x 3 convolutions reach 4 cells each way
    x = torch.randn(1, 5, 16, 16, requires_grad=True)
    deep.refine(x)[0, :, 8, 8].sum().backward()
    reach = torch.nonzero(x.grad.abs().sum((0, 1)) > 0)
    assert reach.min(0).values.tolist() == [4, 4] and reach.max(0).values.tolist() == [12, 12]
    with pytest.raises(ConfigError, match="fuse_blocks"):
        MapperConfig(fuse_blocks=-1)


def test_mapper_valid_mask_equals_dropping_images():
    m = small_mapper()
    torch.manual_seed(3)
    im, po = torch.rand(1, 5, 3, 32, 32), torch.randn(1, 5, 3)
    valid = torch.tensor([[True, False, True, True, False]])
    with torch.no_grad():
        a = m(im, po, valid)
        b = m(im[:, valid[0]], po[:, valid[0]])
    assert torch.allclose(a, b, atol=1e-5)


def test_fusion_covers_the_view_only():
    """One camera at the map centre facing +x covers cells ahead of it, none behind; unseen cells are 0."""
    m = small_mapper(upsample=1)  # 16 cells of 0.4 m; ego 8 x 8 of 0.4 m
    with torch.no_grad():
        fused, cnt = m.fuse(torch.rand(1, 1, 3, 32, 32), torch.tensor([[[0.2, 0.2, 0.0]]]))
    cov = cnt[0, 0] > 1e-3
    unseen = cnt[0, 0] == 0
    rows, cols = np.nonzero(cov.numpy())
    # robot in cell (8, 8); ahead (+x) = cols 8..15; ego cols c = 0..7 are c - 4 cells to the
    # right (-y), so rows 8 + 4 (left edge) down to 8 - 3 (right edge)
    assert cols.min() == 8 and cols.max() == 15 and rows.min() == 5 and rows.max() == 12
    assert unseen.sum() > 16 * 16 - 8 * 8 - 2 * 16 and (fused[0][:, unseen] == 0).all()
    assert (fused[0][:, cov] != 0).any()


# --------------------------------------------------------------------- value iteration


def _grid_graph(forward_ok, node_valid):
    """(theta, row, col) graph with the lattice's moves (independent of learned.planner)."""
    g = nx.DiGraph()
    m = node_valid.shape[0]
    for r in range(m):
        for c in range(m):
            if not node_valid[r, c]:
                continue
            for t in range(4):
                g.add_edge((t, r, c), ((t + 1) % 4, r, c))
                g.add_edge((t, r, c), ((t - 1) % 4, r, c))
                dr, dc = [(0, 1), (1, 0), (0, -1), (-1, 0)][t]
                if forward_ok[t, r, c] and 0 <= r + dr < m and 0 <= c + dc < m and node_valid[r + dr, c + dc]:
                    g.add_edge((t, r, c), (t, r + dr, c + dc))
    return g


def _toy_grid(m=9):
    valid = np.ones((m, m), bool)
    valid[2, 1 : m - 2] = False  # a wall with a gap on the right
    valid[m // 2 + 1, 3:] = False  # a wall with a gap on the left
    valid[m - 2, m - 2] = False
    fo = np.ones((4, m, m), bool)
    return fo, valid


def test_vi_equals_bfs_on_toy_grid():
    fo, valid = _toy_grid()
    goal = (0, 2)
    dist, q = value_iteration_bfs_check(fo, valid, goal, iterations=60)
    g = _grid_graph(fo, valid)
    rev = g.reverse()
    lengths: dict = {}
    for t in range(4):
        for s, d in nx.single_source_shortest_path_length(rev, (t, *goal)).items():
            lengths[s] = min(d, lengths.get(s, 10**9))
    m = valid.shape[0]
    for t in range(4):
        for r in range(m):
            for c in range(m):
                want = lengths.get((t, r, c), np.inf)
                assert dist[t, r, c] == want, (t, r, c)
    assert np.isfinite(dist).sum() == 4 * valid.sum()
    assert dist.max() > 15  # the walls force a long detour


def test_vi_equals_lattice_distances_and_optimal_actions(world):
    lat = world.lattice
    ny, nx_ = lat.shape
    m = max(ny, nx_)
    fo, valid = lattice_window(lat, (0, 0), m)
    iy, ix = np.argwhere(lat.node_valid)[len(np.argwhere(lat.node_valid)) // 3]
    dist_vi, q = value_iteration_bfs_check(fo, valid, (iy, ix), iterations=400)
    mask, dist = optimal_action_mask(lat, (ix, iy), (0, 0), m)
    reach = dist < UNREACHABLE
    assert reach.sum() == lat.num_valid_states
    assert np.array_equal(dist_vi[reach], dist[reach].astype(float))
    assert np.isinf(dist_vi[~reach]).all()
    qn = q[0].numpy()
    argmax_set = qn >= qn.max(axis=1, keepdims=True) - 1e-9  # (4, 4, M, M)
    assert np.array_equal(argmax_set.transpose(1, 0, 2, 3)[:, reach], mask.transpose(1, 0, 2, 3)[:, reach])


def test_lattice_constructed_by_hand_matches_networkx():
    """A Lattice built from a toy grid: VI, lattice BFS and networkx agree (one forward blocked)."""
    fo, valid = _toy_grid(7)
    fo[0, 3, 1] = False  # one blocked forward into a valid node
    cfg = LatticeConfig()
    lat = Lattice("toy", cfg, np.zeros((1, 1), bool), np.zeros((1, 1), bool), valid,
                  (fo.transpose(1, 2, 0) & valid[..., None]) & _dest_valid(valid), 0)
    goal_ixy = (6, 6)
    dist_l = lat.distances(goal_ixy).reshape(7, 7, 4).transpose(2, 0, 1)
    fo2, v2 = lattice_window(lat, (0, 0), 7)
    dist_vi, _ = value_iteration_bfs_check(fo2, v2, (6, 6), iterations=80)
    fin = dist_l < UNREACHABLE
    assert np.array_equal(dist_vi[fin], dist_l[fin].astype(float)) and np.isinf(dist_vi[~fin]).all()
    g = _grid_graph(fo2, v2)
    d_nx = min(nx.shortest_path_length(g, (0, 3, 1), (t, 6, 6)) for t in range(4))
    assert dist_vi[0, 3, 1] == d_nx


def _dest_valid(valid):
    m = valid.shape[0]
    out = np.zeros((m, m, 4), bool)
    for t, (dr, dc) in enumerate(DIRS_RC):
        for r in range(m):
            for c in range(m):
                out[r, c, t] = 0 <= r + dr < m and 0 <= c + dc < m and valid[r + dr, c + dc]
    return out


def test_read_plan_reaches_goal_on_handset_vi():
    fo, valid = _toy_grid()
    goal = (0, 2)
    dist, q = value_iteration_bfs_check(fo, valid, goal, iterations=60)
    blocked = blocked_from_grid(fo, valid)[0]
    for start in [(0, 8, 0), (3, 8, 8), (1, 4, 4), (2, 6, 0)]:
        rp = read_plan(q, start, max_steps=100, forward_blocked=blocked)
        assert rp.stopped == "stay"
        assert rp.states[-1][1:] == goal
        assert len(rp.actions) == dist[start]  # optimal length
        assert all(valid[s[1], s[2]] for s in rp.states)
        assert set(rp.actions) <= {LEFT, RIGHT, FORWARD}
    rp = read_plan(q, (1, *goal), 10)
    assert rp.actions == () and rp.stopped == "stay"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_cost_reward_plans_to_the_goal_whatever_its_weights(seed):
    """``reward="cost"``: with untrained weights and a random map, every action costs and
    none at the goal, so V <= 0 with V = 0 at the goal, and with the walls known the greedy
    read-off ends on the goal from every valid start (a cost-to-go has no loops)."""
    fo, valid = _toy_grid()
    m, goal = valid.shape[0], (0, 2)
    torch.manual_seed(seed)
    planner = ValueIterationPlanner(PlannerConfig(map_size=m, in_channels=4, hidden=8, iterations=4 * m * m,
                                                  reward="cost")).double()
    world_map = torch.randn(1, 4, m, m, dtype=torch.float64)
    blocked = blocked_from_grid(fo, valid)
    with torch.no_grad():
        r = planner.reward(world_map, torch.tensor([goal]))
        q, v = planner.value(world_map, torch.tensor([goal]), blocked)
    assert (r[..., goal[0], goal[1]] == 0).all() and (r.flatten(3)[..., :].max() <= 0)
    assert (r.sum(dim=(1, 2))[0] < 0).sum() == m * m - 1  # every other cell costs
    assert (v <= 0).all() and (v[0, :, goal[0], goal[1]] == 0).all()
    starts = [(th, r_, c) for th in range(4) for r_ in range(m) for c in range(m) if valid[r_, c]]
    for start in starts:
        rp = read_plan(q, start, max_steps=4 * m * m, forward_blocked=blocked[0])
        assert (rp.stopped, rp.states[-1][1:]) == ("stay", goal), start


def test_a_planner_with_another_k_shares_the_weights():
    planner = ValueIterationPlanner(PlannerConfig(map_size=8, in_channels=4, hidden=8, iterations=5))
    assert planner.with_iterations(None) is planner and planner.with_iterations(5) is planner
    other = planner.with_iterations(12)
    assert (other.cfg.iterations, planner.cfg.iterations) == (12, 5)
    assert all(a is b for a, b in zip(other.parameters(), planner.parameters(), strict=True))
    world_map, goal = torch.randn(1, 4, 8, 8), torch.tensor([[3, 4]])
    with torch.no_grad():
        want = vi_core(planner.reward(world_map, goal), 12)[0]
        torch.testing.assert_close(other(world_map, goal), want)
    with pytest.raises(ConfigError, match="iterations"):
        planner.with_iterations(0)


def test_read_plan_dynamics_and_loops():
    lg = torch.zeros(4, 4, 5, 5)
    lg[:, FORWARD] = 1.0  # always forward: runs into the border and stays -> loop
    rp = read_plan(lg, (0, 2, 2), 20)
    assert rp.states[:3] == ((0, 2, 2), (0, 2, 3), (0, 2, 4)) and rp.stopped == "loop"
    lg = torch.zeros(4, 4, 5, 5)
    lg[:, LEFT] = 1.0
    rp = read_plan(lg, (3, 0, 0), 20)
    assert [s[0] for s in rp.states] == [3, 0, 1, 2, 3] and rp.stopped == "loop"
    lg = torch.zeros(1, 4, 4, 5, 5)
    lg[:, :, STAY] = 1.0
    lg[0, 1, FORWARD, 0, 0] = 2.0  # facing +y: row + 1
    rp = read_plan(lg, (1, 0, 0), 20)
    assert rp.states == ((1, 0, 0), (1, 1, 0)) and rp.stopped == "stay"


def _rot(t):
    """Rotate the grid 90 deg CCW in (x, y) (cell (r, c) -> (c, M - 1 - r)); theta -> theta + 1."""
    return t.transpose(-2, -1).flip(-1)


def test_value_iteration_is_rotation_equivariant():
    torch.manual_seed(4)
    m = 7
    reward = -torch.rand(1, 1, 4, m, m, dtype=torch.float64).expand(1, 4, 4, m, m).clone()  # theta-free
    reward = reward - 0.1 * torch.rand(1, 1, 1, m, m, dtype=torch.float64)
    blocked = torch.rand(1, 4, m, m) < 0.2
    q, v = vi_core(reward, 6, blocked)
    q2, v2 = vi_core(_rot(reward).roll(1, dims=1), 6, _rot(blocked).roll(1, dims=1))
    assert torch.allclose(v2, _rot(v).roll(1, dims=1), atol=1e-12)
    assert torch.allclose(q2, _rot(q).roll(1, dims=1), atol=1e-12)
    # and the value is not trivially symmetric: rotating without permuting theta differs
    assert not torch.allclose(v2, _rot(v), atol=1e-6)


def test_learned_planner_is_rotation_equivariant_with_cell_local_theta_free_reward():
    p = small_planner(reward_kernel=1, iterations=5)
    with torch.no_grad():  # tie the reward across orientations, cell-local (1x1 convs only)
        p.reward_net[2] = torch.nn.Conv2d(8, 8, 1)
        last = p.reward_net[4]
        w = last.weight.view(4, 4, 8, 1, 1)
        w[:] = w[0:1].clone()
        b = last.bias.view(4, 4)
        b[:] = b[0:1].clone()
    torch.manual_seed(5)
    fmap = torch.randn(1, 4, 16, 16)
    goal = torch.tensor([[3, 9]])
    goal_rot = torch.tensor([[9, 16 - 1 - 3]])  # (r, c) -> (c, M - 1 - r)
    with torch.no_grad():
        _, v = p.value(fmap, goal)
        _, v2 = p.value(_rot(fmap), goal_rot)
    assert torch.allclose(v2, _rot(v).roll(1, dims=1), atol=1e-4)


def test_vi_gradcheck():
    torch.manual_seed(6)
    reward = -torch.rand(1, 4, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    v0 = torch.randn(1, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    blocked = torch.rand(1, 4, 4, 4) < 0.2
    assert torch.autograd.gradcheck(lambda r, v: vi_core(r, 3, blocked, v), (reward, v0), eps=1e-6, atol=1e-5)


def test_multi_hot_nll_values_and_gradcheck():
    torch.manual_seed(7)
    logits = torch.randn(2, 4, 4, 3, 3, dtype=torch.float64, requires_grad=True)
    mask = torch.rand(2, 4, 4, 3, 3) < 0.4
    mask[0, 0, :, 0, 0] = False  # a state with no optimal action is ignored
    assert torch.autograd.gradcheck(lambda x: multi_hot_nll(x, mask), (logits,))
    loss = multi_hot_nll(logits, mask)
    p = torch.softmax(logits, dim=2)
    ok = mask.any(2)
    want = -(torch.log((p * mask).sum(2))[ok]).mean()
    assert torch.allclose(loss, want)
    # all-optimal mask: loss 0; uniform logits with one optimal action: log 4
    assert multi_hot_nll(logits, torch.ones_like(mask)).item() == pytest.approx(0.0, abs=1e-12)
    one = torch.zeros_like(mask)
    one[:, :, 2] = True
    assert multi_hot_nll(torch.zeros_like(logits), one).item() == pytest.approx(math.log(4))


def test_planner_learns_a_toy_grid_quickly():
    """The learned reward can fit optimal actions from a map showing walls (a few Adam steps)."""
    fo, valid = _toy_grid(16)
    goal = (0, 2)
    dist, q = value_iteration_bfs_check(fo, valid, goal, iterations=60)
    qn = q[0]
    mask = (qn >= qn.amax(1, keepdim=True) - 1e-9) & torch.as_tensor(np.isfinite(dist))[:, None]
    p = small_planner(in_channels=1, iterations=30, hidden=16)
    fmap = torch.as_tensor(valid, dtype=torch.float32)[None, None]
    opt = torch.optim.Adam(p.parameters(), lr=0.02)
    g = torch.tensor([goal])
    losses = []
    for _ in range(40):
        loss = multi_hot_nll(p(fmap, g), mask[None])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0]


# --------------------------------------------------------------------- end to end


def test_end_to_end_on_a_real_building(world):
    lat = world.lattice
    rng = np.random.default_rng(0)
    states = lat.valid_states()
    pick = states[rng.choice(len(states), 6, replace=False)]
    poses_w = lat.pose(pick)
    rgb = world.renderer.render(poses_w, 32, depth=False).rgb
    mcfg = MapperConfig(encoder=SMALL_ENC, ego_size=8, ego_hidden=8, map_size=32, channels=4)
    torch.manual_seed(0)
    mapper = Mapper(mcfg)
    planner = ValueIterationPlanner(PlannerConfig(map_size=32, in_channels=4, hidden=8, iterations=20))
    # local frame: origin on a cell corner half a cell below-left of a lattice node
    node0 = lat.node_xy(*pick[0][:2])
    origin = node0 - 0.2
    local = poses_w.copy()
    local[:, :2] -= origin
    im = to_tensor(rgb)[None]
    fmap = mapper(im, torch.as_tensor(local, dtype=torch.float32)[None])
    assert fmap.shape == (1, 4, 32, 32) and torch.isfinite(fmap).all()
    # lattice node -> cell: col = ix - ix0 + 16 where (ix0, iy0) is the origin node
    ix0, iy0 = int(pick[0][0]) - 16, int(pick[0][1]) - 16
    goal_node = tuple(int(v) for v in pick[1][:2])
    mask, dist = optimal_action_mask(lat, goal_node, (ix0, iy0), 32)
    gr, gc = goal_node[1] - iy0, goal_node[0] - ix0
    if not (0 <= gr < 32 and 0 <= gc < 32):
        gr, gc = 16, 16
    logits = planner(fmap, torch.tensor([[gr, gc]]))
    loss = multi_hot_nll(logits, torch.as_tensor(mask)[None])
    loss.backward()
    assert torch.isfinite(loss) and mapper.psi.convs[0].weight.grad.abs().sum() > 0
    # the node's centre is the centre of cell (16, 16)
    x = (16 + 0.5) * 0.4 - 32 * 0.4 / 2
    assert np.allclose(node0 - origin, [x, x])
    rp = read_plan(logits, (0, 16, 16), 10)
    assert len(rp.states) == len(rp.actions) + 1
    # the Mapper / Planner protocols
    from sim.types import RegisteredImages
    reg = RegisteredImages(poses_w, tuple(map(tuple, pick)), {32: rgb}, camera={})
    out = mapper.build_map(reg, origin=tuple(origin))
    assert out.ok and out.free_space.shape == (32, 32)
    plan = planner.plan(out, poses_w[0], poses_w[1], lattice=lat.config)
    assert plan.ok and len(plan.states) == len(plan.actions) + 1
    assert tuple(plan.states[0]) == tuple(int(v) for v in pick[0])


def test_node_mask_blocks_every_forward_from_or_into_a_low_cell():
    free = np.ones((6, 6))
    free[:, 3] = 0.2  # a wall along column 3
    free[2, 3] = 0.9  # with a door in row 2
    blk = node_mask_blocked(free, 0.5, keep=[(4, 3)])[0].numpy()  # (4, M, M); (4, 3) kept valid
    # forward +x (theta 0) from column 2 into the wall: blocked except through the door and the kept cell
    assert blk[0, :, 2].tolist() == [True, True, False, True, False, True]
    assert blk[2, :, 4].tolist() == [True, True, False, True, False, True]  # -x from column 4
    assert not blk[1, 0, 0] and blk[1, 5, 0]  # +y inside the grid is free; off the grid is blocked
    with pytest.raises(ValueError, match="threshold"):
        node_mask_blocked(free, 1.5)
    with pytest.raises(ValueError, match=r"\(M, M\)"):
        node_mask_blocked(np.ones((3, 4)), 0.5)


def test_planner_plan_never_moves_through_a_blocked_forward(world):
    lat = world.lattice
    torch.manual_seed(1)
    planner = ValueIterationPlanner(PlannerConfig(map_size=16, in_channels=4, hidden=8, iterations=16))
    node = lat.valid_states()[0]
    (ix0, iy0), origin = lattice_plan_window(lat, node, node, 16)
    assert (ix0, iy0) == (int(node[0]) - 8, int(node[1]) - 8)
    start = lat.pose(np.array(node))
    goal = lat.pose(np.array([node[0] + 3, node[1], 0]))
    from sim.types import MapOutput

    out = MapOutput({"map": torch.randn(4, 16, 16), "origin": origin, "cell_m": 0.4, "map_size": 16})
    free = planner.plan(out, start, goal, lattice=lat.config, max_steps=40)
    every = torch.ones(1, 4, 16, 16, dtype=torch.bool)
    stuck = planner.plan(out, start, goal, lattice=lat.config, max_steps=40, forward_blocked=every)
    assert len({(s[0], s[1]) for s in stuck.states}) == 1  # every forward blocked: it never moves
    assert free.ok and stuck.ok


def test_a_gate_of_exact_free_space_plans_like_the_known_nodes():
    fo, valid = _toy_grid()
    goal = (0, 2)
    r, v0 = handset_reward(torch.as_tensor(valid), goal)
    _, v_nodes = vi_core(r, 60, blocked_from_grid(np.ones_like(fo), valid), v0)
    gate = forward_gate_from_free(torch.as_tensor(valid, dtype=torch.float64)[None])
    _, v_gate = vi_core(r, 60, None, v0, forward_gate=gate)
    on = np.broadcast_to(valid, (4, *valid.shape))
    assert torch.equal(v_gate[0][torch.as_tensor(on.copy())], v_nodes[0][torch.as_tensor(on.copy())])
    _, v_free = vi_core(r, 60, None, v0)  # no gate: straight through the walls
    assert (v_free[0] >= v_gate[0]).all() and (v_free[0] > v_gate[0])[torch.as_tensor(on.copy())].any()
    # the gate of theta is the probability of the cell a forward along theta leads to
    free = torch.rand(1, 5, 5)
    g = forward_gate_from_free(free)[0]
    for t, (dr, dc) in enumerate(DIRS_RC):
        assert torch.equal(g[t, 1:4, 1:4], free[0, 1 + dr:4 + dr, 1 + dc:4 + dc])
    with pytest.raises(ValueError, match="forward_gate"):
        vi_core(r, 2, None, v0, forward_gate=torch.ones(1, 4, 3, 3, dtype=torch.float64))


def test_gated_vi_gradcheck_reaches_the_free_space():
    torch.manual_seed(7)
    reward = -torch.rand(1, 4, 4, 4, 4, dtype=torch.float64, requires_grad=True)
    free = torch.rand(1, 4, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda r, f: vi_core(r, 3, None, forward_gate=forward_gate_from_free(f)),
                                    (reward, free), eps=1e-6, atol=1e-5)


def test_a_gated_planner_needs_the_free_space_and_plans_from_build_map(world):
    with pytest.raises(ConfigError, match="transition"):
        PlannerConfig(transition="soft")
    cfg = PlannerConfig(map_size=16, in_channels=4, hidden=8, iterations=8, transition="free-space-gated")
    torch.manual_seed(2)
    planner = ValueIterationPlanner(cfg)
    fmap, goal = torch.randn(1, 4, 16, 16), torch.tensor([[3, 4]])
    with pytest.raises(ValueError, match="free_prob"):
        planner(fmap, goal)
    with pytest.raises(ValueError, match="fixed"):
        ValueIterationPlanner(PlannerConfig(map_size=16, in_channels=4, hidden=8))(fmap, goal, None,
                                                                                    torch.ones(1, 16, 16))
    # all free: the gate changes nothing; all occupied: no forward reaches a better value
    fixed = ValueIterationPlanner(PlannerConfig(map_size=16, in_channels=4, hidden=8, iterations=8))
    fixed.load_state_dict(planner.state_dict())
    assert torch.allclose(planner(fmap, goal, None, torch.ones(1, 16, 16)), fixed(fmap, goal))
    lat = world.lattice
    node = lat.valid_states()[0]
    _, origin = lattice_plan_window(lat, node, node, 16)
    from sim.types import MapOutput

    start, target = lat.pose(np.array(node)), lat.pose(np.array([node[0] + 3, node[1], 0]))
    out = MapOutput({"map": fmap[0], "origin": origin, "cell_m": 0.4, "map_size": 16})
    nofree = planner.plan(out, start, target, lattice=lat.config)
    assert not nofree.ok and "free-space" in nofree.reason
    out = MapOutput({"map": fmap[0], "origin": origin, "cell_m": 0.4, "map_size": 16},
                    free_space=np.ones((16, 16), np.float32))
    assert planner.plan(out, start, target, lattice=lat.config).ok
