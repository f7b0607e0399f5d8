"""`compare report` tables: the rows of path following, the full system and long paths
in the paper's order, as Markdown cells and booktabs LaTeX."""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass

from sim.metrics import SUCCESS_ACTIONS

from .format import _ci, _finite, _g, _is_num, _latex_escape, _num, _pct, _setting_label, interval_unit
from .load import RunDir

PATH_SETTING_ORDER: tuple[str, ...] = ("5-from-path", "10-from-path", "all-from-path")

#: Path-following (and long-path) rows: the paper's Table 1 order (the paper's method beside
#: ours), the ablation from the paper's method to ours (one evaluation-time addition off at a
#: time), then our extra rows.
PATH_METHODS: tuple[str, ...] = ("initial", "open-loop", "learned-action", "gru", "nearest-neighbor",
                                 "ours-paper", "ours", "ours-no-match-no-calibration", "ours-no-match",
                                 "ours-no-calibration", "ours-perturbed", "ours-paper-perturbed",
                                 "ours-uncalibrated", "ours-uncalibrated-perturbed", "oracle", "classical",
                                 "classical-oracle-loc", "classical-unguided", "classical-no-replan",
                                 "classical-vo", "classical-pnp-only", "classical-astar", "classical-rgbd")
PATH_LABELS = {
    "initial": "Initial",
    "open-loop": "Open loop action execution",
    "learned-action": "Learned action execution",
    "gru": "GRU",
    "nearest-neighbor": "Nearest neighbor",
    "ours-paper": "Ours, the paper's method",
    "ours": "Ours",
    "ours-no-match-no-calibration": "Ours without the matched pointer and the calibration",
    "ours-no-match": "Ours without the matched pointer",
    "ours-no-calibration": "Ours without start-view calibration",
    "ours-paper-perturbed": "Ours (the paper's method), perturbed observations",
    "ours-perturbed": "Ours, perturbed observations",
    "ours-uncalibrated": "Ours without start-view calibration",
    "ours-uncalibrated-perturbed": "Ours without start-view calibration, perturbed",
    "oracle": "Oracle (expert from the true state)",
    "classical": "Classical (SfM + tracking + GTSAM + OMPL)",
    "classical-oracle-loc": "Classical, oracle localization",
    "classical-unguided": "Classical, relocalization at every step (first draft)",
    "classical-no-replan": "Classical without replanning",
    "classical-vo": "Classical, odometry and frame-to-frame motion only",
    "classical-pnp-only": "Classical, PnP from scratch, no motion prior",
    "classical-astar": "Classical, replanning by lattice A* (not OMPL)",
    "classical-rgbd": "Classical with a depth camera (ICP)",
}
#: Methods whose numbers do not depend on the reference images (shown once across settings
#: when every run agrees).
IMAGE_FREE = frozenset({"initial", "oracle", "open-loop", "learned-action"})

PLANNERS: tuple[str, ...] = ("learned", "learned-paper", "classical", "classical-astar", "classical-rgbd",
                             "gt-map")
EXECUTORS: tuple[str, ...] = ("open-loop", "ours", "ours-paper", "classical")
PLANNER_LABELS = {"learned": "Learned mapper + planner",
                  "learned-paper": "Learned mapper + planner (the paper's)",
                  "classical": "Classical map (SfM)",
                  "classical-astar": "Classical map (SfM), lattice A* (not OMPL)",
                  "classical-rgbd": "Classical map (RGB-D)",
                  "gt-map": "Ground-truth map"}
EXECUTOR_LABELS = {"open-loop": "open loop", "ours": "ours", "ours-paper": "ours (the paper's)",
                   "classical": "classical", "open-loop-no-noise": "open loop (no noise)"}
NO_NOISE = "learned+open-loop-no-noise"


# --------------------------------------------------------------------------- tables


@dataclass(frozen=True)
class Row:
    """One table row: a method's summary in one run."""

    label: str
    method: str
    run: str
    stats: dict
    group: str = ""
    """Rows of one group are set apart by a rule (full system: the planner)."""


def method_label(m: str) -> str:
    """Human-readable name of a method (unknown names verbatim)."""
    if m in PATH_LABELS:
        return PATH_LABELS[m]
    if m == NO_NOISE:
        return f"{PLANNER_LABELS['learned']} / {EXECUTOR_LABELS['open-loop-no-noise']}"
    p, sep, e = m.partition("+")
    if sep and p in PLANNER_LABELS and e in EXECUTOR_LABELS:
        return f"{PLANNER_LABELS[p]} / {EXECUTOR_LABELS[e]}"
    return m


