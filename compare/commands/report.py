"""``compare report DIR [DIR ...] --out REPORT``: the report of run and sweep directories
(:mod:`compare.report`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache

from ..report import report

HELP = ("paper-ready tables, figures, report.md and report.html from run "
        "and sweep directories")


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


def run(args) -> int:
    """``compare report``: write the report and print what was written."""
    doc = report(args.dirs, args.out, episodes_per_figure=args.episodes_per_figure, gif=args.gif,
                 cache=Cache(getattr(args, "cache_dir", None)))
    print(f"wrote {args.out}: report.md, report.html, tables.tex, report.json and "
          f"{len(doc['figures'])} figure(s) in figures/")
    return 0
