"""Figure-quality first-person views with Open3D's Filament ``OffscreenRenderer``.

For nicer figures only, never for training data: :mod:`sim.renderer` is the
renderer of record (exact, 100-1000x faster). Same frames and camera model as
:mod:`sim.camera` (OpenCV camera, ``cam_from_world`` extrinsics); the Filament
depth buffer agrees with the ray caster's z-depth.

Here Filament runs on the CPU through Vulkan llvmpipe. Its quirks, handled here:

* Deleting an ``OffscreenRenderer``, or exiting with two alive, aborts the
  process, so there is exactly **one renderer per process** (a lazy module
  singleton, never deleted) and its framebuffer size is fixed when it is
  created: every view is rendered on a square canvas of ``canvas_px()``
  pixels and resampled to the requested resolution (area averaging, i.e.
  supersampled anti-aliasing when the request is smaller).
* numpy textures need ``np.flipud`` for ``albedo_img``.
* A broken graphics stack can abort rather than raise, so before the first
  renderer is created a short probe runs in a subprocess; if it fails,
  :func:`render_filament` raises :class:`RuntimeError` with the probe's output.

The mesh is the building's (Open3D's lit material is double-sided), textured from an
atlas of all tiles (2 px replicated border against bleeding), lit by a sun
along :data:`sim.renderer.LIGHT_DIR` and ambient (image-based) light, with shadows off (the ceiling
would shade everything) and linear tone mapping.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from typing import Any

import numpy as np

from .camera import CameraConfig, cam_from_world, intrinsics
from .renderer import LIGHT_DIR
from .scene import Building

#: Default canvas side in pixels (env ``NAVCOMPARE_FILAMENT_CANVAS`` overrides it).
DEFAULT_CANVAS_PX = 512
#: Largest texture atlas side; tiles are downscaled to fit.
MAX_ATLAS_PX = 8192
_PAD = 2

_state: dict[str, Any] = {}

_PROBE = """
import numpy as np
import open3d as o3d
import open3d.visualization.rendering as rendering
r = rendering.OffscreenRenderer(16, 16)
m = o3d.geometry.TriangleMesh.create_box(1, 1, 1)
m.compute_vertex_normals()
mat = rendering.MaterialRecord()
mat.shader = "defaultLit"
r.scene.add_geometry("b", m, mat)
r.setup_camera(60.0, [0.5, 0.5, 0.5], [3, 3, 3], [0, 0, 1])
img = np.asarray(r.render_to_image())
assert img.shape == (16, 16, 3), img.shape
print("FILAMENT_OK")
"""


def canvas_px() -> int:
    """Side of the square canvas Filament renders on in this process."""
    if "renderer" in _state:
        return int(_state["canvas"])
    return int(os.environ.get("NAVCOMPARE_FILAMENT_CANVAS", DEFAULT_CANVAS_PX))


def filament_available(timeout_s: float = 120.0) -> tuple[bool, str]:
    """Whether Filament can render here: ``(ok, probe output)``, probed once per process
    in a subprocess (a failing graphics stack may abort instead of raising)."""
    if "probe" not in _state:
        try:
            p = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                               timeout=timeout_s)
            ok = p.returncode == 0 and "FILAMENT_OK" in p.stdout
            msg = (p.stdout + p.stderr)[-3000:] + f"\n(exit code {p.returncode})"
        except (OSError, subprocess.TimeoutExpired) as e:
            ok, msg = False, repr(e)
        _state["probe"] = (ok, msg)
    return _state["probe"]


def _renderer():
    """The process-wide ``OffscreenRenderer`` (created on first use, never deleted)."""
    if "renderer" not in _state:
        ok, msg = filament_available()
        if not ok:
            raise RuntimeError(
                "Open3D Filament OffscreenRenderer does not work here (needs libEGL/libGL and a "
                "Vulkan driver such as mesa-vulkan-drivers + libvulkan1). Probe output:\n" + msg)
        import open3d.visualization.rendering as rendering

        c = canvas_px()
        r = rendering.OffscreenRenderer(c, c)
        scene = r.scene
        scene.set_background([0.0, 0.0, 0.0, 1.0])
        scene.view.set_shadowing(False)
        scene.view.set_color_grading(rendering.ColorGrading(
            rendering.ColorGrading.Quality.HIGH, rendering.ColorGrading.ToneMapping.LINEAR))
        sun = (-LIGHT_DIR).astype(np.float32)
        scene.scene.set_sun_light(sun, np.ones(3, np.float32), 60000.0)
        scene.scene.enable_sun_light(True)
        # Extra directional lights are ignored here; ambient (IBL) light keeps ceilings visible.
        scene.scene.set_indirect_light_intensity(55000.0)
        _state["renderer"] = r
        _state["canvas"] = c
    return _state["renderer"]


def _atlas(building: Building) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Texture atlas (A, A, 3) uint8 and the per-corner atlas (u, v) of every triangle."""
    tiles = building.tiles
    n, th, tw = tiles.shape[:3]
    ncol = int(math.ceil(math.sqrt(n)))
    nrow = int(math.ceil(n / ncol))
    scale = min(1.0, (MAX_ATLAS_PX / ncol - 2 * _PAD) / tw, (MAX_ATLAS_PX / nrow - 2 * _PAD) / th)
    if scale < 1.0:
        import cv2

        sw, sh = max(1, int(tw * scale)), max(1, int(th * scale))
        tiles = np.stack([cv2.resize(t, (sw, sh), interpolation=cv2.INTER_AREA) for t in tiles])
        th, tw = sh, sw
    cw, ch = tw + 2 * _PAD, th + 2 * _PAD
    atlas = np.zeros((nrow * ch, ncol * cw, 3), np.uint8)
    padded = np.pad(tiles, ((0, 0), (_PAD, _PAD), (_PAD, _PAD), (0, 0)), mode="edge")
    for i in range(n):
        r, c = divmod(i, ncol)
        atlas[r * ch:(r + 1) * ch, c * cw:(c + 1) * cw] = padded[i]
    tile = building.tri_tile.astype(np.float64)
    r, c = np.divmod(tile, ncol)
    uv = np.clip(building.tri_uv.astype(np.float64), 0.0, 1.0)
    u = (c[:, None] * cw + _PAD + uv[..., 0] * tw) / atlas.shape[1]
    v = (r[:, None] * ch + _PAD + uv[..., 1] * th) / atlas.shape[0]
    return atlas, u, v