def path_order(names: Iterable[str]) -> list[str]:
    """Paper order, then our extra rows, then any other name sorted."""
    names = set(names)
    return [m for m in PATH_METHODS if m in names] + sorted(names - set(PATH_METHODS))


def full_order(names: Iterable[str]) -> list[str]:
    """Initial, the planner x executor grid planner by planner, the no-noise row, then others."""
    names = set(names)
    grid = [f"{p}+{e}" for p in PLANNERS for e in EXECUTORS]
    known = ["initial", *grid, NO_NOISE]
    return [m for m in known if m in names] + sorted(names - set(known))


def _same_numbers(stats: list[dict]) -> bool:
    keys = ("mean_distance", "p75_distance", "success_rate", "episodes")
    return all(all(s.get(k) == stats[0].get(k) for k in keys) for s in stats[1:])


def _setting_key(setting: str) -> tuple:
    """Path settings in the paper's order, then ``N-from-env`` by N, then anything else."""
    if setting in PATH_SETTING_ORDER:
        return (0, PATH_SETTING_ORDER.index(setting), "")
    m = re.fullmatch(r"(\d+)-from-env", setting)
    return (1, int(m.group(1)), "") if m else (2, 0, setting)


def _by_setting(runs: list[RunDir]) -> list[RunDir]:
    return sorted(runs, key=lambda r: (_setting_key(r.setting), r.label))


def path_rows(runs: list[RunDir]) -> list[Row]:
    """Rows of a Table-1-style table over runs of one task: per method (paper order), one
    row per setting; image-free methods once when every run agrees."""
    from ..methods import AUDIT_METHODS

    runs = _by_setting(runs)
    multi = len({r.setting for r in runs}) > 1
    rows = []
    for m in path_order(n for r in runs for n in r.methods if n not in AUDIT_METHODS):
        having = [r for r in runs if m in r.methods]
        if m in IMAGE_FREE and multi and _same_numbers([r.methods[m] for r in having]):
            rows.append(Row(method_label(m), m, having[0].label, having[0].methods[m]))
            continue
        for r in having:
            suffix = f" ({_setting_label(r.setting)})" if multi else ""
            rows.append(Row(method_label(m) + suffix, m, r.label, r.methods[m]))
    return rows


def full_rows(runs: list[RunDir]) -> list[Row]:
    """Rows of the full-system table: initial, planner by planner, the no-noise row, extras."""
    runs = _by_setting(runs)
    multi = len(runs) > 1
    rows = []
    for r in runs:
        for m in full_order(r.methods):
            p, sep, _ = m.partition("+")
            group = p if sep and p in PLANNERS else m
            suffix = f" ({_setting_label(r.setting)})" if multi else ""
            rows.append(Row(method_label(m) + suffix, m, r.label, r.methods[m], group=f"{r.label}:{group}"))
    return rows


SIGNIFICANT = "*"
"""Marks a paired difference whose interval excludes 0 (the summary's ``significant``)."""


def _paired(s: dict, with_reference: bool = True) -> str:
    """The paired success difference to the run's reference row (``vs_reference``, or the
    older ``vs_open_loop``), in percentage points with its 95% interval, followed by
    :data:`SIGNIFICANT` where the summary calls it significant (its interval excludes 0;
    files from before the clustered bootstrap record no ``significant`` and get no mark)."""
    v = s.get("vs_reference") or s.get("vs_open_loop")
    if not isinstance(v, dict) or not _finite(v.get("difference")):
        return ""
    ref = v.get("reference", "open-loop" if "vs_open_loop" in s else None)
    mark = SIGNIFICANT if v.get("significant") is True else ""
    return (f"{100 * v['difference']:+.1f} {_ci(v.get('ci95'))}".strip() + mark
            + (f" vs {ref}" if ref and with_reference else ""))


MD_HEADER = ["Method", "Mean", "75th", "Success % [95% CI]", "SPL", "Collisions", "Errors",
             "Paired success difference (pts)"]


def md_rows(rows: list[Row]) -> list[list[str]]:
    """Markdown/HTML cells of a table: the paper's columns plus SPL, collisions, errors and the
    paired success difference to the run's reference row."""
    out = []
    for r in rows:
        s = r.stats
        out.append([r.label, _num(s.get("mean_distance")), _num(s.get("p75_distance"), 1),
                    f"{_pct(s.get('success_rate'))} {_ci(s.get('success_ci95'))}".strip(),
                    _num(s.get("spl"), 3), _num(s.get("collisions")), _g(s.get("errors")), _paired(s)])
    return out


