"""``compare sweep KIND``: one factored sweep (:mod:`compare.sweep`)."""

from __future__ import annotations

import sys
from pathlib import Path

from sim.cache import Cache

from ..sweep import (
    DEFAULT_EPISODES,
    DEFAULT_IMAGES,
    DEFAULT_P_FAIL,
    FIXED_IMAGES,
    MAX_IMAGES,
    METHODS,
    SWEEPS,
    sweep,
    table,
)
from .common import UsageError, add_sensing_arguments, sensed_checkpoints

HELP = ("factored sweeps (mapping, planning, localization, path-following, full-system) "
        "against the number of images, the noise, the texture richness or its repetition")


def add_arguments(parser) -> None:
    """The ``compare sweep`` options."""
    parser.add_argument("kind", help=f"which sweep: {', '.join(SWEEPS)}")
    parser.add_argument("--images", default=None,
                        help=f"comma-separated image counts in [1, {MAX_IMAGES}] "
                             f"(default {','.join(map(str, DEFAULT_IMAGES))}; {FIXED_IMAGES} when another "
                             f"axis is swept)")
    parser.add_argument("--p-fail", default=None,
                        help=f"path-following, full-system: forward failure rate(s) in [0, 1] (default "
                             f"{DEFAULT_P_FAIL}); several values sweep it")
    parser.add_argument("--texture-richness", default=None,
                        help="path-following, full-system: texture richness(es) in [0, 1]; several values "
                             "sweep it")
    parser.add_argument("--texture-repetition", default=None,
                        help="path-following, full-system: share(s) of surface panels reusing one repetitive "
                             "tile, in [0, 1]; several values sweep it")
    parser.add_argument("--methods", default=None,
                        help="comma-separated methods (default per sweep: "
                             + "; ".join(f"{k}: {','.join(v)}" for k, v in METHODS.items()) + ")")
    parser.add_argument("--split", default="test", help="val, test or seeds:A-B (not overlapping train)")
    parser.add_argument("--episodes", default=None,
                        help="episodes per axis value (default: "
                             + ", ".join(f"{k} {v}" for k, v in DEFAULT_EPISODES.items()) + ")")
    parser.add_argument("--seed", default="0", help="root seed (bootstrap intervals, compare run)")
    add_sensing_arguments(parser)
    parser.add_argument("--out", type=Path, required=True, help="output directory")


def _int_arg(name: str, s, lo: int, hi: int) -> int | None:
    if s is None:
        return None
    try:
        v = int(str(s), 10)
    except ValueError:
        raise UsageError(f"{name} {s!r} is not an integer; give an integer in [{lo}, {hi}]") from None
    if not lo <= v <= hi:
        raise UsageError(f"{name} {v} is out of range [{lo}, {hi}]")
    return v


def run(args) -> int:
    """``compare sweep``: run the sweep, print its table, return 0 (bad input: :class:`UsageError`
    or :class:`compare.errors.SweepError`)."""
    doc = sweep(args.kind, images=args.images, p_fail=args.p_fail, texture_richness=args.texture_richness,
                texture_repetition=args.texture_repetition,
                split=args.split, episodes=_int_arg("--episodes", args.episodes, 1, 100_000),
                seed=_int_arg("--seed", args.seed, 0, 2**31 - 1), out=args.out,
                cache=Cache(getattr(args, "cache_dir", None)), methods=args.methods,
                sensing=args.sensing, actuation=args.actuation,
                checkpoints=sensed_checkpoints(None, args.sensing, warn=lambda m: print(m, file=sys.stderr)))
    print(table(doc))
    print(f"wrote {args.out}/sweep.json and figures/{doc['sweep']}.png, .pdf")
    return 0
