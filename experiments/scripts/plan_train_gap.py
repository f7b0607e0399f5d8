"""Full-system plan success of a mapper-planner on the buildings it trained on and on val.

    python experiments/scripts/plan_train_gap.py STEM [EPISODES]

Draws EPISODES (default 200) full-system episodes on the checkpoint's train buildings (its
card's ``seeds.train_buildings``, the first of the train split) and on the val split, plans
each from its 40 environment images and executes the plan without noise
(:func:`learned.probe.plan_success`, the trainer's ``val_plan_success``). Equal rates mean
the plans fail as often where the model was trained as on new buildings: more buildings
would not help, the model underfits. Two torch threads."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.pretrained import load_model  # noqa: E402
from learned.probe import plan_success  # noqa: E402
from sim.episodes import episode_set  # noqa: E402


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    torch.set_num_threads(2)
    stem, n = argv[0], int(argv[1]) if len(argv) > 1 else 200
    model, card = load_model(stem, name="mapper-planner")
    train = list(card.get("seeds", {}).get("train_buildings") or [])
    print(f"{stem}: train buildings {train}")
    for split, nb in (("train", len(train)), ("val", None)):
        t = time.time()
        kw = {"num_buildings": nb} if nb else {}
        eps = list(episode_set(split, "full-system", n, progress=False, **kw).episodes)
        r = plan_success(model, eps)
        print(f"{split}: {len(eps)} episodes, success {r['success']:.3f}, "
              f"collisions {r['collisions']:.2f} per episode ({time.time() - t:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
