"""``compare export``: buildings as meshes and episodes as Habitat PointNav files.

* :func:`export_mesh`: a building as ``.glb`` (its tiles packed into one texture atlas),
  ``.obj`` (+ ``.mtl`` and the atlas image) or ``.ply`` (vertex colours sampled from the
  tiles at the corners), through trimesh. ``.glb`` and ``.obj`` are written in glTF's and
  Habitat's frame (y up: the suite's ``(x, y, z)`` is ``(x, z, -y)``), ``.ply`` in the suite's
  (z up). ``compare scenes import`` reads all three back (``--up y`` for glb/obj).
* :func:`pointnav_episode`: one path-following episode as a Habitat PointNav episode
  (``episode_id``, ``scene_id``, ``start_position``, ``start_rotation`` ``[x, y, z, w]`` about
  +y, ``goals`` with ``position`` and ``radius``, ``info.geodesic_distance`` in metres: the
  shortest way over the lattice's forward moves).
* :func:`export_split`: every building of a split and its episodes, plus the suite's own
  episode file.
"""

from __future__ import annotations

import gzip
import io
import json
import math
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from .cache import Cache
from .episodes import Episode, episode_set
from .lattice import DIRS, Lattice
from .provenance import provenance
from .scans import habitat_rotation, to_habitat
from .scene import Building
from .splits import resolve_buildings
from .world import WorldConfig, load_world

MESH_FORMATS = ("glb", "obj", "ply")
#: Habitat PointNav goal radius written to the episodes (metres): half a lattice step, i.e.
#: the goal node. The suite's own success (final geodesic distance <= 3 actions) is looser.
GOAL_RADIUS_M = 0.2


class ExportError(ValueError):
    """A bad export request (format, split); one line."""


def _atlas(b: Building, texture_px: int | None):
    """(atlas (H, W, 3) uint8, per-corner UVs (T, 3, 2) in the atlas, v = 0 at its first row)."""
    import cv2

    tiles = b.tiles
    if texture_px is not None and texture_px != tiles.shape[1]:
        tiles = np.stack([cv2.resize(t, (texture_px, texture_px), interpolation=cv2.INTER_AREA)
                          for t in tiles])
    n, s = tiles.shape[0], tiles.shape[1]
    cols = int(math.ceil(math.sqrt(n)))
    rows = int(math.ceil(n / cols))
    atlas = np.zeros((rows * s, cols * s, 3), np.uint8)
    for k in range(n):
        r, c = divmod(k, cols)
        atlas[r * s:(r + 1) * s, c * s:(c + 1) * s] = tiles[k]
    r, c = np.divmod(b.tri_tile.astype(np.int64), cols)
    # inside each tile by half a texel, so that filtering does not reach the neighbour
    e = 0.5 / s
    uv = np.clip(b.tri_uv.astype(np.float64), e, 1 - e)
    out = np.empty_like(uv)
    out[..., 0] = (c[:, None] + uv[..., 0]) / cols
    out[..., 1] = (r[:, None] + uv[..., 1]) / rows
    return atlas, out


def _corner_colours(b: Building) -> np.ndarray:
    """(T, 3, 3) uint8 colour at each triangle corner: the vertex colour, or the tile's texel."""
    if b.vertex_coloured:
        return b.vertex_rgb[b.triangles]
    s = b.tiles.shape[1]
    uv = np.clip(b.tri_uv, 0, 1 - 1e-6)
    col = (uv[..., 0] * s).astype(np.int64)
    row = (uv[..., 1] * s).astype(np.int64)
    return b.tiles[b.tri_tile[:, None], row, col]


def export_mesh(b: Building, path: str | Path, *, texture_px: int | None = None,
                image_format: str = "png") -> Path:
    """Write building ``b`` to ``path`` (the suffix picks glb, obj or ply; see the module
    docstring). ``texture_px``: resample tiles to this side first (None: as they are);
    ``image_format``: png (lossless) or jpeg for the atlas of glb/obj."""
    import trimesh
    from PIL import Image

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in MESH_FORMATS:
        raise ExportError(f"mesh format {fmt!r} of {path.name!r} is not supported; choose one of "
                          f"{', '.join(MESH_FORMATS)}")
    if image_format not in ("png", "jpeg"):
        raise ExportError(f"image format {image_format!r} is not supported; choose png or jpeg")
    path.parent.mkdir(parents=True, exist_ok=True)
    t = b.num_triangles
    corners = b.vertices.astype(np.float64)[b.triangles].reshape(-1, 3)  # one vertex per corner
    faces = np.arange(3 * t, dtype=np.int64).reshape(t, 3)
    if fmt == "ply":
        cc = _corner_colours(b).reshape(-1, 3)
        m = trimesh.Trimesh(corners, faces, vertex_colors=np.c_[cc, np.full(len(cc), 255, np.uint8)],
                            process=False)
        m.export(str(path))
        return path
    v = to_habitat(corners)
    if b.vertex_coloured:
        cc = _corner_colours(b).reshape(-1, 3)
        m = trimesh.Trimesh(v, faces, vertex_colors=np.c_[cc, np.full(len(cc), 255, np.uint8)], process=False)
    else:
        atlas, uv = _atlas(b, texture_px)
        uv = uv.reshape(-1, 2).copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # trimesh keeps OBJ's v (0 at the image's last row)
        buf = io.BytesIO()
        Image.fromarray(atlas).save(buf, format="JPEG" if image_format == "jpeg" else "PNG", quality=92)
        img = Image.open(io.BytesIO(buf.getvalue()))
        material = trimesh.visual.material.SimpleMaterial(image=img, diffuse=[255, 255, 255, 255])
        m = trimesh.Trimesh(v, faces, visual=trimesh.visual.TextureVisuals(uv=uv, material=material),
                            process=False)
    m.export(str(path))
    return path


