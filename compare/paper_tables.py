"""The paper's Tables 1 and 2, and an ablation table, from the rows of a ``compare targets`` directory.

Table 1 (path following, the optimal plan given): the rows every memory setting shares
(``initial``, the start's distance; ``open-loop``; ``oracle``, the expert on the true state,
an upper bound), then each policy of :data:`compare.targets.POLICIES` in each setting. Table 2
(full system, plans from 40 environment images): ``initial`` and the full-system rows. Each row
gives the final distance to the goal in actions (mean with its interval, 75th percentile),
success with its interval, SPL, and a paired success difference against ``ours`` of the same
setting (Table 2: against ``learned+ours``) over the episodes both ran, *significant* when its
interval excludes 0. Table 3 (all from path, clean and perturbed observations, :data:`ABLATION`):
the paper's policy, ``ours`` with each evaluation-time addition switched off, and ``ours``,
each paired with ``ours`` on the same observations. Every interval is the two-stage bootstrap
of :func:`compare.metrics.bootstrap_ci` (buildings, then episodes within them).

:func:`tables` reads ``DIR/path-following/SETTING/METHOD/episodes.parquet`` and
``DIR/full-system/METHOD/episodes.parquet``; a row that did not run is left out.
:func:`markdown` renders what :func:`tables` returns (``targets.md``, ``docs/results.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.metrics import SUCCESS_ACTIONS

from .metrics import bootstrap_ci, paired_difference, spl

INITIAL = "initial"
"""The row of the episodes' start: its distance is where every method begins."""
SHARED: tuple[tuple[str, str], ...] = (("open-loop", "all-from-path"), ("oracle", "all-from-path"))
"""(method, the setting directory it runs in) of the Table 1 rows that read no reference images,
so one run serves every memory setting."""
ORDER: tuple[str, ...] = ("learned-action", "gru", "nearest-neighbor", "ours-paper", "ours")
"""Table 1's policies in the paper's order (baselines first, Ours last); others follow."""
ABLATION: tuple[tuple[str, str, str], ...] = (
    ("clean", "ours-paper", "ours"), ("clean", "ours-no-match", "ours"), ("clean", "ours", "ours"),
    ("perturbed", "ours-paper-perturbed", "ours-perturbed"),
    ("perturbed", "ours-no-match-perturbed", "ours-perturbed"),
    ("perturbed", "ours-uncalibrated-perturbed", "ours-perturbed"),
    ("perturbed", "ours-perturbed", "ours-perturbed"))
"""Table 3 (all from path), (observations, row, the row it is paired with): the paper's policy,
``ours`` with one evaluation-time addition switched off (the matched pointer; the start-view
calibration, which acts only on perturbed views), and ``ours`` with all of them."""
PATH_REFERENCE = "ours"
FULL_REFERENCE = "learned+ours"
LABELS: dict[str, str] = {
    INITIAL: "Initial", "open-loop": "Open-loop action execution", "oracle": "Oracle (true state)",
    "learned-action": "Learned action execution", "gru": "GRU", "nearest-neighbor": "Nearest neighbor",
    "ours-paper": "Ours, the paper's policy", "ours": "Ours",
    "learned+open-loop": "Learned plan, open-loop execution", "learned+ours": "Learned plan, Ours",
    "learned+open-loop-no-noise": "Learned plan, open-loop, no noise",
    "learned-paper+open-loop": "The paper's planner, open-loop execution",
    "learned-paper+ours": "The paper's planner, Ours",
    "learned-paper+ours-paper": "The paper's planner and policy",
    "ours-no-match": "Ours without the matched pointer", "ours-perturbed": "Ours",
    "ours-paper-perturbed": "Ours, the paper's policy",
    "ours-no-match-perturbed": "Ours without the matched pointer",
    "ours-uncalibrated-perturbed": "Ours without start-view calibration",
}


def _episodes(run_dir: Path) -> pd.DataFrame | None:
    f = Path(run_dir) / "episodes.parquet"
    if not f.exists():
        return None
    cols = ["episode_id", "building_seed", "start_distance", "final_distance", "actions_taken"]
    return pd.read_parquet(f, columns=cols).set_index("episode_id").sort_index()


def _row(df: pd.DataFrame, *, method: str, setting: str | None, run: str | None, seed: int,
         distance: str = "final_distance") -> dict[str, Any]:
    d = df[distance].to_numpy(float)
    g = df["building_seed"].to_numpy()
    succ = (d <= SUCCESS_ACTIONS).astype(float)
    row: dict[str, Any] = {"method": method, "label": LABELS.get(method, method), "setting": setting,
                           "run": run, "episodes": int(len(df)), "mean_distance": float(d.mean()),
                           "mean_distance_ci95": list(bootstrap_ci(d, g, seed=seed)),
                           "p75_distance": float(np.percentile(d, 75)), "success_rate": float(succ.mean()),
                           "success_ci95": list(bootstrap_ci(succ, g, seed=seed))}
    if distance == "final_distance":
        row["spl"] = float(spl(succ > 0, df["start_distance"].to_numpy(float),
                               df["actions_taken"].to_numpy(float)).mean())
    return row


