"""Plans from an ensemble of mapper-planners: each model maps the 40 environment images and
runs its value iteration; the read-off takes the argmax of the models' mean action
probabilities (softmax over the 4 actions at every cell and orientation).

    python experiments/scripts/plan_ensemble.py EPISODES SPLIT STEM [STEM ...]

Executes every plan without noise on the true lattice, as `compare probe STEM --plans`
does for one model (its `as_trained` row), and prints the success and collisions of
each model alone and of the ensemble on the same episodes (paired bootstrap interval of
the ensemble minus the first model). Not in the paper."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.planner import lattice_plan_window, read_plan  # noqa: E402
from learned.pretrained import load_model  # noqa: E402
from sim.episodes import episode_set, setting_reference_states  # noqa: E402
from sim.metrics import SUCCESS_ACTIONS  # noqa: E402
from sim.world import load_world, registered_images  # noqa: E402


@torch.no_grad()
def main() -> None:
    n, split, stems = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
    models = []
    for s in stems:
        m, card = load_model(s)
        if card.get("name") != "mapper-planner":
            raise SystemExit(f"{s} is {card.get('name')!r}, not a mapper-planner checkpoint")
        models.append(m.eval())
    sizes = {int(m.planner.cfg.map_size) for m in models}
    if len(sizes) != 1:
        raise SystemExit(f"the models plan on different map sizes {sorted(sizes)}")
    msize = sizes.pop()
    res = tuple(sorted({int(m.mapper.cfg.encoder.resolution) for m in models}))
    eps = list(episode_set(split, "full-system", n, progress=False).episodes)
    names = [Path(s).parent.name + "/" + Path(s).name for s in stems] + ["ensemble"]
    rows = {k: [] for k in names}
    world = None
    for e in eps:
        if world is None or world.building.seed != e.building_seed:
            world = load_world(e.building_seed)
        lat = world.lattice
        images = registered_images(world, setting_reference_states(lat, e, "40-from-env"), res)
        (ix0, iy0), origin = lattice_plan_window(lat, e.start, e.goal, msize)
        s = (int(e.start[2]), int(e.start[1]) - iy0, int(e.start[0]) - ix0)
        goal_t = torch.tensor([[int(e.goal[1]) - iy0, int(e.goal[0]) - ix0]])
        dist = lat.distances(tuple(int(v) for v in e.goal[:2]))
        probs = []
        for m in models:
            fmap = m.mapper.build_map(images, origin=origin).data["map"][None]
            gate = torch.sigmoid(m.mapper.free_space_logits(fmap))[:, 0] if m.planner.cfg.gated else None
            probs.append(torch.softmax(m.planner(fmap, goal_t, None, gate)[0], dim=1))
        for name, p in zip(names, probs + [torch.stack(probs).mean(0)], strict=True):
            rp = read_plan(torch.log(p), s, 4 * e.steps)
            st, coll = tuple(int(v) for v in e.start), 0
            for a in rp.actions[: e.steps]:
                st, c = lat.step(st, int(a))
                coll += int(c)
            rows[name].append((int(dist[lat.index(st)]) <= SUCCESS_ACTIONS, coll))
    out = {k: {"success": float(np.mean([r[0] for r in v])), "collisions": float(np.mean([r[1] for r in v]))}
           for k, v in rows.items()}
    a = np.array([r[0] for r in rows["ensemble"]], float) - np.array([r[0] for r in rows[names[0]]], float)
    rng = np.random.default_rng(0)
    boots = [a[rng.integers(len(a), size=len(a))].mean() for _ in range(2000)]
    out["ensemble_minus_first"] = {"mean": float(a.mean()), "ci95": [float(np.percentile(boots, 2.5)),
                                                                    float(np.percentile(boots, 97.5))]}
    print(json.dumps({"split": split, "episodes": len(eps), "checkpoints": stems, "results": out}, indent=2))


if __name__ == "__main__":
    main()
