"""`compare report` "where geometry breaks": what the classical rows' stage diagnostics say
about the runs and sweeps."""

from __future__ import annotations

import json
from collections.abc import Iterable

import pandas as pd

from .figures import _sweep_counters
from .format import _finite, _g, _is_num
from .load import Inputs, RunDir, SweepDir
from .tables import PLANNERS, full_order, path_order

# --------------------------------------------------------------------------- where geometry breaks


def _diagnostics(df: pd.DataFrame) -> pd.DataFrame:
    """One row per episode row with parsed classical counters (rows without them dropped)."""
    if "diagnostics" not in df.columns:
        return pd.DataFrame()
    recs = []
    for m, e, s, ok in zip(df["method"], df["episode_id"], df["diagnostics"], df["success"], strict=True):
        if not isinstance(s, str):
            continue
        try:
            d = json.loads(s)
        except json.JSONDecodeError:
            continue
        if isinstance(d, dict):
            recs.append({"method": m, "episode_id": e, "success": bool(ok),
                         **{k: d.get(k) for k in ("fixes", "fix_failures", "replans", "replan_failures",
                                                  "map_ok", "map_reason")}})
    return pd.DataFrame(recs)


def _most_common(values: Iterable) -> str | None:
    s = pd.Series([v for v in values if isinstance(v, str) and v])
    if s.empty:
        return None
    counts = s.value_counts()
    top = counts[counts == counts.max()].index
    return sorted(top)[0]


def _counter(d: pd.DataFrame, k: str) -> pd.Series | None:
    if k not in d.columns:
        return None
    v = pd.to_numeric(d[k], errors="coerce")
    return v if v.notna().any() else None


def method_breaks(run: RunDir, method: str, d: pd.DataFrame) -> str:
    """Short factual sentences on one method's stage failures in one run."""
    n = len(d)
    who = f"{method} ({run.label})"
    parts = []
    if "map_ok" in d.columns and d["map_ok"].notna().any():
        bad = d["map_ok"].map(lambda v: v is False or v == 0)
        k = int(bad.sum())
        s = f"{who}: the map failed in {k} of {n} episodes ({100 * k / n:.1f}%)"
        reason = _most_common(d.loc[bad, "map_reason"]) if k and "map_reason" in d.columns else None
        parts.append(s + (f", most often: {reason}." if reason else "."))
        if 0 < k < n:
            parts.append(f"Episodes with a failed map succeeded in "
                         f"{100 * d.loc[bad, 'success'].mean():.1f}%, the others in "
                         f"{100 * d.loc[~bad, 'success'].mean():.1f}%.")
    else:
        parts.append(f"{who}: {n} episodes with stage diagnostics.")
    fx, ff = _counter(d, "fixes"), _counter(d, "fix_failures")
    if fx is not None and ff is not None:
        tries = int(fx.sum() + ff.sum())
        if tries:
            parts.append(f"Relocalization failed in {int(ff.sum())} of {tries} attempts "
                         f"({100 * ff.sum() / tries:.1f}%).")
        else:
            parts.append("It never tried to relocalize.")
    rf, rp = _counter(d, "replan_failures"), _counter(d, "replans")
    if rf is not None:
        s = (f"Replanning failed {int(rf.sum())} times ({rf.sum() / n:.2f} per episode, in "
             f"{int((rf > 0).sum())} of {n} episodes)")
        parts.append(s + (f" against {int(rp.sum())} successful replans." if rp is not None else "."))
    return " ".join(parts)


def plan_breaks(run: RunDir) -> list[str]:
    """Per planner of a full-system run: the share of episodes without a plan and why."""
    df = run.episodes
    if "plan_ok" not in df.columns or "planner" not in df.columns:
        return []
    df = df[(df["method"] != "initial") & df["plan_ok"].notna()]
    out = []
    present = set(df["planner"].dropna())
    planners = [p for p in PLANNERS if p in present] + sorted(present - set(PLANNERS))
    for p in planners:
        d = df[df["planner"] == p].drop_duplicates("episode_id")
        bad = d["plan_ok"].map(lambda v: v is False or v == 0)
        n, k = len(d), int(bad.sum())
        reason = _most_common(d.loc[bad, "plan_reason"]) if k and "plan_reason" in d.columns else None
        out.append(f"Planner {p} ({run.label}) found no plan in {k} of {n} episodes ({100 * k / n:.1f}%)"
                   + (f", most often: {reason}." if reason else "."))
    return out


def sweep_breaks(sw: SweepDir) -> list[str]:
    """One sentence per (method, counter) of a sweep's diagnostics against its axis."""
    doc = sw.doc
    out = []
    for m, k in _sweep_counters(doc):
        ys = doc["diagnostics"][m][k]
        pts = [(x, y) for x, y in zip(doc["values"], ys, strict=True) if _finite(y)]
        if not pts:
            continue
        (x0, y0), (x1, y1) = pts[0], pts[-1]
        trend = "rises" if y1 > y0 else "falls" if y1 < y0 else "stays"
        vals = ", ".join(f"{_g(y)} at {_g(x) if _is_num(x) else x}" for x, y in pts)
        span = f"from {_g(y0)} to {_g(y1)}" if trend != "stays" else f"at {_g(y0)}"
        out.append(f"{sw.name} sweep ({sw.label}), {m}: {k} {trend} {span} as {doc['axis']} goes from "
                   f"{_g(x0) if _is_num(x0) else x0} to {_g(x1) if _is_num(x1) else x1} ({vals}).")
    return out


def geometry_breaks(inputs: Inputs) -> list[str]:
    """The "Where geometry breaks" sentences: per run and method with stage diagnostics, the
    planners' failures, and the sweeps' diagnostics against their axis."""
    out = []
    for r in inputs.runs:
        diag = _diagnostics(r.episodes)
        if not diag.empty:
            order = full_order if r.task == "full-system" else path_order
            for m in order(diag["method"].unique()):
                out.append(method_breaks(r, m, diag[diag["method"] == m]))
        out += plan_breaks(r)
    for sw in inputs.sweeps:
        out += sweep_breaks(sw)
    return out or ["No input recorded classical stage diagnostics."]
