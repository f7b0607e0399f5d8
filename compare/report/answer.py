"""`compare report`'s "Where learning wins" section (issue 43): per swept axis, the learned and
the classical pipeline with their intervals, the crossover marked with its interval, and one
generated sentence; then every pair's crossover as a table (and both in ``tables.tex``).

It reads only what a path-following sweep's ``sweep.json`` records: the methods' means and
intervals and the ``crossovers`` :mod:`compare.crossover` computed from the runs' episodes,
so a report of shipped sweep files needs no episode data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..attribution import attribution, sentences
from ..cost import cost_figure
from ..crossover import CrossoverConfig
from ..errors import SweepError
from ..sweep import sweep_crossovers
from .document import Block, Figure, Heading, Para, Table
from .figures import _colors, _plt, plot_with_band, save_figure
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
        plot_with_band(ax, x, doc, m, colors[m])
    context = [m for m in CONTEXT if m in doc["methods"] and m not in colors]
    for m, ls in zip(context, (":", "-."), strict=False):  # the bounds, without bands
        ys = np.asarray([np.nan if y is None else y for y in doc["methods"][m]], float)
        ax.plot(x, ys, color="0.45", ls=ls, lw=1.2, label=m)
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
           f"({sw.label}); shaded bands: 95% intervals (buildings, then episodes)"
           + (f"; grey lines: {' and '.join(context)} for reference" if context else "")
           + ("; dashed: the crossover, grey band: its 95% interval" if pair.get("reached") else "") + ".")
    return Figure(path, cap)


CONTEXT = ("open-loop", "oracle")
"""Methods drawn without bands beside the pair where a sweep ran them: the lower and upper bound."""

UNITS = (("keypoints_per_view", "SIFT keypoints per view"), ("points", "points in the classical map"))
"""The classical method's diagnostics a texture crossover is restated in (per axis value)."""


def measured_units(doc: dict, pair: dict) -> str | None:
    """A texture axis's crossover (and its interval's ends) restated in the classical map's
    measured units, interpolated linearly between the axis values: mean SIFT keypoints per view
    at the SfM resolution and triangulated points, so that it carries to other scenes."""
    if not doc["axis"].startswith("texture"):
        return None
    diag = (doc.get("diagnostics") or {}).get(next((m for m in ("classical", "classical-oracle-loc")
                                                    if m in (doc.get("diagnostics") or {})), ""), {})
    x = np.asarray(doc["values"], float)
    if not pair.get("reached"):  # no crossover: the range the axis spans in the same units
        spans = []
        for key, label in UNITS:
            ys = diag.get(key)
            if ys and not any(y is None for y in ys):
                y = np.asarray(ys, float)
                spans.append(f"{y[np.argmin(x)]:.0f} to {y[np.argmax(x)]:.0f} {label}")
        return (f"In measured units, {doc['axis'].replace('_', ' ')} {_g(x.min())} to {_g(x.max())} spans "
                + " and ".join(spans) + ".") if spans else None
    parts = []
    lo, hi = pair["ci95"]
    for key, label in UNITS:
        ys = diag.get(key)
        if not ys or any(y is None for y in ys):
            continue
        y = np.asarray(ys, float)

        def at(v: float, y: np.ndarray = y) -> str:
            return f"{float(np.interp(v, x, y)):.0f}"

        lo_t = f"at most {at(x[0])}" if pair["lower_censored"] else at(lo)
        hi_t = f"beyond {at(x[-1])}" if pair["upper_censored"] else at(hi)
        if y[-1] < y[0]:  # the unit falls along the axis: the interval's ends swap
            lo_t, hi_t = hi_t.replace("beyond", "below"), lo_t.replace("at most", "at least")
        parts.append(f"{at(pair['crossover'])} {label} (interval {lo_t} to {hi_t})")
    return ("In measured units the crossover lies at " + " and ".join(parts) + ".") if parts else None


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
    if doc.get("crossovers") or doc.get("sweep") not in ("path-following", "full-system"):
        return sw
    seed = int((doc.get("config") or {}).get("seed", 0))
    try:
        got = sweep_crossovers(sw.path, config=CrossoverConfig(seed=seed))
    except SweepError:
        return sw
    return SweepDir(sw.path, sw.label, {**doc, "crossovers": got}, sw.maps)