def _versus(row: dict, df: pd.DataFrame, ref: pd.DataFrame | None, ref_name: str, seed: int) -> dict:
    """``row`` with ``versus``: the paired success difference ``ref - row`` over the episodes
    both ran (its clustered interval, whether it excludes 0)."""
    if ref is None:
        return row
    common = df.index.intersection(ref.index)
    if len(common) == 0:
        return row
    a = (ref.loc[common, "final_distance"].to_numpy(float) <= SUCCESS_ACTIONS).astype(float)
    b = (df.loc[common, "final_distance"].to_numpy(float) <= SUCCESS_ACTIONS).astype(float)
    p = paired_difference(a, b, groups=df.loc[common, "building_seed"].to_numpy(), seed=seed)
    row["versus"] = {"reference": ref_name, "episodes": int(len(common)), **p}
    return row


def compare_sets(a: Path, b: Path, *, seed: int = 0) -> list[dict[str, Any]]:
    """Every row two ``compare targets`` directories both ran (``path-following/SETTING/METHOD``,
    ``full-system/METHOD``), paired over the episodes both ran: ``{"run", "episodes",
    "success_a", "success_b", "difference"}`` (a - b) with its clustered ``ci95`` and
    ``significant``, sorted by run. For two sets of models evaluated on the same split and
    sensing: how much one set loses against the other, row by row (issue 42's one set or two)."""
    a, b = Path(a), Path(b)
    rels = sorted({str(p.parent.relative_to(a)) for p in a.glob("*/**/episodes.parquet")}
                  & {str(p.parent.relative_to(b)) for p in b.glob("*/**/episodes.parquet")})
    out = []
    for rel in rels:
        da, db = _episodes(a / rel), _episodes(b / rel)
        common = da.index.intersection(db.index)
        if len(common) == 0:
            continue
        sa = (da.loc[common, "final_distance"].to_numpy(float) <= SUCCESS_ACTIONS).astype(float)
        sb = (db.loc[common, "final_distance"].to_numpy(float) <= SUCCESS_ACTIONS).astype(float)
        p = paired_difference(sa, sb, groups=da.loc[common, "building_seed"].to_numpy(), seed=seed)
        out.append({"run": rel, "episodes": int(len(common)), "success_a": float(sa.mean()),
                    "success_b": float(sb.mean()), **p})
    return out


def _initial(dfs: list[pd.DataFrame], seed: int) -> dict | None:
    if not dfs:
        return None
    return _row(dfs[0], method=INITIAL, setting=None, run=None, seed=seed, distance="start_distance")


def tables(out: Path, settings: tuple[str, ...], policies: tuple[str, ...], full: tuple[str, ...], *,
           seed: int = 0) -> dict[str, Any]:
    """``{"path-following": {"settings", "reference", "rows"}, "full-system": {...},
    "ablation": {...}}`` from the rows under ``out`` (see the module docstring); rows that did not
    run are left out."""
    out = Path(out)
    pf, fs = out / "path-following", out / "full-system"
    rows: list[dict] = []
    seen: list[pd.DataFrame] = []
    for m, s in SHARED:
        df = _episodes(pf / s / m)
        if df is not None:
            seen.append(df)
            rows.append(_row(df, method=m, setting=None, run=f"path-following/{s}/{m}", seed=seed))
    for m in sorted(policies, key=lambda m: ORDER.index(m) if m in ORDER else len(ORDER)):
        for s in settings:
            df = _episodes(pf / s / m)
            if df is None:
                continue
            seen.append(df)
            row = _row(df, method=m, setting=s, run=f"path-following/{s}/{m}", seed=seed)
            if m != PATH_REFERENCE:
                row = _versus(row, df, _episodes(pf / s / PATH_REFERENCE), PATH_REFERENCE, seed)
            rows.append(row)
    init = _initial(seen, seed)
    path = {"settings": list(settings), "reference": PATH_REFERENCE, "rows": ([init] if init else []) + rows}
    rows, seen = [], []
    ref = _episodes(fs / FULL_REFERENCE)
    for m in full:
        df = _episodes(fs / m)
        if df is None:
            continue
        seen.append(df)
        row = _row(df, method=m, setting="40-from-env", run=f"full-system/{m}", seed=seed)
        if m != FULL_REFERENCE:
            row = _versus(row, df, ref, FULL_REFERENCE, seed)
        rows.append(row)
    init = _initial(seen, seed)
    fullsys = {"settings": ["40-from-env"], "reference": FULL_REFERENCE,
               "rows": ([init] if init else []) + rows}
    rows = []
    for obs, m, ref_name in ABLATION:
        df = _episodes(pf / "all-from-path" / m)
        if df is None:
            continue
        row = _row(df, method=m, setting=obs, run=f"path-following/all-from-path/{m}", seed=seed)
        if m != ref_name:
            row = _versus(row, df, _episodes(pf / "all-from-path" / ref_name), ref_name, seed)
        rows.append(row)
    ablation = {"settings": ["clean", "perturbed"], "reference": PATH_REFERENCE, "rows": rows}
    return {"path-following": path, "full-system": fullsys, "ablation": ablation}


