"""``compare report DIR [DIR ...] --out REPORT``: tables, figures and a written summary.

Each ``DIR`` is one of

* a **run** directory from ``compare run`` (``summary.json``, ``episodes.parquet``, and
  ``config.json`` when present), or a parent whose immediate subdirectories are run (or
  sweep) directories: ``compare run --task all`` writes ``DIR/path-following``,
  ``DIR/full-system`` and ``DIR/long``;
* a **sweep** directory from ``compare sweep`` (``sweep.json``, optionally
  ``localization_maps.npz``).

``REPORT`` receives ``report.md``, a self-contained ``report.html`` (every figure inlined as
base64, no external resource), ``tables.tex`` (booktabs, laid out like the paper's Table 1
and Table 2, plus the long-path table), ``figures/*.png`` and ``*.pdf`` (and a few
``*.gif``), and ``report.json`` (the inputs and every file written).

Bad input (a directory that is neither kind, an unreadable or corrupt file, an ``--out``
holding something other than a report of the same inputs) raises
:class:`compare.cli.UsageError` with one line naming the path and what was expected, before
anything is written. The report is built in a temporary folder beside ``REPORT`` and moved
into place at the end, so an interrupted run leaves no half-written report. The same inputs
give the same ``report.md`` and ``tables.tex`` bytes.

Conventions: distances are geodesic distances to the goal in lattice actions; success is a
final distance of at most :data:`sim.metrics.SUCCESS_ACTIONS` actions; rates are shown in
percent; top views have world x to the right and y up (metres).
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.metrics import SUCCESS_ACTIONS

REPORT_VERSION = "1"
TASK_ORDER: tuple[str, ...] = ("path-following", "full-system", "long")
PATH_SETTING_ORDER: tuple[str, ...] = ("5-from-path", "10-from-path", "all-from-path")

#: Path-following (and long-path) rows: the paper's Table 1 order, then our extra rows.
PATH_METHODS: tuple[str, ...] = ("initial", "open-loop", "learned-action", "gru", "nearest-neighbor",
                                 "ours", "ours-perturbed", "ours-uncalibrated",
                                 "ours-uncalibrated-perturbed", "oracle", "classical", "classical-oracle-loc")
PATH_LABELS = {
    "initial": "Initial",
    "open-loop": "Open loop action execution",
    "learned-action": "Learned action execution",
    "gru": "GRU",
    "nearest-neighbor": "Nearest neighbour",
    "ours": "Ours",
    "ours-perturbed": "Ours, perturbed observations",
    "ours-uncalibrated": "Ours without start-view calibration",
    "ours-uncalibrated-perturbed": "Ours without start-view calibration, perturbed",
    "oracle": "Oracle (expert from the true state)",
    "classical": "Classical (SfM + PnP + GTSAM + OMPL)",
    "classical-oracle-loc": "Classical, oracle localization",
}
#: Methods whose numbers do not depend on the reference images (shown once across settings
#: when every run agrees).
IMAGE_FREE = frozenset({"initial", "oracle", "open-loop", "learned-action"})

PLANNERS: tuple[str, ...] = ("learned", "classical", "classical-rgbd", "gt-map")
EXECUTORS: tuple[str, ...] = ("open-loop", "ours", "classical")
PLANNER_LABELS = {"learned": "Learned mapper + planner", "classical": "Classical map (SfM)",
                  "classical-rgbd": "Classical map (RGB-D)", "gt-map": "Ground-truth map"}
EXECUTOR_LABELS = {"open-loop": "open loop", "ours": "ours", "classical": "classical",
                   "open-loop-no-noise": "open loop (no noise)"}
NO_NOISE = "learned+open-loop-no-noise"

#: Method pairs whose disagreement makes an episode worth a picture (first pair present wins).
CONTRAST_PAIRS: tuple[tuple[str, str], ...] = (("ours", "classical"), ("learned+ours", "classical+classical"),
                                               ("ours", "open-loop"), ("classical", "open-loop"))
ACTION_COLORS = ("#bbbbbb", "#4c72b0", "#55a868", "#dd8452")  # stay, left, right, forward
ACTION_NAMES = ("stay", "left", "right", "forward")
GIF_MAX_BYTES = 1_000_000
MAX_GIFS = 2


def _error(message: str) -> Exception:
    """A :class:`compare.cli.UsageError` (imported lazily: ``cli`` imports this module)."""
    from .cli import UsageError

    return UsageError(" ".join(str(message).split()))


# --------------------------------------------------------------------------- inputs


@dataclass
class RunDir:
    """One ``compare run`` directory, read and checked."""

    path: Path
    label: str
    summary: dict
    episodes: pd.DataFrame
    config: dict
    """The resolved run config (``summary["config"]``, else ``config.json["config"]``)."""
    world_config: Any
    """The :class:`sim.world.WorldConfig` the run used."""

    @property
    def task(self) -> str:
        return str(self.summary.get("task", "path-following"))

    @property
    def setting(self) -> str:
        return str(self.summary.get("setting", ""))

    @property
    def methods(self) -> dict[str, dict]:
        return self.summary["methods"]


@dataclass
class SweepDir:
    """One ``compare sweep`` directory, read and checked."""

    path: Path
    label: str
    doc: dict
    maps: dict[str, np.ndarray] | None = None
    """Arrays of ``localization_maps.npz`` when present."""

    @property
    def name(self) -> str:
        return str(self.doc["sweep"])


@dataclass
class Inputs:
    """Every input directory of one report, runs and sweeps in command-line order."""

    runs: list[RunDir] = field(default_factory=list)
    sweeps: list[SweepDir] = field(default_factory=list)


def _read_json(path: Path, what: str) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _error(f"{path} is not readable JSON ({type(e).__name__}); expected {what}") from None
    if not isinstance(doc, dict):
        raise _error(f"{path} holds a {type(doc).__name__}, expected {what} (a JSON object)")
    return doc


def _is_run(p: Path) -> bool:
    return (p / "summary.json").is_file()


def _is_sweep(p: Path) -> bool:
    return (p / "sweep.json").is_file()


SUMMARY_KEYS = ("mean_distance", "p75_distance", "success_rate", "success_ci95")


def _check_summary(doc: dict, path: Path) -> None:
    methods = doc.get("methods")
    if not isinstance(methods, dict) or not methods:
        raise _error(f"{path} has no 'methods' object; expected a compare run summary.json")
    for m, s in methods.items():
        missing = [k for k in SUMMARY_KEYS if not isinstance(s, dict) or k not in s]
        if missing:
            raise _error(f"{path}: method {m!r} lacks {', '.join(missing)}; expected a compare run "
                         f"summary.json")
    task = doc.get("task", "path-following")
    if task not in TASK_ORDER:
        raise _error(f"{path}: task {task!r} is not one of {', '.join(TASK_ORDER)}")


def _world_config(doc: dict | None, path: Path):
    """A :class:`sim.world.WorldConfig` from its ``to_dict`` form (lists become tuples;
    unknown fields are ignored so older or newer files still load)."""
    from sim.building import BuildingConfig
    from sim.config import ConfigError
    from sim.lattice import LatticeConfig
    from sim.render import CameraConfig
    from sim.world import WorldConfig

    if not isinstance(doc, dict):
        return WorldConfig()

    def make(cls, d):
        names = {f.name for f in fields(cls)}
        d = d if isinstance(d, dict) else {}
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})

    try:
        return WorldConfig(building=make(BuildingConfig, doc.get("building")),
                           lattice=make(LatticeConfig, doc.get("lattice")),
                           camera=make(CameraConfig, doc.get("camera")))
    except (ConfigError, ValueError, TypeError) as e:
        raise _error(f"{path}: the world config is invalid ({e})") from None


def _read_episodes(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow raises several types for a truncated or foreign file
        raise _error(f"{path} is not a readable parquet file ({type(e).__name__}); expected the "
                     f"episodes table of compare run") from None
    missing = [c for c in ("method", "episode_id", "final_distance") if c not in df.columns]
    if missing:
        raise _error(f"{path} lacks column(s) {', '.join(missing)}; expected the episodes table of "
                     f"compare run")
    if "success" not in df.columns:
        df["success"] = df["final_distance"] <= SUCCESS_ACTIONS
    df["episode_id"] = df["episode_id"].astype(str)
    return df


def load_run(path: Path, label: str) -> RunDir:
    """Read and check a run directory (raises the one-line usage error on bad content)."""
    summary = _read_json(path / "summary.json", "a compare run summary.json")
    _check_summary(summary, path / "summary.json")
    if not (path / "episodes.parquet").is_file():
        raise _error(f"{path} has summary.json but no episodes.parquet; expected a compare run directory")
    episodes = _read_episodes(path / "episodes.parquet")
    config = summary.get("config") if isinstance(summary.get("config"), dict) else None
    if (path / "config.json").is_file():
        cdoc = _read_json(path / "config.json", "the config.json of compare run")
        config = config or (cdoc.get("config") if isinstance(cdoc.get("config"), dict) else None)
    config = config or {}
    return RunDir(path, label, summary, episodes, config,
                  _world_config(config.get("world"), path / "summary.json"))


def _check_sweep(doc: dict, path: Path) -> None:
    for k in ("sweep", "axis", "values", "methods"):
        if k not in doc:
            raise _error(f"{path} lacks {k!r}; expected a compare sweep sweep.json")
    values, methods = doc["values"], doc["methods"]
    if not isinstance(values, list) or not values:
        raise _error(f"{path}: 'values' must be a non-empty list of axis values")
    if not isinstance(methods, dict):
        raise _error(f"{path}: 'methods' must map each method to one value per axis value")
    for m, ys in methods.items():
        if not isinstance(ys, list) or len(ys) != len(values) or not all(_is_num(y) or y is None for y in ys):
            raise _error(f"{path}: method {m!r} must have {len(values)} numbers (or null), one per "
                         f"{doc['axis']} value")
    for m, cis in (doc.get("ci95") or {}).items():
        if not isinstance(cis, list) or len(cis) != len(values):
            raise _error(f"{path}: ci95 of {m!r} must have one [lo, hi] (or null) per axis value")
        for ci in cis:
            if ci is not None and not (isinstance(ci, list) and len(ci) == 2
                                       and all(_is_num(v) or v is None for v in ci)):
                raise _error(f"{path}: ci95 of {m!r} holds {ci!r}; expected [lo, hi] or null")


def _read_maps(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            maps = {k: np.asarray(z[k]) for k in z.files}
    except Exception as e:  # zipfile / numpy raise several types for a corrupt archive
        raise _error(f"{path} is not a readable .npz archive ({type(e).__name__}); expected the "
                     f"localization maps of compare sweep") from None
    q, c = maps.get("quality"), maps.get("contribution")
    if q is None and c is None:
        raise _error(f"{path} holds neither 'quality' nor 'contribution'; expected localization maps")
    if q is not None and q.ndim != 3:
        raise _error(f"{path}: 'quality' has shape {q.shape}; expected (orientations, H, W)")
    if c is not None and c.ndim != 3:
        raise _error(f"{path}: 'contribution' has shape {c.shape}; expected (N, H, W) or (H, W, N)")
    if "extent" in maps and maps["extent"].shape != (4,):
        raise _error(f"{path}: 'extent' has shape {maps['extent'].shape}; expected (4,) xmin, ymin, "
                     f"xmax, ymax")
    return maps


def load_sweep(path: Path, label: str) -> SweepDir:
    """Read and check a sweep directory (and its optional localization maps)."""
    doc = _read_json(path / "sweep.json", "a compare sweep sweep.json")
    _check_sweep(doc, path / "sweep.json")
    npz = path / "localization_maps.npz"
    return SweepDir(path, label, doc, _read_maps(npz) if npz.is_file() else None)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", s).strip("-.") or "input"


def load_inputs(dirs: Sequence[str | Path]) -> Inputs:
    """Read every input directory (a parent of run/sweep directories expands to its
    children, in task order). Raises the one-line usage error on the first bad one."""
    if not dirs:
        raise _error("give at least one run or sweep directory")
    found: list[tuple[Path, str, str]] = []  # (path, label, kind)
    for d in dirs:
        p = Path(d)
        if not p.is_dir():
            raise _error(f"{p} is not a directory; expected a run directory (summary.json) or a sweep "
                         f"directory (sweep.json)")
        if _is_run(p) or _is_sweep(p):
            found.append((p, p.resolve().name, "run" if _is_run(p) else "sweep"))
            continue
        kids = sorted((c for c in p.iterdir() if c.is_dir() and (_is_run(c) or _is_sweep(c))),
                      key=lambda c: (TASK_ORDER.index(c.name) if c.name in TASK_ORDER else 99, c.name))
        if not kids:
            raise _error(f"{p} holds neither summary.json nor sweep.json (nor subdirectories with them); "
                         f"expected a compare run or compare sweep directory")
        found += [(c, f"{p.resolve().name}/{c.name}", "run" if _is_run(c) else "sweep") for c in kids]
    out, seen, labels = Inputs(), set(), set()
    for p, label, kind in found:
        key = p.resolve()
        if key in seen:
            continue
        seen.add(key)
        slug, k = _slug(label), 2
        while slug in labels:
            slug, k = f"{_slug(label)}-{k}", k + 1
        labels.add(slug)
        if kind == "run":
            out.runs.append(load_run(p, slug))
        else:
            out.sweeps.append(load_sweep(p, slug))
    return out


# --------------------------------------------------------------------------- formatting


def _is_num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return _is_num(v) and math.isfinite(v)


def _num(v: Any, digits: int = 2) -> str:
    return f"{v:.{digits}f}" if _finite(v) else "–"


def _pct(v: Any) -> str:
    return f"{100 * v:.1f}" if _finite(v) else "–"


def _ci(ci: Any) -> str:
    if isinstance(ci, list | tuple) and len(ci) == 2 and all(_finite(v) for v in ci):
        return f"[{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"
    return ""


def _g(v: Any) -> str:
    """A compact number: integers as such, else 3 significant digits."""
    if not _finite(v):
        return "–"
    return str(int(v)) if float(v).is_integer() else f"{v:.3g}"


def _setting_label(s: str) -> str:
    return s.replace("-", " ")


def _latex_escape(s: str) -> str:
    table = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
             "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
    return "".join(table.get(c, c) for c in s)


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
    runs = _by_setting(runs)
    multi = len({r.setting for r in runs}) > 1
    rows = []
    for m in path_order(n for r in runs for n in r.methods):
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


def _paired(s: dict) -> str:
    """The paired success difference to the run's reference row (``vs_reference``, or the
    older ``vs_open_loop``), in percentage points with its 95% interval."""
    v = s.get("vs_reference") or s.get("vs_open_loop")
    if not isinstance(v, dict) or not _finite(v.get("difference")):
        return ""
    ref = v.get("reference", "open-loop" if "vs_open_loop" in s else None)
    return (f"{100 * v['difference']:+.1f} {_ci(v.get('ci95'))}".strip() + (f" vs {ref}" if ref else ""))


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
                     + (f", p_fail {p_fail}" if _is_num(p_fail) else ""))
    return (f"{what}. Final distance to the goal in actions (mean, 75th percentile) and success "
            f"(final distance of at most {SUCCESS_ACTIONS} actions) with its 95% bootstrap interval. "
            + "; ".join(parts) + ".")


def latex_table(rows: list[Row], caption: str, label: str) -> str:
    """A booktabs table ``Method | Mean | 75th | Success`` (success in % with its 95% CI)."""
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{{_latex_escape(caption)}}}", rf"\label{{{label}}}",
             r"\begin{tabular}{lrrr}", r"\toprule", r"Method & Mean & 75th & Success (\%) \\", r"\midrule"]
    prev = None
    for r in rows:
        if prev is not None and r.group != prev:
            lines.append(r"\midrule")
        prev = r.group
        s = r.stats
        succ = f"{_pct(s.get('success_rate'))} {_ci(s.get('success_ci95'))}".strip()
        lines.append(f"{_latex_escape(r.label)} & {_num(s.get('mean_distance'))} & "
                     f"{_num(s.get('p75_distance'), 1)} & {_latex_escape(succ)} \\\\")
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


# --------------------------------------------------------------------------- document blocks


@dataclass(frozen=True)
class Heading:
    level: int
    text: str


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]


@dataclass(frozen=True)
class Figure:
    path: str
    """Relative to the report folder (``figures/NAME.png`` or ``.gif``)."""
    caption: str


Block = Heading | Para | Bullets | Table | Figure


def _md_cell(s: str) -> str:
    return str(s).replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: list[Block]) -> str:
    """The report as Markdown (figures by relative path)."""
    out: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Para):
            out += [b.text, ""]
        elif isinstance(b, Bullets):
            out += [f"- {x}" for x in b.items] + [""]
        elif isinstance(b, Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            out.append("|" + "|".join("---" for _ in b.header) + "|")
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
            out.append("")
        elif isinstance(b, Figure):
            out += [f"![{b.caption}]({b.path})", "", f"*{b.caption}*", ""]
    return "\n".join(out).rstrip() + "\n"


HTML_STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:90%}th,td{border:1px solid #ccc;padding:3px 8px}
th{background:#f0f0f0}td{text-align:right}td:first-child{text-align:left}
figure{margin:1.5em 0}img{max-width:100%}figcaption{font-size:90%;color:#444}"""