def success_grid(run: RunDir) -> tuple[list[str], list[list[str]]]:
    """Planner x executor grid of success rates (%, with mean distance) of a full-system run."""
    header = ["Planner \\ executor", *[EXECUTOR_LABELS[e] for e in EXECUTORS]]
    body = []
    for p in PLANNERS:
        cells = []
        for e in EXECUTORS:
            s = run.methods.get(f"{p}+{e}")
            cells.append(f"{_pct(s['success_rate'])} ({_num(s['mean_distance'])})" if s else "")
        if any(cells):
            body.append([PLANNER_LABELS[p], *cells])
    return header, body


def _caption(runs: list[RunDir], what: str) -> str:
    parts = []
    for r in _by_setting(runs):
        p_fail = r.config.get("p_fail")
        parts.append(f"{r.label}: {r.summary.get('episodes', '?')} {r.summary.get('split', '?')} episodes, "
                     f"{_setting_label(r.setting) or 'setting unknown'}"
                     + (f", p_fail {p_fail}" if _is_num(p_fail) else "")
                     + f", intervals: {interval_unit(r.summary)}")
    return (f"{what}. Final distance to the goal in actions (mean, 75th percentile) and success "
            f"(final distance of at most {SUCCESS_ACTIONS} actions) with its 95% bootstrap interval "
            f"(each run below says what was resampled). Paired "
            f"difference: success minus the run's reference row over the same episodes, in points; "
            f"{SIGNIFICANT} marks a significant one (its interval excludes 0). "
            + "; ".join(parts) + ".")


def latex_table(rows: list[Row], caption: str, label: str) -> str:
    """A booktabs table ``Method | Mean | 75th | Success | Paired diff.`` (success in % with its
    95% CI; the paired difference to the run's reference row in points, :data:`SIGNIFICANT`
    where significant)."""
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{{_latex_escape(caption)}}}", rf"\label{{{label}}}",
             r"\begin{tabular}{lrrrr}", r"\toprule",
             r"Method & Mean & 75th & Success (\%) & Paired diff. (pts) \\", r"\midrule"]
    prev = None
    for r in rows:
        if prev is not None and r.group != prev:
            lines.append(r"\midrule")
        prev = r.group
        s = r.stats
        succ = f"{_pct(s.get('success_rate'))} {_ci(s.get('success_ci95'))}".strip()
        diff = _paired(s, with_reference=False) or "--"
        lines.append(f"{_latex_escape(r.label)} & {_num(s.get('mean_distance'))} & "
                     f"{_num(s.get('p75_distance'), 1)} & {_latex_escape(succ)} & {_latex_escape(diff)} \\\\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def latex_grid(run: RunDir, label: str) -> str:
    """The planner x executor success grid as a booktabs table."""
    header, body = success_grid(run)
    cols = "l" + "r" * (len(header) - 1)
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{Full system ({_latex_escape(run.label)}): success (\%) with mean final distance in "
             r"parentheses, by planner and executor.}", rf"\label{{{label}}}",
             rf"\begin{{tabular}}{{{cols}}}", r"\toprule",
             " & ".join(_latex_escape(h) for h in ["Planner", *header[1:]]) + r" \\", r"\midrule"]
    lines += [" & ".join(_latex_escape(c) for c in row) + r" \\" for row in body]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def audit_lines(runs: list[RunDir]) -> list[str]:
    """One sentence per run with the ``frame-identity`` audit row: its success beside open loop's
    under the run's sensing, and whether the simulator leaks its noise through identical frames
    (the audit recovers more than 3 points over open loop) or not."""
    out = []
    for r in runs:
        fi, ol = r.methods.get("frame-identity"), r.methods.get("open-loop")
        if not fi or not ol:
            continue
        mode = (r.summary.get("sensing") or {}).get("mode", "ideal")
        gap = 100 * (float(fi["success_rate"]) - float(ol["success_rate"]))
        verdict = ("the frames leak the noise" if gap > 3 else "no leak through identical frames")
        out.append(f"Leak audit ({r.label}, {mode} sensing): `frame-identity` (dead reckoning corrected by "
                   f"byte-identical frames; not a method) {_pct(fi['success_rate'])}% against open loop "
                   f"{_pct(ol['success_rate'])}% ({gap:+.1f} points): {verdict}.")
    return out
