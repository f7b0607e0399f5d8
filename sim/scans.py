"""Meshes a user brings: scans (Replica, ScanNet, S3DIS, Gibson, Matterport3D, HM3D) as buildings.

:func:`import_scene` reads a triangle mesh (``.ply`` with vertex colours, ``.obj`` + ``.mtl``
with image textures, ``.glb``/``.gltf``), brings it into the suite's frame (:mod:`sim.scene`:
metres, z up, the floor at z = 0, the building in ``[0, width] x [0, depth]``), picks the
floor, cuts a multi-floor mesh to that floor and stores a :class:`~sim.scene.Building` in the
cache under a **scene seed** (:func:`scene_seed`, a range of its own beyond every split), so
that :func:`sim.world.load_world`, the lattice, the episodes and both pipelines treat it as
any generated building; ``--split scenes:NAME,...`` (:func:`sim.splits.resolve_buildings`)
addresses it.

* **Frame**: ``up`` (``z`` or ``y``: a y-up mesh, glTF's and Habitat's convention, maps
  ``(x, y, z) -> (x, -z, y)``), ``units`` (m, cm, mm).
* **Floor**: the triangles facing up within ``floor_slope_deg`` are binned by height
  (``floor_bin_m``); the floor is the lowest bin holding at least ``floor_share`` of the
  largest bin's area (a storey's floor, not a table top), or ``floor_height`` when given
  (metres, in the converted frame). A triangle is kept if it reaches above ``floor -
  floor_tolerance_m`` and starts below the storey's top (``floor + storey_m``, or the next
  level's floor if that is lower), so the storeys below and above are dropped.
* **Semantics**: scans carry none; classes come from geometry: ``floor`` (facing up within
  ``floor_tolerance_m`` of the floor), ``ceiling`` (facing down above ``ceiling_min_m``),
  ``wall`` (steeper than ``wall_slope_deg`` from vertical), :data:`OTHER_CLASS` otherwise.
  The lattice reads only floor and ceiling, as for generated buildings.
* **Colours**: image textures become square power-of-two tiles of ``texture_px`` (the
  renderer's texture path, mip-mapped); vertex colours are kept per vertex and interpolated
  (:attr:`~sim.scene.Building.vertex_rgb`); a mesh with neither renders a flat grey.

Every problem (an unreadable file, no floor, a floor too small for an episode, a bad option)
raises :class:`SceneImportError` with one line, and nothing is stored.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .cache import Cache
from .config import ConfigError, check_choice, check_range, to_dict
from .scene import CLASS_ID, Building

#: Scene seeds live in ``[SCENE_SEED_BASE, SCENE_SEED_BASE + SCENE_SEED_SPAN)``: past every split.
SCENE_SEED_BASE = 1_000_000_000
SCENE_SEED_SPAN = 1_000_000_000
#: Version of the import (bump when the same file and options give another building).
SCAN_VERSION = "scan-1"
#: The class of surfaces that are neither floor, ceiling nor wall (furniture, clutter).
OTHER_CLASS = "table"
FORMATS = ("auto", "ply", "obj", "glb", "gltf")
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
_NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_-]{0,39}$")
_SUFFIX = {".ply": "ply", ".obj": "obj", ".glb": "glb", ".gltf": "gltf"}


class SceneImportError(ValueError):
    """A mesh that cannot become a scene, or a scene that is not in the cache. One line."""


@dataclass(frozen=True)
class ImportConfig:
    """How a user's mesh becomes a building (``compare scenes import``)."""

    format: str = "auto"
    """File format: auto (from the suffix), ply, obj, glb or gltf."""
    up: str = "z"
    """The mesh's up axis: z, or y (glTF, Habitat, most scan exports)."""
    units: str = "m"
    """The mesh's length unit: m, cm or mm."""
    floor_height: float | None = None
    """The floor's height in metres after the unit and axis conversion (None: found, see the
    module docstring); in [-1000, 1000]."""
    storey_m: float = 3.5
    """Height of the kept storey above the floor (metres, 2-10); triangles starting higher go."""
    floor_slope_deg: float = 10.0
    """A triangle within this of facing straight up (or down) is horizontal (degrees, 0-45)."""
    floor_bin_m: float = 0.05
    """Height bins of the floor search (metres, 0.01-0.5)."""
    floor_share: float = 0.5
    """The floor is the lowest bin with this share of the largest bin's area (0.05-1)."""
    floor_tolerance_m: float = 0.05
    """Horizontal surfaces within this of the floor are floor (metres, 0-0.1; the lattice's
    obstacles start at 0.10 m)."""
    ceiling_min_m: float = 1.8
    """Downward-facing surfaces above this are ceiling (metres, 1-5)."""
    wall_slope_deg: float = 60.0
    """Surfaces steeper than this from horizontal are wall (degrees, 30-90)."""
    texture_px: int = 1024
    """Side of the square tile each image texture is resampled to (a power of two, 16-4096;
    the renderer holds about 4 x texture_px^2 bytes a texture)."""
    max_side_m: float = 300.0
    """A storey longer than this a side is refused as a wrong unit or up axis (metres, 5-2000)."""

    def __post_init__(self) -> None:
        o = "ImportConfig"
        check_choice(o, "format", self.format, FORMATS)
        check_choice(o, "up", self.up, ("z", "y"))
        check_choice(o, "units", self.units, tuple(UNITS))
        if self.floor_height is not None:
            check_range(o, "floor_height", self.floor_height, -1000.0, 1000.0)
        check_range(o, "storey_m", self.storey_m, 2.0, 10.0)
        check_range(o, "floor_slope_deg", self.floor_slope_deg, 0.0, 45.0)
        check_range(o, "floor_bin_m", self.floor_bin_m, 0.01, 0.5)
        check_range(o, "floor_share", self.floor_share, 0.05, 1.0)
        check_range(o, "floor_tolerance_m", self.floor_tolerance_m, 0.0, 0.1)
        check_range(o, "ceiling_min_m", self.ceiling_min_m, 1.0, 5.0)
        check_range(o, "wall_slope_deg", self.wall_slope_deg, 30.0, 90.0)
        check_range(o, "texture_px", self.texture_px, 16, 4096, integer=True)
        check_range(o, "max_side_m", self.max_side_m, 5.0, 2000.0)
        if self.texture_px & (self.texture_px - 1):
            raise ConfigError(f"ImportConfig.texture_px = {self.texture_px} must be a power of two")


