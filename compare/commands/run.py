"""``compare run``: every method on the same episodes, images and noise draws (:mod:`compare.run`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim.cache import Cache

from .common import UsageError, add_sensing_arguments, positive, sensed_checkpoints, sensing_configs

HELP = "every method on the same episodes, images and noise draws"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    r = parser
    r.add_argument("--setting", required=True,
                   help="5-from-path, 10-from-path, all-from-path, 40-from-env (or N-from-env)")
    r.add_argument("--task", default=None,
                   help="path-following, full-system, long or all (default: path-following, plus "
                        "full-system for env settings)")
    r.add_argument("--methods", default=None,
                   help="comma-separated names (see docs/cli.md) or pkg.module:factory (default: every "
                        "method of the task whose checkpoints exist, the paper's ours-paper and "
                        "learned-paper+... included; the others are named on stderr; opt-in: ours-no-match, "
                        "ours-no-calibration, NAME-perturbed)")
    r.add_argument("--episodes", type=positive("--episodes", 1, 100_000), default=50)
    r.add_argument("--split", default="test", help="val, test or seeds:A-B (not overlapping train)")
    r.add_argument("--p-fail", type=float, default=0.2)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--workers", type=positive("--workers", 1, 64), default=None,
                   help="worker processes (episodes are sharded; the results do not depend on it; "
                        "default: one per core; 1 runs in this process)")
    r.add_argument("--executor", choices=["inprocess", "local", "ray"], default="local",
                   help="where the shards run: this process, a local process pool (default) or Ray "
                        "(needs pip install -e .[ray])")
    r.add_argument("--address", default=None,
                   help="ray: a running cluster, auto or HOST:PORT (default: start a local Ray instance)")
    r.add_argument("--checkpoints", type=Path, default=None,
                   help="checkpoint directory (default: $NAVCOMPARE_CHECKPOINTS or checkpoints/)")
    r.add_argument("--vi-iterations", type=positive("--vi-iterations", 1, 1000), default=None, metavar="K",
                   help="full system: the learned planner's value-iteration steps at planning time "
                        "(default: the mapper-planner card's, as trained)")
    r.add_argument("--perturbation", choices=["episode", "step"], default="episode",
                   help="the NAME-perturbed rows: one camera change drawn per episode (episode; the "
                        "paper's) or a new one before every step's observation (step; not in the paper)")
    r.add_argument("--checkpoint-selection", choices=["val", "fine-tune", "base"], default="val",
                   help="which of a policy's checkpoints a setting serves: val (the base or the per-setting "
                        "fine-tune, as the checkpoint directory's selection.json decided on val; default), "
                        "fine-tune (the fine-tune whenever it exists) or base")
    add_sensing_arguments(r)
    r.add_argument("--out", type=Path, default=None, help="default: runs/<setting>")
    r.add_argument("--resume", action="store_true")


def run(args) -> int:
    from ..executors import check_executor, default_workers
    from ..run import RunConfig, RunError, default_tasks, resolve_methods, run, split_methods, table

    out = args.out or Path("runs") / args.setting
    try:
        check_executor(args.executor)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.address is not None and args.executor != "ray":
        raise UsageError(f"--address {args.address!r} is for --executor ray only")
    workers = args.workers if args.workers is not None else default_workers()
    try:
        tasks = default_tasks(args.setting, args.task)
        cfgs = []
        args.checkpoints = sensed_checkpoints(args.checkpoints, args.sensing,
                                              warn=lambda m: print(m, file=sys.stderr))
        ck = None if args.checkpoints is None else str(args.checkpoints)
        sensing, actuation = sensing_configs(args)
        for task in tasks:  # validate every task's config before anything is printed or run
            RunConfig(setting=args.setting, task=task, methods=("initial",), episodes=args.episodes,
                      split=args.split, p_fail=args.p_fail, seed=args.seed, checkpoints=ck,
                      vi_iterations=args.vi_iterations, perturbation=args.perturbation,
                      sensing=sensing, actuation=actuation, selection=args.checkpoint_selection)
        specs = split_methods(args.methods, tasks)
        tasks = tuple(specs)
        for task in tasks:
            methods = resolve_methods(specs[task], task, args.setting, args.checkpoints,
                                      warn=lambda m: print(m, file=sys.stderr),
                                      selection=args.checkpoint_selection)
            if not methods:
                raise RunError(f"{task}: no method can run (every one needs a missing checkpoint)")
            cfgs.append(RunConfig(setting=args.setting, task=task, methods=tuple(methods),
                                  episodes=args.episodes, split=args.split, p_fail=args.p_fail,
                                  seed=args.seed, checkpoints=ck, vi_iterations=args.vi_iterations,
                                  perturbation=args.perturbation, sensing=sensing, actuation=actuation,
                                  selection=args.checkpoint_selection))
        dirs = [out if len(cfgs) == 1 else out / c.task for c in cfgs]
        if out.exists() and any(out.iterdir()) and not args.resume:
            raise RunError(f"--out {out} already holds files; pass --resume to continue that run "
                           f"or choose an empty directory")
        summaries = [run(c, d, resume=args.resume, cache=Cache(args.cache_dir), workers=workers,
                         executor=args.executor, address=args.address)
                     for c, d in zip(cfgs, dirs, strict=True)]
    except RunError as e:
        raise UsageError(str(e)) from None
    for s, d in zip(summaries, dirs, strict=True):
        print(table(s))
        print(f"wrote {d}/episodes.parquet, summary.json, config.json")
    return 0
