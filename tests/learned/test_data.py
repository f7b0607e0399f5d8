"""Training data from the simulator: shapes, ground truth against the lattice, DAgger
labels from the true state, determinism and worker seeding (test building 0, 32 px)."""

from __future__ import annotations

import numpy as np
import pytest

from learned.data import (
    PathFollowBatcher,
    WorldPool,
    dagger_rollout,
    expert_action,
    worker_generator,
)
from learned.mapper_data import FreeSpaceBatcher, MapPlanBatcher
from sim.episodes import EpisodeConfig, make_episode
from sim.splits import BuildingRef
from sim.types import FORWARD, LEFT, RIGHT, STAY
from sim.world import state_renders
from tests.seeds import WORLD_SEED

RES = 32  # the tests render at 32 px (the models use 64): same code path, quarter the cost


@pytest.fixture(scope="module")
def pool(world, cache_dir):
    return WorldPool([world], image_res=RES, cache=cache_dir)


@pytest.fixture(scope="module")
def renders(world, cache_dir):
    return state_renders(world, RES, cache=cache_dir)


@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(8)]


def _same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def _row(world, state) -> int:
    lat = world.lattice
    return int(np.searchsorted(lat.index(lat.valid_states()), lat.index(state)))


# ----------------------------------------------------------------------------- seeds
def test_worker_generators_are_distinct_and_reproducible():
    a = worker_generator(7, 0, 0).random(8)
    assert np.array_equal(a, worker_generator(7, 0, 0).random(8))
    others = [worker_generator(7, 1, 0), worker_generator(7, 0, 1), worker_generator(8, 0, 0),
              np.random.default_rng(np.random.SeedSequence(7))]
    draws = [a] + [g.random(8) for g in others]
    for i in range(len(draws)):
        for j in range(i):
            assert not np.array_equal(draws[i], draws[j]), (i, j)
    with pytest.raises(ValueError, match="worker_id"):
        worker_generator(7, -1, 0)


def test_expert_action_priority():
    opt = np.array([[1, 1, 1, 0], [0, 1, 1, 1], [0, 1, 1, 0], [0, 0, 1, 0]], bool)
    assert expert_action(opt).tolist() == [STAY, FORWARD, LEFT, RIGHT]


# ----------------------------------------------------------------------------- free space
def test_free_space_batch_shapes_and_ground_truth(world, pool, renders):
    fs = FreeSpaceBatcher(pool, area_m=32.0, map_cells=64, n_images=(5, 9), image_res=RES, batch_size=3)
    b = fs(np.random.default_rng(0), 0)
    n = b["images"].shape[1]
    assert 5 <= n <= 9
    expect = {"images": ((3, n, RES, RES, 3), np.uint8), "states": ((3, n, 3), np.int64),
              "poses": ((3, n, 3), np.float32), "free": ((3, 64, 64), np.float32),
              "area": ((3, 4), np.float64), "building": ((3,), np.int64)}
    for k, (shape, dtype) in expect.items():
        assert b[k].shape == shape and b[k].dtype == dtype, k
    lat = world.lattice
    trav = lat.traversable
    for i in range(3):
        x0, y0, x1, y1 = b["area"][i]
        assert x1 - x0 == pytest.approx(32.0) and y1 - y0 == pytest.approx(32.0)
        # images are the cached renders of the sampled (valid) states
        for k in range(n):
            st = b["states"][i, k]
            assert lat.is_valid(st)
            assert np.array_equal(b["images"][i, k], renders[_row(world, st)])
        # poses are area-local (origin at the centre): world pose minus the centre
        wp = lat.pose(b["states"][i])
        assert np.allclose(b["poses"][i, :, 0], wp[:, 0] - (x0 + 16), atol=1e-4)
        assert np.allclose(b["poses"][i, :, 1], wp[:, 1] - (y0 + 16), atol=1e-4)
        assert np.all(np.abs(b["poses"][i, :, :2]) <= 16)
        # every image's node lies in a map cell that is (at least partly) free
        col = np.floor((b["poses"][i, :, 0] + 16) / 0.5).astype(int)
        row = np.floor((b["poses"][i, :, 1] + 16) / 0.5).astype(int)
        assert np.all(b["free"][i, row, col] > 0)
    # hand check of one partly free cell: the mean of its 10 x 10 block of 5 cm cells
    i = 0
    f = b["free"][i]
    r, c = np.argwhere((f > 0.2) & (f < 0.8))[0]
    x0, y0 = b["area"][i, :2]
    j0, i0 = int(round(x0 / 0.05)) + 10 * c, int(round(y0 / 0.05)) + 10 * r
    block = [trav[y, x] if 0 <= y < trav.shape[0] and 0 <= x < trav.shape[1] else False
             for y in range(i0, i0 + 10) for x in range(j0, j0 + 10)]
    assert f[r, c] == pytest.approx(np.mean(block), abs=1e-6)
    assert 0 < f.mean() < 1
    # outside the building is not free: the area's corner cell lies beyond the grid
    if x0 < -0.5 and y0 < -0.5:
        assert f[0, 0] == 0.0
    # fully free cells exist where the traversable grid is free
    assert np.any(f == 1.0)


