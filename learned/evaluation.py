"""The evaluation metrics of the learned models, shared by the training loops' validation
and the probes (:mod:`learned.probe`).

* :func:`plan_success` / :func:`execute_plans`: a mapper-planner's full-system plans read off
  and executed on the lattice without noise (success: final distance <= 3 actions);
* :func:`localization_val_aps` / :func:`localization_val_ap`: the near/far average precision
  of a localization model at a range of reference-image counts.

It imports no training loop and no checkpoint catalog.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from sim.metrics import average_precision

from .tensors import float_images, to_device


def execute_plans(model, eps, *, fsm=None, thresholds: tuple[float, ...] = (0.5,), cache=None,
                   oracles: bool = True, sensing=None) -> tuple[dict[str, list[tuple[bool, int, bool]]],
                                                                dict[str, list[float]]]:
    """The core of :func:`learned.probe.probe_plans` on a loaded mapper-planner: per variant, per episode
    ``(success, collisions, reached_goal_imagined)``; and the free-space sources' node APs.
    ``oracles=False``: the plan as trained only. ``sensing``: how the registered images are
    sensed (:class:`sim.sensing.SensingConfig`; None: ideal)."""
    from sim.episodes import setting_reference_states
    from sim.metrics import SUCCESS_ACTIONS, average_precision
    from sim.world import load_world, registered_images

    from .planner import (
        blocked_from_grid,
        lattice_plan_window,
        lattice_window,
        node_mask_blocked,
        read_plan,
    )

    own = oracles and float(getattr(model.cfg, "free_space_loss_weight", 0.0)) > 0
    m = int(model.planner.cfg.map_size)
    res = int(model.mapper.cfg.encoder.resolution)
    rows: dict[str, list[tuple[bool, int, bool]]] = {}
    node_ap: dict[str, list[float]] = {}
    world = None
    for e in eps:
        if world is None or world.building.seed != e.building_seed:
            world = load_world(e.building_seed, cache=cache)
        lat = world.lattice
        refs = setting_reference_states(lat, e, "40-from-env")
        sizes = {res} | ({int(fsm.mapper.cfg.encoder.resolution)} if fsm is not None else set())
        images = registered_images(world, refs, tuple(sorted(sizes)), sensing=sensing,
                                   noise_seed=e.noise_seed)
        (ix0, iy0), origin = lattice_plan_window(lat, e.start, e.goal, m)
        fmap = model.mapper.build_map(images, origin=origin).data["map"][None]
        s = (int(e.start[2]), int(e.start[1]) - iy0, int(e.start[0]) - ix0)
        g = (int(e.goal[1]) - iy0, int(e.goal[0]) - ix0)
        keep = (s[1:], g)
        fo, nv = lattice_window(lat, (ix0, iy0), m)
        variants: dict[str, torch.Tensor | None] = {"as_trained": None}
        if oracles:
            variants.update(walls_known=blocked_from_grid(fo, nv),
                            nodes_known=blocked_from_grid(np.ones_like(fo), nv))
        probs: dict[str, np.ndarray] = {}
        if own:
            probs["own_head"] = torch.sigmoid(model.mapper.free_space_logits(fmap))[0, 0].numpy()
        if fsm is not None:
            fm = fsm.mapper.build_map(images, origin=origin)
            probs["free_space_mapper"] = sample_grid(fm.free_space, fm.free_space_extent, lat, ix0, iy0, m)
        for name, pr in probs.items():
            if nv.any() and (~nv).any():
                node_ap.setdefault(name, []).append(average_precision(pr.ravel(), nv.ravel()))
            for t in thresholds:
                variants[f"{name}@{t:g}"] = node_mask_blocked(pr, t, keep)
        dist = lat.distances(tuple(int(v) for v in e.goal[:2]))
        goal_t = torch.tensor([list(g)])
        gate = (torch.sigmoid(model.mapper.free_space_logits(fmap))[:, 0] if model.planner.cfg.gated
                else None)
        for name, blk in variants.items():
            logits = model.planner(fmap, goal_t, blk, gate)[0]
            rp = read_plan(logits, s, 4 * e.steps, None if blk is None else blk[0])
            st, coll = tuple(int(v) for v in e.start), 0
            for a in rp.actions[: e.steps]:
                st, c = lat.step(st, int(a))
                coll += int(c)
            ok = int(dist[lat.index(st)]) <= SUCCESS_ACTIONS
            rows.setdefault(name, []).append((ok, coll, rp.states[-1][1:] == g))
    return rows, node_ap


@torch.no_grad()
def plan_success(model, episodes, *, cache=None, sensing=None) -> dict[str, float]:
    """Success (final distance <= 3 actions after the episode's steps, no noise) and
    collisions per episode of a loaded mapper-planner's full-system plans, as trained, on
    ``episodes`` (its validation metric in :func:`learned.loops_mapper.train_mapper_planner`)."""
    rows, _ = execute_plans(model, list(episodes), thresholds=(), cache=cache, oracles=False, sensing=sensing)
    r = rows.get("as_trained", [])
    return {"success": float(np.mean([x[0] for x in r])) if r else float("nan"),
            "collisions": float(np.mean([x[1] for x in r])) if r else float("nan")}


def sample_grid(free, extent, lat, ix0: int, iy0: int, m: int) -> np.ndarray:
    """A ``MapOutput.free_space`` grid (rows along +y over ``extent``) at the lattice nodes of
    an ``m x m`` window (nearest cell; outside the grid: 0)."""
    xe0, ye0, xe1, ye1 = extent
    h, w = free.shape
    cols, rows = np.meshgrid(np.arange(m), np.arange(m))
    xy = np.asarray(lat.node_xy(ix0 + cols, iy0 + rows), np.float64)  # (m, m, 2)
    x, y = xy[..., 0], xy[..., 1]
    c = np.floor((x - xe0) / ((xe1 - xe0) / w)).astype(int)
    r = np.floor((y - ye0) / ((ye1 - ye0) / h)).astype(int)
    inside = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    out = np.zeros((m, m), np.float64)
    out[inside] = free[r[inside], c[inside]]
    return out


# ----------------------------------------------------------------------------- localization
VAL_BATCHES_PER_COUNT = 2
"""synthesizer-localization validation: batches (of 4 val episodes, ``pairs`` pairs each) per
image count: two batches at every count of :func:`localization_val_counts`, so that the
metric ranks checkpoints steadily (one batch at one drawn count was too noisy for that)."""


def localization_val_counts(n_images: tuple[int, int]) -> tuple[int, ...]:
    """The image counts validation runs at: ``lo, 2 lo, 4 lo, ...`` below ``hi``, and ``hi``
    (5, 10, 20, 40, 80 for the cpu preset's 5-80)."""
    lo, hi = int(n_images[0]), int(n_images[1])
    out, n = [], lo
    while n < hi:
        out.append(n)
        n *= 2
    return (*out, hi)


def localization_val_aps(model: nn.Module, batcher, counts: tuple[int, ...],
                         device: torch.device | str = "cpu") -> dict[int, float]:
    """Average precision of ``model``'s near/far logits at each image count in ``counts``
    (``VAL_BATCHES_PER_COUNT`` batches from ``batcher`` each, drawn from
    ``default_rng(12345)``: the same pairs every call)."""
    def img(x):
        return float_images(x, device)

    rng, aps = np.random.default_rng(12345), {}
    with torch.no_grad():
        for n in counts:
            scores, near = [], []
            for _ in range(VAL_BATCHES_PER_COUNT):
                b = batcher(rng, 0, n=n)
                logits, _ = model(img(b["ref_images"]), to_device(b["ref_poses"], device),
                                  to_device(b["theta_poses"], device), img(b["phi_images"]))
                scores.append(logits.cpu().numpy().ravel())
                near.append(b["near"].ravel() > 0.5)
            aps[int(n)] = float(average_precision(np.concatenate(scores), np.concatenate(near)))
    return aps


def localization_val_ap(model: nn.Module, batcher, counts: tuple[int, ...],
                        device: torch.device | str = "cpu") -> float:
    """synthesizer-localization's validation metric: :func:`localization_val_aps` averaged
    over the counts."""
    return float(np.mean(list(localization_val_aps(model, batcher, counts, device).values())))