# ----------------------------------------------------------------------------- names and seeds


def check_scene_name(name: str) -> str:
    """``name`` if it is a valid scene name (lower-case letters, digits, ``_`` and ``-``, at
    most 40, starting with a letter or digit), else :class:`SceneImportError`."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise SceneImportError(f"scene name {name!r} is not allowed; use 1-40 of a-z, 0-9, '_', '-' "
                               "starting with a letter or digit")
    return name


def scene_seed(name: str) -> int:
    """The building seed of scene ``name``: a hash of the name in the scene range, so that
    ``scenes:NAME`` needs no lookup and episodes of a scene are the same on every machine."""
    h = int.from_bytes(hashlib.sha256(check_scene_name(name).encode()).digest()[:8], "big")
    return SCENE_SEED_BASE + h % SCENE_SEED_SPAN


def is_scene_seed(seed: int) -> bool:
    return SCENE_SEED_BASE <= int(seed) < SCENE_SEED_BASE + SCENE_SEED_SPAN


def scene_building_key(seed: int) -> str:
    return f"scene-{int(seed)}.npz"


def scene_card_key(seed: int) -> str:
    return f"scene-{int(seed)}.json"


def scene_episodes_key(seed: int) -> str:
    return f"scene-{int(seed)}-pointnav.json"


# ----------------------------------------------------------------------------- Habitat's frame


def to_habitat(p) -> np.ndarray:
    """Suite positions (..., 3) (z up) in glTF/Habitat's frame (y up, -z north)."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def habitat_rotation(yaw: float) -> list[float]:
    """``[x, y, z, w]``: the rotation about Habitat's +y that turns its forward (-z) to the
    suite's heading ``yaw`` (counter-clockwise from +x, z up)."""
    phi = yaw - math.pi / 2
    return [0.0, math.sin(phi / 2), 0.0, math.cos(phi / 2)]


