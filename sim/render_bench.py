"""Rendering throughput benchmark of :class:`~sim.renderer.Renderer` (frames per second)."""

from __future__ import annotations

import multiprocessing as mp
import time
from typing import Any

import numpy as np

from .renderer import MAX_RAYS_PER_CAST, Renderer
from .scene import Building
from .sensing import FRAME_STREAM, REALISTIC, apply_photometric, cameras_world_from_cam, frame_noise


def random_poses(building: Building, n: int, seed: int = 0, margin: float = 0.3) -> np.ndarray:
    """(n, 3) poses with x, y uniform inside the building bounds (``margin`` metres from the
    border) and yaw uniform in [-pi, pi)."""
    rng = np.random.default_rng(seed)
    mx = min(margin, building.width / 4)
    my = min(margin, building.depth / 4)
    return np.stack([
        rng.uniform(mx, building.width - mx, n),
        rng.uniform(my, building.depth - my, n),
        rng.uniform(-np.pi, np.pi, n),
    ], axis=1)


def render_sensed(r: Renderer, poses: np.ndarray, res: int, *, realistic: bool, seed: int = 0,
                  step: int = 0):
    """RGB+depth of ``poses`` (N, 3) as the environment senses them: under ``realistic`` every
    view's noise drawn (:func:`sim.sensing.frame_noise`, view ``i`` as image index ``i``), its
    jittered camera rendered and its photometric noise applied; else the plain render."""
    if not realistic:
        return r.render(poses, res, depth=True)
    noises = [frame_noise(REALISTIC, seed, FRAME_STREAM, step, i) for i in range(len(poses))]
    wc = cameras_world_from_cam(poses, r.camera, np.stack([z.jitter for z in noises]))
    out = r.render(poses, res, depth=True, world_from_cam=wc)
    for i, z in enumerate(noises):
        out.rgb[i] = apply_photometric(out.rgb[i], REALISTIC, z)
    return out


def _bench_worker(payload: bytes, res: int, batch: int, seed: int, windows: int,
                  window_s: float, barrier, queue, realistic: bool = False, alternate: bool = False) -> None:
    """Worker of the multi-process benchmark: frames rendered in each timed window (with
    ``alternate``, odd windows sensed realistically, even ones ideal)."""
    bld = Building.from_bytes(payload)
    r = Renderer(bld, nthreads=1)
    poses = random_poses(bld, batch, seed=seed)
    for warm in {realistic, alternate}:  # warm-up (allocations, caches, the noise bank)
        render_sensed(r, poses, res, realistic=warm, seed=seed)
    counts = []
    step = 0
    for w in range(windows):
        sensed = realistic or (alternate and w % 2 == 1)
        barrier.wait(timeout=300)
        t0 = time.monotonic()
        frames = 0
        while True:
            step += 1
            render_sensed(r, poses, res, realistic=sensed, seed=seed, step=step)
            frames += batch
            t1 = time.monotonic()
            if t1 - t0 >= window_s:
                break
        counts.append((t0, t1, frames))
    queue.put(counts)


def _bench_multi(payload: bytes, res: int, batch: int, nproc: int, repeats: int,
                 window_s: float, realistic: bool = False, alternate: bool = False):
    """Aggregate frames/s of ``nproc`` workers, median over ``repeats`` windows; with
    ``alternate``, ``(ideal fps, realistic fps, cost)`` over ``repeats`` pairs of windows taken
    in turn (cost: the median of each pair's ideal / realistic ratio)."""
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(nproc)
    queue = ctx.Queue()
    procs = [ctx.Process(target=_bench_worker, daemon=True,
                         args=(payload, res, batch, 1000 + i, 2 * repeats if alternate else repeats, window_s,
                               barrier, queue, realistic, alternate))
             for i in range(nproc)]
    for p in procs:
        p.start()
    results = []
    try:
        deadline = time.monotonic() + 300 + 3 * repeats * window_s
        while len(results) < nproc:
            try:
                results.append(queue.get(timeout=0.5))
            except queue_mod.Empty:
                dead = [p for p in procs if not p.is_alive() and p.exitcode != 0]
                if dead or time.monotonic() > deadline:
                    codes = [p.exitcode for p in procs]
                    raise RuntimeError(f"bench_render worker failed (exit codes {codes})") from None
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.terminate()
    fps = []
    for w in range(len(results[0])):
        start = min(r[w][0] for r in results)
        end = max(r[w][1] for r in results)
        frames = sum(r[w][2] for r in results)
        fps.append(frames / (end - start))
    if alternate:
        ideal, real = np.asarray(fps[0::2]), np.asarray(fps[1::2])
        return float(np.median(ideal)), float(np.median(real)), float(np.median(ideal / real))
    return float(np.median(fps))


