"""``compare export``: buildings as meshes and episodes as Habitat PointNav files (:mod:`sim.export`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache

from .common import UsageError, positive, world_config

HELP = "export buildings (.glb/.obj/.ply) and episodes (Habitat PointNav json.gz)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    s = parser
    s.add_argument("--split", required=True, help="val, test, seeds:A-B or scenes:NAME,... (train too)")
    s.add_argument("--out", type=Path, required=True, help="output directory")
    s.add_argument("--format", default="habitat", help="habitat (the only one): meshes + PointNav json.gz")
    s.add_argument("--mesh", default="glb", help="glb (default), obj or ply")
    s.add_argument("--buildings", type=positive("--buildings", 1, 10000), default=10)
    s.add_argument("--episodes", type=positive("--episodes", 1, 10**6), default=100)
    s.add_argument("--task", default="path-following", help="path-following (default), full-system or long")
    s.add_argument("--texture-px", type=positive("--texture-px", 8, 4096), default=None,
                   help="resample every texture tile to this side first (default: as generated)")
    s.add_argument("--image-format", default="png", help="the texture atlas: png (default) or jpeg")
    s.add_argument("--texture-richness", type=float, default=None)
    s.add_argument("--texture-repetition", type=float, default=None)


def run(args) -> int:
    if args.format != "habitat":
        raise UsageError(f"--format {args.format!r} is not supported; choose habitat")
    if args.task not in ("path-following", "full-system", "long"):
        raise UsageError(f"--task {args.task!r} has no start and goal to export; choose path-following, "
                         "full-system or long")
    from sim.export import MESH_FORMATS, export_split

    if args.mesh not in MESH_FORMATS:
        raise UsageError(f"--mesh {args.mesh!r} is not supported; choose one of {', '.join(MESH_FORMATS)}")
    if args.image_format not in ("png", "jpeg"):
        raise UsageError(f"--image-format {args.image_format!r} is not supported; choose png or jpeg")
    doc = export_split(args.split, args.out, buildings=args.buildings, episodes=args.episodes, task=args.task,
                       mesh_format=args.mesh, texture_px=args.texture_px, image_format=args.image_format,
                       cache=Cache(args.cache_dir), world_config=world_config(args), progress=True)
    print(f"wrote {len(doc['buildings'])} building(s) as .{doc['mesh_format']} and {doc['episodes']} "
          f"{doc['task']} episodes (PointNav {args.out / (doc['task'] + '.json.gz')}) to {args.out}")
    return 0
