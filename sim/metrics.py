"""Metrics shared by every method (defined once, as habitat-lab's Measures are)."""

from __future__ import annotations

import numpy as np

SUCCESS_ACTIONS = 3
"""Success: final geodesic distance to the goal at most this many actions (the paper's rule)."""


def average_precision(scores, labels) -> float:
    """Average precision of ``scores`` ranking the True ``labels`` first, with tied scores
    grouped (as ``sklearn.metrics.average_precision_score``): ``sum_k (R_k - R_{k-1}) P_k``
    over the distinct score thresholds. NaN when there is no positive."""
    s = np.asarray(scores, np.float64).reshape(-1)
    y = np.asarray(labels, bool).reshape(-1)
    if s.shape != y.shape:
        raise ValueError(f"scores {s.shape} and labels {y.shape} differ in size")
    npos = int(y.sum())
    if npos == 0:
        return float("nan")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    tp = np.cumsum(y)
    last = np.r_[np.flatnonzero(np.diff(s) != 0), len(s) - 1]  # end of each tie group
    tp_t = tp[last].astype(np.float64)
    prec = tp_t / (last + 1)
    rec = tp_t / npos
    drec = np.diff(np.r_[0.0, rec])
    return float((drec * prec).sum())


def success(final_distance) -> np.ndarray:
    """Per-episode success: ``final_distance <= SUCCESS_ACTIONS``."""
    return np.asarray(final_distance) <= SUCCESS_ACTIONS
