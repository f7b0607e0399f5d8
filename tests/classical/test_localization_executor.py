"""GTSAM pose tracking and the classical relocalize-and-replan executor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from classical.executor import ClassicalExecutor, PoseFix
from classical.localization import LocalizerConfig, Pose2Localizer
from sim.config import ConfigError
from sim.lattice import DIRS, LatticeConfig
from sim.types import FORWARD, LEFT, RIGHT, STAY, Plan
from tests.seeds import WORLD_SEED

P_FAIL = 0.2


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _simulate(rng, actions, start=(0, 0, 0), p_fail=P_FAIL):
    """Lattice states on an unbounded lattice (pure geometry) under forward failures."""
    ix, iy, th = start
    states = [(ix, iy, th)]
    for a in actions:
        if a == LEFT:
            th = (th + 1) % 4
        elif a == RIGHT:
            th = (th - 1) % 4
        elif a == FORWARD and rng.random() >= p_fail:
            ix, iy = ix + int(DIRS[th, 0]), iy + int(DIRS[th, 1])
        states.append((ix, iy, th))
    return states


def _poses(cfg: LatticeConfig, states):
    s = np.asarray(states)
    return np.concatenate([cfg.node_xy(s[:, 0], s[:, 1]), s[:, 2:3] * (np.pi / 2)], axis=1)


# ----------------------------------------------------------------------------- (a)
def test_exact_fixes_recover_the_trajectory():
    lat = LatticeConfig()
    rng = np.random.default_rng(0)
    actions = rng.choice([FORWARD, FORWARD, FORWARD, LEFT, RIGHT, STAY], size=60).tolist()
    truth = _poses(lat, _simulate(rng, actions, start=(3, 4, 1)))
    loc = Pose2Localizer(LocalizerConfig(p_fail=P_FAIL))
    loc.reset(truth[0])
    for t, a in enumerate(actions, start=1):
        loc.predict(a)
        assert loc.add_fix(truth[t], inliers=500, sigma=(1e-3, 1e-3))
        loc.update()
        est, cov = loc.estimate()  # filtered estimate at every step
        assert np.hypot(*(est[:2] - truth[t, :2])) < 0.01, t
        assert abs(_wrap(est[2] - truth[t, 2])) < 0.01, t
        assert np.all(np.diag(cov) < 1e-4)
    traj = loc.trajectory()  # smoothed
    assert traj.shape == truth.shape
    assert np.abs(traj[:, :2] - truth[:, :2]).max() < 0.01
    assert np.abs(_wrap(traj[:, 2] - truth[:, 2])).max() < 0.01
    assert np.median(loc.update_ms) < 20.0  # measured about 0.2-0.5 ms on 2 cores


def test_fix_below_min_inliers_is_ignored():
    loc = Pose2Localizer(LocalizerConfig(min_inliers=20))
    loc.reset([1.0, 2.0, 0.0])
    loc.predict(FORWARD)
    assert not loc.add_fix([5.0, 5.0, 1.0], inliers=19)
    assert not loc.add_fix([np.nan, 5.0, 1.0], inliers=50)
    est, _ = loc.estimate()
    assert np.allclose(est, [1.0 + 0.8 * 0.4, 2.0, 0.0], atol=1e-6)


def test_robust_fix_resists_an_outlier():
    """One wildly wrong PnP fix among good ones moves the Huber estimate far less than
    its full weight would."""
    lat = LatticeConfig()
    rng = np.random.default_rng(1)
    actions = [FORWARD] * 12
    truth = _poses(lat, _simulate(rng, actions))
    loc = Pose2Localizer(LocalizerConfig())
    loc.reset(truth[0])
    for t in range(1, 13):
        loc.predict(FORWARD)
        fix = truth[t] + (np.array([3.0, -2.0, 0.0]) if t == 6 else 0.0)
        loc.add_fix(fix, inliers=100)
        loc.update()
    traj = loc.trajectory()
    assert np.hypot(*(traj[6, :2] - truth[6, :2])) < 1.0  # 3.6 m outlier, mostly rejected
    assert np.abs(traj[10:, :2] - truth[10:, :2]).max() < 0.1


# ----------------------------------------------------------------------------- (b)
def test_dead_reckoning_drift_matches_the_odometry_model():
    T, runs = 20, 4000
    cfg = LocalizerConfig(p_fail=P_FAIL)
    loc = Pose2Localizer(cfg)
    start = np.array([2.0, 1.0, np.pi / 2])  # heading +y: along-track is world y, body x
    loc.reset(start)
    for _ in range(T):
        loc.predict(FORWARD)
        loc.update()
    est, cov = loc.estimate()
    # the mean estimate: (1 - p) * 0.4 m per forward, along the heading
    assert est[1] - start[1] == pytest.approx((1 - P_FAIL) * 0.4 * T, abs=1e-6)
    assert est[0] == pytest.approx(start[0], abs=1e-6)
    # with no fixes the estimate is the same whatever happened: the error is the truth's spread
    rng = np.random.default_rng(7)
    moved = (rng.random((runs, T)) >= P_FAIL).sum(1) * 0.4
    err = moved - (est[1] - start[1])
    var_emp = err.var(ddof=1)
    var_model = cov[0, 0]  # body x = along-track
    assert var_model == pytest.approx(
        T * (P_FAIL * (1 - P_FAIL) * 0.16 + cfg.sigma_forward_m**2) + cfg.start_sigma_m**2, rel=1e-6)
    assert abs(var_emp / var_model - 1) < 0.10, (var_emp, var_model)
    assert abs(err.mean()) < 4 * math.sqrt(var_emp / runs)
    # the test discriminates: a model without the failure term, or a wrong p, fails it
    for wrong in (LocalizerConfig(p_fail=0.0), LocalizerConfig(p_fail=0.3)):
        w = Pose2Localizer(wrong)
        w.reset(start)
        for _ in range(T):
            w.predict(FORWARD)
        west, wcov = w.estimate()
        bad_var = abs(var_emp / wcov[0, 0] - 1) >= 0.10
        bad_mean = abs(np.mean(moved) - (west[1] - start[1])) > 4 * math.sqrt(var_emp / runs)
        assert bad_var and bad_mean


def test_yaw_wraps_and_rotation_odometry():
    loc = Pose2Localizer()
    loc.reset([0.0, 0.0, 3.0])
    for _ in range(4):
        loc.predict(LEFT)
    loc.update()
    est, cov = loc.estimate()
    assert abs(_wrap(est[2] - 3.0)) < 1e-6 and -np.pi <= est[2] <= np.pi
    assert cov[2, 2] == pytest.approx(4 * 0.02**2 + 0.01**2, rel=1e-6)


# ----------------------------------------------------------------------------- env fixtures
@pytest.fixture(scope="module")
def episodes(world):
    from sim.episodes import EpisodeConfig, make_episode
    from sim.splits import BuildingRef

    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(24)]


class LatticeReplanner:
    """Test-only replan function: BFS on the ground-truth lattice."""

    def __init__(self, lattice):
        self.lat = lattice
        self._dist = {}
        self.calls = 0

    def __call__(self, start_pose, goal_pose) -> Plan:
        self.calls += 1
        lat = self.lat
        s, g = lat.nearest_state(start_pose), lat.nearest_state(goal_pose)
        if not lat.is_valid(s) or not lat.is_valid(g):
            return Plan.failure("start or goal off the lattice")
        if g[:2] not in self._dist:
            self._dist[g[:2]] = lat.distances(g[:2])
        d = self._dist[g[:2]]
        try:
            actions = lat.expert_plan(s, d)
        except ValueError as e:
            return Plan.failure(str(e))
        states = lat.rollout(s, actions)
        return Plan(tuple(actions), tuple(states), lat.pose(np.array(states)))


class OracleRelocalizer:
    """Test-only relocalize function: the env's true pose plus small deterministic noise."""

    def __init__(self, env, world, noise=(0.02, 0.01), inliers=200):
        self.env, self.world, self.noise, self.inliers = env, world, noise, inliers

    def __call__(self, rgb):
        assert rgb.shape == (224, 224, 3)
        env = self.env.unwrapped
        rng = np.random.default_rng([env.t, 99])
        p = self.world.lattice.pose(np.asarray(env.state))
        p = p + np.array([*rng.normal(0, self.noise[0], 2), rng.normal(0, self.noise[1])])
        return PoseFix(p, self.inliers)