def bench_render(
    building: Building,
    resolutions: tuple[int, ...] = (64, 128),
    batch: int = 64,
    repeats: int = 7,
    processes: tuple[int, ...] = (1, 2),
    *,
    nthreads: int = 0,
    window_s: float = 1.0,
    seed: int = 0,
    realistic: bool = True,
) -> dict[str, Any]:
    """Throughput of RGB+depth rendering of random poses (frames per second).

    Keys per resolution R: ``fps_R_1proc`` (one process, a renderer with
    ``nthreads`` Embree threads, median over ``repeats`` batches of ``batch``
    views, rays generated inside the timing); ``raycast_fps_R`` (bare
    ``cast_rays`` of the same precomputed rays in the same chunks, same renderer,
    interleaved with the frame timings); ``frame_over_raycast_R`` (frame time / bare cast time);
    ``fps_R_Pproc`` for P > 1 (P spawned processes each with a
    ``Renderer(nthreads=1)`` built from ``building.to_bytes()``, aggregate frames
    over ``repeats`` synchronized windows of ``window_s`` seconds, median;
    start-up and warm-up excluded). With ``realistic``, the same multi-process keys again with
    the ``realistic`` sensing of :mod:`sim.sensing` (``fps_R_Pproc_realistic``: noise drawn,
    jittered cameras, photometric noise, all inside the timing), the ideal and realistic windows
    taken in turn, and ``realistic_cost_R_Pproc``, the median over the pairs of windows of ideal
    fps / realistic fps.
    """
    out: dict[str, Any] = {"batch": batch, "repeats": repeats, "nthreads_1proc": nthreads,
                           "num_triangles": building.num_triangles,
                           "building_id": building.building_id}
    r = Renderer(building, nthreads=nthreads)
    poses = random_poses(building, batch, seed=seed)
    for res in resolutions:
        # The same rays in the same chunks as render() casts them.
        per = max(1, MAX_RAYS_PER_CAST // (res * res))
        chunks = [r._o3c.Tensor.from_numpy(r.rays(poses[s:s + per], res))
                  for s in range(0, batch, per)]

        def bare_cast(chunks=chunks) -> None:
            for c in chunks:
                r.cast(c)

        r.render(poses, res)
        bare_cast()
        tf, tc = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r.render(poses, res, depth=True)
            t1 = time.perf_counter()
            bare_cast()
            t2 = time.perf_counter()
            tf.append(t1 - t0)
            tc.append(t2 - t1)
        f, c = float(np.median(tf)), float(np.median(tc))
        out[f"fps_{res}_1proc"] = batch / f
        out[f"raycast_fps_{res}"] = batch / c
        out[f"frame_over_raycast_{res}"] = f / c
        out[f"ms_per_frame_{res}_1proc"] = 1000 * f / batch
        out[f"ms_per_raycast_{res}"] = 1000 * c / batch
    payload = building.to_bytes() if any(p > 1 for p in processes) else b""
    for res in resolutions:
        for nproc in processes:
            if nproc > 1:
                if realistic:  # ideal and realistic windows in turn: each ratio side by side
                    ideal, real, cost = _bench_multi(payload, res, batch, nproc, repeats, window_s,
                                                     alternate=True)
                    out[f"fps_{res}_{nproc}proc"] = ideal
                    out[f"fps_{res}_{nproc}proc_realistic"] = real
                    out[f"realistic_cost_{res}_{nproc}proc"] = cost
                else:
                    out[f"fps_{res}_{nproc}proc"] = _bench_multi(payload, res, batch, nproc,
                                                                repeats, window_s)
    return out
