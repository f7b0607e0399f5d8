"""The mappers' training loops: ``mapper-free-space`` and ``mapper-planner``.

A loop is ``train_<model>(config, out_dir, *, resume=True, buildings=None, cache=None)``:
it builds the model and its on-the-fly simulator data (:mod:`learned.mapper_data`), trains
with :class:`learned.trainer.Trainer` (Adam, step LR drops, TensorBoard, exact resume) and
writes ``out_dir/final.pt`` with its JSON card (which records ``config``).
``buildings``: train and validate on these buildings instead (smoke tests).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch.nn.functional as F

from sim.metrics import average_precision

from .configs import SELECT, FreeSpaceTrainConfig, MapPlanTrainConfig
from .data import sensing_kw, sensing_seeds
from .encoder import EncoderConfig
from .evaluation import plan_success
from .loops_common import device_of, seed_model_init, train_seeds, val_seeds
from .mapper import MapperConfig
from .mapper_data import FreeSpaceBatcher, MapPlanBatcher
from .models import FreeSpaceModel, MapPlanConfig, MapPlanModel
from .planner import PlannerConfig, multi_hot_nll
from .tensors import batch_images, to_device
from .trainer import Trainer


def train_mapper_free_space(config: FreeSpaceTrainConfig, out_dir: str | Path, *, resume: bool = True,
                            buildings=None, cache=None) -> tuple[list[float], Trainer]:
    """The mapper-alone experiment: free space over a 32 m x 32 m area from N images
    (binary cross-entropy against the free fraction of every cell); validation: the
    free-space AP on a fixed batch of the val buildings."""
    p = config
    tc = p.run_trainer
    seeds = train_seeds(p.buildings, buildings)
    cell = 32.0 / p.map_cells
    enc = EncoderConfig(resolution=p.image_res, norm=p.encoder_norm)
    mcfg = MapperConfig(encoder=enc, map_size=p.map_cells, cell_m=cell, ego_cell_m=cell,
                        fuse_blocks=int(p.fuse_blocks), ego_projection=p.ego_projection)
    seed_model_init(tc)
    model = FreeSpaceModel(mcfg)
    batcher = FreeSpaceBatcher(seeds, area_m=32.0, map_cells=p.map_cells, n_images=p.n_images,
                               image_res=p.image_res, batch_size=tc.batch_size, cache=cache,
                               max_worlds=len(seeds), **sensing_kw(p))
    dev = device_of(tc)

    def loss_fn(batch):
        logits = model(batch_images(batch, dev), to_device(batch["poses"], dev).float())
        target = to_device(batch["free"], dev).float()  # (B, M, M) free fraction
        loss = F.binary_cross_entropy_with_logits(logits, target)
        acc = ((logits > 0) == (target > 0.5)).float().mean()
        return loss, {"accuracy": float(acc)}

    vseeds = val_seeds(buildings)
    val = FreeSpaceBatcher(vseeds, area_m=32.0, map_cells=p.map_cells, n_images=p.n_images,
                           image_res=p.image_res, batch_size=4, cache=cache, **sensing_kw(p))

    def eval_fn(m):
        b = val(np.random.default_rng(12345), 0)
        logits = m(batch_images(b, dev), to_device(b["poses"], dev).float())
        return {"val_free_space_ap": average_precision(logits.cpu().numpy(), b["free"] > 0.5)}

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name="mapper-free-space",
                      model_config=mcfg, seeds={"train_buildings": seeds, "val_buildings": vseeds,
                                                **sensing_seeds(p)},
                      move_batch=False, select=SELECT["mapper-free-space"], training_config=config)
    return trainer.fit(resume=resume), trainer


def train_mapper_planner(config: MapPlanTrainConfig, out_dir: str | Path, *, resume: bool = True,
                         buildings=None, cache=None) -> tuple[list[float], Trainer]:
    """Mapper + planner (16 m x 16 m, goals up to 20 actions): multi-hot NLL of the optimal
    actions at every cell and orientation, plus ``free_space_loss`` times the free-space
    head's cross-entropy against the valid lattice nodes (:attr:`MapPlanConfig.free_space_loss_weight`).
    ``train_images="path"`` lays the items out as full-system episodes with ``path_images``
    images (:class:`learned.mapper_data.MapPlanBatcher`).

    Validation: greedy-optimal on a validation batch, and ``val_plan_success`` (what the
    ``best`` checkpoint is kept by) and ``val_plan_collisions`` of the full-system plans of
    ``val_plans`` validation episodes, executed without noise
    (:func:`learned.evaluation.plan_success`)."""
    from sim.episodes import episode_set

    p = config
    tc = p.run_trainer
    seeds = train_seeds(p.buildings, buildings)
    m = p.map_cells
    cfg = MapPlanConfig(
        mapper=MapperConfig(encoder=EncoderConfig(resolution=p.image_res, norm=p.encoder_norm), map_size=m,
                            cell_m=16.0 / m, fuse_blocks=int(p.fuse_blocks),
                            ego_projection=str(p.ego_projection)),
        planner=PlannerConfig(map_size=m, cell_m=16.0 / m, iterations=int(p.vi_iterations),
                              transition=p.planner_transition,
                              reward=p.planner_reward),
        free_space_loss_weight=float(p.free_space_loss),
        train_images=p.train_images)
    seed_model_init(tc)
    model = MapPlanModel(cfg)
    n_images = p.n_images if p.train_images == "window" else tuple(p.path_images)
    batcher = MapPlanBatcher(seeds, area_m=16.0, map_cells=m, n_images=n_images, image_res=p.image_res,
                             batch_size=tc.batch_size, cache=cache, max_worlds=len(seeds),
                             images=p.train_images, **sensing_kw(p))
    dev = device_of(tc)

    def loss_fn(batch):
        goal = to_device(batch["goal"], dev).float()[:, None]  # (B, 1, M, M)
        images, poses = batch_images(batch, dev), to_device(batch["poses"], dev).float()
        parts = {}
        logits, free = model.forward_with_free_space(images, poses, goal)
        if cfg.free_space_loss_weight > 0:
            target = to_device(batch["node_free"], dev).float()
            free_loss = F.binary_cross_entropy_with_logits(free, target)
            parts["free_space_loss"] = float(free_loss.detach())
        loss = multi_hot_nll(logits, to_device(batch["optimal"], dev), to_device(batch["valid"], dev))
        if cfg.free_space_loss_weight > 0:
            parts["plan_loss"] = float(loss.detach())
            loss = loss + cfg.free_space_loss_weight * free_loss
            parts["node_free_ap"] = average_precision(free.detach().cpu().numpy(), batch["node_free"])
        best = logits.argmax(2)  # (B, 4, M, M) greedy action per state
        opt = to_device(batch["optimal"], dev).gather(2, best[:, :, None]).squeeze(2)
        valid = to_device(batch["valid"], dev)
        return loss, {"greedy_optimal": float(opt[valid].float().mean()), **parts}

    vseeds = val_seeds(buildings)
    val = MapPlanBatcher(vseeds, area_m=16.0, map_cells=m, n_images=p.n_images, image_res=p.image_res,
                         batch_size=4, cache=cache, **sensing_kw(p))

    # full-system plans from 40 environment images, executed without noise (what `compare run`
    # measures; `compare probe --plans` on more episodes)
    plan_eps = list(episode_set("val" if buildings is None else f"seeds:{min(vseeds)}-{max(vseeds)}",
                                "full-system", int(p.val_plans), num_buildings=len(vseeds),
                                cache=cache, progress=False).episodes)

    def eval_fn(_m):
        _, parts = loss_fn(val(np.random.default_rng(12345), 0))
        ps = plan_success(model, plan_eps, cache=cache, sensing=sensing_kw(p)["sensing"])
        out = {"val_greedy_optimal": parts["greedy_optimal"], "val_plan_success": ps["success"],
               "val_plan_collisions": ps["collisions"]}
        if "node_free_ap" in parts:
            out["val_node_free_ap"] = parts["node_free_ap"]
        return out

    trainer = Trainer(model, loss_fn, batcher, tc, out_dir, eval_fn, name=p.model_name or "mapper-planner",
                      model_config=cfg,
                      seeds={"train_buildings": seeds, "val_buildings": vseeds, **sensing_seeds(p)},
                      move_batch=False,
                      select=SELECT[p.model_name or "mapper-planner"], training_config=config)
    return trainer.fit(resume=resume), trainer
