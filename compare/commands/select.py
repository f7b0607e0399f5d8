"""``compare select``: base or fine-tune in each setting, decided on val (:mod:`compare.selection`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.cache import Cache

from .common import UsageError, add_sensing_arguments, positive, sensed_checkpoints, sensing_configs

HELP = "decide on val which policy checkpoint (base or per-setting fine-tune) each setting serves"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    p = parser
    p.add_argument("--runs", type=Path, nargs="+", default=None, metavar="DIR",
                   help="decide from these `compare run` directories (split val, path following, one run "
                        "per candidate; e.g. one with --checkpoint-selection fine-tune and one with base) "
                        "instead of running them")
    p.add_argument("--episodes", type=positive("--episodes", 1, 100_000), default=200,
                   help="val episodes per setting when the runs are made here (default 200)")
    p.add_argument("--settings", default=None, metavar="S,S",
                   help="settings whose candidates are run here (comma-separated; default: the paper's "
                        "5-from-path, 10-from-path, all-from-path and the environment counts "
                        "5,10,20,40,80,160-from-env)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=positive("--workers", 1, 64), default=None,
                   help="worker processes (default: one per core)")
    p.add_argument("--workdir", type=Path, default=Path("runs/select"),
                   help="where the val runs go (SETTING-base, SETTING-fine-tune; resumed; default "
                        "runs/select)")
    p.add_argument("--checkpoints", type=Path, default=None,
                   help="checkpoint directory whose selection.json is written (default: "
                        "$NAVCOMPARE_CHECKPOINTS or checkpoints/)")
    add_sensing_arguments(p)
    p.add_argument("--leave-out-unserved", action="store_true",
                   help="then delete from the checkpoint directory the per-setting fine-tunes the decision "
                        "serves at no setting (each listed in selection.json's left_out with its SHA-256 "
                        "and the command that trains it back); what fits two sets in the size budget")
    p.add_argument("--dry-run", action="store_true", help="print the decision, write nothing")


def run(args) -> int:
    from learned.catalog import left_out, selection_path
    from sim.episodes import parse_setting

    from ..executors import default_workers
    from ..run import RunConfig, RunError
    from ..selection import SETTINGS, decide, leave_out, run_candidates, table, unserved, write_selection

    settings = SETTINGS if args.settings is None else \
        tuple(v.strip() for v in args.settings.split(",") if v.strip())
    for v in settings:
        try:
            parse_setting(v)
        except ValueError as e:
            raise UsageError(f"--settings: {e}") from None
    if not settings:
        raise UsageError("--settings: give at least one setting")
    ck = sensed_checkpoints(args.checkpoints, args.sensing, warn=lambda m: print(m, file=sys.stderr))
    try:
        if args.runs is None:
            sensing, actuation = sensing_configs(args)
            base = RunConfig(split="val", sensing=sensing, actuation=actuation)
            dirs = run_candidates(args.workdir, settings=settings, episodes=args.episodes, seed=args.seed,
                                  checkpoints=ck, workers=args.workers or default_workers(),
                                  cache=Cache(args.cache_dir), base_config=base)
        else:
            dirs = args.runs
        doc = decide(dirs, ck)
    except RunError as e:
        raise UsageError(str(e)) from None
    kept = left_out(ck)  # left out before and still missing: the record stays
    if kept:
        doc["left_out"] = kept
    print(table(doc))
    names = unserved(doc, ck) if args.leave_out_unserved else []
    for n in names:
        print(f"{'would leave' if args.dry_run else 'leaving'} out {n}: served at no setting")
    if args.dry_run:
        return 0
    try:
        if names:
            gone = leave_out(doc, names, ck)
            mb = sum(e["bytes"] for e in gone.values()) / 1e6
            print(f"left out {len(gone)} checkpoints ({mb:.1f} MB); wrote {selection_path(ck)}")
        else:
            print(f"wrote {write_selection(doc, ck)}")
    except RunError as e:  # a selection file of the other sensing mode is there
        raise UsageError(str(e)) from None
    return 0
