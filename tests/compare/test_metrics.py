import numpy as np
import pytest

from compare import metrics
from compare.metrics import (
    BOOTSTRAP_RESAMPLES,
    MetricsError,
    bootstrap_ci,
    bootstrap_info,
    bootstrap_means,
    paired_difference,
    spl,
    summarize,
)


def test_spl_formula():
    # success with the shortest path: 1; success with twice the path: 0.5; failure: 0
    assert spl([1, 1, 0], [10, 10, 10], [10, 20, 5]).tolist() == [1.0, 0.5, 0.0]


def test_summary_percentiles_and_success():
    s = summarize([0, 2, 3, 4, 10], [17] * 5, [17] * 5, [0, 1, 0, 0, 2], [0.1] * 5, groups=[7, 7, 8, 8, 8])
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["p75_distance"] == pytest.approx(4.0)
    assert s["mean_distance"] == pytest.approx(3.8)
    lo, hi = s["success_ci95"]
    assert lo <= 0.6 <= hi


def _fractions(means: np.ndarray) -> dict[float, float]:
    vals, counts = np.unique(means, return_counts=True)
    return {float(v): c / means.size for v, c in zip(vals, counts, strict=True)}


def test_two_stage_bootstrap_against_a_hand_computed_case():
    # building 0: four successes, building 1: four failures. A resample draws two buildings with
    # replacement: (0, 0) -> mean 1, (1, 1) -> 0, one of each -> 0.5 (episodes within a building
    # are all alike): P = 1/4, 1/4, 1/2, so the 95% interval is [0, 1].
    v = [1, 1, 1, 1, 0, 0, 0, 0]
    g = [0, 0, 0, 0, 1, 1, 1, 1]
    f = _fractions(bootstrap_means(v, g))
    assert set(f) == {0.0, 0.5, 1.0}
    assert f[0.0] == pytest.approx(0.25, abs=0.04) and f[0.5] == pytest.approx(0.5, abs=0.04)
    assert bootstrap_ci(v, g) == (0.0, 1.0)
    # unequal sizes: the mean is over all drawn episodes (one success in building 0, three
    # failures in building 1): (0, 0) -> 1, (1, 1) -> 0, one of each -> 1 / 4
    f = _fractions(bootstrap_means([1, 0, 0, 0], [0, 1, 1, 1]))
    assert set(f) == {0.0, 0.25, 1.0}
    assert f[0.25] == pytest.approx(0.5, abs=0.04)
    # one building: the episode bootstrap within it (two episodes: 0, 0.5, 1 with 1/4, 1/2, 1/4)
    f = _fractions(bootstrap_means([1, 0], [5, 5]))
    assert set(f) == {0.0, 0.5, 1.0} and f[0.5] == pytest.approx(0.5, abs=0.04)


def test_the_interval_widens_when_buildings_differ():
    v = np.array([1] * 20 + [0] * 20)
    one = bootstrap_ci(v, [0] * 40)  # the same episodes in one building
    apart = bootstrap_ci(v, [0] * 20 + [1] * 20)  # buildings that differ
    mixed = bootstrap_ci(v, [0, 1] * 20)  # buildings alike (half successes each)
    w = {k: hi - lo for k, (lo, hi) in {"one": one, "apart": apart, "mixed": mixed}.items()}
    assert w["apart"] > 2 * w["one"]
    assert w["mixed"] == pytest.approx(w["one"], rel=0.35)
    for lo, hi in (one, apart, mixed):
        assert lo <= 0.5 <= hi


def test_paired_difference():
    a = np.array([1, 1, 1, 0] * 25)
    b = np.array([0, 1, 1, 0] * 25)
    r = paired_difference(a, b, groups=np.arange(100) % 5)
    assert r["difference"] == pytest.approx(0.25) and r["ci95"][0] > 0 and r["significant"] is True


def test_paired_difference_of_identical_rows_is_exactly_zero():
    a = np.random.default_rng(1).random(60) < 0.4
    r = paired_difference(a, a, groups=np.arange(60) // 6)
    assert r == {"difference": 0.0, "ci95": [0.0, 0.0], "significant": False}


def test_same_seed_same_interval_and_bad_groups(monkeypatch):
    rng = np.random.default_rng(0)
    v, g = rng.random(300) < 0.3, rng.integers(0, 12, 300)
    assert bootstrap_ci(v, g, seed=3) == bootstrap_ci(v, g, seed=3)
    assert bootstrap_means(v, g, seed=3).tobytes() == bootstrap_means(v, g, seed=3).tobytes()
    assert bootstrap_ci(v, g, seed=3) != bootstrap_ci(v, g, seed=4)
    # many resamples at once or a few per chunk: the same kind of interval, within the values
    monkeypatch.setattr(metrics, "_DRAWS_PER_CHUNK", 1000)
    lo, hi = bootstrap_ci(v, g, seed=3)
    assert 0 <= lo < v.mean() < hi <= 1
    assert bootstrap_info(g) == {"unit": "building", "resamples": BOOTSTRAP_RESAMPLES, "buildings": 12}
    assert np.isnan(bootstrap_ci([], [])).all()
    with pytest.raises(MetricsError, match="one building per episode"):
        bootstrap_ci([1, 0], [0])
    with pytest.raises(TypeError):
        paired_difference([1], [0])  # the buildings are required


def test_classical_step_tally_counts_fixes_wrong_fixes_and_replans_with_a_true_way(world):
    from sim.lattice import UNREACHABLE

    lat = world.lattice
    valid = lat.valid_states()
    dist = lat.distances(tuple(int(v) for v in valid[0][:2]))
    reach = next(tuple(int(v) for v in s) for s in valid[1:] if dist[int(lat.index(tuple(s)))] != UNREACHABLE)
    true = np.array([1.0, 2.0, 0.0])
    tally = metrics.ClassicalStepTally()
    tally.add({"fix_pose": true + [0.3, 0.0, 0.0]}, true, lat, dist)  # a fix 0.3 m off: right
    tally.add({"fix_pose": true + [0.4, 0.4, 0.0]}, true, lat, dist)  # 0.57 m off: wrong
    tally.add({"replan_from": reach, "replanned": True}, true, lat, dist)
    tally.add({"replan_from": reach, "replanned": False}, true, lat, dist)
    tally.add({"replan_from": (-5, -5, 0), "replanned": False}, true, lat, dist)  # off the lattice
    tally.add({}, true, lat, dist)
    assert (tally.steps, tally.fixes, tally.wrong, tally.attempts, tally.replans_ok) == (6, 2, 1, 2, 1)
    assert tally.fix_rate == pytest.approx(2 / 6) and tally.wrong_fix_rate == 0.5
    assert tally.replan_success_rate == 0.5
    assert metrics.ClassicalStepTally().wrong_fix_rate is None
