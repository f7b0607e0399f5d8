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

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.planner import read_plan  # noqa: E402
from learned.pretrained import load_model  # noqa: E402
from sim.episodes import env_reference_states, setting_reference_states  # noqa: E402
from sim.world import registered_images  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from plan_readoff import execute, paired_table, windows  # noqa: E402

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
    n = int(argv[1]) if len(argv) > 1 else 200
    rows: dict[str, list[tuple[bool, int]]] = {}
    with torch.no_grad():
        for world, e, origin, s, g in windows(n, m):
            lat = world.lattice
            for name, spec in LAYOUTS.items():
                refs = (setting_reference_states(lat, e, "40-from-env") if spec is None
                        else env_reference_states(lat, e, spec[0], area_m=spec[1]))
                images = registered_images(world, refs, (res,))
                fmap = model.mapper.build_map(images, origin=origin).data["map"]
                rp = read_plan(model.planner(fmap[None], torch.tensor([list(g)]))[0], s, 4 * e.steps)
                rows.setdefault(name, []).append(execute(lat, e, rp.actions))
    print(f"{argv[0]}: {n} val episodes, no noise")
    print(paired_table(rows, "own 40 over 8 m", "images"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
