"""The planning sweep: open-loop success, without noise, of the plans from the learned
mapper-planner and the paper's, SfM occupancy + OMPL, rendered-depth occupancy + OMPL and the
ground-truth map."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.cache import Cache
from sim.metrics import SUCCESS_ACTIONS

from .common import (
    CHECKPOINT,
    SweepConfig,
    _bar,
    _episodes,
    _order,
    _point,
    _resolutions,
    _subset,
    _torch_inference,
    _Worlds,
)


# ----------------------------------------------------------------------------- planning
def _final_distance(lat, e, actions) -> int:
    """Geodesic distance (actions) to ``e``'s goal after ``actions`` from its start, no noise."""
    final = lat.rollout(e.start, actions)[-1]
    d = lat.distances(tuple(e.goal[:2]))
    return int(d[lat.index(final)])


def _sweep_planning(cfg: SweepConfig, models, cache: Cache, progress: bool, checkpoints):
    """The planners of ``compare run``'s full-system grid (:data:`compare.methods.PLANNERS`), each
    plan executed open loop without noise."""
    from sim.types import Plan
    from sim.world import registered_images

    from .. import methods as M

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if ("planning", m) not in CHECKPOINT or m in models]
    ck = None if checkpoints is None else Path(checkpoints)
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    reasons: dict[str, list[list[str | None]]] = {m: [[None] * ne for _ in range(nv)] for m in methods}
    points = np.zeros((nv, ne))
    nmax = max(cfg.images)
    bar = _bar(ne, "sweep planning", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        ctx = M.Context(world, cache, "area", ck, realistic=cfg.sensing_config.realistic)
        needs_images = bool(set(methods) - {"gt-map"})
        allim = registered_images(world, e.references["area"][:nmax], res, sensing=cfg.sensing_config,
                                  noise_seed=e.noise_seed, depth="classical-rgbd" in methods) \
            if needs_images else None
        for vi, v in enumerate(cfg.values):
            im = None if allim is None else _subset(allim, _point(cfg, v)[0])
            for m in methods:
                try:
                    with _torch_inference():
                        plan = M.PLANNERS[m](ctx, e, im)
                except Exception as err:  # a planning stack's failure is data (as in compare run)
                    plan = Plan.failure(f"{type(err).__name__}: {err}")
                reason = plan.reason
                if plan.ok and plan.info.get("ended") is not None:
                    reason = f"read-off ended ({plan.info['ended']}) off the goal"
                if m == "classical":
                    points[vi, ei] = float(plan.info.get("points") or 0)
                d = _final_distance(world.lattice, e, plan.actions if plan.ok else ())
                scores[m][vi, ei] = float(d <= SUCCESS_ACTIONS)
                reasons[m][vi][ei] = reason
        bar.update(1)
    bar.close()
    counters: dict[str, dict[str, np.ndarray]] = {}
    for m in methods:
        if m == "gt-map":
            continue
        c = {"plan_failures": np.array([sum(r is not None for r in row) for row in reasons[m]], float)}
        for r in sorted({r for row in reasons[m] for r in row if r is not None}):
            c[f"reason: {r}"] = np.array([sum(x == r for x in row) for row in reasons[m]], float)
        if m == "classical":
            c["points"] = points.mean(1)
        counters[m] = c
    return eps, scores, counters, {}
