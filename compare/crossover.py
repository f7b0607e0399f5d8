"""Where one method overtakes another along a swept axis, with a bootstrap interval (issue 43).

A sweep runs every method on the same episodes at every axis value. For a pair ``(a, b)`` the
difference curve is ``d(x) = mean_b(x) - mean_a(x)`` over the values both were measured at. The
*leader* is the method ahead at the first value where they differ; the *crossover* is the first
axis value at which the other one draws level or goes ahead: the zero of ``d``'s linear
interpolation between the two grid values where the leader's advantage ends (in ``log x`` on
the image-count axis, whose grid is geometric; in ``x`` on the others). Where it never ends
the pair reads "not reached in [x1, xn]".

The interval: every (method, value) mean is recomputed in each resample of the suite's
two-stage bootstrap (buildings, then episodes within them: :func:`compare.metrics.
bootstrap_counts`, the same draws for every method and value, so the pair stays paired), and
each resample's crossover is taken in the same direction. A resample in which the leader never
loses its advantage lies beyond the axis; one in which it has none at the first value lies at
that value. The percentile interval of those is reported with ``lower_censored`` /
``upper_censored`` where an end is the axis's first value / beyond its last, and
``reached_fraction`` is the share of resamples that cross within the axis.

:func:`pair_crossover` works on an outcome matrix; :func:`crossovers` on a path-following
sweep's document and its runs' episodes (``compare sweep path-following``: one ``compare run``
per axis value; :func:`compare.sweep.sweep_crossovers` reads a sweep's directory).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.config import check_choice, check_range
from sim.metrics import SUCCESS_ACTIONS

from .errors import SweepError
from .metrics import BOOTSTRAP_RESAMPLES, bootstrap_counts, significant, spl

METRICS: dict[str, bool] = {"success": True, "spl": True, "final_distance": False}
"""The per-episode metrics a crossover can be taken on, and whether higher is better."""
AXIS_LABEL: dict[str, str] = {"images": "images", "p_fail": "p_fail", "texture_richness": "texture richness"}


@dataclass(frozen=True)
class CrossoverConfig:
    """How crossovers and their intervals are computed (recorded beside them)."""

    metric: str = "success"
    """Per-episode metric: success (final distance <= 3 actions), spl or final_distance (lower
    is better: the leader is the lower curve); one of :data:`METRICS`."""
    resamples: int = BOOTSTRAP_RESAMPLES
    """Bootstrap resamples, in [100, 100000]."""
    level: float = 0.95
    """Interval level, in [0.5, 0.999]."""
    scale: str = "auto"
    """Where the crossover is interpolated between grid values: log (of the axis value), linear,
    or auto (log on the images axis, linear on the others)."""
    seed: int = 0
    """Seed of the bootstrap draws, in [0, 2**31 - 1]."""

    def __post_init__(self) -> None:
        o = "CrossoverConfig"
        check_choice(o, "metric", self.metric, tuple(METRICS))
        check_range(o, "resamples", self.resamples, 100, 100_000, integer=True)
        check_range(o, "level", self.level, 0.5, 0.999)
        check_choice(o, "scale", self.scale, ("auto", "log", "linear"))
        check_range(o, "seed", self.seed, 0, 2**31 - 1, integer=True)


def _first_crossing(d: np.ndarray, xt: np.ndarray, lead: float) -> np.ndarray:
    """Per row of ``d`` (resamples x values, the difference b - a), the transformed axis value at
    which the leader (``lead``: +1 when b leads, -1 when a leads) loses its advantage: ``xt[0]``
    where it has none at the first value, the interpolated zero between the last value where it
    leads and the first where it does not, ``inf`` where it always leads."""
    ahead = lead * d > 0
    out = np.full(d.shape[0], np.inf)
    lost = ~ahead
    any_lost = lost.any(axis=1)
    j = np.argmax(lost, axis=1)
    at_start = any_lost & (j == 0)
    out[at_start] = xt[0]
    mid = any_lost & (j > 0)
    r = np.nonzero(mid)[0]
    if r.size:
        jj = j[r]
        d0, d1 = d[r, jj - 1], d[r, jj]
        t = d0 / (d0 - d1)  # in (0, 1]: d0 has the leader's sign, d1 is 0 or the other's
        out[r] = xt[jj - 1] + t * (xt[jj] - xt[jj - 1])
    return out


def _untransform(v: float, log: bool) -> float:
    """The axis value of a transformed one, to 6 significant digits (exp(log 20) is not 20)."""
    return float(f"{(math.exp(v) if log and math.isfinite(v) else v):.6g}")


def pair_crossover(values, a_cols: np.ndarray, b_cols: np.ndarray, groups, *, a: str = "a", b: str = "b",
                   axis: str = "images", config: CrossoverConfig | None = None,
                   counts: np.ndarray | None = None) -> dict[str, Any]:
    """The crossover of methods ``a`` and ``b`` from their per-episode outcomes ``a_cols`` and
    ``b_cols`` (episodes x axis values, the same episodes in the same rows; higher is better),
    ``groups`` the building of each episode. ``counts``: the bootstrap's draw counts
    (:func:`compare.metrics.bootstrap_counts`) when several pairs share them. See the module
    docstring for what is returned."""
    cfg = config or CrossoverConfig()
    x = np.asarray(values, float)
    A, B = np.asarray(a_cols, float), np.asarray(b_cols, float)
    if A.shape != B.shape or A.ndim != 2 or A.shape[1] != x.size:
        raise SweepError(f"outcomes of {a} and {b}: shapes {A.shape} and {B.shape} for {x.size} axis values")
    log = cfg.scale == "log" or (cfg.scale == "auto" and axis == "images")
    if log and (x <= 0).any():
        raise SweepError(f"a log-scale crossover needs positive axis values, got {list(values)}")
    xt = np.log(x) if log else x
    if counts is None:
        counts = bootstrap_counts(groups, n=cfg.resamples, seed=cfg.seed)
    diff = B - A  # (E, n)
    point = diff.mean(axis=0)
    boot = counts @ diff / counts.sum(axis=1, keepdims=True)  # (R, n)
    q = (1 - cfg.level) / 2
    dci = np.quantile(boot, [q, 1 - q], axis=0, method="inverted_cdf").T
    rec: dict[str, Any] = {
        "a": a, "b": b, "axis": axis, "metric": cfg.metric, "values": [float(v) for v in x],
        "difference": [float(v) for v in point],
        "difference_ci95": [[float(lo), float(hi)] for lo, hi in dci],
        "significant": [significant(ci) for ci in dci], "scale": "log" if log else "linear",
        "range": [float(x[0]), float(x[-1])], "resamples": int(counts.shape[0]), "level": cfg.level,
    }
    nz = np.nonzero(point != 0)[0]
    if nz.size == 0:
        rec.update(leader=None, trailing=None, lead_changes=0, crossover=None, reached=False, ci95=None,
                   reached_fraction=None, lower_censored=False, upper_censored=False)
        return rec
    lead = float(np.sign(point[nz[0]]))
    signs = np.sign(point[nz])
    changes = int((signs[1:] != signs[:-1]).sum())  # how often the lead passes between the two
    leader, trailing = (b, a) if lead > 0 else (a, b)
    at = _first_crossing(point[None, :], xt, lead)[0]
    # the point estimate's leader leads at the first differing value; before it the two are level
    reached = bool(np.isfinite(at))
    cross = _first_crossing(boot, xt, lead)
    lo, hi = np.quantile(cross, [q, 1 - q], method="inverted_cdf")
    rec.update(leader=leader, trailing=trailing, lead_changes=changes,
               crossover=_untransform(at, log) if reached else None,
               reached=reached,
               ci95=[_untransform(lo, log), _untransform(hi, log) if np.isfinite(hi) else None],
               reached_fraction=float(np.isfinite(cross).mean()),
               lower_censored=bool(lo <= xt[0]), upper_censored=bool(not np.isfinite(hi)))
    return rec


def _fmt(v: float, axis: str) -> str:
    if axis == "images":
        return f"{v:.0f}" if float(v).is_integer() or v >= 10 else f"{v:.1f}"
    return f"{v:.3g}"


def sentence(rec: dict) -> str:
    """One sentence stating a pair's crossover and its interval (or that there is none)."""
    ax, unit = rec["axis"], AXIS_LABEL.get(rec["axis"], rec["axis"])
    x0, xn = (_fmt(v, ax) for v in rec["range"])
    metric = rec["metric"].replace("_", " ")
    pct = round(100 * rec["level"])
    if rec["leader"] is None:
        return f"`{rec['a']}` and `{rec['b']}` are level in {metric} at every {unit} value in [{x0}, {xn}]."
    lead, trail = rec["leader"], rec["trailing"]
    sig = [_fmt(v, ax) for v, s in zip(rec["values"], rec["significant"], strict=True) if s]
    sig_txt = f"; the difference is significant at {', '.join(sig)}" if sig else \
        "; the difference is significant nowhere"
    lo, hi = rec["ci95"]
    lo_txt = f"at most {x0}" if rec["lower_censored"] else _fmt(lo, ax)
    hi_txt = f"beyond {xn}" if rec["upper_censored"] else _fmt(hi, ax)
    if not rec["reached"]:
        return (f"`{lead}` leads `{trail}` in {metric} over {unit} {x0}-{xn} and is not overtaken there "
                f"(overtaken in {100 * rec['reached_fraction']:.0f}% of the bootstrap resamples){sig_txt}.")
    back = (f"; the lead passes between them {rec['lead_changes']} times in [{x0}, {xn}]"
            if rec.get("lead_changes", 0) > 1 else "")
    return (f"`{trail}` draws level with or overtakes `{lead}` in {metric} at {_fmt(rec['crossover'], ax)} "
            f"{unit} ({pct}% interval {lo_txt} to {hi_txt}; reached within [{x0}, {xn}] in "
            f"{100 * rec['reached_fraction']:.0f}% of the resamples){back}{sig_txt}.")


