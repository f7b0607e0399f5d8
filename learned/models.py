"""The learned models trained by :mod:`learned.loops` and rebuilt from their cards by
:mod:`learned.catalog`, with their model configs (what a card's ``config`` holds).

* :class:`FreeSpaceModel`: the mapper alone with its free-space head (``mapper-free-space``);
* :class:`MapPlanModel` / :class:`MapPlanConfig`: mapper + value-iteration planner
  (``mapper-planner``);
* :class:`PolicyModel` / :class:`PolicyModelConfig`: a path-following policy with its
  encoder and synthesizer (``policy-*``; :data:`POLICY_KINDS`);
* :class:`LocalizationModel` / :class:`LocalizationModelConfig`: encoder, feature
  synthesizer and near/far head (``synthesizer-localization``).

A leaf of the package: it imports the component modules only, never a training loop or
the checkpoint catalog.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from sim.config import ConfigError, check_choice, check_range

from .baselines import NearestNeighborPolicy, VanillaGRUPolicy
from .data import OBS_AUGMENTS
from .encoder import Encoder, EncoderConfig
from .mapper import Mapper, MapperConfig
from .mapper_data import MAP_PLAN_IMAGES
from .planner import PlannerConfig, ValueIterationPlanner
from .policy import PathSignaturePolicy
from .synthesizer import FeatureSynthesizer, LocalizationHead, encode_images


class FreeSpaceModel(nn.Module):
    """The mapper alone with its free-space head."""

    def __init__(self, cfg: MapperConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.mapper = Mapper(cfg)

    def forward(self, images: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        return self.mapper.free_space_logits(self.mapper(images, poses))[:, 0]  # (B, M, M)


@dataclass(frozen=True)
class MapPlanConfig:
    """Mapper + planner trained jointly."""

    mapper: MapperConfig = field(default_factory=MapperConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    free_space_loss_weight: float = 0.0
    """Weight of an auxiliary loss (not in the paper): binary cross-entropy of the mapper's
    free-space head, on the planner's cells, against the valid lattice nodes. 0: off (the
    paper's end-to-end planning loss alone)."""
    train_images: str = "window"
    """How the training items were laid out (:data:`learned.data.MAP_PLAN_IMAGES`): ``window``
    (the paper's: images uniform over a random 16 m window) or ``path`` (not in the paper: as
    the full-system episodes, 20-60 images in the 8 m square around the expert path)."""

    def __post_init__(self) -> None:
        check_range("MapPlanConfig", "free_space_loss_weight", self.free_space_loss_weight, 0.0, 1000.0)
        if self.train_images not in MAP_PLAN_IMAGES:
            raise ConfigError(f"MapPlanConfig.train_images {self.train_images!r} is not one of "
                              f"{', '.join(MAP_PLAN_IMAGES)}")
        if self.free_space_loss_weight > 0 and not self.mapper.free_space_head:
            raise ConfigError("MapPlanConfig.free_space_loss_weight > 0 needs MapperConfig.free_space_head")
        if self.planner.gated and not self.mapper.free_space_head:
            raise ConfigError("PlannerConfig.transition = 'free-space-gated' needs "
                              "MapperConfig.free_space_head")


