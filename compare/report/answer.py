"""`compare report`'s "Where learning wins" section (issue 43): per swept axis, the learned and
the classical pipeline with their intervals, the crossover marked with its interval, and one
generated sentence; then every pair's crossover as a table (and both in ``tables.tex``).

It reads only what a path-following sweep's ``sweep.json`` records: the methods' means and
intervals and the ``crossovers`` :mod:`compare.crossover` computed from the runs' episodes,
so a report of shipped sweep files needs no episode data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..crossover import CrossoverConfig
from ..errors import SweepError
from ..sweep import sweep_crossovers
from .document import Block, Figure, Heading, Para, Table
from .figures import _colors, _plt, _series, save_figure
from .format import _g
from .load import Inputs, SweepDir, _slug
from .tables import _latex_escape

AXIS_TITLE = {"images": "Registered images", "p_fail": "Forward failure probability",
              "texture_richness": "Texture richness", "texture_repetition": "Texture repetition"}


def _main_pair(doc: dict) -> dict | None:
    """The sweep's learned-against-classical pair (its ``crossover`` reference and challenger),
    else its first pair."""
    pairs = (doc.get("crossovers") or {}).get("pairs") or []
    c = doc.get("crossover") or {}
    want = {c.get("reference"), c.get("challenger")}
    return next((p for p in pairs if {p["a"], p["b"]} == want), pairs[0] if pairs else None)


def _interval_text(p: dict) -> str:
    if not p.get("reached") or p.get("ci95") is None:
        return f"not reached in [{_g(p['range'][0])}, {_g(p['range'][1])}]"
    lo, hi = p["ci95"]
    lo_t = f"<= {_g(p['range'][0])}" if p["lower_censored"] else _g(lo)
    hi_t = f"> {_g(p['range'][1])}" if p["upper_censored"] else _g(hi)
    return f"{_g(p['crossover'])} [{lo_t}, {hi_t}]"


def answer_figure(sw: SweepDir, pair: dict, figdir: Path) -> Figure:
    """The pair's two curves with their 95% bands against the axis, the crossover dashed and its
    interval shaded grey (to the axis's edge where the interval is censored there)."""
    plt = _plt()
    doc = sw.doc
    x = np.asarray(doc["values"], float)
    fig, ax = plt.subplots(figsize=(5.6, 3.8))
    colors = dict(zip((pair["a"], pair["b"]), _colors(2), strict=True))
    for m in (pair["a"], pair["b"]):
        ax.plot(x, _series(doc["methods"][m]), marker="o", label=m, color=colors[m])
        ci = (doc.get("ci95") or {}).get(m)
        if ci:
            lo = _series([c[0] if c else None for c in ci])
            hi = _series([c[1] if c else None for c in ci])
            ax.fill_between(x, lo, hi, color=colors[m], alpha=0.18, linewidth=0)
    if pair.get("reached"):
        lo, hi = pair["ci95"]
        left = x[0] if pair["lower_censored"] else lo
        right = x[-1] if pair["upper_censored"] else hi
        ax.axvspan(left, right, color="0.6", alpha=0.25, linewidth=0, label="crossover interval")
        ax.axvline(pair["crossover"], color="k", ls="--", lw=1, label=f"crossover {_g(pair['crossover'])}")
    if doc["axis"] == "images":
        ax.set_xscale("log")
        ax.set_xticks(x)
        ax.set_xticklabels([_g(v) for v in x])
        ax.minorticks_off()
    ax.set_xlabel(AXIS_TITLE.get(doc["axis"], doc["axis"]))
    ax.set_ylabel(str(doc.get("metric", "metric")).replace("_", " "))
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{pair['a']} vs {pair['b']} ({sw.label})", fontsize=10)
    fig.tight_layout()
    path = save_figure(fig, figdir, f"answer-{sw.label}")
    cap = (f"{pair['a']} and {pair['b']} against {AXIS_TITLE.get(doc['axis'], doc['axis']).lower()} "
           f"({sw.label}); shaded bands: 95% intervals (buildings, then episodes); dashed: the crossover, "
           f"grey: its 95% interval.")
    return Figure(path, cap)


def _pair_rows(doc: dict) -> list[tuple[str, ...]]:
    rows = []
    for p in (doc.get("crossovers") or {}).get("pairs") or []:
        sig = [_g(v) for v, s in zip(p["values"], p["significant"], strict=True) if s]
        frac = "-" if p.get("reached_fraction") is None else f"{100 * p['reached_fraction']:.0f}%"
        rows.append((f"{p['a']} vs {p['b']}", p["leader"] or "level", _interval_text(p), frac,
                     ", ".join(sig) or "none"))
    return rows


PAIR_HEADER = ("Pair", "Leads at the start", "Crossover [95% interval]", "Resamples crossing",
               "Significant at")


def _with_crossovers(sw: SweepDir) -> SweepDir:
    """``sw`` with its ``crossovers``: a path-following sweep written before they were recorded
    gets them from its runs' episodes where those are there."""
    doc = sw.doc
    if doc.get("crossovers") or doc.get("sweep") != "path-following":
        return sw
    seed = int((doc.get("config") or {}).get("seed", 0))
    try:
        got = sweep_crossovers(sw.path, config=CrossoverConfig(seed=seed))
    except SweepError:
        return sw
    return SweepDir(sw.path, sw.label, {**doc, "crossovers": got}, sw.maps)


def blocks(inputs: Inputs, figdir: Path) -> tuple[list[Block], list[str]]:
    """The section's blocks and its LaTeX (a figure and a table per sweep); none without a sweep
    that carries crossovers (or, written before they were recorded, the runs to compute them)."""
    sweeps = [sw for sw in map(_with_crossovers, inputs.sweeps)
              if (sw.doc.get("crossovers") or {}).get("pairs")]
    if not sweeps:
        return [], []
    out: list[Block] = [Heading(2, "Where learning wins"),
                        Para("Per swept axis: the learned and the classical pipeline, where one overtakes "
                             "the other, with a 95% interval from a bootstrap over buildings, then episodes "
                             "(the same draws for both, so the pair stays paired). A crossover is the first "
                             "axis value where the method behind at the start draws level or goes ahead, "
                             "interpolated between the grid values (in log images on the images axis).")]
    tex: list[str] = []
    for sw in sweeps:
        doc = sw.doc
        pair = _main_pair(doc)
        title = AXIS_TITLE.get(doc["axis"], doc["axis"])
        fig = answer_figure(sw, pair, figdir)
        rows = _pair_rows(doc)
        out += [Heading(3, f"{title} ({sw.label})"), Para(pair["sentence"]), fig,
                Table(PAIR_HEADER, tuple(rows))]
        tex += [_latex_figure(fig, pair), _latex_pairs(sw, rows)]
    return out, tex


def _latex_figure(fig: Figure, pair: dict) -> str:
    pdf = fig.path.removesuffix(".png") + ".pdf"
    said = _latex_escape(pair["sentence"].replace("`", ""))
    return "\n".join([r"\begin{figure}[t]", r"\centering", rf"\includegraphics[width=0.8\linewidth]{{{pdf}}}",
                      rf"\caption{{{_latex_escape(fig.caption)} {said}}}",
                      rf"\label{{fig:{Path(fig.path).stem}}}", r"\end{figure}", ""])


def _latex_pairs(sw: SweepDir, rows: list[tuple[str, ...]]) -> str:
    lines = [r"\begin{table}[t]", r"\centering", r"\small",
             rf"\caption{{Crossovers of every pair of methods against {_latex_escape(sw.doc['axis'])} "
             rf"({_latex_escape(sw.label)}), with 95\% intervals over buildings, then episodes.}}",
             rf"\label{{tab:crossovers-{_slug(sw.label)}}}", r"\begin{tabular}{lllrl}", r"\toprule",
             " & ".join(_latex_escape(h) for h in PAIR_HEADER) + r" \\", r"\midrule"]
    lines += [" & ".join(_latex_escape(c.replace("<=", "at most").replace(">", "beyond")) for c in r) + r" \\"
              for r in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)
