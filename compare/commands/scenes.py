"""``compare scenes``: pictures and statistics of generated buildings (:mod:`compare.scenes`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache
from sim.splits import resolve_buildings

from .common import add_sensing_arguments, positive, sensing_configs, world_config

HELP = "pictures and statistics of generated buildings"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    s = parser
    s.add_argument("--split", default="test", help="train, val, test or seeds:A-B")
    s.add_argument("--count", type=positive("--count", 1, 1000), default=3)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--resolution", type=positive("--resolution", 16, 1024), default=224,
                   help="first-person view resolution for views.png")
    s.add_argument("--texture-richness", type=float, default=None)
    s.add_argument("--texture-repetition", type=float, default=None)
    add_sensing_arguments(s, actuation=False)


def run(args) -> int:
    refs = resolve_buildings(args.split, args.count)
    cfg = world_config(args)
    from ..scenes import write_scenes

    stats = write_scenes(refs, args.out, resolution=args.resolution, config=cfg,
                         cache=Cache(args.cache_dir), sensing=sensing_configs(args)[0])
    for s in stats:
        print(f"{s['building_id']}  {s['width_m']:.1f} x {s['depth_m']:.1f} m  rooms {s['rooms']:3d}  "
              f"doors {s['doors']:3d}  states {s['lattice_states']:6d}  free {s['free_fraction']:.2f}  "
              f"SIFT/224 {s['mean_sift_keypoints_224']:.0f}")
    print(f"wrote {len(stats)} building(s) to {args.out}")
    return 0
