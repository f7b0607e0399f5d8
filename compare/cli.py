"""The ``compare`` command line: a thin layer over importable functions.

Bad input exits with status 2 and one line ``compare: error: ...`` naming the
value and what is allowed; nothing is written before the input is validated.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from sim.cache import CacheError, lru_budget_bytes
from sim.config import ConfigError
from sim.export import ExportError
from sim.provenance import pin_commit
from sim.scans import SceneImportError
from sim.splits import SplitError

from .commands import (
    answer,
    bench,
    checkpoints,
    episodes,
    export,
    probe,
    report,
    run,
    scenes,
    select,
    sweep,
    targets,
    train,
    tune,
)
from .commands.common import Parser, UsageError
from .errors import ReportError, SweepError, TrainingError, TuneError

COMMANDS = {"scenes": scenes, "run": run, "episodes": episodes, "train": train, "checkpoints": checkpoints,
            "probe": probe, "select": select, "targets": targets, "sweep": sweep, "answer": answer,
            "report": report, "bench": bench, "tune": tune, "export": export}
"""Every subcommand's module (``HELP``, ``add_arguments``, ``run``), in ``--help`` order."""

ERRORS = (UsageError, CacheError, ConfigError, SplitError, SceneImportError, ExportError, ReportError,
          SweepError, TrainingError, TuneError)
"""What ``main`` reports as ``compare: error: ...`` with exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="compare", description=__doc__.splitlines()[0])
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="cache directory (default: $NAVCOMPARE_CACHE or ~/.cache/navcompare)")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name, command in COMMANDS.items():
        command.add_arguments(sub.add_parser(name, help=command.HELP))
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        pin_commit()  # the files of a long run name the code it started with
        lru_budget_bytes()  # a bad $NAVCOMPARE_CACHE_LRU_GB fails before anything runs
        logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                            format="%(levelname)s %(name)s: %(message)s")
        return COMMANDS[args.command].run(args)
    except ERRORS as e:
        print(f"compare: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