def _episode_metric(df, metric: str) -> np.ndarray:
    fd = df["final_distance"].to_numpy(float)
    ok = (fd <= SUCCESS_ACTIONS).astype(float)
    if metric == "success":
        return ok
    if metric == "spl":
        return spl(ok, df["start_distance"].to_numpy(float), df["actions_taken"].to_numpy(float))
    return -fd  # final distance: lower is better, negated so that higher is better


def outcomes(doc: dict, run_files, metric: str = "success"):
    """``(episode_ids, groups, {method: (episodes x values) outcomes})`` of a path-following
    sweep document ``doc`` (its ``values`` and ``methods``) from ``run_files``, each value's
    ``episodes.parquet``. A method missing at a value, or an episode missing for a method, is
    left out (the caller records it as not compared)."""
    import pandas as pd

    if doc.get("sweep") not in ("path-following", "full-system"):  # the sweeps made of runs
        raise SweepError(f"a {doc.get('sweep')!r} sweep: crossovers with intervals read path-following and "
                         f"full-system sweeps (their per-episode runs)")
    run_files = [Path(f) for f in run_files]
    if len(run_files) != len(doc["values"]):
        raise SweepError(f"{len(run_files)} run files for {len(doc['values'])} axis values")
    frames = []
    for vi, (v, f) in enumerate(zip(doc["values"], run_files, strict=True)):
        if not f.is_file():
            raise SweepError(f"no episodes for {doc['axis']} = {v} ({f} is missing)")
        fr = pd.read_parquet(f, columns=["method", "episode_id", "building_seed", "final_distance",
                                         "start_distance", "actions_taken"])
        fr["vi"] = vi
        frames.append(fr)
    df = pd.concat(frames, ignore_index=True)
    df["value"] = _episode_metric(df, metric)
    ids = sorted(set(df["episode_id"]))
    groups = df.drop_duplicates("episode_id").set_index("episode_id").loc[ids, "building_seed"].to_numpy()
    n = len(doc["values"])
    out = {}
    for m in doc["methods"]:
        w = df[df["method"] == m].pivot_table(index="episode_id", columns="vi", values="value",
                                              aggfunc="first")
        w = w.reindex(index=ids, columns=range(n))
        if w.notna().all().all():
            out[m] = w.to_numpy(float)
    return ids, groups, out


