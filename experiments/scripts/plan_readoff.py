"""Can a mapper-planner's own free-space head steer its plans off walls at planning time?

    python experiments/scripts/plan_readoff.py STEM [EPISODES]

Plans the first EPISODES (default 200) full-system validation episodes from their 40
environment images, as `compare run` does, executes each plan without noise and compares
its success with the plan as trained (paired: episodes gained / lost). The variants use the
head's free-space probability ``p`` of the cell a forward leads to; the weights stay as
trained:

* ``readoff_penalty@L``: the read-off picks ``argmax log softmax(Q) + L log p`` (forward only);
* ``readoff_block@T``: the read-off never picks a forward into a cell with ``p <= T``;
* ``vi_gate@G``: value iteration with forwards that succeed with probability ``p ** G``
  (the ``free-space-gated`` transition, untrained);
* ``vi_block@T``: value iteration and read-off with the cells ``p <= T`` blocked
  (:func:`learned.planner.node_mask_blocked`; start and goal kept).

One torch thread; about 0.4 s per episode."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.planner import (  # noqa: E402
    forward_gate_from_free,
    lattice_plan_window,
    node_mask_blocked,
    read_plan,
    vi_core,
)
from learned.pretrained import load_model  # noqa: E402
from sim.episodes import episode_set, setting_reference_states  # noqa: E402
from sim.metrics import SUCCESS_ACTIONS  # noqa: E402
from sim.types import FORWARD  # noqa: E402
from sim.world import load_world, registered_images  # noqa: E402


def variants(model, fmap, goal_t, s, g) -> dict[str, tuple[torch.Tensor, torch.Tensor | None]]:
    """Name -> (scores (4, 4, M, M) to read the plan off, forward_blocked (4, M, M) or None)."""
    p = torch.sigmoid(model.mapper.free_space_logits(fmap))[:, 0]  # (1, M, M)
    p_next = forward_gate_from_free(p)[0]  # (4, M, M): p of the cell each forward leads to
    reward, k = model.planner.reward(fmap, goal_t), model.planner.cfg.iterations
    q = vi_core(reward, k)[0][0]
    out: dict[str, tuple[torch.Tensor, torch.Tensor | None]] = {"as_trained": (q, None)}
    lsm = torch.log_softmax(q, dim=1)
    for lam in (0.5, 1, 2, 4):
        sc = lsm.clone()
        sc[:, FORWARD] += lam * torch.log(p_next.clamp_min(1e-6))
        out[f"readoff_penalty@{lam:g}"] = (sc, None)
    for t in (0.05, 0.1, 0.2, 0.3):
        sc = q.clone()
        sc[:, FORWARD] = torch.where(p_next <= t, torch.full_like(sc[:, FORWARD], -1e9), sc[:, FORWARD])
        out[f"readoff_block@{t:g}"] = (sc, None)
    for gam in (0.5, 1.0, 2.0):
        gate = forward_gate_from_free(p ** gam)
        out[f"vi_gate@{gam:g}"] = (vi_core(reward, k, forward_gate=gate)[0][0], None)
    for t in (0.02, 0.05, 0.1, 0.2):
        blk = node_mask_blocked(p[0].numpy(), t, (s[1:], g))
        out[f"vi_block@{t:g}"] = (vi_core(reward, k, blk)[0][0], blk[0])
    return out


def windows(n: int, m: int):
    """For the first ``n`` full-system validation episodes: ``(world, episode, origin, start
    (theta, row, col), goal (row, col))`` in the ``m x m`` window `compare run` plans in."""
    world = None
    for e in episode_set("val", "full-system", n, progress=False).episodes:
        if world is None or world.building.seed != e.building_seed:
            world = load_world(e.building_seed)
        (ix0, iy0), origin = lattice_plan_window(world.lattice, e.start, e.goal, m)
        s = (int(e.start[2]), int(e.start[1]) - iy0, int(e.start[0]) - ix0)
        yield world, e, origin, s, (int(e.goal[1]) - iy0, int(e.goal[0]) - ix0)


def execute(lat, e, actions) -> tuple[bool, int]:
    """``(success, collisions)`` of the first ``e.steps`` of ``actions`` from the episode's
    start on the true lattice, without noise."""
    st, coll = tuple(int(v) for v in e.start), 0
    for a in actions[: e.steps]:
        st, c = lat.step(st, int(a))
        coll += int(c)
    return int(lat.distances(tuple(int(v) for v in e.goal[:2]))[lat.index(st)]) <= SUCCESS_ACTIONS, coll


def paired_table(rows: dict[str, list[tuple[bool, int]]], base: str, first: str) -> str:
    """Markdown: success, collisions and the paired change against row ``base`` per row."""
    b = np.array([r[0] for r in rows[base]], float)
    out = [f"| {first} | success | collisions / episode | vs {base} (gained / lost) |", "|---|---|---|---|"]
    for name, v in rows.items():
        d = np.array([r[0] for r in v], float) - b
        out.append(f"| {name} | {100 * np.mean([r[0] for r in v]):.1f}% | {np.mean([r[1] for r in v]):.2f} | "
                   f"{100 * d.mean():+.1f} (+{int((d > 0).sum())} / -{int((d < 0).sum())}) |")
    return "\n".join(out)


def main(argv: list[str]) -> int:
    if not 1 <= len(argv) <= 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    model, card = load_model(argv[0])
    if card.get("name") != "mapper-planner" or model.mapper.free_head is None:
        print(f"{argv[0]} is not a mapper-planner with a free-space head", file=sys.stderr)
        return 2
    m, res = int(model.planner.cfg.map_size), int(model.mapper.cfg.encoder.resolution)
    n = int(argv[1]) if len(argv) > 1 else 200
    rows: dict[str, list[tuple[bool, int]]] = {}
    with torch.no_grad():
        for world, e, origin, s, g in windows(n, m):
            lat = world.lattice
            images = registered_images(world, setting_reference_states(lat, e, "40-from-env"), (res,))
            fmap = model.mapper.build_map(images, origin=origin).data["map"][None]
            for name, (sc, blk) in variants(model, fmap, torch.tensor([list(g)]), s, g).items():
                rows.setdefault(name, []).append(execute(lat, e, read_plan(sc, s, 4 * e.steps, blk).actions))
    print(f"{argv[0]}: {n} val episodes, no noise")
    print(paired_table(rows, "as_trained", "variant"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
