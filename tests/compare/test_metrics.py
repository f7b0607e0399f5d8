import numpy as np
import pytest

from compare.metrics import bootstrap_ci, paired_difference, spl, summarize


def test_spl_formula():
    # success with the shortest path: 1; success with twice the path: 0.5; failure: 0
    assert spl([1, 1, 0], [10, 10, 10], [10, 20, 5]).tolist() == [1.0, 0.5, 0.0]


def test_summary_percentiles_and_success():
    s = summarize([0, 2, 3, 4, 10], [17] * 5, [17] * 5, [0, 1, 0, 0, 2], [0.1] * 5)
    assert s["success_rate"] == pytest.approx(0.6)
    assert s["p75_distance"] == pytest.approx(4.0)
    assert s["mean_distance"] == pytest.approx(3.8)
    lo, hi = s["success_ci95"]
    assert lo <= 0.6 <= hi


def test_bootstrap_interval_shrinks_with_n_and_is_seeded():
    rng = np.random.default_rng(0)
    small = rng.random(20) < 0.5
    big = rng.random(2000) < 0.5
    w_small = np.diff(bootstrap_ci(small))[0]
    w_big = np.diff(bootstrap_ci(big))[0]
    assert w_big < w_small / 4
    assert bootstrap_ci(small, seed=3) == bootstrap_ci(small, seed=3)


def test_paired_difference():
    a = np.array([1, 1, 1, 0] * 25)
    b = np.array([0, 1, 1, 0] * 25)
    r = paired_difference(a, b)
    assert r["difference"] == pytest.approx(0.25) and r["ci95"][0] > 0
