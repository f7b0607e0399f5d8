"""Training loops of the learned models, each with named presets (smoke, cpu, gpu).

A loop is ``train_<model>(preset, out_dir, *, resume=True, buildings=None)``: it builds
the model and its on-the-fly simulator data (:mod:`learned.data`), trains with
:class:`learned.trainer.Trainer` (Adam, step LR drops, TensorBoard, exact resume) and
writes ``out_dir/final.pt`` with its JSON card. Presets are plain data (no registry);
``smoke`` is for tests (tiny images, a few iterations, one building).

Models so far: ``mapper-free-space`` (the mapper alone predicting free space over a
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
    """Number of train buildings (the first of the train split)."""
    n_images: tuple[int, int]
    """Registered images per item (inclusive range)."""
    image_res: int = 64
    """Image resolution of the models' inputs."""
    map_cells: int = 64
    """Output map side (cells)."""
    iterations_vi: int = 40
    """Value-iteration steps (mapper-planner)."""
    extra: dict[str, Any] = field(default_factory=dict)


def _tc(**kw) -> TrainerConfig:
    return TrainerConfig(**kw)


PRESETS: dict[str, dict[str, LoopPreset]] = {
    "mapper-free-space": {
        "smoke": LoopPreset(_tc(iterations=30, lr=2e-3, lr_step=1000, batch_size=2, checkpoint_every=10,
                                log_every=5, progress=False), 1, (4, 6), image_res=32, map_cells=32),
        "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2500, batch_size=8, checkpoint_every=250),
                          50, (10, 20)),
        "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000), 200, (10, 20)),
    },
    "mapper-planner": {
        "smoke": LoopPreset(_tc(iterations=30, lr=2e-3, lr_step=1000, batch_size=2, checkpoint_every=10,
                                log_every=5, progress=False), 1, (6, 8), image_res=32, map_cells=40,
                            iterations_vi=20),
        "cpu": LoopPreset(_tc(iterations=6000, lr=1e-3, lr_step=2500, batch_size=8, checkpoint_every=250),
                          50, (20, 40), map_cells=40, iterations_vi=40),
        "gpu": LoopPreset(_tc(iterations=60000, lr=1e-3, lr_step=20000, batch_size=32,
                              checkpoint_every=1000), 200, (20, 40), map_cells=40, iterations_vi=40),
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


def _images(batch, dev) -> torch.Tensor:
    im = _to(batch["images"], dev)  # (B, N, R, R, 3) uint8
    return im.movedim(-1, -3).float().div_(255.0)  # (B, N, 3, R, R)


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


class MapPlanModel(nn.Module):
    """``logits (B, 4, 4, M, M) = planner(mapper(images, poses), goal)``."""

    def __init__(self, cfg: MapPlanConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.mapper = Mapper(cfg.mapper)
        self.planner = ValueIterationPlanner(cfg.planner)

    def forward(self, images, poses, goal) -> torch.Tensor:
        return self.planner(self.mapper(images, poses), goal)


def _device(tc: TrainerConfig) -> torch.device:
    if tc.device == "cuda" or (tc.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def _train_seeds(p: LoopPreset, buildings) -> list[int]:
    if buildings is not None:
        return list(buildings)
    return [r.seed for r in resolve_buildings("train", p.buildings)]


def train_mapper_free_space(name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                            iterations: int | None = None, cache=None) -> tuple[list[float], Trainer]:
    """The mapper-alone experiment: free space over a 32 m x 32 m area from N images."""
    p = preset("mapper-free-space", name)
    tc = p.trainer if iterations is None else replace(p.trainer, iterations=iterations)
    seeds = _train_seeds(p, buildings)
    cell = 32.0 / p.map_cells
    mcfg = MapperConfig(encoder=EncoderConfig(resolution=p.image_res), map_size=p.map_cells, cell_m=cell,
                        ego_cell_m=cell)
    model = FreeSpaceModel(mcfg)
    batcher = FreeSpaceBatcher(seeds, area_m=32.0, map_cells=p.map_cells, n_images=p.n_images,
                               image_res=p.image_res, batch_size=tc.batch_size, cache=cache)
    dev = _device(tc)

    def loss_fn(batch):
        logits = model(_images(batch, dev), _to(batch["poses"], dev).float())
        target = _to(batch["free"], dev).float()  # (B, M, M) free fraction
        loss = F.binary_cross_entropy_with_logits(logits, target)
        acc = ((logits > 0) == (target > 0.5)).float().mean()
        return loss, {"accuracy": float(acc)}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, name="mapper-free-space", model_config=mcfg,
                      seeds={"train_buildings": seeds}, move_batch=False)
    return trainer.fit(resume=resume), trainer


def train_mapper_planner(name: str, out_dir: str | Path, *, resume: bool = True, buildings=None,
                         iterations: int | None = None, cache=None) -> tuple[list[float], Trainer]:
    """Mapper + planner (16 m x 16 m, goals up to 20 actions): multi-hot NLL of the optimal
    actions at every cell and orientation."""
    p = preset("mapper-planner", name)
    tc = p.trainer if iterations is None else replace(p.trainer, iterations=iterations)
    seeds = _train_seeds(p, buildings)
    m = p.map_cells
    cfg = MapPlanConfig(
        mapper=MapperConfig(encoder=EncoderConfig(resolution=p.image_res), map_size=m, cell_m=16.0 / m),
        planner=PlannerConfig(map_size=m, cell_m=16.0 / m, iterations=p.iterations_vi))
    model = MapPlanModel(cfg)
    batcher = MapPlanBatcher(seeds, area_m=16.0, map_cells=m, n_images=p.n_images, image_res=p.image_res,
                             batch_size=tc.batch_size, cache=cache)
    dev = _device(tc)

    def loss_fn(batch):
        goal = _to(batch["goal"], dev).float()[:, None]  # (B, 1, M, M)
        logits = model(_images(batch, dev), _to(batch["poses"], dev).float(), goal)
        loss = multi_hot_nll(logits, _to(batch["optimal"], dev), _to(batch["valid"], dev))
        best = logits.argmax(2)  # (B, 4, M, M) greedy action per state
        opt = _to(batch["optimal"], dev).gather(2, best[:, :, None]).squeeze(2)
        valid = _to(batch["valid"], dev)
        return loss, {"greedy_optimal": float(opt[valid].float().mean())}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, name="mapper-planner", model_config=cfg,
                      seeds={"train_buildings": seeds}, move_batch=False)
    return trainer.fit(resume=resume), trainer


LOOPS = {"mapper-free-space": train_mapper_free_space, "mapper-planner": train_mapper_planner}


def smoke_losses(history: list[float], k: int = 5) -> tuple[float, float]:
    """Mean of the first and last ``k`` losses of a history."""
    h = np.asarray(history, float)
    return float(h[:k].mean()), float(h[-k:].mean())
