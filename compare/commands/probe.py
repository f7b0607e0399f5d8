"""``compare probe CHECKPOINT``: does a policy use its signature, does a mapper use its images
(:mod:`learned.probe`); prints JSON."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sim.cache import Cache

from .common import UsageError, positive

HELP = ("does a policy checkpoint use its signature (feature spread, "
        "synthesis quality, logit changes), does a mapper use its images "
        "(metric with real, gray, shuffled images)? on held-out data (JSON)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pb = parser
    pb.add_argument("checkpoint", type=Path, help="a policy or mapper checkpoint stem, .pt or .json")
    pb.add_argument("--episodes", type=positive("--episodes", 2, 4096), default=32,
                    help="policies: episodes; mappers: items (in batches of 8)")
    pb.add_argument("--split", default="val",
                    help="val (default: probes inform decisions, which are made on val), test or seeds:A-B")
    pb.add_argument("--plans", action="store_true",
                    help="mapper-planner: execute its full-system plans (no noise) as trained and with "
                         "blocked forwards from the true walls, the true nodes, a free-space estimate")
    pb.add_argument("--sensitivity", action="store_true",
                    help="how much the checkpoint's image encoder feature changes under blur, sub-pixel "
                         "shifts and the perturbation family, against a move of one action")
    pb.add_argument("--free-space", type=Path, default=None, metavar="CKPT",
                    help="with --plans: also block the cells a mapper-free-space checkpoint calls occupied")
    pb.add_argument("--thresholds", default="0.5",
                    help="with --plans: free-space probabilities at or below which a cell is blocked "
                         "(comma-separated, in [0, 1])")

    pb.add_argument("--vi-iterations", type=positive("--vi-iterations", 1, 1000), default=None, metavar="K",
                    help="with --plans: value-iteration steps at planning time (default: the card's, "
                         "as trained)")


def run(args) -> int:
    from learned.checkpoint import CheckpointError, read_card
    from learned.probe import probe_mapper, probe_plans, probe_policy, probe_sensitivity

    try:
        if args.sensitivity:
            if args.plans or args.free_space is not None or args.vi_iterations is not None:
                raise UsageError("--sensitivity takes no --plans, --free-space or --vi-iterations")
            doc = probe_sensitivity(args.checkpoint, episodes=args.episodes, split=args.split,
                                    cache=Cache(args.cache_dir))
        elif args.plans or args.free_space is not None:
            try:
                th = tuple(float(t) for t in args.thresholds.split(",") if t.strip())
            except ValueError:
                raise UsageError(f"--thresholds {args.thresholds!r} is not a comma-separated list of "
                                 f"numbers in [0, 1]") from None
            if not th or any(not 0.0 <= t <= 1.0 for t in th):
                raise UsageError(f"--thresholds {args.thresholds!r}: each must be in [0, 1]")
            if not args.plans:
                raise UsageError("--free-space needs --plans")
            doc = probe_plans(args.checkpoint, episodes=args.episodes, split=args.split,
                              free_space=args.free_space, thresholds=th, vi_iterations=args.vi_iterations,
                              cache=Cache(args.cache_dir))
        elif args.vi_iterations is not None:
            raise UsageError("--vi-iterations needs --plans")
        elif str(read_card(args.checkpoint).get("name", "")).startswith("mapper-"):
            doc = probe_mapper(args.checkpoint, batches=max(1, args.episodes // 8), split=args.split,
                               cache=Cache(args.cache_dir))
        else:
            doc = probe_policy(args.checkpoint, episodes=args.episodes, split=args.split,
                               cache=Cache(args.cache_dir))
    except (CheckpointError, ValueError) as e:
        raise UsageError(str(e).splitlines()[0]) from None
    print(json.dumps(doc, indent=2))
    return 0