def render_html(blocks: list[Block], root: Path) -> str:
    """The report as one self-contained HTML page: figures are read from ``root`` and
    inlined as base64 ``data:`` URIs."""
    e = html.escape
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           "<title>Navigation comparison report</title>", f"<style>{HTML_STYLE}</style></head><body>"]
    for b in blocks:
        if isinstance(b, Heading):
            out.append(f"<h{b.level}>{e(b.text)}</h{b.level}>")
        elif isinstance(b, Para):
            out.append(f"<p>{e(b.text)}</p>")
        elif isinstance(b, Bullets):
            out.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in b.items) + "</ul>")
        elif isinstance(b, Table):
            head = "".join(f"<th>{e(h)}</th>" for h in b.header)
            body = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in b.rows)
            out.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif isinstance(b, Figure):
            mime = "image/gif" if b.path.endswith(".gif") else "image/png"
            data = base64.b64encode((root / b.path).read_bytes()).decode("ascii")
            out.append(f'<figure><img alt="{e(b.caption)}" src="data:{mime};base64,{data}">'
                       f"<figcaption>{e(b.caption)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


# --------------------------------------------------------------------------- figures: helpers


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colors(n: int) -> list:
    plt = _plt()
    cmap = plt.get_cmap("tab10" if n <= 10 else "tab20")
    return [cmap(i % cmap.N) for i in range(n)]


def save_figure(fig, figdir: Path, name: str) -> str:
    """Save ``fig`` as ``figdir/name.png`` and ``.pdf`` without timestamps; returns the PNG's
    path relative to the report folder."""
    fig.savefig(figdir / f"{name}.png", dpi=110, metadata={"Software": None})
    fig.savefig(figdir / f"{name}.pdf", metadata={"CreationDate": None, "Creator": None, "Producer": None})
    _plt().close(fig)
    return f"figures/{name}.png"


def _axis_positions(values: list) -> tuple[np.ndarray, list[str] | None]:
    """Numeric x positions of sweep axis values (category positions if not numeric)."""
    if all(_is_num(v) for v in values):
        return np.asarray(values, float), None
    return np.arange(len(values), dtype=float), [str(v) for v in values]


def crossovers(doc: dict) -> list[tuple[str, float | None]]:
    """``(label, axis value or None)`` pairs from a sweep's ``crossover`` entry, which may be
    a number, ``{"value"|"at"|"x": v, "methods": [...]}``, or a mapping of labels to either."""
    c = doc.get("crossover")
    keys = ("value", "at", "x", str(doc.get("axis")))

    def first(d: dict) -> float | None:
        return next((float(d[k]) for k in keys if _finite(d.get(k))), None)

    if _finite(c):
        return [("crossover", float(c))]
    if not isinstance(c, dict) or not c:
        return []
    if any(k in c for k in keys):
        between = c.get("methods") or c.get("between") or []
        label = " vs ".join(map(str, between)) if isinstance(between, list) and between else "crossover"
        return [(label, first(c))]
    out = []
    for k, v in c.items():
        if _finite(v):
            out.append((str(k), float(v)))
        elif isinstance(v, dict):
            out.append((str(k), first(v)))
        elif v is None:
            out.append((str(k), None))
    return out


def _series(ys: list) -> np.ndarray:
    return np.array([np.nan if not _finite(y) else float(y) for y in ys], float)


# --------------------------------------------------------------------------- figure (1): sweeps


def sweep_figure(sw: SweepDir, figdir: Path) -> Figure:
    """Metric against the sweep axis per method (95% bands where given, crossovers dashed),
    and up to three stage-diagnostic counters against the same axis."""
    plt = _plt()
    doc = sw.doc
    x, ticks = _axis_positions(doc["values"])
    counters = _sweep_counters(doc)[:3]
    fig, axes = plt.subplots(1, 1 + len(counters), figsize=(5.2 * (1 + len(counters)), 3.8), squeeze=False)
    axes = axes[0]
    methods = list(doc["methods"])
    colors = dict(zip(methods, _colors(len(methods)), strict=True))
    ax = axes[0]
    for m in methods:
        ax.plot(x, _series(doc["methods"][m]), marker="o", label=m, color=colors[m])
        ci = (doc.get("ci95") or {}).get(m)
        if ci:
            lo = _series([c[0] if c else None for c in ci])
            hi = _series([c[1] if c else None for c in ci])
            ax.fill_between(x, lo, hi, color=colors[m], alpha=0.18, linewidth=0)
    for label, xc in crossovers(doc):
        if xc is not None and ticks is None:
            ax.axvline(xc, color="k", ls="--", lw=1)
            ax.annotate(f"{label}: {_g(xc)}", (xc, 0.02), xycoords=("data", "axes fraction"), fontsize=8,
                        rotation=90, ha="right", va="bottom")
    ax.set_title(f"{sw.name} sweep ({sw.label})")
    ax.set_ylabel(str(doc.get("metric", "metric")))
    ax.legend(fontsize=8)
    for ax, (m, counter) in zip(axes[1:], counters, strict=True):
        ax.plot(x, _series(doc["diagnostics"][m][counter]), marker="s", color=colors.get(m, "k"))
        ax.set_title(f"{m}: {counter}", fontsize=10)
    for ax in axes:
        ax.set_xlabel(str(doc["axis"]))
        ax.set_xticks(x)
        ax.set_xticklabels(ticks or [_g(v) for v in x], fontsize=8)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = save_figure(fig, figdir, f"sweep-{sw.label}")
    cap = (f"{sw.name} sweep ({sw.label}): {doc.get('metric', 'metric')} against {doc['axis']} per method"
           + ("; shaded: 95% intervals" if doc.get("ci95") else "")
           + ("; dashed: crossover" if any(x is not None for _, x in crossovers(doc)) else "")
           + (f"; right: {', '.join(f'{m} {c}' for m, c in counters)}" if counters else "") + ".")
    return Figure(path, cap)


def _sweep_counters(doc: dict) -> list[tuple[str, str]]:
    """``(method, counter)`` pairs of a sweep's diagnostics with one value per axis value."""
    out = []
    for m, d in (doc.get("diagnostics") or {}).items():
        if isinstance(d, dict):
            out += [(m, k) for k, v in d.items() if isinstance(v, list) and len(v) == len(doc["values"])]
    return out


def sweep_table(doc: dict) -> Table:
    """The sweep's metric per method (rows) and axis value (columns), with 95% intervals."""
    header = ("Method", *[f"{doc['axis']} = {_g(v) if _is_num(v) else v}" for v in doc["values"]])
    rows = []
    for m, ys in doc["methods"].items():
        cis = (doc.get("ci95") or {}).get(m) or [None] * len(ys)
        cells = []
        for y, ci in zip(ys, cis, strict=True):
            band = (f" [{_num(ci[0], 3)}, {_num(ci[1], 3)}]" if isinstance(ci, list) and all(map(_finite, ci))
                    else "")
            cells.append((_num(y, 3) + band) if _finite(y) else "–")
        rows.append((m, *cells))
    return Table(header, tuple(rows))


# --------------------------------------------------------------------------- figure (2): long paths


def long_distance_figure(run: RunDir, figdir: Path) -> Figure:
    """Histogram and empirical CDF of the final distance per method of a long-path run."""
    plt = _plt()
    df = run.episodes
    methods = path_order(df["method"].unique())
    colors = _colors(len(methods))
    fig, (ah, ae) = plt.subplots(1, 2, figsize=(11, 3.8))
    dmax = int(max(1, np.nanmax(df["final_distance"].to_numpy(float))))
    bins = np.arange(-0.5, dmax + 1.5, 1.0)
    for m, c in zip(methods, colors, strict=True):
        d = np.sort(df.loc[df["method"] == m, "final_distance"].to_numpy(float))
        ah.hist(d, bins=bins, histtype="step", color=c, label=m, linewidth=1.4)
        ae.ecdf(d, color=c, label=m)
    for ax in (ah, ae):
        ax.axvline(SUCCESS_ACTIONS + 0.5, color="k", ls=":", lw=1)
        ax.set_xlabel("final distance to goal (actions)")
        ax.grid(alpha=0.3)
    ah.set_ylabel("episodes")
    ae.set_ylabel("share of episodes with distance <= x")
    ae.legend(fontsize=8)
    fig.suptitle(f"Long paths ({run.label}, {_setting_label(run.setting)})")
    fig.tight_layout()
    path = save_figure(fig, figdir, f"long-final-distance-{run.label}")
    return Figure(path, f"Long paths ({run.label}): distribution of the final distance per method, histogram "
                        f"(left) and empirical CDF (right); dotted: the success threshold "
                        f"({SUCCESS_ACTIONS} actions).")


# --------------------------------------------------------------------------- figure (3): trajectories


def parse_trajectory(s: Any) -> dict | None:
    """A row's ``trajectory`` JSON as a dict with at least one ``[ix, iy, theta]`` state, else
    None (a missing or malformed trajectory is left out of the pictures)."""
    if not isinstance(s, str):
        return None
    try:
        t = json.loads(s)
    except json.JSONDecodeError:
        return None
    if not isinstance(t, dict) or not isinstance(t.get("states"), list) or not t["states"]:
        return None
    if not all(isinstance(x, list) and len(x) == 3 and all(_is_num(v) for v in x) for x in t["states"]):
        return None
    return t


def choose_episodes(df: pd.DataFrame, k: int) -> list[str]:
    """``k`` episode ids with trajectories, chosen deterministically: first the episodes (in id
    order) where the first present :data:`CONTRAST_PAIRS` pair differs in success, then in
    final distance, then the first ids."""
    if k <= 0 or "trajectory" not in df.columns:
        return []
    have = df[df["trajectory"].map(lambda s: isinstance(s, str))]
    ids = sorted(have["episode_id"].unique())
    chosen: list[str] = []
    present = set(have["method"])
    pair = next((p for p in CONTRAST_PAIRS if set(p) <= present), None)
    if pair:
        a, b = (have[have["method"] == m].drop_duplicates("episode_id").set_index("episode_id") for m in pair)
        common = sorted(set(a.index) & set(b.index))
        chosen = [e for e in common if bool(a.at[e, "success"]) != bool(b.at[e, "success"])]
        chosen += [e for e in common
                   if e not in chosen and a.at[e, "final_distance"] != b.at[e, "final_distance"]]
        chosen = chosen[:k]
    chosen += [e for e in ids if e not in chosen][: k - len(chosen)]
    return chosen


def _episode_trajectories(run: RunDir, episode_id: str) -> list[tuple[str, dict, pd.Series]]:
    """``(method, trajectory, row)`` of one episode, in table order, rows with trajectories only."""
    d = run.episodes[run.episodes["episode_id"] == episode_id]
    order = full_order if run.task == "full-system" else path_order
    out = []
    for m in order(d["method"].unique()):
        row = d[d["method"] == m].iloc[0]
        t = parse_trajectory(row.get("trajectory"))
        if t is not None and (len(t["states"]) > 1 or t.get("actions")):  # "initial" never moves
            out.append((m, t, row))
    return out


def actions_between(states: list) -> list[int]:
    """Lattice actions that take each state to the next (0 stay, 1 left, 2 right, 3 forward)."""
    out = []
    for (x0, y0, t0), (x1, y1, t1) in zip(states[:-1], states[1:], strict=True):
        if (x0, y0) != (x1, y1):
            out.append(3)
        elif t1 == (t0 + 1) % 4:
            out.append(1)
        elif t1 == (t0 - 1) % 4:
            out.append(2)
        else:
            out.append(0)
    return out


class TopViews:
    """Top views of buildings, made once per building: the first surface seen from above
    coloured by semantic class (:data:`compare.scenes.CLASS_COLORS`), traversable space tinted
    green; (H, W, 3) floats in [0, 1], row ``j`` at ``y = (j + 0.5) * cell``."""

    def __init__(self) -> None:
        self._img: dict[int, np.ndarray] = {}

    def image(self, world) -> np.ndarray:
        from sim.render import topdown_semantic
        from sim.scene import SEMANTIC_CLASSES

        from .scenes import CLASS_COLORS

        seed = int(world.building.seed)
        if seed not in self._img:
            sem = topdown_semantic(world.building, world.lattice.config.cell_m)
            img = np.array([CLASS_COLORS[n] for n in SEMANTIC_CLASSES])[sem]
            free = world.lattice.traversable
            h, w = min(img.shape[0], free.shape[0]), min(img.shape[1], free.shape[1])
            sub = img[:h, :w]
            sub[free[:h, :w]] = sub[free[:h, :w]] * 0.6 + np.array([0.62, 0.86, 0.62]) * 0.4
            self._img[seed] = img
        return self._img[seed]

    def draw(self, ax, world, xy: np.ndarray, margin_m: float = 1.2) -> None:
        """Draw the part of the building around the points ``xy`` (N, 2) world metres."""
        img = self.image(world)
        cell = world.lattice.config.cell_m
        h, w = img.shape[:2]
        x0, y0 = np.floor((xy.min(0) - margin_m) / cell).astype(int)
        x1, y1 = np.ceil((xy.max(0) + margin_m) / cell).astype(int)
        x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
        ax.imshow(img[y0:y1, x0:x1], origin="lower", extent=(x0 * cell, x1 * cell, y0 * cell, y1 * cell),
                  interpolation="nearest")
        ax.set_xlim(x0 * cell, x1 * cell)
        ax.set_ylim(y0 * cell, y1 * cell)
        ax.set_aspect("equal")


def _xy(world, states: list) -> np.ndarray:
    return world.lattice.pose(np.asarray(states, np.int64).reshape(-1, 3))[:, :2]


def _plans(trajs: list[tuple[str, dict, pd.Series]]) -> list[tuple[list, list[str]]]:
    """Distinct plans of an episode's trajectories with the methods that followed each."""
    out: dict[tuple, list[str]] = {}
    for m, t, _ in trajs:
        ps = t.get("plan_states")
        if isinstance(ps, list) and ps:
            out.setdefault(tuple(tuple(int(v) for v in s) for s in ps), []).append(m)
    return [(list(k), v) for k, v in out.items()]


def trajectory_figure(run: RunDir, episode_id: str, world, tops: TopViews, figdir: Path) -> Figure | None:
    """One episode: top view with the plan(s) (dashed) and each method's executed path (offset
    a few cm per method so that they do not hide each other), failed forwards as red crosses,
    collisions as black squares; beside it the distance to the goal, the action profile and
    the policy's pointer ``eta`` over time."""
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.lines import Line2D

    trajs = _episode_trajectories(run, episode_id)
    if not trajs:
        return None
    plans = _plans(trajs)
    colors = dict(zip([m for m, _, _ in trajs], _colors(len(trajs)), strict=True))
    fig = plt.figure(figsize=(14, 6.2))
    gs = fig.add_gridspec(3, 2, width_ratios=(1.15, 1.0), height_ratios=(1, 1, 1))
    ax = fig.add_subplot(gs[:, 0])
    pts = [_xy(world, t["states"]) for _, t, _ in trajs] + [_xy(world, p) for p, _ in plans]
    tops.draw(ax, world, np.concatenate(pts))
    for k, (plan, who) in enumerate(plans):
        p = _xy(world, plan)
        ax.plot(p[:, 0], p[:, 1], ls="--", color="k", lw=1.6, alpha=0.8 - 0.2 * min(k, 2),
                label="plan" if len(plans) == 1 else f"plan of {', '.join(who)}")
        ax.plot(*p[-1], marker="*", ms=16, color="gold", mec="k", zorder=6)
    for k, (m, t, _) in enumerate(trajs):
        off = 0.04 * (k - (len(trajs) - 1) / 2)
        p = _xy(world, t["states"]) + off
        ax.plot(p[:, 0], p[:, 1], color=colors[m], lw=2, label=m, marker=".", ms=4)
        ax.plot(*p[0], marker="o", ms=8, color=colors[m], mec="k", zorder=5)
        fails, colls = _event_steps(t)
        if fails:
            ax.plot(p[fails, 0], p[fails, 1], "x", color="red", ms=9, mew=2.2, zorder=7)
        if colls:
            ax.plot(p[colls, 0], p[colls, 1], "s", mfc="none", mec="k", ms=9, mew=1.5, zorder=7)
    extra = [Line2D([], [], ls="", marker="x", color="red", mew=2, label="failed forward"),
             Line2D([], [], ls="", marker="s", mfc="none", mec="k", label="collision")]
    ax.legend(handles=ax.get_legend_handles_labels()[0] + extra, fontsize=7, loc="best")
    ax.set_title(f"{run.label}: episode {episode_id} (building {int(trajs[0][2]['building_seed'])})"
                 if "building_seed" in trajs[0][2] else f"{run.label}: episode {episode_id}", fontsize=10)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")

    ad = fig.add_subplot(gs[0, 1])
    for m, t, _ in trajs:
        d = t.get("distance")
        if isinstance(d, list) and d:
            ad.plot(np.arange(len(d)), _series(d), color=colors[m], label=m, marker=".")
    ad.axhline(SUCCESS_ACTIONS, color="k", ls=":", lw=1)
    ad.set_ylabel("distance to goal")
    ad.grid(alpha=0.3)

    aa = fig.add_subplot(gs[1, 1], sharex=ad)
    rows = [("plan", actions_between(plans[0][0]) if plans else [], None)]
    rows += [(m, [int(a) for a in t.get("actions") or []], t) for m, t, _ in trajs]
    T = max([len(a) for _, a, _ in rows] + [1])
    grid = np.full((len(rows), T), np.nan)
    for i, (_, acts, _) in enumerate(rows):
        grid[i, : len(acts)] = acts[:T]
    aa.imshow(np.ma.masked_invalid(grid), cmap=ListedColormap(ACTION_COLORS), vmin=-0.5, vmax=3.5,
              aspect="auto", interpolation="nearest", extent=(-0.5, T - 0.5, len(rows) - 0.5, -0.5))
    for i, (_, _, t) in enumerate(rows):
        if t is not None:
            fails, colls = _event_steps(t, states=False)
            aa.plot(fails, [i] * len(fails), "x", color="red", ms=6, mew=1.8)
            aa.plot(colls, [i] * len(colls), "s", mfc="none", mec="k", ms=6)
    aa.set_yticks(range(len(rows)))
    aa.set_yticklabels([r[0] for r in rows], fontsize=7)
    aa.legend(handles=[Line2D([], [], ls="", marker="s", color=c, label=n)
                       for c, n in zip(ACTION_COLORS, ACTION_NAMES, strict=True)],
              fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, 1.25), frameon=False)

    ae = fig.add_subplot(gs[2, 1], sharex=ad)
    etas = [(m, t["eta"]) for m, t, _ in trajs if isinstance(t.get("eta"), list) and t["eta"]]
    for m, eta in etas:
        ae.plot(np.arange(len(eta)), _series(eta), color=colors[m], label=m, marker=".")
    if etas:
        ae.legend(fontsize=7)
    else:
        ae.text(0.5, 0.5, "no method recorded a pointer (eta)", ha="center", va="center",
                transform=ae.transAxes, fontsize=9, color="0.4")
    ae.set_ylabel("pointer eta")
    ae.set_xlabel("time step")
    ae.grid(alpha=0.3)
    fig.tight_layout()
    path = save_figure(fig, figdir, f"trajectory-{run.label}-{_slug(episode_id)}")
    return Figure(path, f"{run.label}, episode {episode_id}: plan (dashed, goal star) and executed paths "
                        f"(start circles) on the top view; red crosses: failed forwards; black squares: "
                        f"collisions. Right: distance to the goal, actions per step (plan first), and the "
                        f"learned policy's pointer eta.")


