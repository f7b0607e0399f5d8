"""Training loops of the learned models, each with named presets (smoke, cpu, gpu).

A loop is ``train_<model>(preset, out_dir, *, resume=True, buildings=None)``: it builds
the model and its on-the-fly simulator data (:mod:`learned.data`), trains with
:class:`learned.trainer.Trainer` (Adam, step LR drops, TensorBoard, exact resume) and
writes ``out_dir/final.pt`` with its JSON card. Presets are plain data (no registry);
``smoke`` is for tests (tiny images, a few iterations, one building).

Models: ``mapper-free-space`` (the mapper alone predicting free space over a
32 m area) and ``mapper-planner`` (mapper + value iteration trained jointly on the
optimal actions at every cell and orientation of a 16 m area).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sim.config import ConfigError, check_choice, check_range
from sim.metrics import average_precision
from sim.splits import resolve_buildings

from .data import FreeSpaceBatcher, MapPlanBatcher
from .encoder import EncoderConfig
from .mapper import Mapper, MapperConfig
from .planner import PlannerConfig, ValueIterationPlanner, multi_hot_nll
from .trainer import Trainer, TrainerConfig


@dataclass(frozen=True)
class LoopPreset:
    """One training run's sizes: data, model and optimisation."""

    trainer: TrainerConfig
    """Iterations, learning rate and its drops, batch size, intervals, seed, device."""
    buildings: int
    """Number of train buildings (the first of the train split). Every one stays loaded
    (its lattice and the renders of all its states, about 0.3 GB), so cpu uses 8 and gpu 24;
    the paper trained on 3 scanned areas."""
    n_images: tuple[int, int]
    """Registered images per item (inclusive range)."""
    image_res: int = 64
    """Image resolution of the models' inputs."""
    map_cells: int = 64
    """Output map side (cells)."""
    iterations_vi: int = 40
    """Value-iteration steps (mapper-planner)."""
    extra: dict[str, Any] = field(default_factory=dict)


SELECT: dict[str, tuple[str, str]] = {
    "mapper-free-space": ("val_free_space_ap", "max"),
    # plan success, not greedy-optimal: mp-cost's best greedy-optimal (0.719 at 1,500) planned
    # 55.0% against 62.0% for its final (README: "Training notes: why the learned plans run into walls")
    "mapper-planner": ("val_plan_success", "max"),
    "synthesizer-localization": ("val_localization_ap", "max"),
    "policy": ("val_success", "max"),
}
"""The validation metric each loop keeps its ``best`` checkpoint by (every policy:
``policy``); :func:`learned.pretrained.ship` ships ``final`` unless told ``best``."""


def _tc(**kw) -> TrainerConfig:
    return TrainerConfig(**kw)


PRESETS: dict[str, dict[str, LoopPreset]] = {
    "mapper-free-space": {
        "smoke": LoopPreset(_tc(iterations=30, lr=2e-3, lr_step=1000, batch_size=2, checkpoint_every=10,
                                log_every=5, progress=False), 1, (4, 6), image_res=32, map_cells=32),
        "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2500, batch_size=8,
                              checkpoint_every=250, eval_every=500),
                          8, (10, 20)),
        "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000, eval_every=2000), 24, (10, 20)),
    },
    # the shipped mapper-planner adds the free-space loss with weight 4 and the floor projection of the
    # encoder's feature maps (both not in the paper; README: "Training notes: why the learned plans run
    # into walls"); `--free-space-loss 0 --ego-projection none` trains the paper's
    "mapper-planner": {
        "smoke": LoopPreset(_tc(iterations=30, lr=2e-3, lr_step=1000, batch_size=2, checkpoint_every=10,
                                log_every=5, progress=False), 1, (6, 8), image_res=32, map_cells=40,
                            iterations_vi=20,
                            extra={"free_space_loss": 4.0, "val_plans": 2, "ego_projection": "ground"}),
        "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2500, batch_size=8,
                              checkpoint_every=250, eval_every=500),
                          8, (20, 40), map_cells=40, iterations_vi=40,
                          extra={"free_space_loss": 4.0, "val_plans": 64, "ego_projection": "ground"}),
        "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000, eval_every=2000), 24, (20, 40), map_cells=40,
                          iterations_vi=40,
                          extra={"free_space_loss": 4.0, "val_plans": 200, "ego_projection": "ground"}),
    },
}
MODELS: tuple[str, ...] = tuple(PRESETS)


def preset(model: str, name: str) -> LoopPreset:
    """The named preset of ``model``; ValueError naming the allowed values otherwise."""
    if model not in PRESETS:
        raise ValueError(f"unknown model {model!r}; choose one of {', '.join(PRESETS)}")
    if name not in PRESETS[model]:
        raise ValueError(f"unknown preset {name!r} for {model}; choose one of {', '.join(PRESETS[model])}")
    return PRESETS[model][name]


def _to(x: Any, dev: torch.device) -> torch.Tensor:
    return torch.as_tensor(x).to(dev)


def _float_images(x: Any, dev: torch.device | str) -> torch.Tensor:
    """``(..., R, R, 3)`` uint8 -> ``(..., 3, R, R)`` float in [0, 1] on ``dev``."""
    return _to(x, dev).movedim(-1, -3).float().div_(255.0)


def _images(batch, dev) -> torch.Tensor:
    return _float_images(batch["images"], dev)  # (B, N, R, R, 3) uint8 -> (B, N, 3, R, R)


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
        from .data import MAP_PLAN_IMAGES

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


