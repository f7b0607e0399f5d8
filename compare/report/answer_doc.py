"""The answer in the documentation (issue 43): the README's headline figure and sentences and the
"Where learning wins" sections of ``docs/results.md``, rendered from ``bench/answer/MODE/`` (what
``compare answer --out bench/answer/MODE`` wrote) alone.

:mod:`compare.results_doc` calls this only when ``bench/answer`` exists, so the generator of the
other tables stays free of the plotting and runner modules. Figures are rendered into a folder
the caller gives and returned as bytes, so ``results_doc --check`` can compare them without
writing."""

from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

from .answer import _main_pair, _with_crossovers, blocks, measured_units
from .document import Figure, Heading, Para, Table, render_markdown
from .format import _g
from .load import load_inputs

MODES: tuple[tuple[str, str, str], ...] = (
    ("ideal", "ideal", "lattice"), ("realistic", "realistic", "lattice"),
    ("realistic-drift", "realistic", "drift"))
"""``(folder under bench/answer, sensing, actuation)`` in the order they are shown."""

HEADLINE_SWEEPS = ("path-following-images", "path-following-texture-richness", "full-system-images")
"""The sweeps whose learned-against-classical sentence the README states, in its order."""


class AnswerDocError(Exception):
    """An answer folder that cannot be rendered (no answer.json, or run in another mode)."""