def habitat_yaw(q) -> float:
    """The suite's heading of a Habitat rotation ``[x, y, z, w]`` (inverse of
    :func:`habitat_rotation` for a rotation about +y; the heading of any other)."""
    x, y, z, w = (float(c) for c in q)
    fx = -2.0 * (x * z + w * y)  # R (0, 0, -1): Habitat's forward, rotated
    fz = -(1.0 - 2.0 * (x * x + y * y))
    return math.atan2(-fz, fx)


def from_habitat(p) -> np.ndarray:
    """Inverse of :func:`to_habitat`."""
    p = np.asarray(p, np.float64)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


# ----------------------------------------------------------------------------- reading


@dataclass
class RawMesh:
    """A mesh as read, in its own frame and units."""

    vertices: np.ndarray  #: (V, 3) float64
    triangles: np.ndarray  #: (T, 3) int64
    vertex_rgb: np.ndarray | None = None  #: (V, 3) uint8
    tri_uv: np.ndarray | None = None  #: (T, 3, 2) float64, v = 0 at the image's first row
    tri_texture: np.ndarray | None = None  #: (T,) int64 index into textures, -1 = none
    textures: tuple[np.ndarray, ...] = ()  #: (H, W, 3) uint8 images


def mesh_format(path: Path, fmt: str = "auto") -> str:
    if fmt != "auto":
        return fmt
    f = _SUFFIX.get(path.suffix.lower())
    if f is None:
        raise SceneImportError(f"cannot tell the format of {path.name!r} from its suffix; "
                               f"give --format ({', '.join(FORMATS[1:])})")
    return f


def read_mesh(path: str | Path, fmt: str = "auto") -> RawMesh:
    """Read ``path`` through Open3D (trimesh where Open3D gives no triangles)."""
    path = Path(path)
    if not path.is_file():
        raise SceneImportError(f"mesh file {str(path)!r} does not exist")
    fmt = mesh_format(path, fmt)
    raw = _read_open3d(path)
    if raw is None or len(raw.triangles) == 0:
        raw = _read_trimesh(path, fmt)
    if raw is None or len(raw.triangles) == 0:
        raise SceneImportError(f"cannot read a triangle mesh from {str(path)!r} as {fmt}")
    v = raw.vertices
    if not np.isfinite(v).all():
        raise SceneImportError(f"mesh {str(path)!r} has non-finite vertex coordinates")
    return raw


def _read_open3d(path: Path) -> RawMesh | None:
    import open3d as o3d

    level = o3d.utility.get_verbosity_level()
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    try:
        m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    except Exception:  # noqa: BLE001 - an unreadable file is reported below, in one line
        return None
    finally:
        o3d.utility.set_verbosity_level(level)
    tri = np.asarray(m.triangles, np.int64)
    if len(tri) == 0:
        return None
    raw = RawMesh(np.asarray(m.vertices, np.float64), tri)
    if m.has_vertex_colors():
        raw.vertex_rgb = np.clip(np.rint(np.asarray(m.vertex_colors) * 255), 0, 255).astype(np.uint8)
    texs = [np.asarray(t) for t in m.textures]
    if m.has_triangle_uvs() and any(t.ndim == 3 for t in texs):
        # Open3D flips its texture images so that row = v * H (v = 0 at the first row)
        raw.tri_uv = np.asarray(m.triangle_uvs, np.float64).reshape(-1, 3, 2)
        ids = np.asarray(m.triangle_material_ids, np.int64)
        if ids.shape != (len(tri),):
            ids = np.zeros(len(tri), np.int64)
        keep = [i for i, t in enumerate(texs) if t.ndim == 3]
        remap = np.full(len(texs) + 1, -1, np.int64)
        remap[keep] = np.arange(len(keep))
        raw.tri_texture = remap[np.where((ids >= 0) & (ids < len(texs)), ids, len(texs))]
        raw.textures = tuple(_rgb8(texs[i]) for i in keep)
    return raw