def _device(tc: TrainerConfig) -> torch.device:
    if tc.device == "cuda" or (tc.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def _seed_model_init(tc: TrainerConfig) -> None:
    """Seed torch before a model is built: same preset and seed, same initial weights
    (whatever ran before in the process)."""
    torch.manual_seed(int(tc.seed))


def _val_seeds(buildings) -> list[int]:
    """Validation buildings: the val split's first two, or the given buildings (smoke runs)."""
    if buildings is not None:
        return list(buildings)
    return [r.seed for r in resolve_buildings("val", 2)]


def _train_seeds(p: LoopPreset, buildings) -> list[int]:
    if buildings is not None:
        return list(buildings)
    return [r.seed for r in resolve_buildings("train", p.buildings)]


def train_mapper_free_space(name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                            iterations: int | None = None, cache=None,
                            encoder_norm: str = "none",
                            image_res: int | None = None,
                            fuse_blocks: int = 0,
                            ego_projection: str = "none") -> tuple[list[float], Trainer]:
    """The mapper-alone experiment: free space over a 32 m x 32 m area from N images.
    ``encoder_norm="group"``: the policies' normalized encoder (:class:`EncoderConfig`);
    ``image_res``: the encoder's input resolution (None: the preset's ``image_res``);
    ``fuse_blocks``: :attr:`MapperConfig.fuse_blocks` (0: the paper's mapper);
    ``ego_projection``: :attr:`MapperConfig.ego_projection` ("none": the paper's)."""
    p = preset("mapper-free-space", name)
    if image_res is not None:
        p = replace(p, image_res=int(image_res))
    tc = p.trainer if iterations is None else replace(p.trainer, iterations=iterations)
    seeds = _train_seeds(p, buildings)
    cell = 32.0 / p.map_cells
    enc = EncoderConfig(resolution=p.image_res, norm=encoder_norm)
    mcfg = MapperConfig(encoder=enc, map_size=p.map_cells, cell_m=cell, ego_cell_m=cell,
                        fuse_blocks=int(fuse_blocks), ego_projection=ego_projection)
    _seed_model_init(tc)
    model = FreeSpaceModel(mcfg)
    batcher = FreeSpaceBatcher(seeds, area_m=32.0, map_cells=p.map_cells, n_images=p.n_images,
                               image_res=p.image_res, batch_size=tc.batch_size, cache=cache,
                               max_worlds=len(seeds))
    dev = _device(tc)

    def loss_fn(batch):
        logits = model(_images(batch, dev), _to(batch["poses"], dev).float())
        target = _to(batch["free"], dev).float()  # (B, M, M) free fraction
        loss = F.binary_cross_entropy_with_logits(logits, target)
        acc = ((logits > 0) == (target > 0.5)).float().mean()
        return loss, {"accuracy": float(acc)}

    vseeds = _val_seeds(buildings)
    val = FreeSpaceBatcher(vseeds, area_m=32.0, map_cells=p.map_cells, n_images=p.n_images,
                           image_res=p.image_res, batch_size=4, cache=cache)

    def eval_fn(m):
        from sim.metrics import average_precision

        b = val(np.random.default_rng(12345), 0)
        logits = m(_images(b, dev), _to(b["poses"], dev).float())
        return {"val_free_space_ap": average_precision(logits.cpu().numpy(), b["free"] > 0.5)}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name="mapper-free-space",
                      model_config=mcfg, seeds={"train_buildings": seeds, "val_buildings": vseeds},
                      move_batch=False, select=SELECT["mapper-free-space"])
    return trainer.fit(resume=resume), trainer


def train_mapper_planner(name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                         iterations: int | None = None, cache=None,
                         encoder_norm: str = "none",
                         free_space_loss: float | None = None,
                         transition: str = "fixed", reward: str = "free",
                         vi_iterations: int | None = None,
                         image_res: int | None = None,
                         fuse_blocks: int = 0,
                         train_images: str = "window",
                         ego_projection: str | None = None) -> tuple[list[float], Trainer]:
    """Mapper + planner (16 m x 16 m, goals up to 20 actions): multi-hot NLL of the optimal
    actions at every cell and orientation. ``encoder_norm``: as for the free-space mapper;
    ``free_space_loss``: :attr:`MapPlanConfig.free_space_loss_weight` (None: the preset's
    ``extra["free_space_loss"]``, default 0); ``transition``:
    :attr:`learned.planner.PlannerConfig.transition`; ``reward``:
    :attr:`learned.planner.PlannerConfig.reward`; ``vi_iterations``: value iteration's K
    while training (None: the preset's ``iterations_vi``); ``image_res``: the encoder's
    input resolution (None: the preset's ``image_res``); ``fuse_blocks``:
    :attr:`learned.mapper.MapperConfig.fuse_blocks` (0: the paper's mapper);
    ``train_images``: :attr:`MapPlanConfig.train_images` (``path``: the items of
    :class:`learned.data.MapPlanBatcher` laid out as full-system episodes, with the preset's
    ``extra["path_images"]`` images, default 20-60); ``ego_projection``:
    :attr:`learned.mapper.MapperConfig.ego_projection` (None: the preset's
    ``extra["ego_projection"]``, default "none", the paper's).

    Validation: greedy-optimal on a validation batch, and ``val_plan_success`` (what the
    ``best`` checkpoint is kept by) and ``val_plan_collisions`` of the full-system plans of
    the preset's ``extra["val_plans"]`` validation episodes, executed without noise
    (:func:`learned.probe.plan_success`)."""
    p = preset("mapper-planner", name)
    if image_res is not None:
        p = replace(p, image_res=int(image_res))
    tc = p.trainer if iterations is None else replace(p.trainer, iterations=iterations)
    seeds = _train_seeds(p, buildings)
    m = p.map_cells
    cfg = MapPlanConfig(
        mapper=MapperConfig(encoder=EncoderConfig(resolution=p.image_res, norm=encoder_norm), map_size=m,
                            cell_m=16.0 / m, fuse_blocks=int(fuse_blocks),
                            ego_projection=str(p.extra.get("ego_projection", "none") if ego_projection is None
                                               else ego_projection)),
        planner=PlannerConfig(map_size=m, cell_m=16.0 / m, iterations=int(vi_iterations or p.iterations_vi),
                              transition=transition,
                              reward=reward),
        free_space_loss_weight=float(p.extra.get("free_space_loss", 0.0) if free_space_loss is None
                                     else free_space_loss),
        train_images=train_images)
    _seed_model_init(tc)
    model = MapPlanModel(cfg)
    n_images = p.n_images if train_images == "window" else tuple(p.extra.get("path_images", (20, 60)))
    batcher = MapPlanBatcher(seeds, area_m=16.0, map_cells=m, n_images=n_images, image_res=p.image_res,
                             batch_size=tc.batch_size, cache=cache, max_worlds=len(seeds),
                             images=train_images)
    dev = _device(tc)

    def loss_fn(batch):
        goal = _to(batch["goal"], dev).float()[:, None]  # (B, 1, M, M)
        images, poses = _images(batch, dev), _to(batch["poses"], dev).float()
        parts = {}
        logits, free = model.forward_with_free_space(images, poses, goal)
        if cfg.free_space_loss_weight > 0:
            target = _to(batch["node_free"], dev).float()
            free_loss = F.binary_cross_entropy_with_logits(free, target)
            parts["free_space_loss"] = float(free_loss.detach())
        loss = multi_hot_nll(logits, _to(batch["optimal"], dev), _to(batch["valid"], dev))
        if cfg.free_space_loss_weight > 0:
            parts["plan_loss"] = float(loss.detach())
            loss = loss + cfg.free_space_loss_weight * free_loss
            parts["node_free_ap"] = average_precision(free.detach().cpu().numpy(), batch["node_free"])
        best = logits.argmax(2)  # (B, 4, M, M) greedy action per state
        opt = _to(batch["optimal"], dev).gather(2, best[:, :, None]).squeeze(2)
        valid = _to(batch["valid"], dev)
        return loss, {"greedy_optimal": float(opt[valid].float().mean()), **parts}

    vseeds = _val_seeds(buildings)
    val = MapPlanBatcher(vseeds, area_m=16.0, map_cells=m, n_images=p.n_images, image_res=p.image_res,
                         batch_size=4, cache=cache)

    from sim.episodes import episode_set

    from .probe import plan_success

    # full-system plans from 40 environment images, executed without noise (what `compare run`
    # measures; `compare probe --plans` on more episodes)
    plan_eps = list(episode_set("val" if buildings is None else f"seeds:{min(vseeds)}-{max(vseeds)}",
                                "full-system", int(p.extra.get("val_plans", 64)), num_buildings=len(vseeds),
                                cache=cache, progress=False).episodes)

    def eval_fn(_m):
        _, parts = loss_fn(val(np.random.default_rng(12345), 0))
        ps = plan_success(model, plan_eps, cache=cache)
        out = {"val_greedy_optimal": parts["greedy_optimal"], "val_plan_success": ps["success"],
               "val_plan_collisions": ps["collisions"]}
        if "node_free_ap" in parts:
            out["val_node_free_ap"] = parts["node_free_ap"]
        return out

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name="mapper-planner", model_config=cfg,
                      seeds={"train_buildings": seeds, "val_buildings": vseeds}, move_batch=False,
                      select=SELECT["mapper-planner"])
    return trainer.fit(resume=resume), trainer