def bar_value(x, pct: bool) -> str:
    """A bar's value (or list of values) as text: a percentage with ``pct``, else 3 decimals."""
    if x is None:
        return "-"
    if isinstance(x, list):
        return ", ".join(bar_value(v, pct) for v in x)
    return f"{100 * x:.1f}%" if pct else f"{x:.3f}"


def _num(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _ci(v: float, ci: list | None, scale: float = 1.0, nd: int = 1) -> str:
    if ci is None or not all(np.isfinite(ci)):
        return f"{scale * v:.{nd}f}"
    return f"{scale * v:.{nd}f} [{scale * ci[0]:.{nd}f}, {scale * ci[1]:.{nd}f}]"


def _versus_cell(row: dict) -> str:
    v = row.get("versus")
    if v is None:
        return "-"
    mark = " *" if v["significant"] else ""
    return f"{_ci(v['difference'], v['ci95'], 100.0)}{mark}"


TITLES: tuple[tuple[str, str, str], ...] = (
    ("path-following", "Table 1: path following (the optimal plan given)", "Ours - row"),
    ("full-system", "Table 2: full system (plans from 40 environment images)", "Learned plan + Ours - row"),
    ("ablation", "Table 3: from the paper's policy to Ours (all from path)", "Ours - row"))
"""(key of :func:`tables`, title, heading of the paired column), in the order they are shown."""


def caption(bootstrap: dict | None = None) -> str:
    """What every table's numbers are and how their intervals were computed."""
    how = ("two-stage bootstrap over buildings, then episodes within them" if bootstrap is None else
           f"two-stage bootstrap over {bootstrap['buildings']} building(s), {bootstrap['resamples']} "
           f"resamples: buildings, then episodes within them")
    return (f"Distance to the goal in actions after the episode (Initial: at its start); success: within "
            f"{SUCCESS_ACTIONS} actions. 95% CI: {how}. The paired column is the success difference over the "
            f"episodes both rows ran (Table 1: against Ours of the row's setting; Table 3: against Ours on "
            f"the same observations); * where its interval excludes 0.")


def cells(doc: dict[str, Any]) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """``[(key, title, header, rows)]`` of the tables of :func:`tables` that have rows, as text."""
    out = []
    for key, title, against in TITLES:
        t = doc.get(key) or {}
        if not t.get("rows"):
            continue
        header = ["Method", "Observations" if key == "ablation" else "Setting", "Mean distance [95% CI]",
                  "75th %ile", "Success % [95% CI]", "SPL", f"{against}, pts [95% CI]", "Episodes"]
        rows = [[r["label"], r["setting"] or "any", _ci(r["mean_distance"], r["mean_distance_ci95"], nd=2),
                 _num(r["p75_distance"], 1), _ci(r["success_rate"], r["success_ci95"], 100.0),
                 _num(r.get("spl"), 3), _versus_cell(r), str(r["episodes"])] for r in t["rows"]]
        out.append((key, title, header, rows))
    return out


def side_by_side(docs: list[tuple[str, dict[str, Any]]], keys: tuple[str, ...] = ("path-following",
                                                                             "full-system")
                 ) -> list[tuple[str, str, list[str], list[list[str]]]]:
    """The same tables measured in several modes (``[(label, tables doc)]``, e.g. ideal,
    realistic and realistic + drift sensing), one success column per mode with its interval:
    ``[(key, title, header, rows)]``; a row a mode did not run reads ``-``. Rows in the first
    mode's order, then any the others add."""
    out = []
    for key, title, _ in TITLES:
        if key not in keys:
            continue
        per = [{(r["method"], r["setting"]): r for r in (d.get(key) or {}).get("rows", [])} for _, d in docs]
        order: list[tuple[str, str | None]] = []
        for rows in per:
            order += [k for k in rows if k not in order]
        if not order:
            continue
        header = ["Method", "Setting", *(f"{label}: success % [95% CI]" for label, _ in docs)]
        rows = []
        for k in order:
            some = next(r[k] for r in per if k in r)
            rows.append([some["label"], some["setting"] or "any",
                         *(_ci(r[k]["success_rate"], r[k]["success_ci95"], 100.0) if k in r else "-"
                           for r in per)])
        out.append((key, title, header, rows))
    return out


def markdown(doc: dict[str, Any], bootstrap: dict | None = None, *, level: int = 3) -> list[str]:
    """The tables as Markdown lines (a heading of ``level`` over each, the caption under it),
    from :func:`tables`."""
    out: list[str] = []
    for _key, title, header, rows in cells(doc):
        out += [f"{'#' * level} {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        out += ["| " + " | ".join(r) + " |" for r in rows]
        out += ["", caption(bootstrap), ""]
    return out
