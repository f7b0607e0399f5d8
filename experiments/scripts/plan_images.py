"""How a mapper-planner's plans depend on where its registered images lie.

    python experiments/scripts/plan_images.py STEM [EPISODES]

Plans the first EPISODES (default 200) full-system validation episodes in their own window
(centred between start and goal) and executes each plan without noise, with the episode's
own 40 environment images (what `compare run` gives it: random states in the 8 m square
around the path) and with N random states in a square of side A around the path
(:func:`sim.episodes.env_reference_states`, seeded by the episode), for (N, A) in 20 / 80
images over 8 m, 40 over 12 m, and 30 / 40 / 80 over 16 m (the paper's training items put
20-40 uniformly over the 16 m window). Paired against the episodes' own images (episodes
gained / lost). One torch thread; about 0.7 s per episode."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.planner import lattice_plan_window, read_plan  # noqa: E402
from learned.pretrained import load_model  # noqa: E402
from sim.episodes import env_reference_states, episode_set, setting_reference_states  # noqa: E402
from sim.metrics import SUCCESS_ACTIONS  # noqa: E402
from sim.world import load_world, registered_images  # noqa: E402

LAYOUTS = {"own 40 over 8 m": None, "20 over 8 m": (20, 8.0), "80 over 8 m": (80, 8.0),
           "40 over 12 m": (40, 12.0), "30 over 16 m": (30, 16.0), "40 over 16 m": (40, 16.0),
           "80 over 16 m": (80, 16.0)}


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    model, card = load_model(argv[0])
    if card.get("name") != "mapper-planner":
        print(f"{argv[0]} is {card.get('name')!r}, not a mapper-planner", file=sys.stderr)
        return 2
    m, res = int(model.planner.cfg.map_size), int(model.mapper.cfg.encoder.resolution)
    eps = list(episode_set("val", "full-system", int(argv[1]) if len(argv) > 1 else 200,
                           progress=False).episodes)
    rows: dict[str, list[tuple[bool, int]]] = {}
    world = None
    with torch.no_grad():
        for e in eps:
            if world is None or world.building.seed != e.building_seed:
                world = load_world(e.building_seed)
            lat = world.lattice
            (ix0, iy0), origin = lattice_plan_window(lat, e.start, e.goal, m)
            s = (int(e.start[2]), int(e.start[1]) - iy0, int(e.start[0]) - ix0)
            g = (int(e.goal[1]) - iy0, int(e.goal[0]) - ix0)
            dist = lat.distances(tuple(int(v) for v in e.goal[:2]))
            for name, spec in LAYOUTS.items():
                refs = (setting_reference_states(lat, e, "40-from-env") if spec is None
                        else env_reference_states(lat, e, spec[0], area_m=spec[1]))
                images = registered_images(world, refs, (res,))
                fmap = model.mapper.build_map(images, origin=origin).data["map"]
                rp = read_plan(model.planner(fmap[None], torch.tensor([list(g)]))[0], s, 4 * e.steps)
                st, coll = tuple(int(v) for v in e.start), 0
                for a in rp.actions[: e.steps]:
                    st, c = lat.step(st, int(a))
                    coll += int(c)
                rows.setdefault(name, []).append((int(dist[lat.index(st)]) <= SUCCESS_ACTIONS, coll))
    base = np.array([r[0] for r in rows["own 40 over 8 m"]], float)
    print(f"{argv[0]}: {len(eps)} val episodes, no noise")
    print("| images | success | collisions / episode | vs own (gained / lost) |\n|---|---|---|---|")
    for name, v in rows.items():
        d = np.array([r[0] for r in v], float) - base
        print(f"| {name} | {100 * np.mean([r[0] for r in v]):.1f}% | {np.mean([r[1] for r in v]):.2f} | "
              f"{100 * d.mean():+.1f} (+{int((d > 0).sum())} / -{int((d < 0).sum())}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
