"""Success of a mapper-planner's plans or of a policy on the buildings it trained on and on val.

    python experiments/scripts/train_gap.py STEM [EPISODES]

Draws EPISODES (default 200) episodes on the checkpoint's train buildings (its card's
``seeds.train_buildings``, the first of the train split) and on the val split's default
buildings. A ``mapper-planner`` plans each full-system episode from its 40 environment
images and the plan is executed without noise (:func:`learned.probe.plan_success`, the
trainer's ``val_plan_success``). A policy follows path-following episodes with all path
images, without and with the actuation noise (:func:`learned.probe.probe_policy`'s
rollouts; on the train buildings, episodes of ``seeds:A-B``, not the training set's). Equal rates mean
the model fails as often where it was trained as on new buildings: it underfits, and more
buildings would not help. Two torch threads."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.checkpoint import read_card  # noqa: E402


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    torch.set_num_threads(2)
    stem, n = argv[0], int(argv[1]) if len(argv) > 1 else 200
    card = read_card(stem)
    train = sorted(card.get("seeds", {}).get("train_buildings") or [])
    if not train:
        print(f"{stem}: its card names no train buildings", file=sys.stderr)
        return 2
    print(f"{stem} ({card.get('name')}): train buildings {train}")
    policy = str(card.get("name")).startswith("policy-")
    # a policy's probe draws episodes on explicit seeds; the planner's, the train split's first buildings
    for split in (f"seeds:{train[0]}-{train[-1]}" if policy else "train", "val"):
        t = time.time()
        if policy:
            from learned.probe import probe_policy

            r = probe_policy(stem, episodes=n, split=split)
            rates = ", ".join(f"{k[len('rollout_'):]}: success {v['success']:.3f}" for k, v in r.items()
                              if k.startswith("rollout_"))
            print(f"{split}: {r['episodes']} episodes, {rates} ({time.time() - t:.0f} s)", flush=True)
        else:
            from learned.pretrained import load_model
            from learned.probe import plan_success
            from sim.episodes import episode_set

            model, _ = load_model(stem, name="mapper-planner")
            kw = {"num_buildings": len(train)} if split == "train" else {}
            eps = list(episode_set(split, "full-system", n, progress=False, **kw).episodes)
            r = plan_success(model, eps)
            print(f"{split}: {len(eps)} episodes, success {r['success']:.3f}, "
                  f"collisions {r['collisions']:.2f} per episode ({time.time() - t:.0f} s)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