def node_geodesic_m(lat: Lattice, goal_xy: tuple[int, int]) -> np.ndarray:
    """(ny, nx) metres of the shortest way from every node to the goal node over forward
    moves (turns are free; ``inf`` where none), by BFS on the nodes."""
    ny, nx = lat.shape
    d = np.full((ny, nx), np.inf)
    gx, gy = goal_xy
    d[gy, gx] = 0.0
    q = deque([(gx, gy)])
    fwd = lat.forward_ok
    while q:
        x, y = q.popleft()
        for th, (dx, dy) in enumerate(DIRS):
            px, py = x - int(dx), y - int(dy)  # a node whose forward in th reaches (x, y)
            if 0 <= px < nx and 0 <= py < ny and fwd[py, px, th] and not np.isfinite(d[py, px]):
                d[py, px] = d[y, x] + 1
                q.append((px, py))
    return d * lat.config.step_m


def pointnav_episode(lat: Lattice, e: Episode, scene_id: str) -> dict[str, Any]:
    """Episode ``e`` (any task with a start and a goal) as a Habitat PointNav episode."""
    sp = lat.pose(np.array(e.start))
    gp = lat.pose(np.array(e.goal))
    geo = float(node_geodesic_m(lat, (int(e.goal[0]), int(e.goal[1])))[e.start[1], e.start[0]])
    return {
        "episode_id": e.episode_id, "scene_id": scene_id,
        "start_position": [round(float(c), 6) for c in to_habitat([sp[0], sp[1], 0.0])],
        "start_rotation": [round(float(c), 9) for c in habitat_rotation(float(sp[2]))],
        "goals": [{"position": [round(float(c), 6) for c in to_habitat([gp[0], gp[1], 0.0])],
                   "radius": GOAL_RADIUS_M}],
        "info": {"geodesic_distance": round(geo, 6), "start_distance_actions": int(e.start_distance),
                 "steps": int(e.steps), "noise_seed": int(e.noise_seed)},
    }


def export_split(
    split: str,
    out: str | Path,
    *,
    buildings: int = 10,
    episodes: int = 100,
    task: str = "path-following",
    mesh_format: str = "glb",
    texture_px: int | None = None,
    image_format: str = "png",
    cache: Cache | None = None,
    world_config: WorldConfig | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Every building of ``split`` (the first ``buildings``) as ``OUT/scenes/<id>.<format>``, the
    first ``episodes`` of ``(split, task)`` as ``OUT/<task>.json.gz`` (Habitat PointNav, one file
    for the split, ``scene_id`` relative to ``OUT``) and ``OUT/episodes-<task>.json.gz`` (the
    suite's own episode set), and ``OUT/export.json`` (what was written, config, provenance)."""
    from tqdm import tqdm

    if mesh_format not in MESH_FORMATS:
        raise ExportError(f"mesh format {mesh_format!r} is not supported; choose one of "
                          f"{', '.join(MESH_FORMATS)}")
    out = Path(out)
    c = cache or Cache()
    wcfg = world_config or WorldConfig()
    refs = resolve_buildings(split, buildings, for_eval=False)
    es = episode_set(split, task, episodes, num_buildings=len(refs), world_config=wcfg, cache=c,
                     progress=progress)
    out.mkdir(parents=True, exist_ok=True)
    scenes: dict[int, str] = {}
    lattices: dict[int, Lattice] = {}
    for ref in tqdm(refs, desc="export buildings", unit="building", disable=not progress):
        w = load_world(ref.seed, wcfg, cache=c)
        rel = f"scenes/{w.building.building_id}.{mesh_format}"
        export_mesh(w.building, out / rel, texture_px=texture_px, image_format=image_format)
        scenes[ref.seed], lattices[ref.seed] = rel, w.lattice
    pn = [pointnav_episode(lattices[e.building_seed], e, scenes[e.building_seed]) for e in es.episodes]
    with gzip.open(out / f"{task}.json.gz", "wt") as f:
        json.dump({"episodes": pn}, f)
    (out / f"episodes-{task}.json.gz").write_bytes(es.to_bytes())
    doc = {"split": split, "task": task, "buildings": [{"seed": s, "file": p} for s, p in scenes.items()],
           "episodes": len(pn), "mesh_format": mesh_format, "texture_px": texture_px,
           "image_format": image_format, "frame": "y up (glTF, Habitat)" if mesh_format != "ply" else "z up",
           "goal_radius_m": GOAL_RADIUS_M, "provenance": provenance()}
    (out / "export.json").write_text(json.dumps(doc, indent=1, sort_keys=True))
    return doc