LOOPS = {"mapper-free-space": train_mapper_free_space, "mapper-planner": train_mapper_planner}


def smoke_losses(history: list[float], k: int = 5) -> tuple[float, float]:
    """Mean of the first and last ``k`` losses of a history."""
    h = np.asarray(history, float)
    return float(h[:k].mean()), float(h[-k:].mean())


# ----------------------------------------------------------------------------- policies (DAgger)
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
    """Training only: "none", "perturb" or "perturb-half" (see :data:`learned.data.OBS_AUGMENTS`)."""

    def __post_init__(self) -> None:
        from .data import OBS_AUGMENTS

        check_choice("PolicyModelConfig", "obs_augment", self.obs_augment, OBS_AUGMENTS)


class PolicyModel(nn.Module):
    """Encoder psi, feature synthesizer and a policy (ours or a baseline) trained together."""

    def __init__(self, cfg: PolicyModelConfig) -> None:
        from .baselines import NearestNeighborPolicy, VanillaGRUPolicy
        from .encoder import Encoder
        from .policy import PathSignaturePolicy
        from .synthesizer import FeatureSynthesizer

        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.encoder)
        cls = {"path-signature": PathSignaturePolicy, "gru": VanillaGRUPolicy,
               "nearest-neighbor": NearestNeighborPolicy}[POLICY_KINDS[cfg.kind]["class"]]
        self.policy = cls(cfg.policy, self.encoder)
        self.synthesizer = FeatureSynthesizer(cfg.synthesizer) if cfg.policy.uses_features else None


POLICY_TRAINER_OVERRIDES: dict[str, dict[str, Any]] = {
    # the first cpu run's encoder collapsed at iteration ~1,700 (its contrastive term jumped
    # from 0.2 to chance, 5.66, and validation success from 93.8% to 0%) with no clipping
    "nearest-neighbor": {"grad_clip": 1.0},
}
"""Trainer fields a policy kind sets over every preset's (README: "Training notes")."""

POLICY_PRESET_OVERRIDES: dict[tuple[str, str], dict[str, Any]] = {
    # the 6,000-iteration cpu run's validation success was 93.8% at every evaluation from 500
    # on, and a 2,000-iteration run equals it on 1,000 test episodes per memory setting
    # (README: "Training budget"); its learning rate never drops (lr_step 2,000)
    ("nearest-neighbor", "cpu"): {"iterations": 2000},
}
"""Trainer fields a policy kind sets over one preset's, after :data:`POLICY_TRAINER_OVERRIDES`."""


def policy_trainer(kind: str, name: str, iterations: int | None = None, *,
                   finetune: bool = False, lr: float | None = None) -> TrainerConfig:
    """The trainer config of policy ``kind`` on preset ``name`` (with its overrides);
    ``finetune``: the preset's fine-tuning schedule (``extra["finetune"]``: fewer
    iterations, a lower learning rate) for a run that starts from trained weights;
    ``lr``: the initial learning rate over the schedule's (its steps still divide it by 10)."""
    if name not in POLICY_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(POLICY_PRESETS)}")
    tc = replace(POLICY_PRESETS[name].trainer, **{**POLICY_TRAINER_OVERRIDES.get(kind, {}),
                                                  **POLICY_PRESET_OVERRIDES.get((kind, name), {})})
    if finetune:
        ft = POLICY_PRESETS[name].extra["finetune"]
        tc = replace(tc, **{k: v for k, v in ft.items() if k != "beta_until"})
    if lr is not None:
        if not 0.0 < lr <= 1.0:
            raise ValueError(f"lr {lr} is out of range (0, 1]")
        tc = replace(tc, lr=float(lr))
    return tc if iterations is None else replace(tc, iterations=int(iterations))


AUX_LOSS_WEIGHT = 0.5
"""Weight of the (contrastive) auxiliary feature loss in the policy loops."""

POLICY_PRESETS: dict[str, LoopPreset] = {
    "smoke": LoopPreset(_tc(iterations=20, lr=2e-3, lr_step=1000, batch_size=4, checkpoint_every=10,
                            log_every=5, progress=False), 1, (0, 0), image_res=32,
                        extra={"episodes": 16, "beta_until": 10,
                               "finetune": {"iterations": 10, "lr": 1e-3, "beta_until": 5}}),
    "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2000, batch_size=16,
                              checkpoint_every=250, eval_every=500),
                      8, (0, 0), extra={"episodes": 20000, "beta_until": 2000,
                                        "finetune": {"iterations": 1500, "lr": 3e-4, "lr_step": 1000,
                                                     "eval_every": 250, "beta_until": 250}}),
    "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000, eval_every=2000), 24, (0, 0),
                      extra={"episodes": 80000, "beta_until": 20000,
                             "finetune": {"iterations": 15000, "lr": 3e-4, "lr_step": 10000,
                                          "eval_every": 1000, "beta_until": 2500}}),
}
"""Policy presets. ``extra["finetune"]``: the schedule of a run started from trained
weights (``train_policy(init=...)``, e.g. a per-memory-setting policy from the all-from-path
one): trainer fields over the preset's and a shorter expert-mixing ramp ``beta_until``."""


