"""Where do a mapper-planner's full-system plans run into walls, and could its map have known?

    python experiments/scripts/plan_failures.py STEM [EPISODES] [--figure PNG]

Plans the first EPISODES (default 200) full-system validation episodes from their 40
environment images, as `compare run` does, and executes each plan without noise on the true
lattice. For every failed episode whose plan runs into a wall, the wall node of its first
collision is scored three ways:

* the free-space probability the planner's own mapper head gives it (trained with
  ``--free-space-loss``), against the lowest probability along the episode's optimal path (the
  door it has to pass): if the two are alike, no threshold on the head tells the wall apart;
* the number of the 40 cameras that see it: within the 60 degree field of view, at most 6.4 m
  away (the ego map's reach), with no invalid lattice node on the straight line between;
* the same count for the middle node of the optimal path, for comparison.

``--figure``: the first 12 failures drawn over the head's free-space probability (white:
free), with the true valid nodes' outline (cyan), the cameras (blue), the optimal path
(red, dotted), the read-off plan as imagined (orange), as executed (green) and its collisions
(red crosses). One torch thread; about 2 s per episode."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from learned.planner import DIRS_RC, lattice_plan_window, lattice_window, read_plan  # noqa: E402
from learned.pretrained import load_model  # noqa: E402
from sim.episodes import episode_set, setting_reference_states  # noqa: E402
from sim.metrics import SUCCESS_ACTIONS  # noqa: E402
from sim.world import load_world, registered_images  # noqa: E402

HALF_FOV = np.deg2rad(30.0)
REACH_M = 6.4


def cameras_seeing(lat, refs, node) -> int:
    """Cameras among ``refs`` (lattice states) that see lattice node ``(ix, iy)``."""
    tx, ty = (float(v) for v in lat.node_xy(node[0], node[1]))
    n = 0
    for x, y, yaw in lat.pose(np.asarray(refs)):
        dx, dy = tx - x, ty - y
        d = float(np.hypot(dx, dy))
        if d > REACH_M or d < 1e-6:
            continue
        if abs((np.arctan2(dy, dx) - yaw + np.pi) % (2 * np.pi) - np.pi) > HALF_FOV:
            continue
        clear = True
        for t in np.linspace(0.0, 1.0, int(d / 0.1) + 2)[1:-1]:
            ix, iy, _ = lat.nearest_state((x + t * dx, y + t * dy, 0.0))
            if (ix, iy) == (node[0], node[1]):
                break
            if not lat.is_valid((ix, iy, 0)):
                clear = False
                break
        n += clear
    return n


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    ap.add_argument("stem")
    ap.add_argument("episodes", nargs="?", type=int, default=200)
    ap.add_argument("--figure", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    model, card = load_model(args.stem)
    if card.get("name") != "mapper-planner" or model.mapper.free_head is None:
        print(f"{args.stem} is not a mapper-planner with a free-space head", file=sys.stderr)
        return 2
    m, res = int(model.planner.cfg.map_size), int(model.mapper.cfg.encoder.resolution)
    eps = list(episode_set("val", "full-system", args.episodes, progress=False).episodes)
    world, fails, p_wall, p_door, seen_wall, seen_mid, drawn = None, 0, [], [], [], [], []
    with torch.no_grad():
        for e in eps:
            if world is None or world.building.seed != e.building_seed:
                world = load_world(e.building_seed)
            lat = world.lattice
            refs = setting_reference_states(lat, e, "40-from-env")
            (ix0, iy0), origin = lattice_plan_window(lat, e.start, e.goal, m)
            images = registered_images(world, refs, (res,))
            fmap = model.mapper.build_map(images, origin=origin).data["map"][None]
            s = (int(e.start[2]), int(e.start[1]) - iy0, int(e.start[0]) - ix0)
            g = (int(e.goal[1]) - iy0, int(e.goal[0]) - ix0)
            p = torch.sigmoid(model.mapper.free_space_logits(fmap))[0, 0].numpy()
            rp = read_plan(model.planner(fmap, torch.tensor([list(g)]))[0], s, 4 * e.steps)
            st, traj, hits, first = tuple(int(v) for v in e.start), [], [], None
            traj.append(st)
            for a in rp.actions[: e.steps]:
                nxt, hit = lat.step(st, int(a))
                if hit:
                    dr, dc = DIRS_RC[st[2]]
                    hits.append(st)
                    first = first or (st[0] + dc, st[1] + dr)
                st = nxt
                traj.append(st)
            mid = e.plan_states[len(e.plan_states) // 2]
            seen_mid.append(cameras_seeing(lat, refs, (mid[0], mid[1])))
            if int(lat.distances(tuple(int(v) for v in e.goal[:2]))[lat.index(st)]) <= SUCCESS_ACTIONS:
                continue
            fails += 1
            if first is None:
                continue
            r, c = first[1] - iy0, first[0] - ix0
            if 0 <= r < m and 0 <= c < m:
                p_wall.append(float(p[r, c]))
                p_door.append(float(min(p[x[1] - iy0, x[0] - ix0] for x in e.plan_states)))
            seen_wall.append(cameras_seeing(lat, refs, first))
            if len(drawn) < 12:
                drawn.append((e, p, lattice_window(lat, (ix0, iy0), m)[1], refs, rp, traj, hits, (ix0, iy0)))
    sw, sm = np.array(seen_wall), np.array(seen_mid)
    q = (0.25, 0.5, 0.75)
    print(f"{args.stem}: {len(eps)} val episodes, {fails} failed, {len(sw)} of them ran into a wall")
    print("head's free-space probability at the first wall hit (quartiles):",
          np.round(np.quantile(p_wall, q), 3))
    print("  lowest along the optimal path, same episodes:", np.round(np.quantile(p_door, q), 3))
    print(f"cameras seeing the wall hit: none in {100 * (sw == 0).mean():.0f}%, quartiles",
          np.quantile(sw, q))
    print(f"cameras seeing the optimal path's middle node (all episodes): none in "
          f"{100 * (sm == 0).mean():.0f}%, quartiles", np.quantile(sm, q))
    if args.figure:
        _figure(drawn, args.figure)
    return 0


def _figure(drawn, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(3, 4, figsize=(16, 12))
    for ax in axs.ravel():
        ax.set_axis_off()
    for ax, (e, p, nv, refs, rp, traj, hits, (ix0, iy0)) in zip(axs.ravel(), drawn, strict=False):
        ax.set_axis_on()
        ax.imshow(p, cmap="gray", vmin=0, vmax=1, origin="lower")
        ax.contour(nv.astype(float), levels=[0.5], colors="cyan", linewidths=0.6)
        cam = np.array([(x[0] - ix0, x[1] - iy0) for x in refs])
        ax.scatter(cam[:, 0], cam[:, 1], s=8, c="tab:blue", label="cameras")
        opt = np.array([(x[0] - ix0, x[1] - iy0) for x in e.plan_states])
        ax.plot(opt[:, 0], opt[:, 1], ":", c="tab:red", lw=1.5, label="optimal")
        im = np.array([(c, r) for (_, r, c) in rp.states])
        ax.plot(im[:, 0], im[:, 1], "-", c="tab:orange", lw=1.5, label="plan, imagined")
        ex = np.array([(x[0] - ix0, x[1] - iy0) for x in traj])
        ax.plot(ex[:, 0], ex[:, 1], "-", c="tab:green", lw=2, label="plan, executed")
        if hits:
            h = np.array([(x[0] - ix0, x[1] - iy0) for x in hits])
            ax.scatter(h[:, 0], h[:, 1], marker="x", c="red", s=60, label="collision")
        ax.set_title(f"{e.episode_id}: {len(hits)} collisions", fontsize=9)
        ax.set_xlim(-0.5, p.shape[1] - 0.5)
        ax.set_ylim(-0.5, p.shape[0] - 0.5)
    axs.ravel()[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=70)
    print(f"figure: {out}")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
