"""Fast first-person rendering of a :class:`~sim.scene.Building` by ray casting: the public face.

The code lives in four modules; this one re-exports their public names so that
``from sim.render import ...`` keeps working:

* :mod:`sim.camera`: :class:`CameraConfig`, :func:`intrinsics`,
  :func:`world_from_cam`, :func:`cam_from_world` and the frame conventions
  (world, planar pose, OpenCV camera, pinhole, pixel centres);
* :mod:`sim.renderer`: :class:`Renderer` (batched RGB / depth / semantic ray
  casting through Open3D's Embree scene, mip-mapped pre-shaded textures),
  :class:`RenderOutput` and the shading constants :data:`LIGHT_DIR`,
  :data:`AMBIENT`, :data:`CAP_COLOUR`, :data:`MAX_RAYS_PER_CAST`,
  :data:`SHADE_BLOCK`;
* :mod:`sim.views`: pictures of a whole building, :func:`topdown_semantic`,
  :func:`topdown_rgb`, :func:`overview_image`, :func:`look_at_rays`;
* :mod:`sim.render_bench`: :func:`bench_render` and :func:`random_poses`.

No module of ``sim`` imports this one; import from the modules above inside ``sim``.
"""

from __future__ import annotations

from .camera import CameraConfig, cam_from_world, intrinsics, world_from_cam
from .render_bench import bench_render, random_poses
from .renderer import (
    AMBIENT,
    CAP_COLOUR,
    LIGHT_DIR,
    MAX_RAYS_PER_CAST,
    SHADE_BLOCK,
    Renderer,
    RenderOutput,
)
from .views import look_at_rays, overview_image, topdown_rgb, topdown_semantic

__all__ = [
    "AMBIENT",
    "CAP_COLOUR",
    "LIGHT_DIR",
    "MAX_RAYS_PER_CAST",
    "SHADE_BLOCK",
    "CameraConfig",
    "RenderOutput",
    "Renderer",
    "bench_render",
    "cam_from_world",
    "intrinsics",
    "look_at_rays",
    "overview_image",
    "random_poses",
    "topdown_rgb",
    "topdown_semantic",
    "world_from_cam",
]
