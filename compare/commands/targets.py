"""``compare targets``: run the rows and sweeps the paper's bars need and check each bar
(:mod:`compare.targets`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.cache import Cache

from ..targets import PARTS
from .common import UsageError, add_sensing_arguments, positive, sensed_checkpoints

HELP = ("run the rows and sweeps the paper's bars need (1,000 episodes "
        "per row) and check each bar: targets.json, targets.md")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    tg = parser
    tg.add_argument("--split", default="test", help="test, val or seeds:A-B (buildings nobody tuned to)")
    tg.add_argument("--episodes", type=positive("--episodes", 1, 100_000), default=1000,
                    help="episodes per row (default 1000)")
    tg.add_argument("--parts", default=",".join(PARTS),
                    help=f"comma-separated subset of {', '.join(PARTS)}")
    tg.add_argument("--sweep-episodes", type=positive("--sweep-episodes", 1, 10_000), default=None,
                    help="episodes per image count in the sweeps (default: compare sweep's)")
    tg.add_argument("--out", type=Path, default=None, help="default runs/targets-SPLIT")
    tg.add_argument("--resume", action="store_true",
                    help="add to --out: rows already run with the current weights are kept")
    tg.add_argument("--checkpoints", type=Path, default=None)
    tg.add_argument("--seed", type=int, default=0)
    tg.add_argument("--workers", type=positive("--workers", 1, 64), default=None,
                    help="worker processes for the per-episode rows (default: one per core)")
    tg.add_argument("--executor", default="local", help="inprocess, local or ray")
    add_sensing_arguments(tg)


def run(args) -> int:
    from ..executors import check_executor, default_workers
    from ..run import RunError
    from ..targets import TargetsError, markdown, targets

    try:
        check_executor(args.executor)
    except ValueError as e:
        raise UsageError(str(e)) from None
    out = args.out or Path("runs") / f"targets-{args.split.replace(':', '-')}"
    parts = tuple(p.strip() for p in args.parts.split(",") if p.strip())
    args.checkpoints = sensed_checkpoints(args.checkpoints, args.sensing,
                                          warn=lambda m: print(m, file=sys.stderr))
    try:
        doc = targets(split=args.split, episodes=args.episodes, out=out, parts=parts,
                      checkpoints=args.checkpoints, seed=args.seed,
                      workers=args.workers or default_workers(), executor=args.executor,
                      resume=args.resume, sweep_episodes=args.sweep_episodes, cache=Cache(args.cache_dir),
                      log=lambda m: print(m, file=sys.stderr), sensing=args.sensing,
                      actuation=args.actuation)
    except (TargetsError, RunError) as e:
        raise UsageError(str(e)) from None
    print(markdown(doc["targets"], f"targets on {args.split}, {args.episodes} episodes per row"))
    print(f"wrote {out}/targets.json, targets.md")
    return 0
