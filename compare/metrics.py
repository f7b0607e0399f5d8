"""Episode metrics, defined once for every method (formulas in the docstrings), and their
intervals: a two-stage bootstrap that resamples buildings, then episodes within them."""

from __future__ import annotations

import numpy as np

from sim.lattice import UNREACHABLE
from sim.metrics import SUCCESS_ACTIONS

from .errors import MetricsError

BOOTSTRAP_RESAMPLES = 2000
"""Resamples of every interval (:func:`bootstrap_ci`)."""
BOOTSTRAP_UNIT = "building"
"""What the first stage of the bootstrap resamples."""
_DRAWS_PER_CHUNK = 4_000_000  # episode draws held at once (about 32 MB of indices)


def spl(success: np.ndarray, shortest: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """Success weighted by path length, per episode: ``S * l / max(p, l)`` with ``l`` the
    geodesic start distance in actions and ``p`` the actions the agent executed that
    were not "stay" (its path length in actions). 0 where ``l = 0`` and the episode failed."""
    s = np.asarray(success, float)
    lo = np.asarray(shortest, float)
    p = np.asarray(taken, float)
    den = np.maximum(np.maximum(p, lo), 1e-12)
    return np.where(lo > 0, s * lo / den, s)


def _checked(values, groups) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(values, float).ravel()
    g = np.asarray(groups).ravel()
    if g.shape != v.shape:
        raise MetricsError(f"groups has {g.size} entries for {v.size} values; give one building per episode")
    return v, g


def bootstrap_means(values, groups, *, n: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> np.ndarray:
    """``(n,)`` means of a two-stage bootstrap: each resample draws the ``B`` buildings
    (distinct ``groups``) with replacement, then within each drawn building as many of its
    episodes as it has, with replacement; the statistic is the mean over all drawn episodes
    (buildings weighted by their episode counts). With one building it is the episode
    bootstrap. ``groups``: the building of each value. Seeded: same inputs and seed, same
    bytes (episodes within a building keep their input order)."""
    v, g = _checked(values, groups)
    if v.size == 0:
        return np.full(int(n), np.nan)
    order = np.argsort(g, kind="stable")
    v, g = v[order], g[order]
    _, start, count = np.unique(g, return_index=True, return_counts=True)
    b = start.size
    rng = np.random.default_rng(seed)
    means = np.empty(int(n))
    per = max(1, _DRAWS_PER_CHUNK // v.size)  # resamples per chunk (each draws about v.size episodes)
    for r0 in range(0, int(n), per):
        k = min(per, int(n) - r0)
        drawn = rng.integers(0, b, size=(k, b))  # stage 1: (k, B) buildings
        c = count[drawn].ravel()  # (k * B,) episodes to draw in each drawn building
        first = np.repeat(start[drawn].ravel(), c)
        idx = first + rng.integers(0, np.repeat(c, c))  # stage 2: episodes within each building
        tot = count[drawn].sum(axis=1)  # (k,) episodes of each resample
        offsets = np.concatenate(([0], np.cumsum(tot)[:-1]))
        means[r0: r0 + k] = np.add.reduceat(v[idx], offsets) / tot
    return means


def bootstrap_counts(groups, *, n: int = BOOTSTRAP_RESAMPLES, seed: int = 0) -> np.ndarray:
    """``(n, E)`` how often each of the ``E`` episodes (``groups``: the building of each) is drawn
    in each resample of :func:`bootstrap_means`'s two-stage bootstrap, with the same draws: for
    any values ``v`` of those episodes ``counts @ v / counts.sum(1)`` are its means. What pairs
    many statistics of the same episodes (every method at every axis value of a sweep) in one
    resample."""
    g = np.asarray(groups).ravel()
    e = g.size
    if e == 0:
        return np.zeros((int(n), 0), np.int32)
    order = np.argsort(g, kind="stable")
    _, start, count = np.unique(g[order], return_index=True, return_counts=True)
    b = start.size
    rng = np.random.default_rng(seed)
    per = max(1, _DRAWS_PER_CHUNK // e)
    sorted_counts = np.zeros((int(n), e), np.int32)
    for r0 in range(0, int(n), per):
        k = min(per, int(n) - r0)
        drawn = rng.integers(0, b, size=(k, b))
        c = count[drawn].ravel()
        first = np.repeat(start[drawn].ravel(), c)
        idx = first + rng.integers(0, np.repeat(c, c))
        rows = np.repeat(np.arange(r0, r0 + k), count[drawn].sum(axis=1))
        np.add.at(sorted_counts, (rows, idx), 1)
    counts = np.empty_like(sorted_counts)
    counts[:, order] = sorted_counts
    return counts


def bootstrap_ci(values, groups, *, n: int = BOOTSTRAP_RESAMPLES, seed: int = 0,
                 q: float = 0.95) -> tuple[float, float]:
    """Percentile interval (level ``q``) of the mean from :func:`bootstrap_means`
    (buildings, then episodes within them); ``(nan, nan)`` without values."""
    means = bootstrap_means(values, groups, n=n, seed=seed)
    if not np.isfinite(means).all():
        return (float("nan"), float("nan"))
    a = (1 - q) / 2
    return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))


def bootstrap_info(groups, *, n: int = BOOTSTRAP_RESAMPLES) -> dict:
    """What every interval of a result file was computed with, as the file records it:
    ``{"unit": "building", "resamples": n, "buildings": B}``."""
    return {"unit": BOOTSTRAP_UNIT, "resamples": int(n), "buildings": int(np.unique(np.asarray(groups)).size)}


def summarize(final_distance, start_distance, taken, collisions, wall_s, *, groups, seed: int = 0) -> dict:
    """Per-method summary: mean and 75th-percentile final distance, success rate (final
    distance <= 3 actions) with its 95% interval (:func:`bootstrap_ci`; ``groups``: the
    building of each episode), SPL, collisions, path length and wall time per episode."""
    d = np.asarray(final_distance, float)
    succ = d <= SUCCESS_ACTIONS
    return {
        "episodes": int(d.size),
        "mean_distance": float(d.mean()),
        "p75_distance": float(np.percentile(d, 75)),
        "success_rate": float(succ.mean()),
        "success_ci95": list(bootstrap_ci(succ, groups, seed=seed)),
        "spl": float(spl(succ, start_distance, taken).mean()),
        "collisions": float(np.mean(collisions)),
        "path_length": float(np.mean(taken)),
        "wall_s_per_episode": float(np.mean(wall_s)),
    }


def significant(ci) -> bool:
    """A paired difference is significant when its interval excludes 0."""
    lo, hi = ci
    return bool(lo > 0 or hi < 0)


def paired_difference(a_success, b_success, *, groups, seed: int = 0) -> dict:
    """Success of A minus B over the same episodes (``groups``: the building of each), with
    the 95% interval of :func:`bootstrap_ci` over the per-episode differences (buildings,
    then episodes, resampled together for A and B) and whether it excludes 0."""
    diff = np.asarray(a_success, float) - np.asarray(b_success, float)
    lo, hi = bootstrap_ci(diff, groups, seed=seed)
    return {"difference": float(diff.mean()), "ci95": [lo, hi], "significant": significant((lo, hi))}


WRONG_FIX_M = 0.5
"""An accepted fix further than this from the true position is a wrong fix (issue 41's
``wrong_fix_rate``)."""


class ClassicalStepTally:
    """Localization and replanning counts over a classical executor's steps (``trace`` records),
    against the true poses the harness reads after each step (the executor never sees them):
    accepted fixes, wrong fixes (:data:`WRONG_FIX_M`), and replans attempted from a state from
    which the true lattice reaches the goal."""

    def __init__(self) -> None:
        self.steps = self.fixes = self.wrong = self.attempts = self.replans_ok = 0

    def add(self, rec: dict, true_pose, lattice, dist_goal) -> None:
        """One step's record ``rec``; ``dist_goal`` the lattice's distances to the episode's goal."""
        true = np.asarray(true_pose, np.float64)
        self.steps += 1
        if rec.get("fix_pose") is not None:
            self.fixes += 1
            self.wrong += int(np.hypot(*(np.asarray(rec["fix_pose"])[:2] - true[:2])) > WRONG_FIX_M)
        if rec.get("replan_from") is not None:
            s0 = tuple(rec["replan_from"])
            if lattice.is_valid(s0) and dist_goal[int(lattice.index(s0))] != UNREACHABLE:
                self.attempts += 1
                self.replans_ok += int(bool(rec.get("replanned")))

    @property
    def fix_rate(self) -> float:
        return self.fixes / max(self.steps, 1)

    @property
    def wrong_fix_rate(self) -> float | None:
        return self.wrong / self.fixes if self.fixes else None

    @property
    def replan_success_rate(self) -> float | None:
        return self.replans_ok / self.attempts if self.attempts else None