def _run(env, executor, plan, images, i):
    obs, info = env.reset(options={"episode": i})
    executor.reset(plan, images, seed=0)
    actions = []
    done = False
    while not done:
        a = executor.act(obs)
        assert a in (STAY, LEFT, RIGHT, FORWARD)
        actions.append(a)
        obs, _, term, trunc, info = env.step(a)
        done = term or trunc
    return info["distance"], actions


def _expert_final(lat, ep):
    """Final distance of the expert acting from the true state (what is possible at all)."""
    from sim.lattice import forward_fail_draws

    d = lat.distances(ep.goal[:2])
    draws = forward_fail_draws(ep.noise_seed, ep.steps)
    s = tuple(ep.start)
    for t in range(ep.steps):
        if d[lat.index(s)] == 0:
            break
        a = lat.expert_plan(s, d)[0]
        s, _ = lat.step(s, a, fail=(a == FORWARD and draws[t] < P_FAIL))
    return int(d[lat.index(s)])


def _images(world, ep):
    from sim.world import registered_images

    return registered_images(world, ep.references["5-from-path"][:1], (224,))


# ----------------------------------------------------------------------------- (c)
@pytest.mark.slow
def test_closed_loop_reaches_goal_where_open_loop_fails(world, episodes):
    from sim.env import NavEnv
    from sim.executors import OpenLoopExecutor, check_executor
    from sim.world import episode_plan

    lat = world.lattice
    # episodes whose failures leave the 20-step budget enough slack to finish (by the expert)
    chosen = [i for i, e in enumerate(episodes) if _expert_final(lat, e) <= 1][:6]
    assert len(chosen) == 6
    env = NavEnv(episodes, resolutions=(224,), p_fail=P_FAIL, world_loader=lambda s: world)
    replanner = LatticeReplanner(lat)
    ex = ClassicalExecutor(lattice=lat.config, relocalize=OracleRelocalizer(env, world),
                           replan=replanner, localizer_cfg=LocalizerConfig(p_fail=P_FAIL))
    closed, opened = [], []
    for i in chosen:
        plan, images = episode_plan(world, episodes[i]), _images(world, episodes[i])
        dc, _ = _run(env, ex, plan, images, i)
        do, _ = _run(env, OpenLoopExecutor(), plan, images, i)
        closed.append(dc)
        opened.append(do)
        assert ex.fixes == episodes[i].steps and ex.replan_failures == 0
        assert all(len(r["cov_diag"]) == 3 and r["fix_inliers"] == 200 for r in ex.trace)
        assert ex.replans == sum(r["replanned"] == "replan" for r in ex.trace)
    assert all(d <= 1 for d in closed), (closed, opened)
    assert sum(d > 1 for d in opened) >= 2, opened
    assert all(c <= o for c, o in zip(closed, opened, strict=True))
    assert replanner.calls > 0

    # the Executor contract (the true state never reaches the executor)
    i = next(j for j, d in zip(chosen, opened, strict=True) if d > 1)
    acts = check_executor(ex, env, episode_plan(world, episodes[i]), _images(world, episodes[i]),
                          episode=i)
    assert len(acts) == episodes[i].steps and ex.replans >= 1

    # oracle-loc reads the exact pose from NavEnv(expose_state=True)
    oenv = NavEnv(episodes, resolutions=(224,), p_fail=P_FAIL, world_loader=lambda s: world,
                  expose_state=True)
    ox = ClassicalExecutor(lattice=lat.config, relocalize=None, replan=LatticeReplanner(lat),
                           variant="oracle-loc")
    for i in chosen[:3]:
        d, _ = _run(oenv, ox, episode_plan(world, episodes[i]), _images(world, episodes[i]), i)
        assert d <= 1
        assert ox.fixes == episodes[i].steps
        assert all(np.all(r["cov_diag"] < 1e-5) for r in ox.trace)
        assert np.linalg.norm(ox.trace[-1]["pose"][:2] - oenv.observe(oenv.state)["pose"][:2]) \
            < 0.41  # the last action may still move it
    # open-loop variant replays exactly like OpenLoopExecutor
    lx = ClassicalExecutor(lattice=lat.config, relocalize=OracleRelocalizer(env, world),
                           replan=replanner, variant="open-loop")
    i = chosen[0]
    plan = episode_plan(world, episodes[i])
    _, a1 = _run(env, lx, plan, _images(world, episodes[i]), i)
    _, a2 = _run(env, OpenLoopExecutor(), plan, _images(world, episodes[i]), i)
    assert a1 == a2 and lx.fixes == 0 and lx.replans == 0