MAX_VAL_EPISODES = 2000
"""The most validation episodes a policy run evaluates (``train_policy(val_episodes=...)``)."""
VAL_CHUNK = 32
"""Validation episodes rolled out at once."""


def train_policy(kind: str, name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                 iterations: int | None = None, cache=None, reference_setting: str = "all-from-path",
                 episodes=None, attention: str | None = None, aux_loss: bool = True,
                 encoder_kind: str = "shallow", obs_augment: str = "none",
                 pointer_loss: float = 0.0, pointer_update: str = "after", init: str | Path | None = None,
                 attention_sharpness: float = 1.0, turn_weight: float = 1.0, stay_at_goal: bool = False,
                 pointer_match: str = "none", match_loss: float = 0.0,
                 model_name: str | None = None, lr: float | None = None,
                 ramp: int | None = None, val_episodes: int | None = None) -> tuple[list[float], Trainer]:
    """DAgger for a path-following policy (``kind``: ours, learned-action, gru,
    nearest-neighbor): roll out the current policy mixed with the expert (``beta`` falls
    linearly from 1 to 0 over ``beta_until`` iterations) under noisy actuation, label every
    visited TRUE state with the expert's optimal actions, train on the rollout. For
    features+actions signatures, the auxiliary loss ties synthesized features to real ones
    at the path poses, and signatures switch slowly from real to synthesized features.

    Ablations: ``attention="uniform"`` (no sequential pointer), ``aux_loss=False``,
    ``encoder_kind="resnet"``; augmentation: ``obs_augment="perturb"`` trains on perturbed
    observations (rollouts stay clean); ``pointer_loss`` > 0 (not in the paper) adds that
    weight times :func:`learned.policy.pointer_loss` (pointer policies only);
    ``pointer_update="before"`` (not in the paper) moves the pointer at the start of each
    step (:class:`learned.policy.PolicyConfig`); ``attention_sharpness`` (not in the paper)
    sharpens the pointer's kernel to ``exp(-s |eta - j|)`` (pointer policies only);
    ``turn_weight`` (not in the paper) weights the imitation loss of the steps where forward is
    not optimal (:func:`learned.policy.turn_step_weights`); ``stay_at_goal`` (not in the paper)
    makes ``STAY`` the only target at the goal (:func:`learned.policy.stay_at_goal_targets`);
    ``pointer_match="window"`` (not in the paper) sets the pointer to the best-matching entry
    near it before each read (:func:`learned.policy.match_pointer`); ``match_loss`` > 0 (not in
    the paper) adds that weight times :func:`learned.policy.match_loss`, which trains each
    on-path observation's feature to pick its own signature entry (features+actions signatures
    only); all recorded in the model config on the card.

    ``init``: a checkpoint of the same policy (kind and architecture) to start from, trained
    on the preset's fine-tuning schedule (``extra["finetune"]``); its name and SHA-256 go on
    the card. ``lr``: the initial learning rate over the schedule's (on the card's trainer).
    ``ramp``: the iterations over which the expert mixing falls to 0 and the signatures
    switch to synthesized features, over the preset's ``beta_until`` (``seeds.ramp`` on
    the card; 1: the policy and synthesized features from the second iteration on).
    ``val_episodes``: validate (and select the best checkpoint) on the first N episodes of the
    val split over its default buildings, the episodes ``compare run --split val --episodes N``
    runs (``seeds.val_episodes`` on the card); default: 32 episodes on the val split's first two
    buildings, as the shipped models were selected.
    ``model_name``: the name on the card (default ``policy-KIND``, or
    ``policy-KIND@SETTING`` for other references). With references other than the path's
    own images (``reference_setting`` ``40-from-env``, ...), the auxiliary loss ties the
    synthesized features to the real views at the path states
    (``PathFollowBatcher(path_images=True)``)."""
    from .data import OBS_AUGMENT_P, PathFollowBatcher, perturb_observations
    from .policy import (
        BatchedPolicy,
        PolicyConfig,
        imitation_loss,
        pointer_targets,
        stay_at_goal_targets,
        turn_step_weights,
    )
    from .policy import aux_loss as aux_loss_fn
    from .policy import match_loss as match_loss_fn
    from .policy import pointer_loss as pointer_loss_fn
    from .synthesizer import SynthesizerConfig, encode_images, mix_features

    if kind not in POLICY_KINDS:
        raise ValueError(f"unknown policy {kind!r}; choose one of {', '.join(POLICY_KINDS)}")
    if name not in POLICY_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(POLICY_PRESETS)}")
    if ramp is not None and int(ramp) < 1:  # before any episode is generated
        raise ValueError(f"ramp {ramp} must be at least 1 iteration")
    if val_episodes is not None and not 1 <= int(val_episodes) <= MAX_VAL_EPISODES:
        raise ValueError(f"val_episodes {val_episodes} is out of range [1, {MAX_VAL_EPISODES}]")
    p = POLICY_PRESETS[name]
    tc = policy_trainer(kind, name, iterations, finetune=init is not None, lr=lr)
    seeds = _train_seeds(p, buildings)
    k = POLICY_KINDS[kind]
    enc = EncoderConfig(kind=encoder_kind, resolution=p.image_res,
                        norm="group" if encoder_kind == "shallow" else "none")
    # contrastive aux loss, normalized encoder and synthesizer input: with the plain MSE the
    # synthesizer learned one mean feature (variance 3e-6 against 1.6e-3 for real features)
    # and the policy ignored the signature's features (README: "Training notes")
    pcfg = PolicyConfig(feature_dim=enc.feature_dim, signature=k["signature"],
                        attention=attention or k["attention"], aux_loss="contrastive",
                        aux_loss_weight=AUX_LOSS_WEIGHT)
    if not aux_loss:
        pcfg = replace(pcfg, aux_loss_weight=0.0)
    for what, on in (("pointer_loss", bool(pointer_loss)), (f"pointer_update={pointer_update!r}",
                                                             pointer_update != "after"),
                     (f"attention_sharpness={attention_sharpness!r}", float(attention_sharpness) != 1.0),
                     (f"pointer_match={pointer_match!r}", pointer_match != "none")):
        if on and (k["class"] != "path-signature" or pcfg.attention != "pointer"):
            raise ValueError(f"{what} needs a policy with a pointer (ours or learned-action with "
                             f"attention='pointer'), not {kind} with attention={pcfg.attention!r}")
    if pointer_loss:
        pcfg = replace(pcfg, pointer_loss_weight=float(pointer_loss))
    if pointer_update != "after":
        pcfg = replace(pcfg, pointer_update=pointer_update)
    if float(attention_sharpness) != 1.0:
        pcfg = replace(pcfg, attention_sharpness=float(attention_sharpness))
    if float(turn_weight) != 1.0:
        pcfg = replace(pcfg, turn_loss_weight=float(turn_weight))
    if stay_at_goal:
        pcfg = replace(pcfg, stay_at_goal=True)
    if pointer_match != "none":
        pcfg = replace(pcfg, pointer_match=pointer_match)  # ConfigError (a ValueError) if it cannot
    if match_loss:
        pcfg = replace(pcfg, match_loss_weight=float(match_loss))  # ConfigError without features
    cfg = PolicyModelConfig(kind=kind, encoder=enc, policy=pcfg,
                            synthesizer=SynthesizerConfig(feature_dim=enc.feature_dim, input_norm=True),
                            obs_augment=obs_augment)
    _seed_model_init(tc)
    model = PolicyModel(cfg)
    init_card = None if init is None else _init_from(model, cfg, init)
    dev = _device(tc)
    if episodes is None:
        from sim.episodes import episode_set

        split = "train" if buildings is None else f"seeds:{min(seeds)}-{max(seeds)}"
        episodes = episode_set(split, "path-following", int(p.extra["episodes"]), num_buildings=len(seeds),
                               cache=cache, progress=tc.progress).episodes
    until = max(int(ramp if ramp is not None else p.extra["finetune"]["beta_until"] if init is not None
                    else p.extra["beta_until"]), 1)
    uses = cfg.policy.uses_features
    # the aux loss needs real features at the path poses: the references themselves for
    # all-from-path (the path's own images), else the path states' views rendered as well
    aux_ok = uses and cfg.policy.aux_loss_weight > 0
    path_images = aux_ok and reference_setting != "all-from-path"
    batched = BatchedPolicy(model.policy, model.synthesizer, model.encoder, device=dev)
    batcher = PathFollowBatcher(episodes, seeds, policy=batched, beta=lambda it: max(0.0, 1.0 - it / until),
                                batch_size=tc.batch_size, reference_setting=reference_setting,
                                image_res=p.image_res, cache=cache, max_worlds=len(seeds),
                                path_images=path_images)

    def batch_fn(rng, it):
        model.eval()  # rollouts run the current policy without dropout/grad
        try:
            b = batcher(rng, it)
        finally:
            model.train()
        b["_p_synth"] = min(1.0, it / until)
        if cfg.obs_augment != "none":  # drawn from the trainer's generator: exact resume
            b["obs"] = perturb_observations(b["obs"], rng, p=OBS_AUGMENT_P[cfg.obs_augment])
        return b

    def loss_fn(batch):
        sig, f_real = training_signature(model, batch, uses_features=uses, aux=aux_ok,
                                         path_images=path_images, device=dev)
        parts: dict[str, float] = {}
        loss_aux = None
        if f_real is not None:
            mask = sig.mask if sig.mask is not None else None
            real = f_real if cfg.policy.aux_loss == "contrastive" else f_real.detach()
            loss_aux = aux_loss_fn(cfg.policy, sig.features, real, mask)
            mixed = mix_features(f_real, sig.features, float(batch["_p_synth"]))
            sig = replace(sig, features=mixed)
            parts["aux"] = float(loss_aux.detach())
        obs = torch.as_tensor(batch["obs"]).to(dev).movedim(-1, -3).float().div_(255.0)  # (B, T, 3, R, R)
        if cfg.policy.match_loss_weight > 0:  # the same psi(o_t) the policy reads, computed once
            obs = encode_images(model.encoder, obs)
            tgt, on_path = pointer_targets(batch["states"][:, : obs.shape[1]], batch["plan_states"])
            loss_match = match_loss_fn(obs, sig.features, torch.as_tensor(tgt).to(dev),
                                       torch.as_tensor(on_path).to(dev), sig.mask,
                                       temperature=cfg.policy.match_temperature)
            parts["match"] = float(loss_match.detach())
        logits, etas = model.policy(sig, obs)
        opt = torch.as_tensor(batch["optimal"])
        if cfg.policy.stay_at_goal:
            opt = stay_at_goal_targets(opt, batch["distance"])
        weights = None if cfg.policy.turn_loss_weight == 1.0 else turn_step_weights(
            opt, cfg.policy.turn_loss_weight).to(dev)
        opt = opt.to(dev)
        loss = imitation_loss(logits, opt, weights)
        parts["imitation"] = float(loss.detach())
        if loss_aux is not None:
            loss = loss + cfg.policy.aux_loss_weight * loss_aux
        if cfg.policy.match_loss_weight > 0:
            loss = loss + cfg.policy.match_loss_weight * loss_match
        if cfg.policy.pointer_loss_weight > 0:
            tgt, on_path = pointer_targets(batch["states"][:, : etas.shape[1]], batch["plan_states"])
            loss_ptr = pointer_loss_fn(etas, torch.as_tensor(tgt).to(dev), torch.as_tensor(on_path).to(dev))
            loss = loss + cfg.policy.pointer_loss_weight * loss_ptr
            parts["pointer"] = float(loss_ptr.detach())
            parts["on_path"] = float(on_path.mean())
        parts["expert_share"] = float(np.mean(batch["expert_used"]))
        parts["final_distance"] = float(np.mean(batch["distance"][:, -1]))
        return loss, parts

    vseeds = _val_seeds(buildings)
    if buildings is not None:
        val_eps = list(episodes)[:16 if val_episodes is None else int(val_episodes)]
    else:
        from sim.episodes import episode_set

        if val_episodes is None:
            val_eps = list(episode_set("val", "path-following", 32, num_buildings=len(vseeds), cache=cache,
                                       progress=False).episodes)
        else:  # the val split's default buildings, as `compare run --split val` draws them
            val_eps = list(episode_set("val", "path-following", int(val_episodes), cache=cache,
                                       progress=False).episodes)
            vseeds = sorted({e.building_seed for e in val_eps})
    # every val world stays loaded: with fewer slots than buildings each episode reloaded its world
    val_batcher = PathFollowBatcher(val_eps, vseeds, batch_size=min(len(val_eps), VAL_CHUNK),
                                    max_worlds=len(vseeds),
                                    reference_setting=reference_setting, image_res=p.image_res, cache=cache)

    def eval_fn(_m):
        from sim.metrics import success

        from .data import dagger_rollout

        val_policy = BatchedPolicy(model.policy, model.synthesizer, model.encoder, device=dev)
        d = []
        for i in range(0, len(val_eps), VAL_CHUNK):  # each episode's own noise: chunks change nothing
            chunk = val_eps[i:i + VAL_CHUNK]
            val_policy.reset(val_batcher.references(chunk))
            r = dagger_rollout(chunk, val_policy, np.random.default_rng(12345), val_batcher.pool, beta=0.0,
                               fresh_noise=False)
            d.append(r["distance"][:, -1])
        d = np.concatenate(d)
        return {"val_success": float(success(d).mean()), "val_mean_distance": float(d.mean())}

    # a policy trained on other references is named for them (policy-ours@40-from-env), the
    # checkpoint name `learned.pretrained.policy_checkpoint` prefers for that setting
    tname = model_name or (f"policy-{kind}" if reference_setting == "all-from-path"
                           else f"policy-{kind}@{reference_setting}")
    trainer = Trainer(model, loss_fn, batch_fn, tc, out_dir, eval_fn, name=tname, model_config=cfg,
                      seeds={"train_buildings": seeds, "val_buildings": vseeds,
                             "reference_setting": reference_setting,
                             **({"init_from": init_card} if init_card else {}),
                             **({"ramp": until} if ramp is not None else {}),
                             **({"val_episodes": len(val_eps)} if val_episodes is not None else {})},
                      move_batch=False,
                      select=SELECT["policy"])
    return trainer.fit(resume=resume), trainer