# ----------------------------------------------------------------------------- map + plan
def test_map_plan_masks_match_the_lattice(world, pool, renders):
    mp = MapPlanBatcher(pool, area_m=16.0, map_cells=40, n_images=6, max_goal_actions=20,
                        image_res=RES, batch_size=2)
    b = mp(np.random.default_rng(1), 0)
    assert b["optimal"].shape == (2, 4, 4, 40, 40) and b["optimal"].dtype == bool
    assert b["valid"].shape == (2, 4, 40, 40) and b["goal"].shape == (2, 40, 40)
    assert b["images"].shape == (2, 6, RES, RES, 3) and b["poses"].dtype == np.float32
    lat = world.lattice
    for i in range(2):
        ix0, iy0 = b["origin"][i]
        gr, gc = b["goal_cell"][i]
        assert b["goal"][i].sum() == 1 and b["goal"][i, gr, gc] == 1
        d = lat.distances((int(ix0 + gc), int(iy0 + gr)))
        opt = lat.optimal_actions(d)
        valid = b["valid"][i]
        assert valid.any() and not valid.all()
        for th, r, c in np.argwhere(valid):
            s = (int(ix0 + c), int(iy0 + r), int(th))
            assert lat.is_valid(s)
            k = lat.index(s)
            assert np.array_equal(b["optimal"][i, th, :, r, c], opt[k]), s
            assert b["distance"][i, th, r, c] == d[k]
        for th, r, c in np.argwhere(~valid):
            assert not b["optimal"][i, th, :, r, c].any()
            assert b["distance"][i, th, r, c] == -1
        # goal cell: stay is optimal there in every orientation
        assert b["optimal"][i, :, STAY, gr, gc].all()
        # start 1..20 actions away, its cell indexes its state
        s = b["start_state"][i]
        assert 1 <= b["start_distance"][i] == d[lat.index(s)] <= 20
        assert tuple(b["start_cell"][i]) == (s[2], s[1] - iy0, s[0] - ix0)
        # poses follow the map convention: cell (row, col) centre at (col + 0.5) * 0.4 - 8
        st = b["states"][i]
        assert np.allclose(b["poses"][i, :, 0], (st[:, 0] - ix0 + 0.5) * 0.4 - 8, atol=1e-4)
        assert np.allclose(b["poses"][i, :, 1], (st[:, 1] - iy0 + 0.5) * 0.4 - 8, atol=1e-4)
        assert np.all(valid[st[:, 2], st[:, 1] - iy0, st[:, 0] - ix0])
        for k in range(len(st)):
            assert np.array_equal(b["images"][i, k], renders[_row(world, st[k])])


def test_map_plan_path_items_are_laid_out_as_full_system_episodes(world, pool, renders):
    """images="path": the window is the one `compare run` plans a full-system episode in
    (centred between start and goal), the images lie in the 8 m square around the expert
    path, and the labels are as in the paper's items."""
    from learned.planner import lattice_plan_window
    from sim.episodes import path_area_box

    mp = MapPlanBatcher(pool, area_m=16.0, map_cells=40, n_images=(10, 30), max_goal_actions=20,
                        image_res=RES, batch_size=3, images="path")
    b = mp(np.random.default_rng(2), 0)
    assert mp(np.random.default_rng(2), 0)["states"].tolist() == b["states"].tolist()  # same seed, same item
    lat = world.lattice
    assert 10 <= b["images"].shape[1] <= 30
    for i in range(3):
        ix0, iy0 = b["origin"][i]
        gr, gc = b["goal_cell"][i]
        g = (int(ix0 + gc), int(iy0 + gr))
        s = tuple(int(v) for v in b["start_state"][i])
        assert lattice_plan_window(lat, s, g, 40)[0] == (ix0, iy0)
        d = lat.distances(g)
        assert 1 <= b["start_distance"][i] == d[lat.index(s)] <= 20
        path = lat.rollout(s, lat.expert_plan(s, d))
        x0, y0, x1, y1 = path_area_box(lat, path, 8.0)
        xy = lat.node_xy(b["states"][i][:, 0], b["states"][i][:, 1])
        assert ((xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)).all()
        opt = lat.optimal_actions(d)
        for th, r, c in np.argwhere(b["valid"][i]):
            assert np.array_equal(b["optimal"][i, th, :, r, c], opt[lat.index((int(ix0 + c), int(iy0 + r),
                                                                               int(th)))])
        st = b["states"][i]
        assert np.array_equal(b["images"][i, 0], renders[_row(world, st[0])])
    with pytest.raises(ValueError, match="images 'area' is not one of window, path"):
        MapPlanBatcher(pool, images="area")