def _read_trimesh(path: Path, fmt: str) -> RawMesh | None:
    try:
        import trimesh

        m = trimesh.load(str(path), file_type=fmt, force="mesh", process=False)
    except Exception:  # noqa: BLE001 - reported by the caller in one line
        return None
    if not hasattr(m, "faces") or len(m.faces) == 0:
        return None
    raw = RawMesh(np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64))
    vis = m.visual
    if getattr(vis, "kind", None) == "vertex":
        raw.vertex_rgb = np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8)
    elif getattr(vis, "kind", None) == "texture" and vis.uv is not None:
        img = getattr(vis.material, "image", None) or getattr(vis.material, "baseColorTexture", None)
        if img is not None:
            uv = np.asarray(vis.uv, np.float64)[raw.triangles]
            uv[..., 1] = 1.0 - uv[..., 1]  # trimesh keeps OBJ's v (0 at the image's last row)
            raw.tri_uv = uv
            raw.tri_texture = np.zeros(len(raw.triangles), np.int64)
            raw.textures = (_rgb8(np.asarray(img.convert("RGB"))),)
    return raw


def _rgb8(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img)
    if a.dtype != np.uint8:
        scale = 255.0 if a.max() <= 1.0 else 1.0
        a = np.clip(np.rint(a.astype(np.float64) * scale), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    return np.ascontiguousarray(a[..., :3])


# ----------------------------------------------------------------------------- to a building


def _face_normals(v: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = v[tri]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    return np.divide(n, area2[:, None], out=np.zeros_like(n), where=area2[:, None] > 0), 0.5 * area2


def find_floor(v: np.ndarray, tri: np.ndarray, cfg: ImportConfig) -> tuple[float, float]:
    """``(floor, top)``: the floor's height (see the module docstring) and where the kept
    storey ends: ``floor + storey_m``, or below the next level (a storey's floor at least 2 m
    up) if that comes first. :class:`SceneImportError` if no triangle faces up."""
    n, area = _face_normals(v, tri)
    up = n[:, 2] >= math.cos(math.radians(cfg.floor_slope_deg))
    if not up.any():
        raise SceneImportError("the mesh has no upward-facing surface to stand on (no floor); "
                               "check --up, or give --floor-height")
    z = v[tri[up]].mean(axis=1)[:, 2]
    b = np.floor((z - z.min()) / cfg.floor_bin_m).astype(np.int64)
    hist = np.bincount(b, weights=area[up])
    levels = np.flatnonzero(hist >= cfg.floor_share * hist.max())
    if cfg.floor_height is not None:
        floor = float(cfg.floor_height)
    else:
        inb = b == int(levels[0])
        floor = float(np.average(z[inb], weights=np.maximum(area[up][inb], 1e-12)))
    level_z = z.min() + levels * cfg.floor_bin_m
    above = level_z[level_z >= floor + 2.0]
    top = floor + cfg.storey_m
    if above.size:
        top = min(top, float(above.min()) - cfg.floor_tolerance_m)
    return floor, top


def _tiles(raw: RawMesh, cfg: ImportConfig, keep: np.ndarray):
    """(tiles, tri_tile, tri_uv) of the kept triangles: one tile per image texture (resampled
    to texture_px square) plus a flat grey tile (the last) for untextured triangles."""
    import cv2

    s = cfg.texture_px
    t = int(keep.sum())
    grey = np.full((1, s, s, 3), 160, np.uint8)
    if raw.tri_uv is None or not raw.textures:
        return grey, np.zeros(t, np.int32), np.full((t, 3, 2), 0.5, np.float32)
    tiles = [cv2.resize(im, (s, s), interpolation=cv2.INTER_AREA if min(im.shape[:2]) >= s
                        else cv2.INTER_LINEAR) for im in raw.textures]
    tex = raw.tri_texture[keep]
    uv = raw.tri_uv[keep].copy()
    # UVs that wrap (repeat): shift each triangle by whole tiles to sit over [0, 1]
    uv -= np.floor(uv.mean(axis=1, keepdims=True))
    tri_tile = np.where(tex >= 0, tex, len(tiles)).astype(np.int32)
    uv = np.where((tex >= 0)[:, None, None], np.clip(uv, 0.0, 1.0), 0.5)
    return np.concatenate([np.stack(tiles), grey]), tri_tile, uv.astype(np.float32)


def to_building(raw: RawMesh, cfg: ImportConfig, *, seed: int, building_id: str,
                provenance: dict[str, Any] | None = None) -> tuple[Building, dict[str, Any]]:
    """The building of a read mesh, and facts of the conversion (floor height found, triangles
    kept and dropped)."""
    v = raw.vertices * UNITS[cfg.units]
    if cfg.up == "y":
        v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], axis=1)
    tri = raw.triangles
    if tri.min() < 0 or tri.max() >= len(v):
        raise SceneImportError("the mesh's triangles index past its vertices")
    floor, top = find_floor(v, tri, cfg)
    zs = v[tri][:, :, 2]
    # what reaches the storey: not wholly below the floor (the storey below's ceiling), not
    # starting above its top (the storey above)
    keep = (zs.max(axis=1) >= floor - cfg.floor_tolerance_m) & (zs.min(axis=1) < top)
    if not keep.any():
        raise SceneImportError(f"no triangle lies in the storey above the floor at {floor:.2f} m")
    used = np.unique(tri[keep])
    remap = np.full(len(v), -1, np.int64)
    remap[used] = np.arange(len(used))
    verts = v[used]
    verts[:, 2] -= floor
    lo = verts[:, :2].min(axis=0)
    verts[:, :2] -= lo
    side = verts[:, :2].max(axis=0)
    if side.max() > cfg.max_side_m:
        raise SceneImportError(f"the storey is {side[0]:.0f} x {side[1]:.0f} m, more than max_side_m = "
                               f"{cfg.max_side_m:g} m a side: check --units ({cfg.units}) "
                               f"and --up ({cfg.up})")
    ktri = remap[tri[keep]]
    n, _ = _face_normals(verts, ktri)
    p = verts[ktri]
    cos_h = math.cos(math.radians(cfg.floor_slope_deg))
    cls = np.full(len(ktri), CLASS_ID[OTHER_CLASS], np.uint8)
    cls[np.abs(n[:, 2]) <= math.cos(math.radians(cfg.wall_slope_deg))] = CLASS_ID["wall"]
    on_floor = (n[:, 2] >= cos_h) & (np.abs(p[:, :, 2]).max(axis=1) <= cfg.floor_tolerance_m)
    cls[on_floor] = CLASS_ID["floor"]
    cls[(n[:, 2] <= -cos_h) & (p[:, :, 2].min(axis=1) >= cfg.ceiling_min_m)] = CLASS_ID["ceiling"]
    if not on_floor.any():
        raise SceneImportError(f"no floor surface at the floor height {floor:.2f} m")
    tiles, tri_tile, tri_uv = _tiles(raw, cfg, keep)
    vrgb = np.zeros((0, 3), np.uint8)
    if raw.vertex_rgb is not None and (raw.tri_uv is None or not raw.textures):
        vrgb = np.ascontiguousarray(raw.vertex_rgb[used])
    ext = verts.max(axis=0)
    ceil = cls == CLASS_ID["ceiling"]
    top = float(np.percentile(p[ceil][:, :, 2], 50)) if ceil.any() else float(min(ext[2], cfg.storey_m))
    b = Building(
        building_id=building_id, seed=int(seed),
        config={"import": to_dict(cfg), **(provenance or {})}, generator_version=SCAN_VERSION,
        vertices=np.ascontiguousarray(verts, np.float32), triangles=np.ascontiguousarray(ktri, np.int32),
        tri_class=cls, tri_tile=tri_tile, tri_uv=tri_uv, tiles=tiles, wall_height=round(top, 4),
        width=float(ext[0]), depth=float(ext[1]), vertex_rgb=vrgb,
    )
    facts = {"floor_height_m": round(floor, 4), "offset_xy_m": [round(float(x), 4) for x in lo],
             "triangles_read": int(len(tri)), "triangles_kept": int(keep.sum()),
             "colour": "vertex" if b.vertex_coloured else ("texture" if raw.textures else "flat")}
    return b, facts