def training_signature(model: PolicyModel, batch: dict, *, uses_features: bool, aux: bool,
                       path_images: bool, device: str | torch.device = "cpu"):
    """A DAgger batch's training signature (with gradients) and the real features ``(B, J, D)``
    the auxiliary loss ties its synthesized ones to (None without the aux loss): psi of the
    path states' views (``path_images``) or, when the path's own images are the references,
    of the references themselves. Those are what the synthesizer reads, so psi runs on them
    once and both uses share it (the same values and, up to rounding, the same gradients as
    encoding them twice)."""
    from .policy import signature_from_batch
    from .synthesizer import encode_images

    f_real = None
    if uses_features and aux:
        ref = torch.as_tensor(batch["path_images" if path_images else "ref_images"]).to(device)
        f_real = encode_images(model.encoder, ref.movedim(-1, -3).float().div_(255.0))
    sig, _ = signature_from_batch(batch, uses_features=uses_features, encoder=model.encoder,
                                  synthesizer=model.synthesizer, device=device,
                                  ref_feats=None if path_images else f_real)
    if f_real is not None:
        f_real = f_real[:, : sig.features.shape[1]]
    return sig, f_real


def _init_from(model: PolicyModel, cfg: PolicyModelConfig, init: str | Path) -> dict[str, Any]:
    """Load ``init``'s weights into ``model`` (same kind and architecture: the configs may
    differ only in loss weights, augmentation, the pointer's update order, its kernel's
    sharpness and its matching, none of which changes a weight); ``{"sha256", "iterations"}`` for the
    card. One-line CheckpointError otherwise."""
    from sim.config import to_dict

    from .checkpoint import CheckpointError
    from .pretrained import load_model

    src, card = load_model(init, name=f"policy-{cfg.kind}")
    loss_only = ("aux_loss_weight", "pointer_loss_weight", "pointer_update", "attention_sharpness",
                 "turn_loss_weight", "stay_at_goal", "pointer_match", "pointer_match_behind",
                 "pointer_match_ahead", "match_loss_weight", "match_temperature")
    a, b = to_dict(src.cfg), to_dict(cfg)
    for d in (a, b):
        d.pop("obs_augment", None)
        for f in loss_only:
            d["policy"].pop(f, None)
    if a != b:
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise CheckpointError(f"init checkpoint {init}: its model differs from the one trained here in "
                              f"{', '.join(diff)}")
    model.load_state_dict(src.state_dict())
    # by content, not path: a resumed run may find the same weights elsewhere (make checkpoints)
    return {"sha256": (card.get("weights") or {}).get("sha256"), "iterations": card.get("iterations")}