def test_map_plan_refuses_cells_that_are_not_lattice_nodes(pool):
    with pytest.raises(ValueError, match="lattice step"):
        MapPlanBatcher(pool, area_m=16.0, map_cells=32, image_res=RES)(np.random.default_rng(0))


# ----------------------------------------------------------------------------- DAgger
def test_dagger_labels_come_from_the_true_state(world, pool, episodes, renders):
    """p_fail = 1: every forward fails, the true state never moves while dead reckoning
    (the believed state) would; labels are the expert's at the unchanged true state."""
    lat = world.lattice
    always_forward = lambda obs, t: np.full(len(obs), FORWARD)  # noqa: E731
    out = dagger_rollout(episodes, always_forward, np.random.default_rng(0), pool, steps=6,
                         p_fail=1.0, beta=0.0)
    assert out["obs"].shape == (8, 6, RES, RES, 3) and out["obs"].dtype == np.uint8
    assert out["optimal"].shape == (8, 6, 4) and out["states"].shape == (8, 7, 3)
    assert (out["actions"] == FORWARD).all() and out["forward_failed"].all()
    moved = False
    for b, e in enumerate(episodes):
        assert (out["states"][b] == np.array(e.start)).all()  # the true state never moves
        opt = lat.optimal_actions(lat.distances(e.goal[:2]))[lat.index(e.start)]
        assert (out["optimal"][b] == opt).all()
        believed = lat.rollout(e.start, [FORWARD] * 6)  # no failures
        moved |= believed[-1] != tuple(e.start)
        assert np.array_equal(out["obs"][b, 3], renders[_row(world, e.start)])
    assert moved


def test_dagger_rollout_is_consistent_and_mixes_the_expert(world, pool, episodes, renders):
    lat = world.lattice
    calls = []

    def policy(obs, t):
        calls.append(t)
        return np.random.default_rng(t).integers(0, 4, size=len(obs))

    out = dagger_rollout(episodes, policy, np.random.default_rng(3), pool, p_fail=0.2, beta=0.5)
    assert calls == list(range(20))
    assert 0.3 < out["expert_used"].mean() < 0.7
    assert (out["actions"][out["expert_used"]] == out["expert_actions"][out["expert_used"]]).all()
    own = ~out["expert_used"]
    assert (out["actions"][own] == out["policy_actions"][own]).all()
    for b, e in enumerate(episodes):
        d = lat.distances(e.goal[:2])
        opt = lat.optimal_actions(d)
        for t in range(20):
            s = tuple(out["states"][b, t])
            assert np.array_equal(out["optimal"][b, t], opt[lat.index(s)])
            assert out["distance"][b, t] == d[lat.index(s)]
            nxt, coll = lat.step(s, int(out["actions"][b, t]), fail=bool(out["forward_failed"][b, t]))
            assert tuple(out["states"][b, t + 1]) == nxt and out["collided"][b, t] == coll
        assert np.array_equal(out["obs"][b, 7], renders[_row(world, out["states"][b, 7])])
    # the expert alone (beta = 1) reaches the goals under noise
    exp = dagger_rollout(episodes, policy, np.random.default_rng(3), pool, p_fail=0.2, beta=1.0)
    assert exp["distance"][:, -1].mean() < 3 < exp["distance"][:, 0].mean()
    assert set(np.unique(exp["actions"])) <= {STAY, LEFT, RIGHT, FORWARD}


def test_batchers_are_deterministic_given_the_generator(pool, episodes):
    fs = FreeSpaceBatcher(pool, map_cells=32, n_images=(3, 6), image_res=RES, batch_size=2)
    mp = MapPlanBatcher(pool, n_images=4, image_res=RES, batch_size=2)
    pf = PathFollowBatcher(episodes, pool, policy=lambda o, t: np.full(len(o), FORWARD), beta=0.3,
                           batch_size=4, image_res=RES)
    for batcher in (fs, mp, pf):
        a = batcher(np.random.default_rng(5), 0)
        b = batcher(np.random.default_rng(5), 0)
        c = batcher(np.random.default_rng(6), 0)
        assert _same(a, b)
        assert not _same(a, c)
    # worker generators with different ids draw different batches
    a = fs(worker_generator(0, 0, 0))
    b = fs(worker_generator(0, 1, 0))
    assert not _same(a, b)


