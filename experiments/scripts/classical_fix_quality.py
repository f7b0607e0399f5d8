"""How good the tracking executor's fixes are on val, for a tracker override.

    python experiments/scripts/classical_fix_quality.py [--buildings 6] [--episodes 3]
        [--set ransac_confidence=1.0 --set max_fix_sigma_m=0 ...]

Runs ``classical`` (``ClassicalPathFollower``, the code's defaults with the ``TrackerConfig``
fields given by ``--set``) on the first ``--episodes`` path-following episodes (40-from-env,
p_fail 0.2) of the first ``--buildings`` val buildings and prints: steps, accepted fixes, the
accepted fixes more than 0.5 m from the true pose (and their sigma), the fixes' median position
error, the estimate's median / p90 position error and the episodes that ended on the goal. The
true poses are the harness's; the executor never sees them. Same arguments, same numbers.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np

from classical.pipeline import ClassicalConfig, ClassicalPathFollower
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.splits import resolve_buildings
from sim.world import episode_plan, load_world, registered_images


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--buildings", type=int, default=6)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a TrackerConfig field (value parsed as JSON)")
    args = ap.parse_args()
    over = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        over[k] = json.loads(v)
    cfg = ClassicalConfig()
    cfg = dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, **over))
    fix_err, fix_sig, est_err, at_goal, episodes = [], [], [], 0, 0
    for ref in resolve_buildings("val", args.buildings, for_eval=True):
        world = load_world(ref.seed)
        eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig())
               for i in range(args.episodes)]
        env = NavEnv(eps, resolutions=(224,), world_loader=lambda s, w=world: w)
        for i, e in enumerate(eps):
            ex = ClassicalPathFollower(cfg)
            obs, info = env.reset(options={"episode": i})
            ex.reset(episode_plan(world, e), registered_images(world, e.references["40-from-env"], (224,)))
            for _ in range(e.steps):
                true = np.asarray(info["pose"], np.float64)
                a = ex.act(obs)
                rec = ex.trace[-1]
                est_err.append(float(np.hypot(*(np.asarray(rec["pose"])[:2] - true[:2]))))
                if rec.get("fix_pose") is not None:
                    fix_err.append(float(np.hypot(*(rec["fix_pose"][:2] - true[:2]))))
                    fix_sig.append(float(rec.get("fix_sigma_m", np.nan)))
                obs, _, _, _, info = env.step(a)
            at_goal += int(info["distance"] == 0)
            episodes += 1
    fe, fs = np.array(fix_err), np.array(fix_sig)
    wrong = fe > 0.5
    print(f"tracker overrides: {over or 'none'}")
    print(f"steps {len(est_err)}, accepted fixes {len(fe)}, more than 0.5 m off {int(wrong.sum())} "
          f"(sigma {', '.join(f'{s:.3f}' for s in fs[wrong])}), fix error median {np.median(fe):.4f} m")
    print(f"estimate error median {np.median(est_err):.4f} m, p90 {np.percentile(est_err, 90):.4f} m; "
          f"episodes ending on the goal {at_goal} of {episodes}")


if __name__ == "__main__":
    main()
