"""`compare report` figures: sweeps, long-path distances, trajectories on the top view,
episode GIFs and localization maps (PNG and PDF in ``figures/``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.metrics import SUCCESS_ACTIONS

from .document import Figure, Table
from .format import _finite, _g, _is_num, _num, _setting_label, interval_unit
from .load import RunDir, SweepDir, _slug
from .tables import full_order, path_order

#: Method pairs whose disagreement makes an episode worth a picture (first pair present wins).
CONTRAST_PAIRS: tuple[tuple[str, str], ...] = (("ours", "classical"), ("learned+ours", "classical+classical"),
                                               ("ours", "open-loop"), ("classical", "open-loop"))
ACTION_COLORS = ("#bbbbbb", "#4c72b0", "#55a868", "#dd8452")  # stay, left, right, forward
ACTION_NAMES = ("stay", "left", "right", "forward")
GIF_MAX_BYTES = 1_000_000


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


def _sweep_crossover(doc: dict, c: dict) -> tuple[str, float | None]:
    """A ``compare sweep`` document's learned-against-classical crossover: the interpolated one of
    its pair analysis (``crossovers``) where the document has it, else the first grid value where
    the challenger's mean is at least the reference's."""
    pair = next((p for p in (doc.get("crossovers") or {}).get("pairs") or []
                 if {p.get("a"), p.get("b")} == {c["reference"], c["challenger"]}), None)
    if pair is not None:
        label = f"{pair['trailing']} reaches {pair['leader']}" if pair.get("leader") else \
            f"{c['challenger']} vs {c['reference']}"
        return label, float(pair["crossover"]) if pair.get("reached") and _finite(pair.get("crossover")) \
            else None
    v = c["classical_vs_learned"]
    return f"{c['challenger']} >= {c['reference']}", float(v) if _finite(v) else None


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
    if {"reference", "challenger", "classical_vs_learned"} <= set(c):  # compare sweep's own form
        return [_sweep_crossover(doc, c)]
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


def plot_with_band(ax, x: np.ndarray, doc: dict, method: str, color) -> None:
    """A sweep method's curve, with its 95% band where ``doc["ci95"]`` has one."""
    ax.plot(x, _series(doc["methods"][method]), marker="o", label=method, color=color)
    ci = (doc.get("ci95") or {}).get(method)
    if ci:
        lo = _series([c[0] if c else None for c in ci])
        hi = _series([c[1] if c else None for c in ci])
        ax.fill_between(x, lo, hi, color=color, alpha=0.18, linewidth=0)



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
        plot_with_band(ax, x, doc, m, colors[m])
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
           + (f"; shaded: 95% intervals ({interval_unit(doc)})" if doc.get("ci95") else "")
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

        from ..scenes import CLASS_COLORS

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