def test_path_follow_batch_references(world, pool, episodes, renders):
    seen = {}

    class Policy:
        def reset(self, refs):
            seen.update(refs)

        def __call__(self, obs, t):
            return np.full(len(obs), STAY)

    pf = PathFollowBatcher(episodes, pool, policy=Policy(), beta=lambda it: 0.0 if it else 1.0,
                           batch_size=4, image_res=RES)
    b = pf(np.random.default_rng(0), 1)
    assert (b["actions"] == STAY).all() and not b["expert_used"].any()
    assert seen["ref_images"] is b["ref_images"]
    lat = world.lattice
    for i, ei in enumerate(b["episode"]):
        e = episodes[ei]
        k = len(e.plan_states)
        assert b["ref_mask"][i].sum() == k and b["plan_len"][i] == len(e.plan_actions)
        assert (b["ref_states"][i, :k] == np.array(e.plan_states)).all()
        assert np.array_equal(b["ref_images"][i, 0], renders[_row(world, e.start)])
        assert np.allclose(b["ref_poses"][i, 0], [0, 0, e.start[2] * np.pi / 2], atol=1e-5)
        g = lat.pose(np.array(e.goal)) - lat.pose(np.array(e.start))
        assert np.allclose(b["goal_pose"][i, :2], g[:2], atol=1e-4)
        assert (b["plan_actions"][i, : len(e.plan_actions)] == e.plan_actions).all()


def test_path_images_are_the_views_at_the_plan_states(world, pool, episodes, renders):
    """With references other than the path's images, the aux loss needs the path's views:
    ``path_images`` holds the render of every plan state, padded with the goal's."""
    pf = PathFollowBatcher(episodes, pool, batch_size=3, image_res=RES, reference_setting="40-from-env",
                           path_images=True)
    b = pf(np.random.default_rng(1))
    assert b["path_images"].shape[:2] == b["plan_states"].shape[:2] and b["path_images"].dtype == np.uint8
    for i, ei in enumerate(b["episode"]):
        e = episodes[ei]
        for j in range(b["path_images"].shape[1]):
            s = e.plan_states[min(j, len(e.plan_states) - 1)]
            assert np.array_equal(b["path_images"][i, j], renders[_row(world, s)]), (i, j)
        assert b["ref_mask"][i].sum() == len(e.references["40-from-env"])
    assert "path_images" not in PathFollowBatcher(episodes, pool, batch_size=2, image_res=RES)(
        np.random.default_rng(1))


def test_perturb_observations_one_draw_per_episode_like_the_wrapper():
    from learned.data import perturb_observations
    from sim.env import PERTURBATION_AMOUNTS, apply_perturbation, draw_perturbation

    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (3, 4, 16, 16, 3), dtype=np.uint8)
    obs[:, :] = obs[:, :1]  # every frame of an episode the same image
    out = perturb_observations(obs, np.random.default_rng(5))
    assert out.shape == obs.shape and out.dtype == np.uint8 and not np.array_equal(out, obs)
    assert all(np.array_equal(out[b, t], out[b, 0]) for b in range(3) for t in range(4))  # one per episode
    assert not np.array_equal(out[0, 0], out[1, 0])  # a new draw for the next episode
    g = np.random.default_rng(5)
    first = apply_perturbation(obs[0, 0], draw_perturbation(g, **PERTURBATION_AMOUNTS))
    assert np.array_equal(out[0, 0], first)
    assert np.array_equal(perturb_observations(obs, np.random.default_rng(5)), out)
    with pytest.raises(ValueError, match="uint8"):
        perturb_observations(obs.astype(np.float32), rng)


def test_perturb_observations_with_probability_leaves_the_others_clean():
    from learned.data import perturb_observations

    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, (64, 2, 16, 16, 3), dtype=np.uint8)
    out = perturb_observations(obs, np.random.default_rng(7), p=0.5)
    changed = np.array([not np.array_equal(out[b], obs[b]) for b in range(64)])
    assert 16 < changed.sum() < 48  # about half the episodes, the rest byte for byte clean
    assert np.array_equal(perturb_observations(obs, np.random.default_rng(7), p=0.5), out)
    assert np.array_equal(perturb_observations(obs, np.random.default_rng(7), p=0.0), obs)
    full = perturb_observations(obs[:4], np.random.default_rng(7))
    assert all(not np.array_equal(a, b) for a, b in zip(full, obs[:4], strict=True))
    with pytest.raises(ValueError, match="out of range"):
        perturb_observations(obs, rng, p=1.5)