def _event_steps(t: dict, *, states: bool = True) -> tuple[list[int], list[int]]:
    """Steps with a failed forward and with a collision (indices into the actions; the agent is
    at ``states[step]`` when it happens)."""
    acts = t.get("actions") or []
    ff = t.get("forward_failed") or []
    col = t.get("collided") or []
    n = len(t["states"]) if states else len(acts)
    fails = [i for i, (a, f) in enumerate(zip(acts, ff, strict=False)) if f and int(a) == 3 and i < n]
    colls = [i for i, c in enumerate(col) if c and i < n]
    return fails, colls


# --------------------------------------------------------------------------- figure (5): GIFs


def _gif_writer(fps: int):
    """A :class:`matplotlib.animation.PillowWriter` whose frames are quantized to an adaptive
    64-colour palette without dithering: much smaller GIFs, and no dither noise flickering
    between frames."""
    from matplotlib.animation import PillowWriter
    from PIL import Image

    class Writer(PillowWriter):
        def grab_frame(self, **savefig_kwargs):
            super().grab_frame(**savefig_kwargs)
            self._frames[-1] = self._frames[-1].convert("RGB").quantize(64, dither=Image.Dither.NONE)

    return Writer(fps=fps)


def episode_gif(run: RunDir, episode_id: str, world, tops: TopViews, path: Path, *,
                resolution: int = 96, max_frames: int = 21) -> Figure | None:
    """An animated GIF: the top view with the paths so far beside the first-person views of up
    to two methods (the contrast pair when present), rendered at the true states. Kept under
    :data:`GIF_MAX_BYTES` by dropping frames and resolution. None when nothing moved."""
    plt = _plt()
    trajs = [x for x in _episode_trajectories(run, episode_id) if len(x[1]["states"]) > 1]
    if not trajs:
        return None
    names = [m for m, _, _ in trajs]
    pair = next((p for p in CONTRAST_PAIRS if set(p) <= set(names)), None)
    trajs = [x for x in trajs if x[0] in pair] if pair else trajs[:2]
    states = {m: np.asarray(t["states"], np.int64).reshape(-1, 3) for m, t, _ in trajs}
    views = {m: world.renderer.render(world.lattice.pose(s), resolution, depth=False).rgb
             for m, s in states.items()}
    n = max(len(s) for s in states.values())
    colors = _colors(len(trajs))
    plans = _plans(trajs)
    for shrink in (1, 2, 3):
        stride = max(1, math.ceil(n / max_frames)) * shrink
        frames = list(range(0, n, stride)) + ([n - 1] if (n - 1) % stride else [])
        fig, axes = plt.subplots(1, 1 + len(trajs), figsize=(3.4 + 2.3 * len(trajs), 2.7),
                                 gridspec_kw={"width_ratios": [1.5] + [1.0] * len(trajs)})
        top = axes[0]
        xy = {m: _xy(world, s) for m, s in states.items()}
        tops.draw(top, world, np.concatenate(list(xy.values()) + [_xy(world, p) for p, _ in plans]))
        for p, _ in plans:
            q = _xy(world, p)
            top.plot(q[:, 0], q[:, 1], "k--", lw=1)
        lines = [top.plot([], [], color=c, lw=2)[0] for c in colors]
        dots = [top.plot([], [], "o", color=c, mec="k", ms=6)[0] for c in colors]
        top.set_xticks([])
        top.set_yticks([])
        ims = []
        for ax, (m, _, _) in zip(axes[1:], trajs, strict=True):
            ims.append(ax.imshow(views[m][0]))
            ax.set_axis_off()
        fig.tight_layout()
        writer = _gif_writer(fps=4)
        with writer.saving(fig, str(path), dpi=72 if shrink == 1 else 56):
            for f in frames:
                for k, (m, t, _) in enumerate(trajs):
                    i = min(f, len(xy[m]) - 1)
                    lines[k].set_data(xy[m][: i + 1, 0], xy[m][: i + 1, 1])
                    dots[k].set_data([xy[m][i, 0]], [xy[m][i, 1]])
                    ims[k].set_data(views[m][i])
                    a = (t.get("actions") or [])
                    act = ACTION_NAMES[int(a[i])] if i < len(a) and 0 <= int(a[i]) < 4 else "end"
                    axes[k + 1].set_title(f"{m}  t={i}  {act}", fontsize=8, color=colors[k])
                top.set_title(f"episode {episode_id}", fontsize=8)
                writer.grab_frame()
        plt.close(fig)
        if path.stat().st_size <= GIF_MAX_BYTES:
            break
    who = " and ".join(m for m, _, _ in trajs)
    return Figure(f"figures/{path.name}", f"{run.label}, episode {episode_id}: top view with the paths so "
                                          f"far (plan dashed) and the first-person views of {who} at "
                                          f"their true states.")


