"""``compare tune classical``: choose the classical pipeline's settings on val (:mod:`compare.tune`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from .common import add_sensing_arguments, positive

HELP = "choose the classical pipeline's settings on val (a search; writes checkpoints/classical.json)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    t = parser
    t.add_argument("target", choices=["classical"])
    t.add_argument("--split", default="val", help="val (default) or seeds:A-B of val; test is refused")
    t.add_argument("--budget", type=positive("--budget", 1, 1000), default=16,
                   help="configurations tried, the code's defaults first")
    t.add_argument("--buildings", type=positive("--buildings", 1, 1000), default=10)
    t.add_argument("--episodes", type=positive("--episodes", 1, 1000), default=4,
                   help="path-following episodes per building (40-from-env)")
    t.add_argument("--seed", type=positive("--seed", 0, 2**31 - 1), default=0)
    t.add_argument("--workdir", type=Path, default=None,
                   help="trials.jsonl and search.json go here (default: runs/tune-classical, or "
                        "runs/tune-classical-realistic with --sensing realistic)")
    t.add_argument("--out", type=Path, default=None,
                   help="the card (default: the checkpoint directory's classical.json; with --sensing "
                        "realistic its realistic/classical.json)")
    t.add_argument("--resume", action="store_true", help="go on with the trials in --workdir")
    add_sensing_arguments(t, actuation=False)


def run(args) -> int:
    from learned.catalog import checkpoint_dir

    from ..tune import CARD, TuneConfig, tune

    cfg = TuneConfig(split=args.split, budget=args.budget, buildings=args.buildings, episodes=args.episodes,
                     seed=args.seed, sensing=args.sensing)
    base = checkpoint_dir() / "realistic" if args.sensing == "realistic" else checkpoint_dir()
    out = args.out or base / CARD
    workdir = args.workdir or Path("runs/tune-classical-realistic" if args.sensing == "realistic"
                                   else "runs/tune-classical")
    card = tune(cfg, workdir, out, resume=args.resume)
    m, d = card["val_metrics"], card["default_metrics"]
    print(f"chosen: {card['values'] or 'the defaults'}")
    print(f"val success {m['success_rate']:.1%} (defaults {d['success_rate']:.1%}), mean distance "
          f"{m['mean_distance']:.2f} ({d['mean_distance']:.2f}); {card['wall_s'] / 60:.1f} min")
    print(f"wrote {out}")
    return 0