def _policy_loop(kind: str):
    def run(name, out_dir, **kw):
        return train_policy(kind, name, out_dir, **kw)

    run.__doc__ = f"DAgger training of the {kind} path-following policy."
    return run


LOOPS.update({f"policy-{k}": _policy_loop(k) for k in POLICY_KINDS})

@dataclass(frozen=True)
class PerSetting:
    """A shipped per-memory-setting policy: fine-tuned from the shipped all-from-path
    ``policy-KIND`` on ``setting``'s references (and ``obs_augment``), on the preset's
    fine-tuning schedule."""

    kind: str
    setting: str
    obs_augment: str = "none"
    lr: float | None = None
    """The initial learning rate over the fine-tuning schedule's (None: the schedule's)."""
    ramp: int | None = None
    """Iterations of expert mixing and real-to-synthesized features (None: the schedule's
    ``beta_until``); see :func:`train_policy`."""
    iterations: tuple[tuple[str, int], ...] = ()
    """``(preset, iterations)`` pairs over the fine-tuning schedule's iterations."""
    options: tuple[tuple[str, Any], ...] = ()
    """``(name, value)`` pairs of further :func:`train_policy` arguments (``pointer_match``,
    ``attention_sharpness``, ...), unless given."""

    def preset_iterations(self, preset: str) -> int | None:
        return dict(self.iterations).get(preset)


PER_SETTING: dict[str, PerSetting] = {
    "policy-ours@40-from-env": PerSetting("ours", "40-from-env"),
    "policy-ours@5-from-path": PerSetting("ours", "5-from-path"),
    "policy-ours@10-from-path": PerSetting("ours", "10-from-path"),
    # not in the paper: the content-matched pointer, a sharper kernel, and the match loss on
    # perturbed observations so that the match holds under them (README: "Training notes: a
    # pointer that matches what it sees", "... a match that holds under perturbation")
    "policy-ours@all-from-path": PerSetting("ours", "all-from-path", "perturb", lr=1e-4, ramp=1,
                                            iterations=(("cpu", 1000), ("gpu", 10000)),
                                            options=(("pointer_match", "window"),
                                                     ("attention_sharpness", 2.0), ("match_loss", 1.0),
                                                     ("val_episodes", 200))),
}
"""Shipped per-memory-setting policies by checkpoint name (``policy-KIND@SETTING``, which
``learned.pretrained.policy_checkpoint`` prefers for that setting). Each starts from
``init`` (default: ``policy-KIND`` in the default checkpoint directory). With 40
environment images the all-from-path model fell below blind replay (README: "Training
notes")."""