# --------------------------------------------------------------------------- figure (4): localization maps


def _contribution(maps: dict[str, np.ndarray]) -> np.ndarray | None:
    """Contribution weights as (N, H, W) (accepting (H, W, N) too)."""
    c = maps.get("contribution")
    if c is None:
        return None
    n = len(maps["ref_poses"]) if "ref_poses" in maps else None
    q = maps.get("quality")
    hw = q.shape[1:] if q is not None else None
    if (n is not None and c.shape[0] == n and c.shape[-1] != n) or (hw is not None and c.shape[1:] == hw):
        return c
    if (n is not None and c.shape[-1] == n) or (hw is not None and c.shape[:2] == hw):
        return np.moveaxis(c, -1, 0)
    return c


def localization_figures(sw: SweepDir, figdir: Path, max_refs: int = 8) -> list[Figure]:
    """Feature-synthesis quality by orientation, and the reference images' contribution maps
    (the dominant reference per cell, then the first ``max_refs`` references); reference
    poses as arrows. Maps are (H, W) with rows along +y over ``extent``."""
    plt = _plt()
    maps = sw.maps or {}
    ext = maps.get("extent")
    q = maps.get("quality")
    shape = (q.shape[1:] if q is not None else _contribution(maps).shape[1:])
    xmin, ymin, xmax, ymax = (ext.astype(float) if ext is not None else (0.0, 0.0, shape[1], shape[0]))
    extent = (xmin, xmax, ymin, ymax)
    refs = maps.get("ref_poses")
    seed = f", building {int(maps['building_seed'])}" if "building_seed" in maps else ""
    out = []

    def arrows(ax, highlight: int | None = None):
        if refs is None:
            return
        for i, (x, y, yaw) in enumerate(np.asarray(refs, float).reshape(-1, 3)[:, :3]):
            ax.arrow(x, y, 0.5 * np.cos(yaw), 0.5 * np.sin(yaw), width=0.05, head_width=0.25,
                     color="red" if i == highlight else "w", ec="k", lw=0.4, length_includes_head=True)

    if q is not None:
        k = q.shape[0]
        fig, axes = plt.subplots(1, k, figsize=(3.2 * k + 1, 3.0), squeeze=False, layout="constrained")
        vmin, vmax = float(np.nanmin(q)), float(np.nanmax(q))
        for i, ax in enumerate(axes[0]):
            im = ax.imshow(q[i], origin="lower", extent=extent, vmin=vmin, vmax=vmax, cmap="viridis")
            arrows(ax)
            ax.set_title(f"orientation {i} ({90 * i} deg)" if k == 4 else f"map {i}", fontsize=9)
        fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="synthesis quality")
        out.append(Figure(save_figure(fig, figdir, f"localization-quality-{sw.label}"),
                          f"Feature-synthesis quality by orientation ({sw.label}{seed}); arrows: reference "
                          f"image poses."))
    c = _contribution(maps)
    if c is not None:
        shown = list(range(min(max_refs, c.shape[0])))
        cols = min(5, len(shown) + 1)
        nrow = math.ceil((len(shown) + 1) / cols)
        fig, axes = plt.subplots(nrow, cols, figsize=(3.2 * cols, 3.2 * nrow), squeeze=False)
        flat = axes.ravel()
        dom = np.argmax(c, axis=0).astype(float)
        dom[~np.isfinite(c).any(0) | (np.nansum(np.abs(c), 0) == 0)] = np.nan
        flat[0].imshow(dom, origin="lower", extent=extent, cmap="tab20", interpolation="nearest")
        flat[0].set_title("dominant reference", fontsize=9)
        arrows(flat[0])
        for ax, i in zip(flat[1:], shown, strict=False):
            ax.imshow(c[i], origin="lower", extent=extent, cmap="magma")
            arrows(ax, highlight=i)
            ax.set_title(f"reference {i}", fontsize=9)
        for ax in flat[len(shown) + 1:]:
            ax.set_axis_off()
        fig.tight_layout()
        out.append(Figure(save_figure(fig, figdir, f"localization-contribution-{sw.label}"),
                          f"Reference-image contribution maps ({sw.label}{seed}): the reference with the "
                          f"largest weight per cell, then the weights of references 0-{shown[-1]} "
                          f"(red arrow: that reference)." if shown else "Reference-image contributions."))
    return out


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


