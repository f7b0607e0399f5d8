"""SIFT against ORB descriptors for the tracked views, alternated in one process on the same 12
val episodes (buildings 100000-100002 x 4, 40-from-env, ideal sensing, the code's defaults
otherwise; the maps are built once and shared):

    python experiments/scripts/orb_tracking.py [ROUNDS] [FIELD=VALUE ...]

``FIELD=VALUE`` pairs set ``TrackerConfig`` fields of the ORB runs (``orb_levels=5``). Prints
per run the median and p90 step time, the share of steps with an accepted fix and the success
rate (docs/notes/2026-12-21-classical-tracking.md, part 7)."""

from __future__ import annotations

import ast
import dataclasses
import sys
import time

import numpy as np
from val_jobs import val_jobs  # experiments/scripts/val_jobs.py

from classical.pipeline import ClassicalConfig, ClassicalMapper, ClassicalPathFollower
from sim.world import episode_plan


def _run(jobs, maps: dict, track: str, **fields) -> dict:
    base = ClassicalConfig()
    cfg = dataclasses.replace(base, tracker=dataclasses.replace(base.tracker, track=track, **fields))
    step_ms, fixes, success = [], 0, 0
    for k, (world, env, i, e, images) in enumerate(jobs):
        if k not in maps:
            maps[k] = ClassicalMapper(cfg).build_map(images)
        ex = ClassicalPathFollower(cfg, variant="track-replan")
        ex.mapper.build_map = lambda _images, m=maps[k]: m
        obs, info = env.reset(options={"episode": i})
        ex.reset(episode_plan(world, e), images)
        for _ in range(e.steps):
            t = time.perf_counter()
            a = ex.act(obs)
            step_ms.append(1000 * (time.perf_counter() - t))
            obs, _, _, _, info = env.step(a)
        fixes += sum(r["loc"] == "fix" for r in ex.trace)
        success += int(info["distance"] == 0)
    return {"step_ms": float(np.median(step_ms)), "p90": float(np.percentile(step_ms, 90)),
            "fix_rate": fixes / len(step_ms), "success": success / len(jobs)}


def main() -> None:
    rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    fields = {k: ast.literal_eval(v) for k, v in (a.split("=", 1) for a in sys.argv[2:])}
    jobs, maps = val_jobs(3, 4), {}
    for r in range(rounds):
        for track in (("sift", "orb") if r % 2 == 0 else ("orb", "sift")):
            res = _run(jobs, maps, track, **(fields if track == "orb" else {}))
            print(r, track, ", ".join(f"{k} {v:.3f}" for k, v in res.items()), flush=True)


if __name__ == "__main__":
    main()
