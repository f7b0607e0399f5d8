"""``compare answer``: every sweep of the suite's answer into one directory (:mod:`compare.answer`)."""

from __future__ import annotations

import sys
from pathlib import Path

from sim.cache import Cache

from .common import UsageError, add_sensing_arguments, positive, sensed_checkpoints

HELP = ("the sweeps of where sparse views break geometry and where learning wins, into one directory "
        "(resumable); `compare report OUT` renders them")


def add_arguments(parser) -> None:
    p = parser
    p.add_argument("--out", type=Path, required=True, help="output directory (resumed where it stopped)")
    p.add_argument("--split", default="test", help="test (default), val or seeds:A-B (held-out buildings)")
    p.add_argument("--episodes", type=positive("--episodes", 1, 100_000), default=200,
                   help="episodes per image count of the images sweeps (default 200)")
    p.add_argument("--axis-episodes", type=positive("--axis-episodes", 1, 100_000), default=100,
                   help="episodes per value of the texture, repetition and p_fail sweeps (default 100)")
    p.add_argument("--map-episodes", type=positive("--map-episodes", 1, 100_000), default=100,
                   help="episodes per image count of the lower-texture images sweeps (default 100)")
    p.add_argument("--val-episodes", type=positive("--val-episodes", 1, 100_000), default=200,
                   help="val episodes of the executor decision (default 200)")
    p.add_argument("--attribution-episodes", type=positive("--attribution-episodes", 0, 100_000), default=200,
                   help="episodes of the stage-attribution run (default 200; 0: none)")
    p.add_argument("--executors", choices=["val", "own"], default="val",
                   help="each planner's executor: its best on val (default, decided first) or its own "
                        "pipeline's")
    p.add_argument("--only", default=None, metavar="NAME,NAME",
                   help="run only these items (their names: --dry-run)")
    p.add_argument("--checkpoints", type=Path, default=None)
    p.add_argument("--seed", type=int, default=0)
    add_sensing_arguments(p)
    p.add_argument("--ship", type=Path, default=None, metavar="DEST",
                   help="then copy the finished answer to DEST in the form that ships (bench/answer/MODE): "
                        "records, sweep.json files and runs without their trajectories")
    p.add_argument("--dry-run", action="store_true",
                   help="print the items and their arguments, run nothing")


def run(args) -> int:
    from sim.config import ConfigError

    from ..answer import AnswerConfig, answer, plan, ship

    try:
        cfg = AnswerConfig(split=args.split, image_episodes=args.episodes, axis_episodes=args.axis_episodes,
                           map_episodes=args.map_episodes, val_episodes=args.val_episodes,
                           attribution_episodes=args.attribution_episodes, executors=args.executors,
                           sensing=args.sensing, actuation=args.actuation, seed=args.seed)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    only = None if args.only is None else tuple(v.strip() for v in args.only.split(",") if v.strip())
    if args.dry_run:
        full = ("PLANNER+EXECUTOR decided on val",) if cfg.executors == "val" else ()
        for name, kind, kw in plan(cfg, full):
            if only is None or name in only:
                flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in kw.items())
                print(f"{name:<38} {kind:<15} {flags}")
        return 0
    ck = sensed_checkpoints(args.checkpoints, args.sensing, warn=lambda m: print(m, file=sys.stderr))
    doc = answer(cfg, args.out, checkpoints=ck, cache=Cache(getattr(args, "cache_dir", None)), only=only,
                 log=lambda m: print(m, file=sys.stderr))
    print(f"wrote {args.out}/answer.json ({len(doc.get('items', {}))} items); render it with `compare report "
          f"{args.out} --out DIR`")
    if args.ship is not None:
        got = ship(args.out, args.ship)
        print(f"shipped {got['items']} items to {args.ship} ({got['bytes'] / 1e6:.2f} MB)")
    return 0