# --------------------------------------------------------------------------- sections


def provenance_blocks(inputs: Inputs, given: list[str]) -> list[Block]:
    """Where every number comes from: one row per input, then the package versions."""
    rows = []
    for r in inputs.runs:
        s = r.summary
        rows.append((r.label, "run", str(r.path), r.task, r.setting, str(s.get("split", "")),
                     str(s.get("episodes", "")), str(s.get("git_commit") or "unknown")))
    for sw in inputs.sweeps:
        d = sw.doc
        rows.append((sw.label, "sweep", str(sw.path), f"{sw.name} sweep", f"{d['axis']}: "
                     + ", ".join(_g(v) if _is_num(v) else str(v) for v in d["values"]),
                     str(d["config"].get("split", "")) if isinstance(d.get("config"), dict) else "",
                     "", str(d.get("git_commit") or "unknown")))
    vers: dict[str, list[str]] = {}
    for label, doc in [(r.label, r.summary) for r in inputs.runs] + [(s.label, s.doc) for s in inputs.sweeps]:
        v = doc.get("versions")
        line = ", ".join(f"{k} {v[k]}" for k in v) if isinstance(v, dict) and v else "not recorded"
        vers.setdefault(line, []).append(label)
    items = tuple(f"Versions ({', '.join(labels)}): {line}" for line, labels in vers.items())
    return [Heading(2, "Provenance"),
            Para("Inputs: " + ", ".join(given) + "."),
            Table(("Input", "Kind", "Path", "Task", "Setting", "Split", "Episodes", "Git commit"),
                  tuple(rows)),
            Bullets(items)]