def crossovers(doc: dict, run_files, pairs=None, config: CrossoverConfig | None = None) -> dict:
    """The crossover of every pair of a path-following sweep's methods (or of ``pairs``), with
    intervals, from each axis value's ``episodes.parquet`` (``run_files``): ``{"config",
    "buildings", "episodes", "pairs": [...], "not_compared": {method: why}}``. One bootstrap's
    draws serve every pair; each pair carries its :func:`sentence`."""
    from sim.config import to_dict

    cfg = config or CrossoverConfig()
    _, groups, cols = outcomes(doc, run_files, cfg.metric)
    methods = [m for m in doc["methods"] if m in cols]
    missing = {m: "not run at every axis value on every episode" for m in doc["methods"] if m not in cols}
    pairs = list(itertools.combinations(methods, 2)) if pairs is None else [tuple(p) for p in pairs]
    for p in pairs:
        for m in p:
            if m not in cols:
                raise SweepError(f"no complete outcomes of {m!r} in the sweep; methods with them: "
                                 f"{', '.join(methods)}")
    counts = bootstrap_counts(groups, n=cfg.resamples, seed=cfg.seed)
    out = [pair_crossover(doc["values"], cols[a], cols[b], groups, a=a, b=b, axis=doc["axis"], config=cfg,
                          counts=counts) for a, b in pairs]
    for r in out:
        r["sentence"] = sentence(r)
    return {"config": to_dict(cfg), "buildings": int(np.unique(groups).size), "episodes": int(len(groups)),
            "pairs": out, "not_compared": missing}
