"""Realistic sensing and drift actuation (:mod:`sim.sensing`): no leak left, common random numbers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from sim.camera import world_from_cam
from sim.config import ConfigError
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.lattice import Lattice
from sim.sensing import (
    DRIFT,
    FRAME_STREAM,
    REALISTIC,
    REGISTERED_STREAM,
    ActuationConfig,
    SensingConfig,
    apply_photometric,
    camera_world_from_cam,
    drift_draws,
    frame_noise,
)
from sim.splits import BuildingRef
from sim.testing import box_building
from sim.types import FORWARD, LEFT
from sim.world import registered_images
from tests.seeds import WORLD_SEED


@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(4)]


def _env(world, episodes, **kw):
    return NavEnv(episodes, world_loader=lambda seed: world, **kw)


def _frames(env, actions, episode=0):
    obs, _ = env.reset(options={"episode": episode})
    out = [obs]
    for a in actions:
        obs, *_ = env.step(a)
        out.append(obs)
    return out


def test_bad_values_name_the_field():
    with pytest.raises(ConfigError, match="SensingConfig.mode"):
        SensingConfig(mode="noisy")
    with pytest.raises(ConfigError, match="SensingConfig.yaw_sigma_deg"):
        SensingConfig(yaw_sigma_deg=-1.0)
    with pytest.raises(ConfigError, match="ActuationConfig.mode"):
        ActuationConfig(mode="skid")


def test_ideal_draws_nothing_and_an_unjittered_camera_renders_the_same_bytes(world):
    assert frame_noise(SensingConfig(), 7, FRAME_STREAM, 3, 0) is None
    pose = world.lattice.pose(np.asarray(world.lattice.valid_states()[40]))
    cam = world.config.camera
    np.testing.assert_allclose(camera_world_from_cam(pose, cam, None), world_from_cam(pose, cam), atol=1e-12)
    a = world.renderer.render(pose, 64).rgb
    b = world.renderer.render(pose, 64, world_from_cam=camera_world_from_cam(pose, cam, None)[None]).rgb
    assert np.array_equal(a, b)


def test_a_yaw_jitter_renders_as_the_turned_pose(world):
    """The 6-DoF camera path agrees with the planar one where both can express the pose."""
    cfg = SensingConfig(mode="realistic", xy_sigma_m=0.0, height_sigma_m=0.0, pitch_sigma_deg=0.0,
                        roll_sigma_deg=0.0)
    noise = frame_noise(cfg, 11, FRAME_STREAM, 2, 0)
    assert noise.jitter[3] != 0.0 and not np.any(noise.jitter[[0, 1, 2, 4, 5]])
    pose = world.lattice.pose(np.asarray(world.lattice.valid_states()[80]))
    turned = pose + np.array([0.0, 0.0, noise.jitter[3]])
    a = world.renderer.render(turned, 64, depth=True)
    b = world.renderer.render(pose, 64, depth=True,
                              world_from_cam=camera_world_from_cam(pose, world.config.camera, noise)[None])
    assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max() <= 1
    np.testing.assert_allclose(a.depth, b.depth, rtol=1e-5)


def test_draws_are_common_random_numbers_with_the_configured_spread():
    a = frame_noise(REALISTIC, 5, FRAME_STREAM, 9, 0)
    b = frame_noise(REALISTIC, 5, FRAME_STREAM, 9, 0)
    assert np.array_equal(a.jitter, b.jitter) and np.array_equal(a.gain, b.gain)
    assert not np.array_equal(a.jitter, frame_noise(REALISTIC, 5, FRAME_STREAM, 10, 0).jitter)
    assert not np.array_equal(a.jitter, frame_noise(REALISTIC, 5, REGISTERED_STREAM, 9, 0).jitter)
    j = np.stack([frame_noise(REALISTIC, s, FRAME_STREAM, 0, 0).jitter for s in range(3000)])
    want = [0.02, 0.02, 0.01, np.radians(1.5), np.radians(1.0), np.radians(1.0)]
    np.testing.assert_allclose(j.std(axis=0), want, rtol=0.08)
    assert np.all(np.abs(j.mean(axis=0)) < 4 * np.array(want) / np.sqrt(3000))
    assert np.array_equal(drift_draws(4, 10)[:5], drift_draws(4, 5))


def test_sensor_noise_has_the_read_and_shot_variance():
    cfg = SensingConfig(mode="realistic", gain_log_sigma=0.0, white_balance_sigma=0.0)
    noise = frame_noise(cfg, 1, FRAME_STREAM, 0, 0)
    for level in (30, 128, 220):
        img = np.full((128, 128, 3), level, np.uint8)
        out = apply_photometric(img, cfg, noise).astype(np.float64) / 255.0
        i = level / 255.0
        want = np.sqrt(cfg.read_noise**2 + cfg.shot_noise**2 * i)
        assert out.std() == pytest.approx(want, rel=0.1)
        assert out.mean() == pytest.approx(i, abs=0.002)
    bright = dataclasses.replace(cfg, gain_log_sigma=0.5)
    z = frame_noise(bright, 3, FRAME_STREAM, 0, 0)
    out = apply_photometric(np.full((64, 64, 3), 100, np.uint8), bright, z)
    np.testing.assert_allclose(out.reshape(-1, 3).mean(axis=0), np.minimum(100 * z.gain, 255), rtol=0.03)


def test_realistic_frames_are_never_byte_identical(world, episodes):
    """A failed forward (p_fail 1) leaves the robot in place, and its frame still differs."""
    env = _env(world, episodes, resolutions=(64, 224), p_fail=1.0, sensing=REALISTIC)
    frames = _frames(env, [FORWARD] * 8 + [LEFT, LEFT, LEFT, LEFT])
    assert len({env.state}) == 1
    for key in ("rgb_64", "rgb_224"):
        blobs = [f[key].tobytes() for f in frames]
        assert len(set(blobs)) == len(blobs), key
    ideal = _frames(_env(world, episodes, resolutions=(64,), p_fail=1.0), [FORWARD] * 3)
    assert ideal[0]["rgb_64"].tobytes() == ideal[3]["rgb_64"].tobytes()  # the leak realistic closes


def test_an_observation_never_equals_its_registered_image(world, episodes):
    e = episodes[1]
    env = _env(world, episodes, resolutions=(64,), p_fail=0.0, sensing=REALISTIC)
    frames = _frames(env, e.plan_actions, episode=1)
    images = registered_images(world, e.plan_states, (64,), sensing=REALISTIC, noise_seed=e.noise_seed)
    ideal = registered_images(world, e.plan_states, (64,))
    reg = {im.tobytes() for im in images.rgb[64]}
    assert len(reg) == len(e.plan_states)
    assert not any(f["rgb_64"].tobytes() in reg for f in frames)
    assert np.array_equal(_frames(env, e.plan_actions, episode=1)[5]["rgb_64"], frames[5]["rgb_64"])
    assert ideal.world_from_cam is None and images.world_from_cam.shape == (len(e.plan_states), 4, 4)


def test_registered_images_are_registered_where_they_were_rendered(world, episodes):
    e = episodes[0]
    states = e.references["40-from-env"][:6]
    images = registered_images(world, states, (64,), sensing=REALISTIC, noise_seed=e.noise_seed, depth=True)
    truth = world.lattice.pose(np.asarray(states))
    for i in range(len(states)):
        z = frame_noise(REALISTIC, e.noise_seed, REGISTERED_STREAM, 0, i)
        np.testing.assert_allclose(images.poses[i], truth[i] + z.jitter[[0, 1, 3]])
        np.testing.assert_allclose(images.world_from_cam[i, :3, 3],
                                   [truth[i, 0] + z.jitter[0], truth[i, 1] + z.jitter[1],
                                    world.config.camera.height_m + z.jitter[2]])
        again = world.renderer.render(truth[i], 64, world_from_cam=images.world_from_cam[i][None])
        np.testing.assert_array_equal(again.depth[0], images.depth[64][i])


def test_zero_drift_follows_the_lattice(world, episodes):
    still = ActuationConfig(mode="drift", forward_sigma=0.0, lateral_sigma_m=0.0, heading_sigma_deg=0.0,
                            turn_sigma_deg=0.0)
    e = episodes[2]
    env = _env(world, episodes, p_fail=0.3, actuation=still)
    ref = _env(world, episodes, p_fail=0.3)
    env.reset(options={"episode": 2})
    ref.reset(options={"episode": 2})
    for a in e.plan_actions:
        _, _, _, _, info = env.step(a)
        _, _, _, _, rinfo = ref.step(a)
        assert info["state"] == rinfo["state"] and info["distance"] == rinfo["distance"]
        np.testing.assert_allclose(info["pose"][:2], rinfo["pose"][:2], atol=1e-9)


def test_drift_moves_a_noisy_step_and_stops_at_walls():
    lat = Lattice.from_building(box_building(4.0, 2.0, walls=((2.6, 0.0, 2.7, 2.0),)))
    ok = lat.valid_states()
    start = min((tuple(s) for s in ok if s[2] == 0), key=lambda s: (s[0], s[1]))
    xy0 = lat.pose(np.asarray(start))[:2]
    end, blocked = lat.sweep(xy0, xy0 + [0.4, 0.0])
    assert not blocked and np.allclose(end, xy0 + [0.4, 0.0])
    end, blocked = lat.sweep(xy0, xy0 + [3.0, 0.0])  # through the wall at x = 2.6
    stop = 2.6 - lat.config.robot_radius_m
    assert blocked and stop - lat.config.cell_m < end[0] < stop
    c, r = int(end[0] // lat.config.cell_m), int(end[1] // lat.config.cell_m)
    assert lat.traversable[r, c]
    assert lat.nearest_valid_state((*end, 0.1)) in {tuple(s) for s in ok}


def test_drift_pose_statistics_and_the_snapped_state(world, episodes):
    env = _env(world, episodes, p_fail=0.0, actuation=DRIFT)
    steps = []
    for ep in range(len(episodes)):
        obs, info = env.reset(options={"episode": ep})
        before = info["pose"]
        obs, _, _, _, info = env.step(FORWARD)
        if not info["collision"]:
            d = info["pose"][:2] - before[:2]
            c, s = np.cos(before[2]), np.sin(before[2])
            steps.append((d[0] * c + d[1] * s, -d[0] * s + d[1] * c))
        assert world.lattice.is_valid(info["state"])
        assert info["state"] == world.lattice.nearest_valid_state(info["pose"])
    along, across = np.array(steps).T
    assert np.all(np.abs(along - 0.4) < 0.4 * 0.05 * 4) and np.all(np.abs(across) < 0.02 * 4)
    assert np.any(np.abs(along - 0.4) > 1e-6)


def test_check_env_passes_with_realistic_sensing_and_drift(world, episodes):
    check_env(_env(world, episodes, resolutions=(64,), sensing=REALISTIC, actuation=DRIFT),
              skip_render_check=True)


def test_an_env_without_resolutions_renders_nothing_and_moves_the_same(world, episodes, monkeypatch):
    """``resolutions=()`` (an agent that reads no images): the same states, poses and infos as
    with images, under realistic sensing and drift, and the renderer is never called."""
    actions = ([FORWARD, FORWARD, LEFT, FORWARD, FORWARD, LEFT, FORWARD] * 4)[: episodes[2].steps]
    kw = dict(p_fail=0.9, sensing=REALISTIC, actuation=DRIFT, expose_state=True)
    seen = _env(world, episodes, resolutions=(64,), **kw)
    infos_seen = [seen.reset(options={"episode": 2})[1]] + [seen.step(a)[4] for a in actions]

    def no_render(*a, **k):
        raise AssertionError("rendered a frame no one reads")

    monkeypatch.setattr(world.renderer, "render", no_render)
    blind = _env(world, episodes, resolutions=(), **kw)
    obs, info = blind.reset(options={"episode": 2})
    assert set(obs) == {"state", "pose"} and blind.observation_space.contains(obs)
    infos = [info] + [blind.step(a)[4] for a in actions]
    for a, b in zip(infos_seen, infos, strict=True):
        assert a["state"] == b["state"] and a["collision"] == b["collision"]
        assert a["forward_failed"] == b["forward_failed"] and np.array_equal(a["pose"], b["pose"])
    assert any(i["forward_failed"] for i in infos) and len({i["state"] for i in infos}) > 2