# ----------------------------------------------------------------------------- (d)
def test_failed_relocalization_is_data(world, episodes):
    from sim.env import NavEnv
    from sim.world import episode_plan

    lat = world.lattice
    env = NavEnv(episodes, resolutions=(224,), p_fail=P_FAIL, world_loader=lambda s: world)
    i = 1
    plan, images = episode_plan(world, episodes[i]), _images(world, episodes[i])
    calls = []

    def pnp_fails(rgb):
        calls.append(rgb.shape)
        return None

    for needs_fix in (True, False):
        ex = ClassicalExecutor(lattice=lat.config, relocalize=pnp_fails,
                               replan=LatticeReplanner(lat), replan_needs_fix=needs_fix)
        d, acts = _run(env, ex, plan, images, i)
        assert len(acts) == episodes[i].steps
        assert ex.fixes == 0 and ex.fix_failures == len(acts) == len(ex.trace)
        assert all(r["fix_inliers"] is None and "relocalization failed" in r["reasons"]
                   for r in ex.trace)
        assert all(np.isfinite(r["pose"]).all() and np.isfinite(r["cov_diag"]).all()
                   for r in ex.trace)
        # the uncertainty grows without fixes
        assert ex.trace[-1]["cov_diag"][0] > ex.trace[0]["cov_diag"][0]
        if needs_fix:
            assert ex.replans == 0 and acts[: len(plan)] == list(plan.actions)
    assert len(calls) == 2 * episodes[i].steps

    # a relocalizer that raises, a replanner that fails: recorded, never raised
    def pnp_raises(rgb):
        raise RuntimeError("degenerate PnP")

    ex = ClassicalExecutor(lattice=lat.config, relocalize=pnp_raises, replan=LatticeReplanner(lat))
    _, acts = _run(env, ex, plan, images, i)
    assert all(any("relocalize raised RuntimeError" in s for s in r["reasons"]) for r in ex.trace)

    ex = ClassicalExecutor(lattice=lat.config, relocalize=OracleRelocalizer(env, world),
                           replan=lambda s, g: Plan.failure("no path in the occupancy grid"))
    d_fail, acts = _run(env, ex, plan, images, i)
    from sim.executors import OpenLoopExecutor

    d_open, _ = _run(env, OpenLoopExecutor(), plan, images, i)
    assert ex.replans == 0 and ex.replan_failures >= 1
    assert any("no path in the occupancy grid" in s for r in ex.trace for s in r["reasons"])
    # keeping the old plan, re-entered where the robot is, still beats replaying it blindly
    assert ex.resyncs >= 1 and d_fail <= d_open

    # a failed plan (e.g. the full-system planner found no path): stay, record, never raise
    ex = ClassicalExecutor(lattice=lat.config, relocalize=lambda rgb: (np.array([1.0, np.inf, 0]), 50),
                           replan=LatticeReplanner(lat))
    _, acts = _run(env, ex, Plan.failure("no path"), images, i)
    assert set(acts) == {STAY} and ex.fixes == 0
    assert all("relocalization returned a malformed pose" in r["reasons"] for r in ex.trace)


# ----------------------------------------------------------------------------- (e)
@pytest.mark.parametrize("field,value", [
    ("p_fail", 1.5), ("p_fail", -0.1), ("min_inliers", 2.5), ("fix_sigma_m", 0.0),
    ("fix_sigma_rad", -1.0), ("huber_k", 0.0), ("sigma_forward_m", "big"), ("step_m", True),
])
def test_bad_localizer_config(field, value):
    with pytest.raises(ConfigError, match=field):
        LocalizerConfig(**{field: value})


@pytest.mark.parametrize("field,value", [
    ("variant", "closed-loop"), ("replan_threshold_m", -0.1), ("replan_yaw_rad", 4.0),
    ("max_replans", 1.5),
])
def test_bad_executor_config(field, value):
    with pytest.raises(ConfigError, match=field):
        ClassicalExecutor(lattice=LatticeConfig(), relocalize=None, replan=None, **{field: value})