def _fixed_texture(doc: dict) -> float:
    """The texture richness an images sweep ran at (the generator's default where not given)."""
    from sim.building_config import BuildingConfig

    tr = (doc.get("config") or {}).get("texture_richness")
    return float(tr[0]) if tr else float(BuildingConfig().texture_richness)


def _learned_minus_classical(doc: dict, pair: dict) -> tuple[list[float], list[bool], str, str]:
    """The main pair's difference as learned (the sweep's crossover reference) minus classical."""
    ref = (doc.get("crossover") or {}).get("reference", pair["a"])
    sign = -1.0 if pair["a"] == ref else 1.0  # difference is b - a
    learned, classical = (pair["a"], pair["b"]) if pair["a"] == ref else (pair["b"], pair["a"])
    return [sign * d for d in pair["difference"]], list(pair["significant"]), learned, classical


def win_maps(sweeps: list[SweepDir], figdir: Path) -> list[tuple[str, Figure, str]]:
    """One :func:`win_map` per sweep kind, split, sensing and actuation with images sweeps at two
    or more texture richnesses: ``(title, figure, sentence)``."""
    imgs = [sw for sw in sweeps if sw.doc["axis"] == "images" and _main_pair(sw.doc) is not None]
    groups: dict[tuple, dict[float, SweepDir]] = {}
    for sw in imgs:
        cfg = sw.doc.get("config") or {}
        key = (sw.doc["sweep"], cfg.get("split"), cfg.get("sensing", "ideal"),
               cfg.get("actuation", "lattice"))
        groups.setdefault(key, {}).setdefault(_fixed_texture(sw.doc), sw)
    groups = {k: g for k, g in groups.items() if len(g) >= 2}
    out = []
    for key, by_t in groups.items():
        parts = [str(k) for k in key if k is not None]  # kind, split, sensing, actuation
        name = "answer-images-x-texture" + ("" if len(groups) == 1 else "-" + _slug("-".join(parts)))
        title = "Registered images x texture richness" + (
            "" if len(groups) == 1 else f" ({', '.join(parts)})")
        fig, said = win_map(by_t, figdir, name)
        out.append((title, fig, said))
    return out


