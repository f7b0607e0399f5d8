"""Start-view calibration: identity on the clean view, a camera change undone on real renders,
the executor wrapper's plumbing, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from sim.calibration import STATUSES, CalibratedExecutor, StartViewCalibration, start_view
from sim.env import PERTURBATION_AMOUNTS, apply_perturbation, draw_perturbation
from sim.types import Plan
from sim.world import episode_plan, registered_images


@pytest.fixture(scope="module")
def path_views(world):
    """The rendered 64 px views along one episode's plan (the robot's path without noise)."""
    from sim.episodes import episode_set

    s = world.building.seed
    e = episode_set(f"seeds:{s}-{s}", "path-following", 1, progress=False).episodes[0]
    assert e.building_seed == world.building.seed
    plan = episode_plan(world, e)
    return plan, registered_images(world, plan.states, (64,))


def _err(a: np.ndarray, b: np.ndarray, m: int = 8) -> float:
    """Mean absolute difference inside a margin (warped borders are reflections)."""
    return float(np.abs(a[m:-m, m:-m].astype(float) - b[m:-m, m:-m].astype(float)).mean())


def test_the_clean_view_is_left_byte_for_byte(path_views):
    _, images = path_views
    ref = images.rgb[64][0]
    cal = StartViewCalibration(ref, ref.copy())
    assert cal.status == "identity"
    for im in images.rgb[64]:
        assert cal.apply(im) is im


def test_a_camera_change_is_undone_on_every_later_view(path_views):
    """One perturbation of the family for the whole path: fitted on the start view, the
    later views come back close to their clean renders (the error falls several-fold)."""
    _, images = path_views
    views = images.rgb[64]
    assert len(views) >= 4
    rng = np.random.default_rng(3)
    for _ in range(3):
        q = draw_perturbation(rng, **PERTURBATION_AMOUNTS)
        seen = np.stack([apply_perturbation(v, q) for v in views])
        cal = StartViewCalibration(views[0], seen[0])
        assert cal.status == "ecc"
        before = np.mean([_err(s, v) for s, v in zip(seen[1:], views[1:], strict=True)])
        after = np.mean([_err(cal.apply(s), v) for s, v in zip(seen[1:], views[1:], strict=True)])
        assert after < before / 3, (before, after)
        assert np.allclose(cal.gain, 1.0 / q["gain"], atol=0.08), (cal.gain, q["gain"])


def test_a_flat_view_falls_back_to_colour_only():
    ref = np.full((32, 32, 3), 100, np.uint8)
    seen = np.full((32, 32, 3), 120, np.uint8)
    cal = StartViewCalibration(ref, seen)
    assert cal.status in ("colour-only", "ecc") and cal.status in STATUSES
    assert np.abs(cal.apply(seen).astype(int) - ref).max() <= 1


def test_bad_input_names_the_value():
    ref = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="reference must be"):
        StartViewCalibration(ref[..., 0], ref[..., 0])
    with pytest.raises(ValueError, match="observed must be"):
        StartViewCalibration(ref, np.zeros((8, 9, 3), np.uint8))
    with pytest.raises(ValueError, match="margin"):
        StartViewCalibration(ref, ref, margin=0.5)


class _Recorder:
    """An inner executor that keeps what it was shown."""

    def __init__(self) -> None:
        self.seen: list[dict] = []
        self.trace = [{"eta": 1.0}]

    def reset(self, plan, images, *, seed=None) -> None:
        self.seen = []

    def act(self, observation) -> int:
        self.seen.append(observation)
        return 0


def test_the_wrapper_fits_on_the_first_observation_and_passes_the_rest(path_views):
    plan, images = path_views
    assert start_view(plan, images) == 0
    views = images.rgb[64]
    q = draw_perturbation(np.random.default_rng(0), **PERTURBATION_AMOUNTS)
    inner = _Recorder()
    ex = CalibratedExecutor(inner)
    ex.reset(plan, images, seed=0)
    for v in views[:3]:
        ex.act({"rgb_64": apply_perturbation(v, q), "other": np.zeros(2)})
    assert ex.trace is inner.trace and ex.calibrations["rgb_64"].status == "ecc"
    assert ex.diagnostics["calibration"]["rgb_64"]["status"] == "ecc"
    assert _err(inner.seen[2]["rgb_64"], views[2]) < _err(apply_perturbation(views[2], q), views[2]) / 3
    assert inner.seen[2]["other"].shape == (2,)
    ex.reset(plan, images, seed=0)  # a new episode fits again: clean now
    first = views[0]
    ex.act({"rgb_64": first})
    assert ex.calibrations["rgb_64"].status == "identity" and inner.seen[0]["rgb_64"] is first


def test_without_a_start_view_the_observations_pass_unchanged(path_views):
    plan, images = path_views
    later = Plan(plan.actions[1:], plan.states[1:], plan.poses[1:])  # starts at the second view...
    from sim.types import RegisteredImages

    only_first = RegisteredImages(images.poses[:1], images.states[:1], {64: images.rgb[64][:1]},
                                  images.camera)  # ...which is not registered
    assert start_view(later, only_first) is None and start_view(Plan.failure("x"), images) is None
    inner = _Recorder()
    ex = CalibratedExecutor(inner)
    ex.reset(later, only_first)
    obs = {"rgb_64": images.rgb[64][1]}
    ex.act(obs)
    assert inner.seen[0] is obs and ex.diagnostics["calibration"] == {"status": "no-start-view"}