def _per_setting_loop(name: str, r: PerSetting):
    def run(preset, out_dir, *, init: str | Path | None = None, **kw):
        from .pretrained import checkpoint_path

        for k, v in (("reference_setting", r.setting), ("obs_augment", r.obs_augment)):
            if kw.pop(k, v) != v:
                raise ValueError(f"{name} trains with {k}={v!r} only")
        init = checkpoint_path(f"policy-{r.kind}") if init is None else init
        recipe = (("lr", r.lr), ("ramp", r.ramp), ("iterations", r.preset_iterations(preset)), *r.options)
        for k, v in recipe:
            if kw.get(k) is None:
                kw[k] = v
        return train_policy(r.kind, preset, out_dir, reference_setting=r.setting, obs_augment=r.obs_augment,
                            init=init, model_name=name, **kw)

    run.__doc__ = f"The {r.kind} policy fine-tuned on {r.setting} references from the all-from-path one."
    return run


LOOPS.update({n: _per_setting_loop(n, r) for n, r in PER_SETTING.items()})
MODELS = tuple(LOOPS)


# ----------------------------------------------------------------------------- synthesizer (localization)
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
        from .encoder import Encoder
        from .synthesizer import FeatureSynthesizer, LocalizationHead

        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg.encoder)
        self.synthesizer = FeatureSynthesizer(cfg.synthesizer)
        self.head = LocalizationHead(cfg.encoder.feature_dim, cfg.head_hidden, inputs=cfg.head_inputs)

    def features(self, ref_images, ref_poses, theta_poses, phi_images):
        """``(f_hat (B, P, D), weights (B, P, N), f_phi (B, P, D))``: the synthesized features at
        theta, the synthesizer's weights and the real features of the phi images."""
        from .synthesizer import encode_images

        feats = encode_images(self.encoder, ref_images)
        f_hat, weights = self.synthesizer(feats, ref_poses, theta_poses)
        return f_hat, weights, encode_images(self.encoder, phi_images)

    def forward(self, ref_images, ref_poses, theta_poses, phi_images):
        """``ref_images (B, N, 3, H, W)``, ``ref_poses (B, N, 3)``, ``theta_poses (B, P, 3)``,
        ``phi_images (B, P, 3, H, W)`` -> logits ``(B, P)`` and synthesizer weights ``(B, P, N)``."""
        f_hat, weights, f_phi = self.features(ref_images, ref_poses, theta_poses, phi_images)
        return self.head(f_hat, f_phi), weights


class LocalizationBatcher:
    """Localization pairs from ``localization`` episodes: per item, ``n_images`` of the
    episode's reference images (poses in the area frame), and ``pairs`` (theta, phi, near)
    queries: theta as a pose, phi as its image. Arrays: ``ref_images (B, N, R, R, 3)``
    uint8, ``ref_poses (B, N, 3)``, ``theta_poses (B, P, 3)``, ``phi_images (B, P, R, R, 3)``,
    ``near (B, P)`` float32."""

    def __init__(self, episodes, pool, *, n_images: tuple[int, int], pairs: int, batch_size: int) -> None:
        if not episodes:
            raise ValueError("LocalizationBatcher needs at least one localization episode")
        self.episodes, self.pool = list(episodes), pool
        self.n_images, self.pairs, self.batch_size = n_images, int(pairs), int(batch_size)

    def __call__(self, rng: np.random.Generator, it: int, n: int | None = None) -> dict[str, np.ndarray]:
        """One batch; ``n``: this many reference images per item instead of a draw from
        ``n_images``."""
        if n is None:
            n = int(rng.integers(self.n_images[0], self.n_images[1] + 1))
        keys = ("ref_images", "ref_poses", "theta_poses", "phi_images", "near")
        out: dict[str, list] = {k: [] for k in keys}
        for _ in range(self.batch_size):
            e = self.episodes[int(rng.integers(len(self.episodes)))]
            wd = self.pool[e.building_seed]
            refs = np.array(e.references["area"])
            refs = refs[rng.choice(len(refs), size=min(n, len(refs)), replace=len(refs) < n)]
            if len(refs) < n:
                refs = np.concatenate([refs, refs[rng.integers(len(refs), size=n - len(refs))]])
            pick = rng.choice(len(e.pairs), size=self.pairs, replace=len(e.pairs) < self.pairs)
            th = np.array([e.pairs[i][0] for i in pick])
            ph = np.array([e.pairs[i][1] for i in pick])
            x0, y0, x1, y1 = e.area
            shift = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
            out["ref_images"].append(wd.images(refs))
            out["ref_poses"].append((wd.lattice.pose(refs) - shift).astype(np.float32))
            out["theta_poses"].append((wd.lattice.pose(th) - shift).astype(np.float32))
            out["phi_images"].append(wd.images(ph))
            out["near"].append(np.array([e.pairs[i][2] for i in pick], np.float32))
        return {k: np.stack(v) for k, v in out.items()}


VAL_BATCHES_PER_COUNT = 2
"""synthesizer-localization validation: batches (of 4 val episodes, ``pairs`` pairs each) per
image count; until 2026-12-18 it was one batch at one drawn count (128 pairs), too noisy to
rank checkpoints by (0.650 then 0.532 at iterations 500 and 1,000 of one run)."""

LOCALIZATION_SYNTHESIZER: dict[str, Any] = {"input_norm": True, "weight_prior": 3.0, "residual": True}
"""The localization loop's :class:`~learned.synthesizer.SynthesizerConfig` fields (besides
``feature_dim``). The weight prior and the residual were added on 2026-12-18: without them
the near/far loss sat at chance (ln 2) for a run-dependent 450 to over 2,000 iterations;
with both it left chance within 100 (``experiments/scripts/localization_probe.py``; README
"Training notes: the localization head that died")."""