def win_map(by_t: dict[float, SweepDir], figdir: Path,
            name: str = "answer-images-x-texture") -> tuple[Figure, str]:
    """Images x texture richness from images sweeps run at several texture richnesses (``by_t``:
    texture richness to its sweep): each cell coloured by the side whose success is
    significantly higher (the paired difference's 95% interval excludes 0), grey where neither
    is; the difference in points written in it."""
    textures = sorted(by_t, reverse=True)
    values = sorted({float(v) for sw in by_t.values() for v in sw.doc["values"]})
    grid = np.full((len(textures), len(values)), np.nan)
    sig = np.zeros(grid.shape, bool)
    names = None
    for i, t in enumerate(textures):
        doc = by_t[t].doc
        diff, significant, learned, classical = _learned_minus_classical(doc, _main_pair(doc))
        names = names or (learned, classical)
        for v, d, s_ in zip(_main_pair(doc)["values"], diff, significant, strict=True):
            j = values.index(float(v))
            grid[i, j], sig[i, j] = d, s_
    plt = _plt()
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    blue, orange = _colors(2)
    code = np.where(np.isnan(grid), 0, np.where(~sig, 1, np.where(grid > 0, 2, 3)))
    fig, ax = plt.subplots(figsize=(1.0 + 0.9 * len(values), 0.9 + 0.6 * len(textures)))
    ax.imshow(code, cmap=ListedColormap(["white", "0.85", blue, orange]), vmin=0, vmax=3, aspect="auto")
    for i in range(len(textures)):
        for j in range(len(values)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{100 * grid[i, j] + 0.0:+.0f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(values)), [_g(v) for v in values])
    ax.set_yticks(range(len(textures)), [_g(t) for t in textures])
    ax.set_xlabel("Registered images")
    ax.set_ylabel("Texture richness")
    ax.legend(handles=[Patch(color=blue, label=f"{names[0]} significantly ahead"),
                       Patch(color=orange, label=f"{names[1]} significantly ahead"),
                       Patch(color="0.85", label="no significant difference")],
              fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path = save_figure(fig, figdir, name)
    n_l, n_c = int((code == 2).sum()), int((code == 3).sum())
    n_ns, n_all = int((code == 1).sum()), int(np.isfinite(grid).sum())
    said = (f"Over {len(values)} image counts x {len(textures)} texture richnesses ({n_all} cells measured), "
            f"`{names[0]}` has the significantly higher success in {n_l}, `{names[1]}` in {n_c}, and neither "
            f"in {n_ns}.")
    cap = (f"Which side wins, by registered images and texture richness: success of {names[0]} minus "
           f"{names[1]} in points in each cell, coloured where its 95% interval (buildings, then episodes) "
           f"excludes 0.")
    return Figure(path, cap), said


def blocks(inputs: Inputs, figdir: Path) -> tuple[list[Block], list[str]]:
    """The section's blocks and its LaTeX: per sweep with crossovers (or, written before they
    were recorded, the runs to compute them) a figure and a table, the images x texture map, and
    the stage attribution of each full-system run that has the oracle rows; nothing without
    either."""
    sweeps = [sw for sw in map(_with_crossovers, inputs.sweeps)
              if (sw.doc.get("crossovers") or {}).get("pairs")]
    stages, stage_tex = attribution_blocks(inputs)
    costs, cost_tex = cost_blocks(inputs, figdir)
    stages, stage_tex = stages + costs, stage_tex + cost_tex
    if not sweeps and not stages:
        return [], []
    out: list[Block] = [Heading(2, "Where learning wins")]
    tex: list[str] = []
    if sweeps:
        out.append(Para("Per swept axis: the learned and the classical pipeline, where one overtakes "
                        "the other, with a 95% interval from a bootstrap over buildings, then episodes "
                        "(the same draws for both, so the pair stays paired). A crossover is the first "
                        "axis value where the method behind at the start draws level or goes ahead, "
                        "interpolated between the grid values (in log images on the images axis)."))
    for sw in sweeps:
        doc = sw.doc
        pair = _main_pair(doc)
        title = AXIS_TITLE.get(doc["axis"], doc["axis"])
        fig = answer_figure(sw, pair, figdir)
        rows = _pair_rows(doc)
        units = measured_units(doc, pair)
        out += [Heading(3, f"{title} ({sw.label})"), Para(pair["sentence"] + (f" {units}" if units else "")),
                fig, Table(PAIR_HEADER, tuple(rows))]
        tex += [_latex_figure(fig, pair["sentence"]), _latex_pairs(sw, rows)]
    for title, fig, said in win_maps(sweeps, figdir):
        out += [Heading(3, title), Para(said), fig]
        tex.append(_latex_figure(fig, said))
    return out + stages, tex + stage_tex


STAGE_HEADER = ("Pipeline", "Stage replaced by its oracle", "Row", "Success [95% CI]", "Gain, pts [95% CI]",
                "Share of the gap")


def _pct_ci(v: float, ci: list[float], points: bool = False) -> str:
    return (f"{100 * v:+.1f} [{100 * ci[0]:+.1f}, {100 * ci[1]:+.1f}]" if points
            else f"{100 * v:.1f}% [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]")


def attribution_blocks(inputs: Inputs) -> tuple[list[Block], list[str]]:
    """Per full-system run with a pipeline's oracle rows (:data:`compare.attribution.CHAINS`):
    the chain as a table, one sentence per pipeline, and the table in LaTeX."""
    out: list[Block] = []
    tex: list[str] = []
    for r in inputs.runs:
        if r.task != "full-system" or r.episodes is None or r.episodes.empty:
            continue
        doc = attribution(r.episodes, seed=int(r.summary.get("seed", 0) or 0))
        if not doc["pipelines"]:
            continue
        rows = []
        for name, p in doc["pipelines"].items():
            for row in p["rows"]:
                gain = "-" if "gain" not in row else _pct_ci(row["gain"], row["gain_ci95"], points=True)
                share = "-" if row.get("share_of_gap") is None else f"{100 * row['share_of_gap']:.0f}%"
                rows.append((name, row["stage"], row["method"], _pct_ci(row["success"], row["success_ci95"]),
                             gain, share))
        out += [Heading(3, f"Stage attribution ({r.label})"),
                Para(f"Each stage replaced by its oracle in turn ({doc['order']}): the success each "
                     f"substitution adds, paired over the same episodes, and its share of the pipeline's gap "
                     f"to the upper bound. " + " ".join(sentences(doc))),
                Table(STAGE_HEADER, tuple(rows))]
        if doc["missing"]:
            out.append(Para("Not attributed: " + "; ".join(f"{n} (no rows {', '.join(ms)})"
                                                            for n, ms in doc["missing"].items()) + "."))
        cap = (f"Stage attribution ({r.label}): each stage replaced by its oracle in turn ({doc['order']}); "
               f"gains in points, paired, 95% intervals over buildings, then episodes.")
        tex.append(_latex_rows(_latex_escape(cap), f"tab:stages-{_slug(r.label)}", STAGE_HEADER, rows,
                               "lllrrr"))
    return out, tex


COST_HEADER = ("Method", "CPU hours to train or tune", "Seconds per episode at 40 images", "Map, s")


def _cost_docs(inputs: Inputs) -> list[tuple[Path, dict]]:
    """Every ``cost.json`` (of ``compare answer``) beside or above the inputs, once each, in the
    inputs' order."""
    import json

    found: list[Path] = []
    for p in [*(sw.path for sw in inputs.sweeps), *(r.path for r in inputs.runs)]:
        f = next((d / "cost.json" for d in (p, p.parent) if (d / "cost.json").is_file()), None)
        if f is not None and f.resolve() not in [g.resolve() for g in found]:
            found.append(f)
    return [(f, json.loads(f.read_text())) for f in found]


def cost_blocks(inputs: Inputs, figdir: Path) -> tuple[list[Block], list[str]]:
    """The cost of each side from each answer's ``cost.json``: the training-budget figure and a
    table of training or tuning hours and seconds per episode at evaluation."""
    docs = _cost_docs(inputs)
    out: list[Block] = []
    tex: list[str] = []
    for path, doc in docs:
        got = _cost_section(path, doc, figdir, None if len(docs) == 1 else _slug(path.parent.name))
        out += got[0]
        tex += got[1]
    return out, tex


def _cost_section(path: Path, doc: dict, figdir: Path, tag: str | None) -> tuple[list[Block], list[str]]:
    tr = doc.get("training") or {}
    if not tr.get("learned") and not tr.get("classical"):
        return [], []
    fig_path = cost_figure(tr, figdir, save_figure, name="cost-training" + (f"-{tag}" if tag else ""))
    learned = tr.get("learned") or {}
    eval40 = (doc.get("eval_seconds_per_episode") or {}).get("40 images") or {}
    cl = tr.get("classical")
    val_l = next(iter(learned.values()))["val"] if learned else None
    cap = ("Val success against CPU hours: each policy's in-training validation (base, then its "
           f"{tr.get('setting')} fine-tune"
           + (f"; {val_l['episodes']} episodes on val buildings {val_l['buildings']}" if val_l else "")
           + ") and the classical tuning's best so far"
           + (f" ({cl['val']['episodes']} val episodes at {cl['val']['setting']}, p_fail "
              f"{cl['val']['p_fail']}), flat after its search" if cl else "")
           + ". The two sides validate on different episodes; wall times are the cards', not a quiet bench.")
    rows = []
    for kind, c in learned.items():
        rows.append((kind, f"{c['hours']:.2f}", _num_s(eval40.get(kind)), "-"))
    if cl:
        rows.append(("classical", f"{cl['hours']:.2f}", _num_s(eval40.get("classical")),
                     _num_s(eval40.get("classical (map)"))))
    out: list[Block] = [Heading(3, "Cost of each side" + (f" ({path.parent.name})" if tag else "")),
                        Figure(fig_path, cap), Table(COST_HEADER, tuple(rows)), Para(f"From {path}.")]
    tex = [_latex_figure(Figure(fig_path, cap), ""), _latex_rows(_latex_escape(
        "Training or tuning CPU hours and seconds per episode at evaluation (40 images)."),
        "tab:cost" + (f"-{tag}" if tag else ""), COST_HEADER, rows, "lrrr")]
    return out, tex


def _num_s(v) -> str:
    return "-" if v is None else f"{float(v):.3f}"


def _latex_rows(caption: str, label: str, header, rows, cols: str) -> str:
    lines = [r"\begin{table}[t]", r"\centering", r"\small", rf"\caption{{{caption}}}", rf"\label{{{label}}}",
             rf"\begin{{tabular}}{{{cols}}}", r"\toprule",
             " & ".join(_latex_escape(h) for h in header) + r" \\", r"\midrule"]
    lines += [" & ".join(_latex_escape(c) for c in row) + r" \\" for row in rows]
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}", ""]
    return "\n".join(lines)


def _latex_figure(fig: Figure, sentence: str) -> str:
    pdf = fig.path.removesuffix(".png") + ".pdf"
    said = _latex_escape(sentence.replace("`", ""))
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