# ----------------------------------------------------------------------------- the store


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_scene_building(seed: int, cache: Cache) -> Building:
    """The stored building of scene seed ``seed``; :class:`SceneImportError` if none was imported."""
    payload = cache.read(scene_building_key(seed))
    if payload is None:
        raise SceneImportError(f"no imported scene has seed {seed} in {cache.root}; "
                               "run `compare scenes import PATH --name NAME` first")
    return Building.from_bytes(payload)


def scene_card(name: str, cache: Cache) -> dict[str, Any]:
    """The card of imported scene ``name`` (:class:`SceneImportError` if it is not imported)."""
    payload = cache.read(scene_card_key(scene_seed(name)))
    if payload is None:
        raise SceneImportError(f"scene {name!r} is not imported in {cache.root}; "
                               "run `compare scenes import PATH --name NAME` first")
    return json.loads(payload)


def scene_digest(seed: int, cache: Cache) -> str:
    """The stored scene's mesh hash (keys of everything derived from it)."""
    payload = cache.read(scene_card_key(seed))
    if payload is None:
        raise SceneImportError(f"no imported scene has seed {seed} in {cache.root}")
    return json.loads(payload)["mesh_sha256"]


def stored_pointnav(seed: int, cache: Cache) -> list[dict] | None:
    """The PointNav starts and goals stored with a scene, snapped to its lattice (``start``
    a state, ``goal`` a node; None if the scene has none)."""
    payload = cache.read(scene_episodes_key(seed))
    return None if payload is None else json.loads(payload)