def table_blocks(inputs: Inputs) -> tuple[list[Block], list[str]]:
    """Markdown/HTML blocks and LaTeX tables for path following, the full system and long paths."""
    blocks: list[Block] = []
    tex: list[str] = []
    by_task = {t: [r for r in inputs.runs if r.task == t] for t in TASK_ORDER}
    titles = {"path-following": ("Path following (Table 1)", "tab:path-following"),
              "full-system": ("Full system (Table 2)", "tab:full-system"),
              "long": ("Long paths", "tab:long")}
    for task, runs in by_task.items():
        if not runs:
            continue
        title, label = titles[task]
        rows = full_rows(runs) if task == "full-system" else path_rows(runs)
        cap = _caption(runs, title.split(" (")[0])
        blocks += [Heading(2, title), Para(cap), Table(tuple(MD_HEADER), tuple(map(tuple, md_rows(rows))))]
        tex.append(latex_table(rows, cap, label))
        if task == "full-system":
            for r in _by_setting(runs):
                header, body = success_grid(r)
                if body:
                    blocks += [Para(f"Success (%) with the mean final distance in parentheses, by "
                                    f"planner and executor ({r.label})."),
                               Table(tuple(header), tuple(map(tuple, body)))]
                    tex.append(latex_grid(r, f"tab:full-system-grid-{_slug(r.label)}"))
    return blocks, tex