def modes(answer_dir: Path) -> list[tuple[str, Path, dict]]:
    """The answer folders present, in :data:`MODES` order, each checked against the sensing and
    actuation its ``answer.json`` recorded."""
    out = []
    for name, sensing, actuation in MODES:
        d = answer_dir / name
        if not d.is_dir():
            continue
        f = d / "answer.json"
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
            was = (doc["config"]["sensing"], doc["config"]["actuation"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise AnswerDocError(f"{f}: not a compare answer record ({e})") from None
        if was != (sensing, actuation):
            raise AnswerDocError(f"{f}: ran under sensing {was[0]!r} and actuation {was[1]!r}, not "
                                 f"{sensing!r} and {actuation!r} as its folder {name!r} says")
        out.append((name, d, doc))
    known = {m[0] for m in MODES}
    unknown = sorted(p.name for p in answer_dir.iterdir() if p.is_dir() and p.name not in known)
    if unknown:
        raise AnswerDocError(f"{answer_dir}: unknown folder(s) {', '.join(unknown)}; expected "
                             f"{', '.join(m[0] for m in MODES)}")
    return out


def command(doc: dict, name: str) -> str:
    """The ``compare answer`` command that wrote a folder, from its recorded config."""
    c = doc["config"]
    args = [f"--split {c['split']}", f"--episodes {c['image_episodes']}",
            f"--axis-episodes {c['axis_episodes']}", f"--map-episodes {c['map_episodes']}",
            f"--val-episodes {c['val_episodes']}",
            f"--attribution-episodes {c['attribution_episodes']}", f"--executors {c['executors']}",
            f"--seed {c['seed']}"]
    if c["sensing"] != "ideal":
        args.append(f"--sensing {c['sensing']}")
    if c["actuation"] != "lattice":
        args.append(f"--actuation {c['actuation']}")
    return f"compare answer --out bench/answer/{name} " + " ".join(args)


def _shift(block, by: int):
    return replace(block, level=block.level + by) if isinstance(block, Heading) else block


def _mode_name(file: str, mode: str) -> str:
    """A figure's file name made unique across modes: the mode appended unless it names it."""
    stem, ext = file.rsplit(".", 1)
    return file if f"-{mode}-" in f"-{stem}-" else f"{stem}-{mode}.{ext}"


def _pct(y) -> str:
    return "-" if y is None else f"{100 * float(y):.1f}%"


def numbers_table(doc: dict) -> Table:
    """A run sweep's success with its interval, SPL and mean final distance per method (rows) and
    axis value (columns), where the sweep recorded them."""
    vals = doc["values"]
    rows = []
    for m, ys in doc["methods"].items():
        cis = (doc.get("ci95") or {}).get(m) or [None] * len(ys)
        spl = (doc.get("spl") or {}).get(m) or [None] * len(ys)
        dist = (doc.get("mean_distance") or {}).get(m) or [None] * len(ys)
        cells = []
        for y, ci, sp, di in zip(ys, cis, spl, dist, strict=True):
            cell = _pct(y) + (f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]" if ci and None not in ci else "")
            cell += "" if sp is None else f" / {float(sp):.2f}"
            cell += "" if di is None else f" / {float(di):.1f}"
            cells.append(cell if y is not None else "-")
        rows.append((m, *cells))
    return Table(("Method", *[f"{doc['axis']} = {_g(v)}" for v in vals]), tuple(rows))


def _ranges(doc: dict, pair: dict) -> str:
    """``"Success over images 5-160: `classical` 63-97%, `ours` 40-53%."``"""
    parts = []
    for m in (pair["a"], pair["b"]):
        ys = [float(y) for y in doc["methods"].get(m) or [] if y is not None]
        if ys:
            lo, hi = 100 * min(ys), 100 * max(ys)
            parts.append(f"`{m}` {lo:.0f}%" if round(lo) == round(hi) else f"`{m}` {lo:.0f}-{hi:.0f}%")
    lo, hi = pair["range"]
    return f"Success over {doc['axis'].replace('_', ' ')} {_g(lo)}-{_g(hi)}: " + ", ".join(parts) + "."


def render(root: Path, answer_rel: Path, figures_rel: Path) -> tuple[list[str], list[str], dict[Path, bytes]]:
    """``(results.md lines, README lines, {figure path relative to root: PNG bytes})``.

    The results section holds, per mode, the report's "Where learning wins" section (figures
    under ``figures_rel``, which must be ``docs/figures`` or below it) and the command that wrote
    it. The README block holds the headline figure (the images sweep's, of the most realistic mode
    measured) and the learned-against-classical sentence of each of :data:`HEADLINE_SWEEPS`."""
    found = modes(root / answer_rel)
    md: list[str] = []
    readme: list[str] = []
    figures: dict[Path, bytes] = {}
    if not found:
        return md, readme, figures
    prefix = figures_rel.relative_to("docs")
    md += ["## Where learning wins (`compare answer`, issue 43)", "",
           "Each mode's sweeps on the buildings its record names: the learned and the classical "
           "pipeline against registered images, texture and actuation noise, every pair's crossover "
           "with a 95% interval (buildings, then episodes), the stage attribution and the cost of each "
           "side. `compare report " + str(answer_rel) + " --out DIR` renders the same section from the "
           "same files.", ""]
    headline = None
    for name, d, doc in found:
        inputs = load_inputs([d])
        with tempfile.TemporaryDirectory() as tmp:
            got, _tex = blocks(inputs, Path(tmp))
            figures.update({figures_rel / _mode_name(p.name, name): p.read_bytes()
                            for p in sorted(Path(tmp).glob("*.png"))})
        got = [_shift(b, 1) for b in got[1:]]  # our own heading replaces the report's
        got = [replace(b, path=str(prefix / _mode_name(Path(b.path).name, name))) if isinstance(b, Figure)
               else b for b in got]
        sweeps = {sw.path.name: _with_crossovers(sw) for sw in inputs.sweeps}
        numbers: list = [Heading(4, "The sweeps in numbers"),
                         Para("Success with its 95% interval (buildings, then episodes) / SPL / mean final "
                              "distance in actions, per method and axis value.")]
        for key, sw in sweeps.items():
            if sw.doc.get("sweep") in ("path-following", "full-system"):
                numbers += [Para(f"`{key}` ({_g(len(sw.doc['seeds']['episodes']))} episodes a value):"
                                 if (sw.doc.get("seeds") or {}).get("episodes") else f"`{key}`:"),
                            numbers_table(sw.doc)]
        md += [f"### Mode: {name.replace('-', ' + ')}", "",
               render_markdown(got + (numbers if len(numbers) > 2 else [])).rstrip("\n"), "",
               f"*Produced by `{command(doc, name)}` at commit `{str(doc.get('git_commit'))[:7]}`.*", ""]
        said = []
        for key in HEADLINE_SWEEPS:
            sw = sweeps.get(key)
            pair = None if sw is None else _main_pair(sw.doc)
            if pair is None:
                continue
            units = measured_units(sw.doc, pair)
            said.append(f"{_ranges(sw.doc, pair)} {pair['sentence']}" + (f" {units}" if units else ""))
        images = next((b for b in got if isinstance(b, Figure)
                       and b.path.endswith("path-following-images.png")), None)
        if said:
            headline = (name, doc, said, images)
    if headline is not None:
        name, doc, said, images = headline
        readme += [f"What the answer's sweeps found under **{name.replace('-', ' + ')}** sensing, "
                   f"split `{doc['config']['split']}` (generated from `{answer_rel / name}` by "
                   f"`make results`; every table in [docs/results.md](docs/results.md)):", ""]
        if images is not None:
            readme += [f"![{images.caption}](docs/{images.path})", ""]
        readme += [f"- {s}" for s in said] + [""]
    return md, readme, figures
