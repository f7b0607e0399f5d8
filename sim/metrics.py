"""Metrics shared by every method (defined once, as habitat-lab's Measures are)."""

from __future__ import annotations

import numpy as np

SUCCESS_ACTIONS = 3
"""Success: final geodesic distance to the goal at most this many actions (the paper's rule)."""


def average_precision(scores, labels) -> float:
    """Average precision of ``scores`` ranking the positive ``labels`` first:
    ``AP = (1 / P) * sum_k precision@k * [label_k]`` over the ranking by decreasing score
    (ties in input order, a stable sort). NaN when there is no positive."""
    s = np.asarray(scores, np.float64).ravel()
    y = np.asarray(labels).astype(bool).ravel()
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ")
    npos = int(y.sum())
    if npos == 0:
        return float("nan")
    order = np.argsort(-s, kind="stable")
    hits = y[order]
    prec = np.cumsum(hits) / np.arange(1, len(hits) + 1)
    return float(prec[hits].sum() / npos)


def success(final_distance) -> np.ndarray:
    """Per-episode success: ``final_distance <= SUCCESS_ACTIONS``."""
    return np.asarray(final_distance) <= SUCCESS_ACTIONS