class MapPlanModel(nn.Module):
    """``logits (B, 4, 4, M, M) = planner(mapper(images, poses), goal)``."""

    def __init__(self, cfg: MapPlanConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.mapper = Mapper(cfg.mapper)
        self.planner = ValueIterationPlanner(cfg.planner)

    def forward(self, images, poses, goal) -> torch.Tensor:
        return self.forward_with_free_space(images, poses, goal)[0]

    def forward_with_free_space(self, images, poses, goal) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(logits (B, 4, 4, M, M), free-space logits (B, M, M))`` from one mapper pass
        (``None`` without a free-space head). A free-space-gated planner plans with
        ``sigmoid`` of these logits."""
        world = self.mapper(images, poses)
        free = self.mapper.free_space_logits(world)[:, 0] if self.mapper.free_head is not None else None
        prob = torch.sigmoid(free) if self.planner.cfg.gated else None
        return self.planner(world, goal, None, prob), free


# ----------------------------------------------------------------------------- policies
POLICY_KINDS: dict[str, dict[str, str]] = {
    "ours": {"signature": "features+actions", "attention": "pointer", "class": "path-signature"},
    "learned-action": {"signature": "actions", "attention": "pointer", "class": "path-signature"},
    "gru": {"signature": "features+actions", "attention": "pointer", "class": "gru"},
    "nearest-neighbor": {"signature": "features+actions", "attention": "pointer",
                         "class": "nearest-neighbor"},
}


@dataclass(frozen=True)
class PolicyModelConfig:
    """A path-following policy with its encoder and (when it uses features) synthesizer."""

    kind: str = "ours"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    policy: Any = None
    synthesizer: Any = None
    obs_augment: str = "none"
    """Training only: "none", "perturb" or "perturb-half" (see :data:`learned.dagger.OBS_AUGMENTS`)."""

    def __post_init__(self) -> None:
        check_choice("PolicyModelConfig", "obs_augment", self.obs_augment, OBS_AUGMENTS)


class PolicyModel(nn.Module):
    """Encoder psi, feature synthesizer and a policy (ours or a baseline) trained together."""

    def __init__(self, cfg: PolicyModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.encoder)
        cls = {"path-signature": PathSignaturePolicy, "gru": VanillaGRUPolicy,
               "nearest-neighbor": NearestNeighborPolicy}[POLICY_KINDS[cfg.kind]["class"]]
        self.policy = cls(cfg.policy, self.encoder)
        self.synthesizer = FeatureSynthesizer(cfg.synthesizer) if cfg.policy.uses_features else None


# ----------------------------------------------------------------------------- localization
@dataclass(frozen=True)
class LocalizationModelConfig:
    """Encoder + feature synthesizer + the near/far classification head."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    synthesizer: Any = None
    head_hidden: int = 256
    head_inputs: str = "concat"
    """:class:`~learned.synthesizer.LocalizationHead` ``inputs`` (the loop trains "interaction")."""
    aux_loss_weight: float = 0.0
    """Weight of the contrastive loss that makes each near pair's synthesized feature pick its
    real one out of the batch (:func:`~learned.synthesizer.contrastive_aux_loss`); 0: none."""


class LocalizationModel(nn.Module):
    """``logit = head(f_hat(theta | reference images), psi(image at phi))``."""

    def __init__(self, cfg: LocalizationModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.encoder)
        self.synthesizer = FeatureSynthesizer(cfg.synthesizer)
        self.head = LocalizationHead(cfg.encoder.feature_dim, cfg.head_hidden, inputs=cfg.head_inputs)

    def features(self, ref_images, ref_poses, theta_poses, phi_images):
        """``(f_hat (B, P, D), weights (B, P, N), f_phi (B, P, D))``: the synthesized features at
        theta, the synthesizer's weights and the real features of the phi images."""
        feats = encode_images(self.encoder, ref_images)
        f_hat, weights = self.synthesizer(feats, ref_poses, theta_poses)
        return f_hat, weights, encode_images(self.encoder, phi_images)

    def forward(self, ref_images, ref_poses, theta_poses, phi_images):
        """``ref_images (B, N, 3, H, W)``, ``ref_poses (B, N, 3)``, ``theta_poses (B, P, 3)``,
        ``phi_images (B, P, 3, H, W)`` -> logits ``(B, P)`` and synthesizer weights ``(B, P, N)``."""
        f_hat, weights, f_phi = self.features(ref_images, ref_poses, theta_poses, phi_images)
        return self.head(f_hat, f_phi), weights



# The cards name a model's class by its public import path (``model_class``:
# ``learned.loops.MapPlanModel``, ...), which :mod:`learned.loops` re-exports: the classes
# keep that name so that every shipped card still matches the code.
for _cls in (FreeSpaceModel, MapPlanModel, PolicyModel, LocalizationModel):
    _cls.__module__ = "learned.loops"
del _cls
