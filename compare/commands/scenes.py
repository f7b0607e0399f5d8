"""``compare scenes``: pictures and statistics of generated buildings (:mod:`compare.scenes`);
``compare scenes import``: a mesh a user brings as a scene (:mod:`sim.scene_import`);
``compare scenes list``: the imported scenes."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache
from sim.splits import resolve_buildings

from .common import Parser, UsageError, add_sensing_arguments, number, positive, sensing_configs, world_config

HELP = "pictures and statistics of generated buildings; `scenes import` brings your own mesh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    s = parser
    s.add_argument("--split", default="test", help="train, val, test, seeds:A-B or scenes:NAME,...")
    s.add_argument("--count", type=positive("--count", 1, 1000), default=3)
    s.add_argument("--out", type=Path, default=None, help="where the pictures and stats go (required)")
    s.add_argument("--resolution", type=positive("--resolution", 16, 1024), default=224,
                   help="first-person view resolution for views.png")
    s.add_argument("--texture-richness", type=float, default=None)
    s.add_argument("--texture-repetition", type=float, default=None)
    add_sensing_arguments(s, actuation=False)
    sub = s.add_subparsers(dest="scenes_action", required=False, parser_class=Parser)
    imp = sub.add_parser("import", help="import a mesh (.ply, .obj + .mtl, .glb/.gltf) as scene NAME")
    imp.add_argument("path", type=Path, help="the mesh file")
    imp.add_argument("--name", required=True, help="the scene's name: 1-40 of a-z, 0-9, '_', '-'")
    imp.add_argument("--format", default="auto", help="auto (from the suffix), ply, obj, glb or gltf")
    imp.add_argument("--up", default="z", help="the mesh's up axis: z, or y (glTF, Habitat)")
    imp.add_argument("--units", default="m", help="the mesh's unit: m, cm or mm")
    imp.add_argument("--floor-height", type=number("--floor-height", -1000, 1000), default=None,
                     help="the floor's height in metres after the unit and axis conversion "
                          "(default: the lowest level with the most floor area)")
    imp.add_argument("--storey", type=number("--storey", 2, 10), default=3.5,
                     help="metres of the storey kept above the floor (default 3.5)")
    imp.add_argument("--texture-px", type=positive("--texture-px", 16, 4096), default=1024,
                     help="side of the square each image texture is resampled to (a power of two, "
                          "default 1024)")
    imp.add_argument("--episodes", type=Path, default=None,
                     help="a Habitat PointNav .json.gz whose starts and goals the scene keeps")
    imp.add_argument("--replace", action="store_true", help="import again over a scene of that name")
    sub.add_parser("list", help="the imported scenes")


def run(args) -> int:
    action = getattr(args, "scenes_action", None)
    if action == "import":
        return _import(args)
    if action == "list":
        return _list(args)
    if args.out is None:
        raise UsageError("the following arguments are required: --out")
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


def _import(args) -> int:
    from sim.scans import ImportConfig
    from sim.scene_import import import_scene

    cfg = ImportConfig(format=args.format, up=args.up, units=args.units, floor_height=args.floor_height,
                       storey_m=args.storey, texture_px=args.texture_px)
    card = import_scene(args.path, args.name, cfg, cache=Cache(args.cache_dir), episodes=args.episodes,
                        replace=args.replace)
    print(f"scene {card['name']}: {card['width_m']:.1f} x {card['depth_m']:.1f} m, floor at "
          f"{card['floor_height_m']:.2f} m, {card['triangles_kept']} of {card['triangles_read']} triangles, "
          f"colour {card['colour']}, traversable {card['traversable_m2']:.1f} m2 "
          f"({card['free_fraction']:.2f}), {card['lattice_states']} lattice states, "
          f"SIFT/224 {card['mean_sift_keypoints_224']:.0f}")
    if card["pointnav"]:
        p = card["pointnav"]
        print(f"  {p['episodes']} PointNav episodes snapped to the lattice (start at most "
              f"{p['start_snap_m_max']:.2f} m, goal {p['goal_snap_m_max']:.2f} m off)")
    print(f"  use it with --split scenes:{card['name']}")
    return 0


def _list(args) -> int:
    from sim.scans import imported_scenes

    cards = imported_scenes(Cache(args.cache_dir))
    for c in cards:
        print(f"{c['name']:20s} {c['width_m']:6.1f} x {c['depth_m']:5.1f} m  "
              f"states {c['lattice_states']:6d}  "
              f"{c['colour']:7s}  {c['source']['file']}")
    if not cards:
        print("no imported scenes (compare scenes import PATH --name NAME)")
    return 0
