"""Episodes, the Gymnasium environment and the perturbation wrapper."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim.cache import Cache
from sim.config import ConfigError
from sim.env import NavEnv, PerturbObservation
from sim.episodes import EpisodeConfig, EpisodeSet, episode_set, make_episode
from sim.splits import BuildingRef, building_seed
from sim.types import FORWARD
from tests.seeds import WORLD_SEED


@pytest.fixture(scope="module")
def ref():
    return BuildingRef("seeds", 0, WORLD_SEED)


@pytest.fixture(scope="module")
def episodes(world, ref):
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(12)]


def _env(world, episodes, **kw):
    return NavEnv(episodes, world_loader=lambda seed: world, **kw)


def test_path_following_ranges(world, episodes):
    lat = world.lattice
    cfg = EpisodeConfig()
    for e in episodes:
        d = lat.distances(e.goal[:2])
        assert 16 <= e.start_distance <= 18
        assert d[lat.index(e.start)] == e.start_distance == len(e.plan_actions)
        assert lat.rollout(e.start, e.plan_actions) == list(e.plan_states)
        assert e.plan_states[-1] == e.goal
        assert e.steps == 20
        assert len(e.references["5-from-path"]) == 5 and len(e.references["10-from-path"]) == 10
        assert set(e.references["10-from-path"]) <= set(e.plan_states)
        assert e.references["all-from-path"] == e.plan_states
        env = e.references["40-from-env"]
        assert len(env) == 40
        poses = lat.pose(np.array(e.plan_states))
        lo, hi = poses[:, :2].min(0), poses[:, :2].max(0)
        c = (lo + hi) / 2
        xy = lat.pose(np.array(env))[:, :2]
        assert (np.abs(xy - c) <= cfg.env_area_m / 2 + 1e-9).all()
        assert all(lat.is_valid(s) for s in env)


def test_other_tasks_ranges(world, ref):
    lat = world.lattice
    cfg = EpisodeConfig()
    e = make_episode(lat, ref, "long", 0, cfg)
    assert 32 <= e.start_distance <= 36 and e.steps == 60
    e = make_episode(lat, ref, "mapping-planning", 0, cfg)
    assert 1 <= e.start_distance <= 20
    x0, y0, x1, y1 = e.area
    assert x1 - x0 == pytest.approx(16.0)
    for task in ("mapping", "localization"):
        e = make_episode(lat, ref, task, 0, cfg)
        xy = lat.pose(np.array(e.references["area"]))[:, :2]
        x0, y0, x1, y1 = e.area
        assert ((xy >= [x0, y0]) & (xy <= [x1, y1])).all()
    near = [(a, b) for a, b, n in e.pairs if n]
    far = [(a, b) for a, b, n in e.pairs if not n]
    assert near and far
    for a, b in near:
        assert a[2] == b[2] and np.linalg.norm(lat.pose(a)[:2] - lat.pose(b)[:2]) <= cfg.near_m + 1e-9


def test_episode_determinism_and_prefix(world, ref):
    lat = world.lattice
    a = make_episode(lat, ref, "path-following", 5, EpisodeConfig())
    b = make_episode(lat, ref, "path-following", 5, EpisodeConfig())
    c = make_episode(lat, ref, "path-following", 6, EpisodeConfig())
    assert a == b and a != c


def test_episode_set_cache_roundtrip(world, tmp_path):
    cache = Cache(tmp_path)
    calls = []

    def loader(seed):
        calls.append(seed)
        return world.lattice

    s1 = episode_set("test", "path-following", 6, num_buildings=2, cache=cache,
                     lattice_loader=loader, progress=False)
    s2 = episode_set("test", "path-following", 6, num_buildings=2, cache=cache,
                     lattice_loader=loader, progress=False)
    assert len(calls) == 2  # second call read the cache
    assert s1.episodes == s2.episodes
    assert [e.building_seed for e in s1.episodes][:2] == [building_seed("test", 0),
                                                            building_seed("test", 1)]
    # a prefix of a longer set is the shorter set
    s3 = episode_set("test", "path-following", 9, num_buildings=2, cache=cache,
                     lattice_loader=loader, progress=False)
    assert s3.episodes[:6] == s1.episodes
    # a corrupt file is detected and rebuilt, never trusted
    f = next(p for p in tmp_path.iterdir() if "-6-2-" in p.name)
    f.write_bytes(f.read_bytes()[:-20])
    s4 = episode_set("test", "path-following", 6, num_buildings=2, cache=cache,
                     lattice_loader=loader, progress=False)
    assert s4.episodes == s1.episodes and len(calls) == 6
    with pytest.raises(ValueError):
        EpisodeSet.from_bytes(b"not gzip")


def test_check_env(world, episodes):
    env = _env(world, episodes, resolutions=(64, 224), depth=True)
    check_env(env, skip_render_check=True)
    check_env(PerturbObservation(_env(world, episodes), seed=3).unwrapped, skip_render_check=True)


def test_observation_shapes_and_same_bytes(world, episodes):
    env = _env(world, episodes, resolutions=(64, 224), depth=True)
    o1, i1 = env.reset(seed=0, options={"episode": 2})
    o2, i2 = env.reset(seed=5, options={"episode": 2})
    assert o1["rgb_64"].shape == (64, 64, 3) and o1["rgb_224"].shape == (224, 224, 3)
    assert o1["depth_64"].dtype == np.float32
    for k in o1:
        assert np.array_equal(o1[k], o2[k])
    assert "state" in i1 and "state" not in o1


def test_expert_reaches_goal_without_noise(world, episodes):
    env = _env(world, episodes, p_fail=0.0)
    for i, e in enumerate(episodes):
        _, info = env.reset(options={"episode": i})
        assert info["distance"] == e.start_distance
        for a in e.plan_actions:
            _, _, term, trunc, info = env.step(a)
            assert not term
        assert info["distance"] == 0 and info["state"] == e.goal
        assert not trunc  # 16-18 actions < 20 steps


def test_noise_is_common_across_runs_and_binomial(world, episodes):
    env = _env(world, episodes, p_fail=0.2)
    fails = tries = 0
    for i in range(len(episodes)):
        runs = []
        for _ in range(2):
            env.reset(options={"episode": i})
            seq = []
            for _t in range(20):
                _, _, _, trunc, info = env.step(FORWARD)
                seq.append(info["forward_failed"])
            runs.append(seq)
            assert trunc
        assert runs[0] == runs[1]
        fails += sum(runs[0])
        tries += len(runs[0])
    p = fails / tries
    sd = np.sqrt(0.2 * 0.8 / tries)
    assert abs(p - 0.2) < 4 * sd, p


def test_bad_env_input(world, episodes):
    with pytest.raises(ConfigError, match="p_fail"):
        _env(world, episodes, p_fail=1.5)
    env = _env(world, episodes)
    env.reset(options={"episode": 0})
    with pytest.raises(ValueError, match="action"):
        env.step(7)
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"episode": 999})


def test_perturbation_changes_rgb_only_and_is_seeded(world, episodes):
    base = _env(world, episodes, depth=True)
    o, _ = base.reset(seed=1, options={"episode": 0})
    p1 = PerturbObservation(_env(world, episodes, depth=True), seed=4)
    a, _ = p1.reset(seed=1, options={"episode": 0})
    p2 = PerturbObservation(_env(world, episodes, depth=True), seed=4)
    b, _ = p2.reset(seed=1, options={"episode": 0})
    assert np.array_equal(a["rgb_64"], b["rgb_64"])
    assert not np.array_equal(a["rgb_64"], o["rgb_64"])
    assert np.array_equal(a["depth_64"], o["depth_64"])
    diff = np.abs(a["rgb_64"].astype(int) - o["rgb_64"].astype(int)).mean()
    assert 2 < diff < 80  # a visible but small change
    with pytest.raises(ConfigError, match="rotate_deg"):
        PerturbObservation(base, rotate_deg=90)


def test_per_step_perturbation_draws_a_new_camera_every_step(world, episodes):
    """per_step=False: one draw per episode (the paper's test); per_step=True: a new draw before
    every step's observation, reproducible from the seed. STAY keeps the true view, so the
    frames differ only by the draw."""
    from sim.types import STAY

    views = {}
    for per_step in (False, True):
        env = PerturbObservation(_env(world, episodes), seed=4, per_step=per_step)
        o, _ = env.reset(seed=1, options={"episode": 0})
        views[per_step] = [o["rgb_64"]] + [env.step(STAY)[0]["rgb_64"] for _ in range(3)]
    assert all(np.array_equal(v, views[False][0]) for v in views[False])
    assert np.array_equal(views[True][0], views[False][0])  # the reset draws as before
    assert all(not np.array_equal(a, b) for a, b in zip(views[True], views[True][1:], strict=False))
    env = PerturbObservation(_env(world, episodes), seed=4, per_step=True)
    env.reset(seed=1, options={"episode": 0})
    assert np.array_equal(env.step(STAY)[0]["rgb_64"], views[True][1])


@pytest.mark.parametrize("field,value", [("path_distance", (18, 16)), ("env_images", 0),
                                         ("env_area_m", -1.0), ("path_steps", 2.5)])
def test_bad_episode_config(field, value):
    with pytest.raises(ConfigError, match=field):
        EpisodeConfig(**{field: value})


def test_open_loop_executor_passes_contract_and_follows_plan(world, episodes):
    from sim.executors import OpenLoopExecutor, check_executor
    from sim.world import episode_plan, registered_images

    e = episodes[0]
    env = _env(world, [e], p_fail=0.0)
    images = registered_images(world, e.references["5-from-path"], (64, 224))
    assert images.rgb[64].shape == (5, 64, 64, 3) and images.rgb[224].shape == (5, 224, 224, 3)
    plan = episode_plan(world, e)
    acts = check_executor(OpenLoopExecutor(), env, plan, images, episode=0)
    assert acts[: len(e.plan_actions)] == list(e.plan_actions)
    assert np.allclose(plan.poses[-1][:2], world.lattice.pose(e.goal)[:2])


@pytest.mark.slow
def test_sanity_figures_match_paper_environment(world, ref):
    """Open-loop replay and the expert under p_fail = 0.2 land near PAPER.md's sanity
    figures (open loop about 6.1 / 35%, expert about 1.05 / 93% on a crude office model)."""
    from sim.sanity import sanity_rollouts

    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig())
           for i in range(300)]
    r = sanity_rollouts(eps, lambda seed: world.lattice, p_fail=0.2)
    assert 16 <= r["initial"]["mean_distance"] <= 18
    assert 4.0 <= r["open-loop"]["mean_distance"] <= 8.5
    assert 0.15 <= r["open-loop"]["success_rate"] <= 0.55
    assert r["expert"]["success_rate"] >= 0.85 and r["expert"]["mean_distance"] <= 1.6


def test_state_renders_cached_and_equal_to_live_renders(world, tmp_path):
    from sim.world import state_renders

    a = state_renders(world, 16, cache=tmp_path)
    states = world.lattice.valid_states()
    assert a.shape == (len(states), 16, 16, 3)
    idx = [0, len(states) // 2, len(states) - 1]
    live = world.renderer.render(world.lattice.pose(states[idx]), 16, depth=False).rgb
    assert np.array_equal(a[idx], live)
    b = state_renders(world, 16, cache=tmp_path)  # from the cache
    assert np.array_equal(a, b)


def test_env_reference_states_nested_and_in_area(world, episodes):
    from sim.episodes import env_reference_states

    lat = world.lattice
    e = episodes[3]
    a = env_reference_states(lat, e, 80)
    b = env_reference_states(lat, e, 20)
    assert b == a[:20] and len(a) == 80
    assert env_reference_states(lat, e, 20) == b  # deterministic
    assert len(set(a)) == 80  # no repeats while the area has enough states
    poses = lat.pose(np.array(e.plan_states))
    c = (poses[:, :2].min(0) + poses[:, :2].max(0)) / 2
    assert (np.abs(lat.pose(np.array(a))[:, :2] - c) <= 4.0 + 1e-9).all()
    assert all(lat.is_valid(s) for s in a)
    with pytest.raises(ValueError, match="at least 1"):
        env_reference_states(lat, e, 0)


def test_setting_reference_states_for_every_setting(world, episodes):
    """What ``compare run`` registers: the stored sets, the plan for all-from-path, any
    N-from-env drawn like ``env_reference_states``; another setting is named in the error."""
    from sim.episodes import env_reference_states, setting_reference_states

    lat, e = world.lattice, episodes[3]
    for s in e.references:
        assert setting_reference_states(lat, e, s) == tuple(e.references[s])
    assert setting_reference_states(lat, e, "all-from-path") == tuple(e.plan_states)
    assert setting_reference_states(lat, e, "7-from-env") == env_reference_states(lat, e, 7)
    with pytest.raises(ValueError, match="3-from-the-sky"):
        setting_reference_states(lat, e, "3-from-the-sky")


def test_expose_state_for_oracle_baselines(world, episodes):
    env = _env(world, episodes, expose_state=True)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(options={"episode": 1})
    assert tuple(obs["state"]) == info["state"]
    assert np.allclose(obs["pose"], info["pose"])
    assert "state" not in _env(world, episodes).reset(options={"episode": 1})[0]
