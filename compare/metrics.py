"""Episode metrics, defined once for every method (formulas in the docstrings)."""

from __future__ import annotations

import numpy as np

from sim.metrics import SUCCESS_ACTIONS


def spl(success: np.ndarray, shortest: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """Success weighted by path length, per episode: ``S * l / max(p, l)`` with ``l`` the
    geodesic start distance in actions and ``p`` the actions the agent executed that
    were not "stay" (its path length in actions). 0 where ``l = 0`` and the episode failed."""
    s = np.asarray(success, float)
    lo = np.asarray(shortest, float)
    p = np.asarray(taken, float)
    den = np.maximum(np.maximum(p, lo), 1e-12)
    return np.where(lo > 0, s * lo / den, s)


def bootstrap_ci(values: np.ndarray, *, n: int = 2000, seed: int = 0, q: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (``n`` resamples, seeded)."""
    v = np.asarray(values, float)
    if v.size == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n, v.size))].mean(axis=1)
    a = (1 - q) / 2
    return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))


def summarize(final_distance, start_distance, taken, collisions, wall_s, *, seed: int = 0) -> dict:
    """Per-method summary: mean and 75th-percentile final distance, success rate (final
    distance <= 3 actions) with its 95% bootstrap interval, SPL, collisions, path length
    and wall time per episode."""
    d = np.asarray(final_distance, float)
    succ = d <= SUCCESS_ACTIONS
    return {
        "episodes": int(d.size),
        "mean_distance": float(d.mean()),
        "p75_distance": float(np.percentile(d, 75)),
        "success_rate": float(succ.mean()),
        "success_ci95": list(bootstrap_ci(succ, seed=seed)),
        "spl": float(spl(succ, start_distance, taken).mean()),
        "collisions": float(np.mean(collisions)),
        "path_length": float(np.mean(taken)),
        "wall_s_per_episode": float(np.mean(wall_s)),
    }


def paired_difference(a_success, b_success, *, seed: int = 0) -> dict:
    """Success of A minus B over the same episodes, with a paired bootstrap 95% interval."""
    diff = np.asarray(a_success, float) - np.asarray(b_success, float)
    lo, hi = bootstrap_ci(diff, seed=seed)
    return {"difference": float(diff.mean()), "ci95": [lo, hi]}
