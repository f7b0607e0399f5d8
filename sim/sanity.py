"""Environment sanity figures without rendering: open-loop replay and the expert.

``PAPER.md`` gives reference numbers for a correct environment (2,400 episodes,
p_fail = 0.2, 20 steps): open-loop replay about 6.1 mean final distance and
35% success; the expert acting from the true state about 1.05 and 93%. A large
miss points to a bug in the lattice, the noise or the distance.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from .episodes import Episode
from .lattice import Lattice, forward_fail_draws
from .types import FORWARD, STAY

SUCCESS_ACTIONS = 3  #: success: final geodesic distance <= 3 actions


def _run(lat: Lattice, ep: Episode, dist: np.ndarray, p_fail: float, policy: str) -> tuple[int, int]:
    draws = forward_fail_draws(ep.noise_seed, ep.steps)
    s = tuple(ep.start)
    opt = lat.optimal_actions(dist) if policy == "expert" else None
    collisions = 0
    for t in range(ep.steps):
        if policy == "open-loop":
            a = ep.plan_actions[t] if t < len(ep.plan_actions) else STAY
        else:
            i = int(lat.index(s))
            row = opt[i]
            a = next(x for x in (FORWARD, 1, 2, STAY) if row[x]) if dist[i] > 0 else STAY
        s, c = lat.step(s, a, fail=(a == FORWARD and draws[t] < p_fail))
        collisions += int(c)
    return int(dist[lat.index(s)]), collisions


def sanity_rollouts(
    episodes: Sequence[Episode],
    lattice_loader: Callable[[int], Lattice],
    *,
    p_fail: float = 0.2,
) -> dict[str, dict[str, float]]:
    """Initial, open-loop and expert final distances over ``episodes``
    (mean, 75th percentile, success rate, collisions per episode)."""
    res: dict[str, list[tuple[int, int]]] = {"initial": [], "open-loop": [], "expert": []}
    cache: dict[int, Lattice] = {}
    for ep in episodes:
        if ep.building_seed not in cache:
            cache[ep.building_seed] = lattice_loader(ep.building_seed)
        lat = cache[ep.building_seed]
        dist = lat.distances(ep.goal[:2])
        res["initial"].append((int(dist[lat.index(ep.start)]), 0))
        res["open-loop"].append(_run(lat, ep, dist, p_fail, "open-loop"))
        res["expert"].append(_run(lat, ep, dist, p_fail, "expert"))
    out = {}
    for k, v in res.items():
        d = np.array([x[0] for x in v], float)
        out[k] = {"mean_distance": float(d.mean()), "p75_distance": float(np.percentile(d, 75)),
                  "success_rate": float((d <= SUCCESS_ACTIONS).mean()),
                  "collisions": float(np.mean([x[1] for x in v])), "episodes": len(v)}
    return out
