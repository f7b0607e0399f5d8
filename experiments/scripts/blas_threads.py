"""The classical step and map build with numpy's default BLAS threads against one thread: the
same 8 val episodes (buildings 100000-100001 x 4, 40-from-env, ideal sensing) run four times in
one process, the two ways alternated (the executor's and the mapper's ``one_blas_thread`` swapped
for a no-op), and every step's pose and fix compared byte for byte.
``python experiments/scripts/blas_threads.py`` on a quiet machine
(docs/notes/2026-12-21-classical-tracking.md, part 4)."""

from __future__ import annotations

import contextlib
import time

import numpy as np
from val_jobs import val_jobs  # experiments/scripts/val_jobs.py

import classical.executor as cx
import classical.pipeline as cp
from classical.pipeline import ClassicalConfig, ClassicalMapper, ClassicalPathFollower
from classical.threads import one_blas_thread
from sim.world import episode_plan


def _run(jobs, limited: bool):
    ctx = one_blas_thread if limited else contextlib.nullcontext
    cx.one_blas_thread = cp.one_blas_thread = ctx
    cfg = ClassicalConfig()
    step_ms, map_s, traces = [], [], []
    for world, env, i, e, images in jobs:
        t = time.perf_counter()
        m = ClassicalMapper(cfg).build_map(images)
        map_s.append(time.perf_counter() - t)
        ex = ClassicalPathFollower(cfg, variant="track-replan")
        ex.mapper.build_map = lambda _images, m=m: m
        obs, _ = env.reset(options={"episode": i})
        ex.reset(episode_plan(world, e), images)
        for _ in range(e.steps):
            t = time.perf_counter()
            a = ex.act(obs)
            step_ms.append(1000 * (time.perf_counter() - t))
            obs, *_ = env.step(a)
        traces.append([(r["pose"].tobytes(), None if r.get("fix_pose") is None else r["fix_pose"].tobytes())
                       for r in ex.trace])
    return float(np.median(step_ms)), float(np.percentile(step_ms, 90)), float(np.median(map_s)), traces


def main(rounds: int = 4) -> None:
    jobs = val_jobs(2, 4)
    out: dict[bool, list] = {True: [], False: []}
    for r in range(rounds):
        for limited in ((True, False) if r % 2 else (False, True)):
            res = _run(jobs, limited)
            out[limited].append(res)
            name = "one thread" if limited else "default"
            print(r, name, f"step {res[0]:.2f} ms p90 {res[1]:.2f} map {res[2]:.3f} s", flush=True)
    ref = out[False][0][3]
    print("poses and fixes identical:", all(o[3] == ref for o in out[True] + out[False]))
    for limited in (False, True):
        med = [float(np.median([o[k] for o in out[limited]])) for k in range(3)]
        name = "one thread" if limited else "default"
        print(name, f"step {med[0]:.2f} ms p90 {med[1]:.2f} map {med[2]:.3f} s")
    cx.one_blas_thread = cp.one_blas_thread = one_blas_thread


if __name__ == "__main__":
    main()
