"""`compare report` of a ``compare targets`` directory: the paper's tables (Markdown, HTML and
booktabs LaTeX), the bars, and a figure of Table 1 (success by memory setting, intervals as
whiskers, the rows every setting shares as lines)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..paper_tables import bar_value as _fmt
from ..paper_tables import caption, cells
from .document import Block, Figure, Heading, Para, Table
from .figures import _colors, _plt, save_figure
from .format import _latex_escape
from .load import TargetsDir

FIGURE_METHODS: tuple[str, ...] = ("learned-action", "gru", "nearest-neighbor", "ours-paper", "ours")
"""Table 1's per-setting rows drawn as bars, in this order."""
SHARED_LINES: tuple[str, ...] = ("open-loop", "oracle")
"""Table 1's rows that hold for every setting, drawn as horizontal lines."""


def _bars_table(doc: dict) -> Table:
    rows = []
    for b in doc.get("targets", []):
        pct = b.get("pct", not str(b["kind"]).startswith("AP"))
        ci = "-" if b["ci95"] is None else f"[{_fmt(b['ci95'][0], pct)}, {_fmt(b['ci95'][1], pct)}]"
        sig = "-" if "significant" not in b else ("yes" if b["significant"] else "no")
        thr = "-" if b["threshold"] is None else _fmt(b["threshold"], pct)
        rows.append((b["target"], _fmt(b["value"], pct), ci, sig, thr, b["status"]))
    return Table(("Target", "Measured", "95% CI", "Significant", "Bar", "Status"), tuple(rows))


def table1_figure(t: TargetsDir, figdir: Path) -> Figure | None:
    """Success per memory setting, one bar per policy with its interval, the shared rows as
    horizontal lines; None without per-setting rows."""
    table = (t.doc.get("tables") or {}).get("path-following") or {}
    rows = table.get("rows") or []
    settings = [s for s in table.get("settings", []) if any(r["setting"] == s for r in rows)]
    methods = [m for m in FIGURE_METHODS if any(r["method"] == m for r in rows)]
    if not settings or not methods:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    w = 0.8 / len(methods)
    x = np.arange(len(settings), dtype=float)
    colors = _colors(len(methods) + len(SHARED_LINES))
    for k, m in enumerate(methods):
        by = {r["setting"]: r for r in rows if r["method"] == m}
        v = np.array([100 * by[s]["success_rate"] if s in by else np.nan for s in settings])
        lo = np.array([100 * by[s]["success_ci95"][0] if s in by else np.nan for s in settings])
        hi = np.array([100 * by[s]["success_ci95"][1] if s in by else np.nan for s in settings])
        label = next(r["label"] for r in rows if r["method"] == m)
        ax.bar(x - 0.4 + (k + 0.5) * w, v, w, yerr=np.vstack([v - lo, hi - v]), capsize=2,
               color=colors[k], label=label)
    for j, m in enumerate(SHARED_LINES):
        r = next((r for r in rows if r["method"] == m), None)
        if r is not None:
            ax.axhline(100 * r["success_rate"], ls="--", lw=1, color=colors[len(methods) + j],
                       label=f"{r['label']} (any setting)")
    ax.set_xticks(x, settings)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.set_title(f"Path following on {t.doc.get('split', '?')} (95% intervals: buildings, then episodes)",
                 fontsize=9)
    ax.legend(fontsize=7, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.08), frameon=False)
    fig.tight_layout()
    return Figure(save_figure(fig, figdir, f"targets-{t.label}-table1"),
                  "Success by memory setting: each policy's bar with its 95% interval; the dashed lines "
                  "are the rows that read no reference images.")


def latex(t: TargetsDir) -> list[str]:
    """One booktabs table per paper table of ``t`` (``\\usepackage{booktabs}``)."""
    out = []
    cap = caption(t.doc.get("bootstrap"))
    for key, title, header, rows in cells(t.doc.get("tables") or {}):
        lines = [r"\begin{table}", r"\centering", r"\footnotesize",
                 rf"\caption{{{_latex_escape(title + '. ' + cap)}}}",
                 rf"\label{{tab:targets-{t.label}-{key}}}",
                 r"\begin{tabular}{ll" + "r" * (len(header) - 2) + "}", r"\toprule",
                 " & ".join(_latex_escape(h) for h in header) + r" \\", r"\midrule"]
        lines += [" & ".join(_latex_escape(c) for c in r) + r" \\" for r in rows]
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
        out.append("\n".join(lines))
    return out


def blocks(t: TargetsDir, figdir: Path) -> list[Block]:
    """The section of one targets directory: where it comes from, its tables, the figure, the bars."""
    d = t.doc
    out: list[Block] = [Heading(2, f"The paper's tables ({t.label}: split {d.get('split')}, "
                                   f"{d.get('episodes')} episodes a row)"),
                        Para(caption(d.get("bootstrap")))]
    for _key, title, header, rows in cells(d.get("tables") or {}):
        out += [Heading(3, title), Table(tuple(header), tuple(map(tuple, rows)))]
    if not d.get("tables"):
        out.append(Para("This targets file records no tables (written before `compare targets` kept "
                        "them); its bars follow."))
    fig = table1_figure(t, figdir)
    if fig is not None:
        out.append(fig)
    out += [Heading(3, "The bars"), _bars_table(d)]
    return out
