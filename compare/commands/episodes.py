"""``compare episodes``: generate (or read from the cache) an episode set, optionally with the
environment's sanity figures."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache
from sim.splits import resolve_buildings

from .common import UsageError, positive

HELP = "generate (or read from the cache) an episode set"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    e = parser
    e.add_argument("--split", default="test")
    e.add_argument("--task", default="path-following")
    e.add_argument("--count", type=positive("--count", 1, 10**6), default=8000)
    e.add_argument("--buildings", type=positive("--buildings", 1, 10**5), default=None)
    e.add_argument("--out", type=Path, default=None, help="also write the set here (.json.gz)")
    e.add_argument("--sanity", action="store_true",
                   help="also run open-loop replay and the expert (no rendering) and print the "
                        "environment's sanity figures")
    e.add_argument("--p-fail", type=float, default=0.2, help="forward failure rate for --sanity")


def run(args) -> int:
    from sim.cache import atomic_write_bytes
    from sim.episodes import TASKS, episode_set

    if args.task not in TASKS:
        raise UsageError(f"unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    resolve_buildings(args.split, 1)  # validate before any work
    if not 0.0 <= args.p_fail <= 1.0:
        raise UsageError(f"--p-fail {args.p_fail} is out of range [0, 1]")
    es = episode_set(args.split, args.task, args.count, num_buildings=args.buildings,
                     cache=Cache(args.cache_dir))
    d = [e.start_distance for e in es.episodes]
    print(f"{len(es)} {args.task} episodes over {es.num_buildings} buildings of {args.split}; "
          f"start distance {min(d)}-{max(d)} actions")
    if args.sanity:
        from sim.sanity import sanity_rollouts
        from sim.world import load_world

        if not es.episodes[0].plan_actions:
            raise UsageError(f"--sanity needs a task with plans; {args.task!r} has none")
        cache = Cache(args.cache_dir)
        r = sanity_rollouts(es.episodes, lambda seed: load_world(seed, cache=cache).lattice,
                            p_fail=args.p_fail)
        print(f"{'method':<10} {'mean':>6} {'p75':>5} {'success':>8} {'collisions':>10}")
        for k, v in r.items():
            print(f"{k:<10} {v['mean_distance']:6.2f} {v['p75_distance']:5.1f} "
                  f"{100 * v['success_rate']:7.1f}% {v['collisions']:10.2f}")
    if args.out:
        atomic_write_bytes(args.out, es.to_bytes())
        print(f"wrote {args.out}")
    return 0