def imported_scenes(cache: Cache) -> list[dict[str, Any]]:
    """Cards of every imported scene in the cache, by name."""
    out = []
    for p in sorted(cache.root.glob("scene-*.json")):
        if p.name.endswith("-pointnav.json"):
            continue
        payload = cache.read(p.name)
        if payload is not None:
            out.append(json.loads(payload))
    return sorted(out, key=lambda c: c["name"])


def remove_scene(seed: int, cache: Cache) -> list[str]:
    """Delete a scene and everything the cache derived from it (lattices, renders, maps of its
    seed); returns the removed names."""
    gone = []
    for p in cache.root.glob(f"*{int(seed)}*"):
        if re.search(rf"(^|[-_]){int(seed)}([-_.]|$)", p.name):
            p.unlink(missing_ok=True)
            gone.append(p.name)
    return sorted(gone)


def read_pointnav(path: str | Path) -> list[dict[str, Any]]:
    """The episodes of a Habitat PointNav ``.json.gz`` (or ``.json``), checked for the fields
    the suite uses."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        doc = json.loads(gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw)
    except (OSError, ValueError) as e:
        raise SceneImportError(f"cannot read PointNav episodes from {str(path)!r}: {e}") from e
    eps = doc.get("episodes") if isinstance(doc, dict) else None
    if not isinstance(eps, list) or not eps:
        raise SceneImportError(f"{str(path)!r} has no 'episodes' list")
    for i, e in enumerate(eps):
        problem = pointnav_problem(e)
        if problem:
            raise SceneImportError(f"{str(path)!r} episode {i}: {problem}")
    return eps


def pointnav_problem(e: Any) -> str | None:
    """What is wrong with one PointNav episode (None if it has every field the schema asks for)."""
    if not isinstance(e, dict):
        return "not an object"
    for k in ("episode_id", "scene_id", "start_position", "start_rotation", "goals"):
        if k not in e:
            return f"missing {k!r}"

    def vec(x, n):
        return isinstance(x, list) and len(x) == n and all(isinstance(c, int | float) for c in x)

    if not vec(e["start_position"], 3):
        return "start_position must be 3 numbers"
    if not vec(e["start_rotation"], 4):
        return "start_rotation must be a quaternion [x, y, z, w]"
    q = np.asarray(e["start_rotation"], np.float64)
    if abs(np.linalg.norm(q) - 1.0) > 1e-3:
        return "start_rotation is not a unit quaternion"
    if not isinstance(e["goals"], list) or not e["goals"]:
        return "goals must be a non-empty list"
    for g in e["goals"]:
        if not isinstance(g, dict) or not vec(g.get("position"), 3):
            return "every goal needs a position of 3 numbers"
        if "radius" in g and g["radius"] is not None and not isinstance(g["radius"], int | float):
            return "a goal's radius must be a number"
    info = e.get("info", {})
    if info and "geodesic_distance" in info and not isinstance(info["geodesic_distance"], int | float):
        return "info.geodesic_distance must be a number"
    return None
