"""`compare report`: the sections assembled, written to a temporary folder and moved into
place (:func:`report`)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import answer as answer_section
from . import targets as targets_section
from .diagnostics import geometry_breaks
from .document import Block, Bullets, Figure, Heading, Para, Table, render_html, render_markdown
from .figures import (
    TopViews,
    choose_episodes,
    crossovers,
    episode_gif,
    localization_figures,
    long_distance_figure,
    sweep_figure,
    sweep_table,
    trajectory_figure,
)
from .format import _g, _is_num, interval_unit
from .load import TASK_ORDER, Inputs, _error, _slug, load_inputs
from .tables import (
    MD_HEADER,
    _by_setting,
    _caption,
    audit_lines,
    full_rows,
    latex_grid,
    latex_table,
    md_rows,
    path_rows,
    success_grid,
)

REPORT_VERSION = "1"
MAX_GIFS = 2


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
    for t in inputs.targets:
        d = t.doc
        rows.append((t.label, "targets", str(t.path), ", ".join(d.get("parts", [])), "",
                     str(d.get("split", "")), str(d.get("episodes", "")),
                     str(d.get("git_commit") or "unknown")))
    vers: dict[str, list[str]] = {}
    docs = ([(r.label, r.summary) for r in inputs.runs] + [(s.label, s.doc) for s in inputs.sweeps]
            + [(t.label, t.doc) for t in inputs.targets])
    for label, doc in docs:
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
        audits = audit_lines(runs)
        if audits:
            blocks.append(Bullets(tuple(audits)))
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
            blocks += [Heading(3, f"{sw.name} sweep ({sw.label})"),
                       Para(f"Mean per method and axis value with its 95% interval "
                            f"({interval_unit(sw.doc)})."),
                       sweep_table(sw.doc), sweep_figure(sw, figdir)]
            cs = crossovers(sw.doc)
            if cs:
                blocks.append(Para("Crossover: " + "; ".join(
                    f"{lab} at {sw.doc['axis']} = {_g(x)}" if x is not None else f"{lab}: none in the range"
                    for lab, x in cs) + "."
                    + (" Interpolated between the grid values; its interval and every other pair are in "
                       "'Where learning wins'." if (sw.doc.get("crossovers") or {}).get("pairs") else "")))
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
    resolved = ([str(r.path.resolve()) for r in inputs.runs] + [str(s.path.resolve()) for s in inputs.sweeps]
                + [str(t.path.resolve()) for t in inputs.targets])
    _check_out(out, resolved)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        figdir = tmp / "figures"
        figdir.mkdir()
        tables, tex = table_blocks(inputs)
        # the paper's tables first: what a paper takes
        tables = [b for t in inputs.targets for b in targets_section.blocks(t, figdir)] + tables
        tex = [x for t in inputs.targets for x in targets_section.latex(t)] + tex
        answer, answer_tex = answer_section.blocks(inputs, figdir)  # the suite's answer comes first
        tex = answer_tex + tex
        blocks: list[Block] = [Heading(1, "Navigation comparison report"), *answer,
                               *provenance_blocks(inputs, given),
                               *tables, *_figure_blocks(inputs, figdir, episodes_per_figure, gif, cache),
                               Heading(2, "Where geometry breaks"), Bullets(tuple(geometry_breaks(inputs)))]
        (tmp / "tables.tex").write_text("% compare report: booktabs tables (\\usepackage{booktabs})\n\n"
                                        + "\n".join(tex) if tex else "% compare report: no run tables\n")
        (tmp / "report.md").write_text(render_markdown(blocks))
        (tmp / "report.html").write_text(render_html(blocks, tmp))
        files = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file()) + ["report.json"]
        doc = {"report_version": REPORT_VERSION, "inputs": given, "inputs_resolved": resolved,
               "runs": [r.label for r in inputs.runs], "sweeps": [s.label for s in inputs.sweeps],
               "targets": [t.label for t in inputs.targets],
               "figures": [b.path for b in blocks if isinstance(b, Figure)], "files": sorted(files)}
        (tmp / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
        _move_into_place(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return {**doc, "out": str(out)}