def _load(building: Building) -> None:
    """Put ``building`` in the Filament scene (kept until another building is rendered)."""
    if _state.get("building") is building:
        return
    import open3d as o3d
    import open3d.visualization.rendering as rendering

    r = _renderer()
    atlas, u, v = _atlas(building)
    tri = building.triangles
    t = tri.shape[0]
    corners = building.vertices.astype(np.float64)[tri]  # (T, 3, 3)
    n = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
    # Open3D's lit material is double-sided (no culling, normal flipped towards the
    # viewer), so one copy of each triangle with its winding normal suffices.
    verts = corners.reshape(-1, 3)
    normals = np.repeat(n, 3, axis=0)
    uvs = np.stack([u, v], axis=-1).reshape(-1, 2)
    mesh = o3d.geometry.TriangleMesh()
    mesh.vertices = o3d.utility.Vector3dVector(verts)
    mesh.triangles = o3d.utility.Vector3iVector(np.arange(3 * t, dtype=np.int32).reshape(-1, 3))
    mesh.vertex_normals = o3d.utility.Vector3dVector(normals)
    mesh.triangle_uvs = o3d.utility.Vector2dVector(uvs)
    mesh.triangle_material_ids = o3d.utility.IntVector(np.zeros(t, np.int32).tolist())
    mat = rendering.MaterialRecord()
    mat.shader = "defaultLit"
    mat.base_roughness = 0.9
    mat.base_reflectance = 0.2
    mat.albedo_img = o3d.geometry.Image(np.ascontiguousarray(np.flipud(atlas)))
    r.scene.clear_geometry()
    r.scene.add_geometry("building", mesh, mat)
    _state["building"] = building


def render_filament(
    building: Building,
    pose: Any,
    resolution: int = 256,
    camera: CameraConfig | None = None,
) -> np.ndarray:
    """(H, W, 3) uint8 Filament rendering of one first-person view ``pose = (x, y, yaw)``.

    Same camera model as :meth:`sim.renderer.Renderer.render` (square image,
    ``camera.hfov_deg``, height, downward tilt). Rendered on the fixed canvas and
    area-resampled to ``resolution``. Raises :class:`RuntimeError` if Filament
    cannot run here. First call in a process: a few seconds (probe, engine start,
    shader compilation); later ones tens of milliseconds.
    """
    import cv2

    cam = camera or CameraConfig()
    p = np.asarray(pose, np.float64)
    if p.shape != (3,):
        raise ValueError(f"pose must be (x, y, yaw), got shape {p.shape}")
    res = int(resolution)
    if res < 1:
        raise ValueError(f"resolution must be >= 1, got {resolution!r}")
    _load(building)
    r = _renderer()
    c = int(_state["canvas"])
    r.setup_camera(intrinsics(c, cam.hfov_deg), cam_from_world(p, cam), c, c)
    img = np.asarray(r.render_to_image())
    if img.shape[:2] != (res, res):
        interp = cv2.INTER_AREA if res < c else cv2.INTER_LINEAR
        img = cv2.resize(img, (res, res), interpolation=interp)
    return np.ascontiguousarray(img[..., :3], dtype=np.uint8)
