"""``compare scenes import``: a user's mesh checked, converted and stored as a scene.

:func:`import_scene` runs :mod:`sim.scans` (read, frame, floor, cut, colours), builds the
lattice with the rules of generated buildings, makes sure one path-following episode fits,
optionally snaps a Habitat PointNav episode file's starts and goals to the lattice, measures
the scene (area, free fraction, lattice size, mean SIFT keypoints of 224 px views) and only then
writes the building, its card and the snapped episodes: a failure leaves nothing in the cache.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from .cache import Cache
from .config import to_dict
from .episodes import EpisodeConfig, make_episode
from .lattice import Lattice
from .provenance import provenance
from .scans import (
    SCAN_VERSION,
    ImportConfig,
    SceneImportError,
    check_scene_name,
    file_sha256,
    from_habitat,
    habitat_yaw,
    read_mesh,
    read_pointnav,
    remove_scene,
    scene_building_key,
    scene_card_key,
    scene_episodes_key,
    scene_seed,
    to_building,
)
from .splits import BuildingRef
from .world import World, WorldConfig

#: Views whose SIFT keypoints the card averages (random valid states, seeded by the scene).
SIFT_VIEWS = 20


def _snap_pointnav(lat: Lattice, eps: list[dict], offset_xy, floor_z: float, cfg: ImportConfig) -> list[dict]:
    """Starts and goals of PointNav episodes (in the mesh's Habitat frame and units) snapped to
    the lattice: the nearest valid state, with the snapping error in metres and radians."""
    from .scans import UNITS

    out = []
    s = UNITS[cfg.units]
    for e in eps:
        st = from_habitat(np.asarray(e["start_position"], np.float64) * s) if cfg.up == "y" \
            else np.asarray(e["start_position"], np.float64) * s
        gl = from_habitat(np.asarray(e["goals"][0]["position"], np.float64) * s) if cfg.up == "y" \
            else np.asarray(e["goals"][0]["position"], np.float64) * s
        yaw = habitat_yaw(e["start_rotation"])
        pose = np.array([st[0] - offset_xy[0], st[1] - offset_xy[1], yaw])
        gpose = np.array([gl[0] - offset_xy[0], gl[1] - offset_xy[1], 0.0])
        start = lat.nearest_valid_state(pose)
        goal = lat.nearest_valid_state(gpose)
        sp, gp = lat.pose(np.array(start)), lat.pose(np.array(goal))
        dyaw = (sp[2] - yaw + math.pi) % (2 * math.pi) - math.pi
        out.append({"episode_id": str(e["episode_id"]), "start": list(start), "goal": list(goal[:2]),
                    "start_snap_m": round(float(np.hypot(*(sp[:2] - pose[:2]))), 4),
                    "start_snap_yaw_rad": round(float(abs(dyaw)), 4),
                    "goal_snap_m": round(float(np.hypot(*(gp[:2] - gpose[:2]))), 4),
                    "height_m": round(float(st[2] - floor_z), 4)})
    return out


def import_scene(
    path: str | Path,
    name: str,
    config: ImportConfig | None = None,
    *,
    cache: Cache | str | Path | None = None,
    world_config: WorldConfig | None = None,
    episodes: str | Path | None = None,
    replace: bool = False,
) -> dict[str, Any]:
    """Import ``path`` as scene ``name`` (see the module docstring); returns its card.

    ``replace``: a scene of that name is replaced (with everything derived from it);
    otherwise an existing name is refused. ``episodes``: a Habitat PointNav ``.json.gz`` whose
    starts and goals the scene keeps (snapped to its lattice; their errors on the card)."""
    cfg = config or ImportConfig()
    wcfg = world_config or WorldConfig()
    c = cache if isinstance(cache, Cache) else Cache(cache)
    check_scene_name(name)
    seed = scene_seed(name)
    if c.read(scene_card_key(seed)) is not None and not replace:
        raise SceneImportError(f"scene {name!r} is already imported; pass --replace to import it again")
    path = Path(path)
    t0 = time.perf_counter()
    raw = read_mesh(path, cfg.format)
    sha = file_sha256(path)
    b, facts = to_building(raw, cfg, seed=seed, building_id=f"scene-{name}",
                           provenance={"source": path.name, "source_sha256": sha})
    try:
        lat = Lattice.from_building(b, wcfg.lattice)
    except ValueError as e:
        raise SceneImportError(f"scene {name!r}: {e}; check --units ({cfg.units}), --up ({cfg.up}) "
                               "and --floor-height") from e
    ecfg = EpisodeConfig()
    try:
        make_episode(lat, BuildingRef("scenes", 0, seed), "path-following", 0, ecfg)
    except RuntimeError as e:
        lo, hi = ecfg.path_distance
        raise SceneImportError(
            f"scene {name!r}: the traversable floor ({lat.num_valid_states} lattice states) is too small "
            f"for a path-following episode ({lo}-{hi} actions from start to goal)") from e
    snapped = None
    if episodes is not None:
        snapped = _snap_pointnav(lat, read_pointnav(episodes), facts["offset_xy_m"],
                                 facts["floor_height_m"], cfg)
    world = World(b, lat, wcfg)
    states = lat.valid_states()
    rng = np.random.default_rng(seed)
    pick = states[rng.choice(len(states), size=min(SIFT_VIEWS, len(states)), replace=False)]
    import cv2

    sift = cv2.SIFT_create()
    views = world.renderer.render(lat.pose(pick), 224, depth=False).rgb
    kp = [len(sift.detect(cv2.cvtColor(v, cv2.COLOR_RGB2GRAY), None)) for v in views]
    card = {
        "name": name, "seed": seed, "building_id": b.building_id, "scan_version": SCAN_VERSION,
        "source": {"file": path.name, "sha256": sha, "bytes": path.stat().st_size},
        "import": to_dict(cfg), **facts,
        "area_m2": round(b.width * b.depth, 3), "width_m": round(b.width, 4), "depth_m": round(b.depth, 4),
        "storey_height_m": b.wall_height,
        "traversable_m2": round(float(lat.traversable.sum()) * wcfg.lattice.cell_m ** 2, 3),
        "free_fraction": round(float(lat.traversable.mean()), 4),
        "lattice_states": int(lat.num_valid_states), "triangles": b.num_triangles,
        "tiles": int(b.tiles.shape[0]),
        "mean_sift_keypoints_224": round(float(np.mean(kp)), 2), "sift_views": len(kp),
        "mesh_sha256": b.mesh_sha256(), "lattice": to_dict(wcfg.lattice),
        "pointnav": None if snapped is None else {
            "file": Path(episodes).name, "episodes": len(snapped),
            "start_snap_m_max": max(e["start_snap_m"] for e in snapped),
            "goal_snap_m_max": max(e["goal_snap_m"] for e in snapped)},
        "import_s": round(time.perf_counter() - t0, 3),
        "provenance": provenance(),
    }
    if replace:
        remove_scene(seed, c)
    # the building first, the card last: a scene without its card is not imported
    c.write(scene_building_key(seed), b.to_bytes())
    if snapped is not None:
        c.write(scene_episodes_key(seed), json.dumps(snapped, sort_keys=True).encode())
    c.write(scene_card_key(seed), json.dumps(card, sort_keys=True, indent=1).encode())
    return card