# --------------------------------------------------------------------------- output folder


def _check_out(out: Path, resolved: list[str]) -> None:
    """Refuse an ``--out`` that is a file or holds anything but a report of the same inputs."""
    if out.exists() and not out.is_dir():
        raise _error(f"--out {out} is a file; expected a new or empty directory (or a report of the "
                     f"same inputs)")
    if not out.is_dir() or not any(out.iterdir()):
        return
    meta = out / "report.json"
    try:
        prev = json.loads(meta.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        raise _error(f"--out {out} already holds files that are not a compare report; choose a new or "
                     f"empty directory") from None
    if not isinstance(prev, dict) or prev.get("inputs_resolved") != resolved:
        raise _error(f"--out {out} holds a report of other inputs; choose another directory")


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _move_into_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` by ``tmp`` (an old report of the same inputs is removed after the move)."""
    tmp.chmod(0o777 & ~_umask())  # mkdtemp made it 0700
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, out)


# --------------------------------------------------------------------------- the report


def _worlds(cache):
    """A loader of worlds by (seed, config), keeping the last one only."""
    from sim.world import load_world

    held: dict[tuple, Any] = {}

    def get(seed: int, cfg):
        key = (int(seed), repr(cfg))
        if key not in held:
            held.clear()
            held[key] = load_world(int(seed), cfg, cache=cache)
        return held[key]

    return get


def _figure_blocks(inputs: Inputs, figdir: Path, episodes_per_figure: int, gif: bool, cache) -> list[Block]:
    """Every figure section: sweeps, long paths, localization maps, trajectories and GIFs."""
    blocks: list[Block] = []
    if inputs.sweeps:
        blocks.append(Heading(2, "Factored experiments (sweeps)"))
        for sw in inputs.sweeps:
            blocks += [Heading(3, f"{sw.name} sweep ({sw.label})"), sweep_table(sw.doc),
                       sweep_figure(sw, figdir)]
            cs = crossovers(sw.doc)
            if cs:
                blocks.append(Para("Crossover: " + "; ".join(
                    f"{lab} at {sw.doc['axis']} = {_g(x)}" if x is not None else f"{lab}: none in the range"
                    for lab, x in cs) + "."))
    longs = [r for r in inputs.runs if r.task == "long"]
    if longs:
        blocks.append(Heading(2, "Long paths: distribution of the final distance"))
        blocks += [long_distance_figure(r, figdir) for r in longs]
    loc = [s for s in inputs.sweeps if s.name == "localization" or s.maps is not None]
    if loc:
        blocks.append(Heading(2, "Localization maps"))
        for sw in loc:
            if sw.maps is None:
                blocks.append(Para(f"{sw.label}: no localization_maps.npz, so no quality or "
                                   f"contribution maps."))
            else:
                blocks += localization_figures(sw, figdir)
    blocks += _trajectory_blocks(inputs, figdir, episodes_per_figure, gif, cache)
    return blocks


def _trajectory_blocks(inputs: Inputs, figdir: Path, k: int, gif: bool, cache) -> list[Block]:
    blocks: list[Block] = [Heading(2, "Trajectories")]
    world_of = _worlds(cache)
    tops = TopViews()
    gifs = 0
    any_run = False
    for r in sorted(inputs.runs, key=lambda r: TASK_ORDER.index(r.task)):
        chosen = choose_episodes(r.episodes, k)
        if not chosen or "building_seed" not in r.episodes.columns:
            continue
        rows = r.episodes.drop_duplicates("episode_id").set_index("episode_id")
        for e in chosen:
            world = world_of(rows.at[e, "building_seed"], r.world_config)
            fig = trajectory_figure(r, e, world, tops, figdir)
            if fig is None:
                continue
            any_run = True
            blocks.append(fig)
            if gif and gifs < MAX_GIFS:
                g = episode_gif(r, e, world, tops, figdir / f"episode-{r.label}-{_slug(e)}.gif")
                if g is not None:
                    blocks.append(g)
                    gifs += 1
    if not any_run:
        reason = ("--episodes-per-figure is 0" if k <= 0 else
                  "no run recorded trajectories" if inputs.runs else "no run directory was given")
        blocks.append(Para(f"No trajectory pictures: {reason}."))
    return blocks


def report(dirs: Sequence[str | Path], out: str | Path, *, episodes_per_figure: int = 3, gif: bool = True,
           cache=None) -> dict:
    """Write the report of run and sweep directories ``dirs`` into ``out``; returns what
    ``report.json`` holds (inputs, files written, figures). ``cache``: the
    :class:`sim.cache.Cache` worlds are loaded from (default: the default cache)."""
    if episodes_per_figure < 0:
        raise _error(f"--episodes-per-figure {episodes_per_figure} must be >= 0")
    given = [str(d) for d in dirs]
    inputs = load_inputs(dirs)
    out = Path(out)
    resolved = [str(r.path.resolve()) for r in inputs.runs] + [str(s.path.resolve()) for s in inputs.sweeps]
    _check_out(out, resolved)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        figdir = tmp / "figures"
        figdir.mkdir()
        tables, tex = table_blocks(inputs)
        blocks: list[Block] = [Heading(1, "Navigation comparison report"), *provenance_blocks(inputs, given),
                               *tables, *_figure_blocks(inputs, figdir, episodes_per_figure, gif, cache),
                               Heading(2, "Where geometry breaks"), Bullets(tuple(geometry_breaks(inputs)))]
        (tmp / "tables.tex").write_text("% compare report: booktabs tables (\\usepackage{booktabs})\n\n"
                                        + "\n".join(tex) if tex else "% compare report: no run tables\n")
        (tmp / "report.md").write_text(render_markdown(blocks))
        (tmp / "report.html").write_text(render_html(blocks, tmp))
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file()) + ["report.json"]
        doc = {"report_version": REPORT_VERSION, "inputs": given, "inputs_resolved": resolved,
               "runs": [r.label for r in inputs.runs], "sweeps": [s.label for s in inputs.sweeps],
               "figures": [b.path for b in blocks if isinstance(b, Figure)], "files": sorted(files)}
        (tmp / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
        _move_into_place(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return {**doc, "out": str(out)}


# --------------------------------------------------------------------------- command line


def _count(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--episodes-per-figure {s!r} is not an integer") from None
    if not 0 <= v <= 100:
        raise argparse.ArgumentTypeError(f"--episodes-per-figure {v} is out of range [0, 100]")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``compare report`` arguments."""
    parser.add_argument("dirs", nargs="+", type=Path, metavar="DIR",
                        help="run directories (summary.json), their parent (--task all) or sweep "
                             "directories (sweep.json)")
    parser.add_argument("--out", type=Path, required=True, help="report directory to create")
    parser.add_argument("--episodes-per-figure", type=_count, default=3,
                        help="episodes with trajectory pictures per run (default 3)")
    parser.add_argument("--gif", action=argparse.BooleanOptionalAction, default=True,
                        help="animated GIFs of a few episodes (default on)")


def cmd(args) -> int:
    """``compare report``: write the report and print what was written."""
    from sim.cache import Cache

    doc = report(args.dirs, args.out, episodes_per_figure=args.episodes_per_figure, gif=args.gif,
                 cache=Cache(getattr(args, "cache_dir", None)))
    print(f"wrote {args.out}: report.md, report.html, tables.tex, report.json and "
          f"{len(doc['figures'])} figure(s) in figures/")
    return 0
