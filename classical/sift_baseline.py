"""The paper's SIFT localisation baseline: how well does a candidate pose explain an image?

``pair_score`` counts SIFT matches between two images that agree with the epipolar
geometry implied by their (known or hypothesised) relative pose: Sampson distance under
the fundamental matrix ``F = K^-T [t]x R K^-1`` below ``cfg.thresh_px``. A true nearby
pair scores high, an unrelated (or wrongly posed) pair scores near zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.config import check_range
from sim.render import CameraConfig, cam_from_world, intrinsics

from .features import FeatureConfig, Features, extract_one, fundamental_from_poses, match, sampson_distance


@dataclass(frozen=True)
class SiftBaselineConfig:
    features: FeatureConfig = field(default_factory=FeatureConfig)
    ratio: float = 0.8
    """Lowe ratio of the matching."""
    mutual: bool = True
    thresh_px: float = 2.0
    """Sampson distance threshold, pixels."""

    def __post_init__(self) -> None:
        if not isinstance(self.features, FeatureConfig):
            raise ValueError("SiftBaselineConfig.features must be a FeatureConfig")
        check_range("SiftBaselineConfig", "ratio", self.ratio, 0.1, 1.0)
        check_range("SiftBaselineConfig", "thresh_px", self.thresh_px, 0.01, 100.0)


def _cam(camera) -> CameraConfig:
    return camera if isinstance(camera, CameraConfig) else CameraConfig(**(camera or {}))


def pair_score_features(f_a: Features, pose_a, f_b: Features, pose_b, camera=None,
                        cfg: SiftBaselineConfig | None = None, resolution: int = 224) -> int:
    """:func:`pair_score` on precomputed features (for scoring many candidate poses)."""
    cfg = cfg or SiftBaselineConfig()
    cam = _cam(camera)
    m = match(f_a, f_b, ratio=cfg.ratio, mutual=cfg.mutual)
    if len(m) == 0:
        return 0
    K = intrinsics(resolution, cam.hfov_deg)
    Ta = cam_from_world(np.asarray(pose_a, np.float64), cam)
    Tb = cam_from_world(np.asarray(pose_b, np.float64), cam)
    if np.allclose(Ta, Tb):  # no baseline: F undefined; count matches at the same pixel
        d = np.linalg.norm(f_a.keypoints[m[:, 0]] - f_b.keypoints[m[:, 1]], axis=1)
        return int((d < cfg.thresh_px).sum())
    F = fundamental_from_poses(K, Ta, K, Tb)
    d = sampson_distance(F, f_a.keypoints[m[:, 0]], f_b.keypoints[m[:, 1]])
    return int((d < cfg.thresh_px).sum())


def pair_score(img_a: np.ndarray, pose_a, img_b: np.ndarray, pose_b, camera=None,
               cfg: SiftBaselineConfig | None = None) -> int:
    """Number of SIFT matches between ``img_a`` and ``img_b`` (square RGB uint8) consistent
    with the fundamental matrix of planar poses ``pose_a``, ``pose_b`` (x, y, yaw)."""
    cfg = cfg or SiftBaselineConfig()
    img_a, img_b = np.asarray(img_a), np.asarray(img_b)
    if img_a.shape != img_b.shape or img_a.ndim != 3 or img_a.shape[0] != img_a.shape[1]:
        raise ValueError(f"pair_score: images must be square RGB of the same size, got "
                         f"{img_a.shape} and {img_b.shape}")
    fa, fb = extract_one(img_a, cfg.features), extract_one(img_b, cfg.features)
    return pair_score_features(fa, pose_a, fb, pose_b, camera, cfg, resolution=img_a.shape[0])
