"""The robot's pinhole camera: configuration, intrinsics and camera/world transforms.

Frames and conventions (metres, radians unless the name says ``_deg``):

* **World**: x east, y north, z up; the floor is the plane z = 0.
* **Planar pose** ``(x, y, yaw)``: position on the floor, heading ``yaw``
  counter-clockwise from +x. Lattice orientation ``theta`` in {0, 1, 2, 3}
  is ``yaw = theta * pi / 2``.
* **Camera** (OpenCV convention): x right, y down, z forward. The camera sits
  ``CameraConfig.height_m`` above the floor at (x, y), looks along ``yaw``
  and is pitched *down* by ``CameraConfig.tilt_deg`` (0 = horizontal, the
  horizon is then the middle image row).
* **Pinhole**: square ``resolution x resolution`` images, horizontal field of
  view ``hfov_deg`` (equal to the vertical one), ``fx = fy = (W/2) /
  tan(hfov/2)``, ``cx = W/2``, ``cy = H/2``; pixel ``(u, v)`` (column, row)
  has its centre at ``(u + 0.5, v + 0.5)``.
* ``cam_from_world`` (pycolmap naming) maps world points into the camera
  frame, ``world_from_cam`` is its inverse; both are 4x4 homogeneous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import check_range


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera mounted on the robot (see the module docstring for frames)."""

    hfov_deg: float = 60.0
    """Horizontal field of view in degrees (square images: also the vertical one)."""
    height_m: float = 1.2
    """Height of the optical centre above the floor, metres."""
    tilt_deg: float = 0.0
    """Downward pitch of the optical axis in degrees (0 = horizontal, negative looks up)."""

    def __post_init__(self) -> None:
        check_range("CameraConfig", "hfov_deg", self.hfov_deg, 10.0, 170.0)
        check_range("CameraConfig", "height_m", self.height_m, 0.1, 3.0)
        check_range("CameraConfig", "tilt_deg", self.tilt_deg, -60.0, 60.0)


def intrinsics(resolution: int, hfov_deg: float = 60.0) -> np.ndarray:
    """(3, 3) float64 pinhole matrix K of a square ``resolution`` image.

    ``fx = fy = (W/2) / tan(hfov/2)``, principal point ``(W/2, H/2)`` (pixel
    centres at half-integers).
    """
    if int(resolution) < 1:
        raise ValueError(f"resolution must be >= 1, got {resolution!r}")
    w = float(resolution)
    f = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array([[f, 0.0, w / 2.0], [0.0, f, w / 2.0], [0.0, 0.0, 1.0]])


def _as_poses(poses: Any) -> tuple[np.ndarray, bool]:
    """``poses`` as an (N, 3) float64 array, and whether a single (3,) pose was given."""
    p = np.asarray(poses, dtype=np.float64)
    if p.shape == (3,):
        return p[None, :], True
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"poses must be (3,) or (N, 3) (x, y, yaw), got shape {p.shape}")
    return p, False


def _rot_wc(yaw: np.ndarray, tilt_rad: float) -> np.ndarray:
    """(N, 3, 3) rotations whose columns are the camera x (right), y (down), z (forward) axes
    in world coordinates, for headings ``yaw`` (N,) and downward pitch ``tilt_rad``."""
    c, s = np.cos(yaw), np.sin(yaw)
    ct, st = math.cos(tilt_rad), math.sin(tilt_rad)
    z = np.zeros_like(yaw)
    right = np.stack([s, -c, z], axis=-1)
    down = np.stack([-st * c, -st * s, np.full_like(yaw, -ct)], axis=-1)
    fwd = np.stack([ct * c, ct * s, np.full_like(yaw, -st)], axis=-1)
    return np.stack([right, down, fwd], axis=-1)


def world_from_cam(pose: Any, camera: CameraConfig | None = None) -> np.ndarray:
    """Camera-to-world 4x4 transform(s): (4, 4) for a (3,) pose, (N, 4, 4) for (N, 3) poses.

    ``world_from_cam @ [X_cam, 1]`` gives world coordinates; the translation is
    the optical centre ``(x, y, camera.height_m)``.
    """
    cam = camera or CameraConfig()
    p, single = _as_poses(pose)
    m = np.zeros((len(p), 4, 4))
    m[:, :3, :3] = _rot_wc(p[:, 2], math.radians(cam.tilt_deg))
    m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = p[:, 0], p[:, 1], cam.height_m
    m[:, 3, 3] = 1.0
    return m[0] if single else m


def cam_from_world(pose: Any, camera: CameraConfig | None = None) -> np.ndarray:
    """World-to-camera 4x4 transform(s) (the extrinsic matrix; pycolmap's ``cam_from_world``):
    (4, 4) for a (3,) pose, (N, 4, 4) for (N, 3) poses."""
    wc = world_from_cam(pose, camera)
    r = wc[..., :3, :3]
    t = wc[..., :3, 3]
    m = np.zeros_like(wc)
    m[..., :3, :3] = np.swapaxes(r, -1, -2)
    m[..., :3, 3] = -np.einsum("...ji,...j->...i", r, t)
    m[..., 3, 3] = 1.0
    return m
