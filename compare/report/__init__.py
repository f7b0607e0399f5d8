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
:class:`compare.errors.ReportError` with one line naming the path and what was expected, before
anything is written. The report is built in a temporary folder beside ``REPORT`` and moved
into place at the end, so an interrupted run leaves no half-written report. The same inputs
give the same ``report.md`` and ``tables.tex`` bytes.

Conventions: distances are geodesic distances to the goal in lattice actions; success is a
final distance of at most :data:`sim.metrics.SUCCESS_ACTIONS` actions; rates are shown in
percent; top views have world x to the right and y up (metres).

The package, one module per part: :mod:`~compare.report.load` (the inputs),
:mod:`~compare.report.tables`, :mod:`~compare.report.document` (blocks, Markdown and HTML),
:mod:`~compare.report.figures`, :mod:`~compare.report.diagnostics` (where geometry breaks)
and :mod:`~compare.report.build` (:func:`report`); ``compare report`` itself is
:mod:`compare.commands.report`.
"""

from __future__ import annotations

from ..errors import ReportError
from .build import MAX_GIFS, REPORT_VERSION, provenance_blocks, report, table_blocks
from .diagnostics import geometry_breaks, method_breaks, plan_breaks, sweep_breaks
from .document import HTML_STYLE, Block, Bullets, Figure, Heading, Para, Table, render_html, render_markdown
from .figures import (
    ACTION_COLORS,
    ACTION_NAMES,
    CONTRAST_PAIRS,
    GIF_MAX_BYTES,
    TopViews,
    actions_between,
    choose_episodes,
    crossovers,
    episode_gif,
    localization_figures,
    long_distance_figure,
    parse_trajectory,
    save_figure,
    sweep_figure,
    sweep_table,
    trajectory_figure,
)
from .load import SUMMARY_KEYS, TASK_ORDER, Inputs, RunDir, SweepDir, load_inputs, load_run, load_sweep
from .tables import (
    EXECUTOR_LABELS,
    EXECUTORS,
    IMAGE_FREE,
    MD_HEADER,
    NO_NOISE,
    PATH_LABELS,
    PATH_METHODS,
    PATH_SETTING_ORDER,
    PLANNER_LABELS,
    PLANNERS,
    Row,
    full_order,
    full_rows,
    latex_grid,
    latex_table,
    md_rows,
    method_label,
    path_order,
    path_rows,
    success_grid,
)

__all__ = [
    "ACTION_COLORS", "ACTION_NAMES", "Block", "Bullets", "CONTRAST_PAIRS", "EXECUTORS",
    "EXECUTOR_LABELS", "Figure", "GIF_MAX_BYTES", "HTML_STYLE", "Heading", "IMAGE_FREE", "Inputs",
    "MAX_GIFS", "MD_HEADER", "NO_NOISE", "PATH_LABELS", "PATH_METHODS", "PATH_SETTING_ORDER", "PLANNERS",
    "PLANNER_LABELS", "Para", "REPORT_VERSION", "ReportError", "Row", "RunDir", "SUMMARY_KEYS",
    "SweepDir", "TASK_ORDER", "Table", "TopViews", "actions_between", "choose_episodes", "crossovers",
    "episode_gif", "full_order", "full_rows", "geometry_breaks", "latex_grid", "latex_table",
    "load_inputs", "load_run", "load_sweep", "localization_figures", "long_distance_figure", "md_rows",
    "method_breaks", "method_label", "parse_trajectory", "path_order", "path_rows", "plan_breaks",
    "provenance_blocks", "render_html", "render_markdown", "report", "save_figure", "success_grid",
    "sweep_breaks", "sweep_figure", "sweep_table", "table_blocks", "trajectory_figure",
]