def localization_val_counts(n_images: tuple[int, int]) -> tuple[int, ...]:
    """The image counts validation runs at: ``lo, 2 lo, 4 lo, ...`` below ``hi``, and ``hi``
    (5, 10, 20, 40, 80 for the cpu preset's 5-80)."""
    lo, hi = int(n_images[0]), int(n_images[1])
    out, n = [], lo
    while n < hi:
        out.append(n)
        n *= 2
    return (*out, hi)


def localization_val_batcher(preset: str, val_seeds, *, cache=None, episodes=None) -> LocalizationBatcher:
    """The validation batches of ``synthesizer-localization --preset PRESET``: 16 ``val``
    localization episodes on ``val_seeds`` (or the given ``episodes``), 4 per batch."""
    from .data import WorldPool

    p = LOCALIZATION_PRESETS[preset]
    if episodes is None:
        from sim.episodes import episode_set

        episodes = episode_set("val", "localization", 16, num_buildings=len(val_seeds), cache=cache,
                               progress=False).episodes
    return LocalizationBatcher(list(episodes), WorldPool(val_seeds, image_res=p.image_res, cache=cache),
                               n_images=p.n_images, pairs=int(p.extra["pairs"]), batch_size=4)


def localization_val_aps(model: nn.Module, batcher: LocalizationBatcher, counts: tuple[int, ...],
                         device: torch.device | str = "cpu") -> dict[int, float]:
    """Average precision of ``model``'s near/far logits at each image count in ``counts``
    (``VAL_BATCHES_PER_COUNT`` batches from ``batcher`` each, drawn from
    ``default_rng(12345)``: the same pairs every call)."""
    def img(x):
        return _float_images(x, device)

    rng, aps = np.random.default_rng(12345), {}
    with torch.no_grad():
        for n in counts:
            scores, near = [], []
            for _ in range(VAL_BATCHES_PER_COUNT):
                b = batcher(rng, 0, n=n)
                logits, _ = model(img(b["ref_images"]), _to(b["ref_poses"], device),
                                  _to(b["theta_poses"], device), img(b["phi_images"]))
                scores.append(logits.cpu().numpy().ravel())
                near.append(b["near"].ravel() > 0.5)
            aps[int(n)] = float(average_precision(np.concatenate(scores), np.concatenate(near)))
    return aps


def localization_val_ap(model: nn.Module, batcher: LocalizationBatcher, counts: tuple[int, ...],
                        device: torch.device | str = "cpu") -> float:
    """synthesizer-localization's validation metric: :func:`localization_val_aps` averaged
    over the counts."""
    return float(np.mean(list(localization_val_aps(model, batcher, counts, device).values())))


LOCALIZATION_PRESETS: dict[str, LoopPreset] = {
    "smoke": LoopPreset(_tc(iterations=30, lr=5e-4, lr_step=1000, batch_size=2, checkpoint_every=10,
                            log_every=5, progress=False), 1, (5, 10), image_res=32,
                        extra={"episodes": 8, "pairs": 64}),
    "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2500, batch_size=8,
                              checkpoint_every=250, eval_every=500),
                      8, (5, 80), extra={"episodes": 2000, "pairs": 32}),
    "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000, eval_every=2000), 24, (5, 80),
                      extra={"episodes": 10000, "pairs": 64}),
}


def train_synthesizer_localization(name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                                   iterations: int | None = None, cache=None,
                                   episodes=None) -> tuple[list[float], Trainer]:
    """The paper's feature-synthesis experiment, trained discriminatively: an MLP on
    ``[f_hat_theta; f_phi]`` predicts whether theta and phi are near (same orientation,
    within ``EpisodeConfig.near_m``), with 5-80 reference images of a 32 m area."""
    from .data import WorldPool
    from .synthesizer import SynthesizerConfig

    if name not in LOCALIZATION_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(LOCALIZATION_PRESETS)}")
    p = LOCALIZATION_PRESETS[name]
    tc = p.trainer if iterations is None else replace(p.trainer, iterations=iterations)
    seeds = _train_seeds(p, buildings)
    enc = EncoderConfig(resolution=p.image_res, norm="group")
    # the interaction head and the contrastive loss: with a plain concatenation and no auxiliary
    # loss the head died (loss ln 2, validation AP 0.5 at 750 iterations; see LocalizationHead)
    cfg = LocalizationModelConfig(encoder=enc, synthesizer=SynthesizerConfig(
                                      feature_dim=enc.feature_dim, **LOCALIZATION_SYNTHESIZER),
                                  head_inputs="interaction", aux_loss_weight=AUX_LOSS_WEIGHT)
    _seed_model_init(tc)
    model = LocalizationModel(cfg)
    dev = _device(tc)
    if episodes is None:
        from sim.episodes import episode_set

        split = "train" if buildings is None else f"seeds:{min(seeds)}-{max(seeds)}"
        episodes = episode_set(split, "localization", int(p.extra["episodes"]), num_buildings=len(seeds),
                               cache=cache, progress=tc.progress).episodes
    pool = WorldPool(seeds, image_res=p.image_res, cache=cache, max_worlds=len(seeds))
    batcher = LocalizationBatcher(episodes, pool, n_images=p.n_images, pairs=int(p.extra["pairs"]),
                                  batch_size=tc.batch_size)

    def img(x):
        return _float_images(x, dev)

    def loss_fn(batch):
        from .synthesizer import contrastive_aux_loss

        f_hat, _, f_phi = model.features(img(batch["ref_images"]), _to(batch["ref_poses"], dev),
                                         _to(batch["theta_poses"], dev), img(batch["phi_images"]))
        logits = model.head(f_hat, f_phi)
        target = _to(batch["near"], dev)
        bce = F.binary_cross_entropy_with_logits(logits, target)
        parts = {"accuracy": float(((logits > 0).float() == target).float().mean()), "bce": bce}
        if cfg.aux_loss_weight > 0:
            aux = contrastive_aux_loss(f_hat, f_phi, target > 0.5)
            parts["aux"] = aux
            return bce + cfg.aux_loss_weight * aux, parts
        return bce, parts

    vseeds = _val_seeds(buildings)
    val = localization_val_batcher(name, vseeds, cache=cache,
                                   episodes=None if buildings is None else episodes)
    counts = localization_val_counts(p.n_images)

    def eval_fn(m):
        return {"val_localization_ap": localization_val_ap(m, val, counts, dev)}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name="synthesizer-localization",
                      model_config=cfg, seeds={"train_buildings": seeds, "val_buildings": vseeds},
                      move_batch=False, select=SELECT["synthesizer-localization"])
    return trainer.fit(resume=resume), trainer


LOOPS["synthesizer-localization"] = train_synthesizer_localization
MODELS = tuple(LOOPS)
