"""``compare bench scale``: how evaluation and training scale with workers, in one run.

* **Evaluation**: episodes per second of one learned method (``ours``, one episode at a
  time through the executor) and one classical method (``classical``: SfM + PnP + GTSAM +
  OMPL) on the same test episodes, with the local process pool and with Ray, for 1 and 2
  workers (:mod:`compare.executors`; the local pool with 1 worker is the in-process
  executor, as ``--workers 1`` is). Per configuration: ``seconds`` (executor start-up
  included, what a user waits), ``eps_per_s`` (= episodes / seconds) and
  ``steady_eps_per_s`` (the episodes finished after the first ``workers`` results over
  the time they took: the rate once every worker is up; needs more episodes than
  workers). The rows of every configuration are checked equal
  (``rows_identical``).
* **Ray's start-up cost**: seconds to start a private local Ray instance (``ray_init_s``)
  and until every actor has built its worker (``ray_startup_s``), per worker count.
* **Training**: samples per second of ``compare train MODEL --preset PRESET`` with one
  process and under ``torchrun`` with 2 gloo ranks (the training loop's wall time from
  the final card: data generation, forward, backward, all-reduce; set-up and the final
  evaluation excluded); samples = iterations x batch size per rank x ranks. Every
  process runs torch on one thread (``OMP_NUM_THREADS=1``, as torchrun sets it), so 2
  ranks use 2 cores where 1 uses one, like the evaluation workers.

Without a shipped ``policy-ours`` checkpoint the learned rows use a timing-only one (the
``cpu`` preset's model after one DAgger iteration on test building 0): the speed of a
policy does not depend on its weights. The machine's load average before and after is
recorded: numbers from a busy machine say so.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sim.cache import Cache
from sim.config import json_safe
from sim.provenance import provenance

METHODS = {"learned": "ours", "classical": "classical"}
EXECUTORS = ("local", "ray")


def _timing_checkpoint(root: Path, cache: Cache) -> Path:
    """A ``policy-ours`` checkpoint with the cpu preset's model (one DAgger iteration on
    test building 0): for timing only."""
    from learned.pretrained import train_shipped
    from sim.splits import building_seed

    train_shipped("cpu", root / "checkpoints", workdir=root / "runs", models=("policy-ours",),
                  buildings=[building_seed("test", 0)], episodes=4, cache=cache, iterations=1)
    return root / "checkpoints"


def _eval_config(executor: str, workers: int, cfg, cache_root: str, shards) -> tuple[dict[str, Any], list]:
    from .executors import LocalPool, RayExecutor, make_executor

    t0 = time.perf_counter()
    out: dict[str, Any] = {"executor": executor, "workers": workers}
    if executor == "ray":
        ex = RayExecutor(cfg, cache_root, workers)
        out["ray_init_s"], out["ray_startup_s"] = ex.init_s, ex.startup_s
    else:
        ex = make_executor("local", cfg, cache_root, workers=workers)
        out["engine"] = "local pool" if isinstance(ex, LocalPool) else "in process"
    done: list[float] = []
    rows: list[dict] = []
    with ex:
        for r in ex.map(shards):
            done.append(time.perf_counter())
            rows += r
    out["seconds"] = time.perf_counter() - t0
    out["eps_per_s"] = len(shards) / out["seconds"]
    k = min(workers, len(done) - 1)  # the first `workers` results carry the start-up
    out["steady_eps_per_s"] = (len(done) - k) / (done[-1] - done[k - 1]) \
        if k >= 1 and done[-1] > done[k - 1] else None
    return out, rows


def _comparable(rows: list[dict]) -> list[tuple]:
    keep = ("method", "episode_id", "final_distance", "actions_taken", "collisions", "forward_failures",
            "status", "trajectory")
    return sorted(tuple(r.get(k) for k in keep) for r in rows)


def bench_eval(*, episodes: int = 8, workers: tuple[int, ...] = (1, 2), setting: str = "10-from-path",
               split: str = "test", checkpoints: str | None = None, cache: Cache | None = None,
               progress=print) -> dict[str, Any]:
    """Episodes per second against workers, per method and executor (see the module doc)."""
    from learned.pretrained import policy_checkpoint

    from .methods import missing_checkpoints

    cache = cache or Cache()
    res: dict[str, Any] = {"episodes": episodes, "setting": setting, "split": split, "configs": {}}
    ck = None if checkpoints is None else Path(checkpoints)
    if missing_checkpoints(["ours"], "path-following", setting, ck):
        progress("bench scale: no policy-ours checkpoint; training a timing-only one "
                 "(cpu preset, 1 iteration)")
        checkpoints = str(_timing_checkpoint(Path(tempfile.mkdtemp(prefix="bench-scale-ckpt-")), cache))
        res["learned_checkpoint"] = "timing-only (cpu preset model, 1 DAgger iteration on test building 0)"
    else:
        res["learned_checkpoint"] = str(policy_checkpoint("ours", setting, checkpoints))
    res["rows_identical"] = True
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # in process like the pool's and Ray's workers: one thread each
    try:
        _eval_all(res, episodes, workers, setting, split, checkpoints, cache, progress)
    finally:
        torch.set_num_threads(threads)
    return res


def _eval_all(res, episodes, workers, setting, split, checkpoints, cache, progress) -> None:
    from sim.episodes import episode_set

    from .run import RunConfig
    from .worker import Worker

    for kind, method in METHODS.items():
        cfg = RunConfig(setting=setting, task="path-following", methods=(method,), episodes=episodes,
                        split=split, batched=False, checkpoints=checkpoints)
        es = episode_set(cfg.split, cfg.task, cfg.episodes, world_config=cfg.world, cache=cache,
                         progress=False).episodes
        w0 = Worker(cfg, str(cache.root))
        for seed in sorted({e.building_seed for e in es}):  # the buildings in the cache before timing
            w0.load(seed)
        shards = [(e, [method]) for e in es]
        ref = None
        for ex in EXECUTORS:
            for w in workers:
                progress(f"bench scale: {method} on {ex} with {w} worker(s)")
                out, rows = _eval_config(ex, w, cfg, str(cache.root), shards)
                res["configs"][f"{kind}/{ex}/{w}"] = {"method": method, **out}
                got = _comparable(rows)
                ref = got if ref is None else ref
                res["rows_identical"] &= got == ref


def bench_train(*, ranks: tuple[int, ...] = (1, 2), model: str = "mapper-free-space", preset: str = "smoke",
                iterations: int = 30, cache: Cache | None = None, progress=print,
                timeout_s: float = 1800) -> dict[str, Any]:
    """Training samples per second with 1 process and with N gloo ranks under torchrun."""
    cache = cache or Cache()
    res: dict[str, Any] = {"model": model, "preset": preset, "iterations": iterations, "runs": {}}
    env = {**os.environ, "NAVCOMPARE_CACHE": str(cache.root), "OMP_NUM_THREADS": "1"}
    env.pop("WORLD_SIZE", None)
    with tempfile.TemporaryDirectory(prefix="bench-scale-train-") as d:
        for n in ranks:
            out = Path(d) / f"ranks{n}"
            train = ["-m", "compare.cli", "train", model, "--preset", preset, "--iterations", str(iterations),
                     "--out", str(out)]
            launch = [sys.executable] if n == 1 else [sys.executable, "-m", "torch.distributed.run",
                                                      "--standalone", "--nproc-per-node", str(n)]
            progress(f"bench scale: train {model} ({preset}) with {n} rank(s)")
            t0 = time.perf_counter()
            r = subprocess.run([*launch, *train], env=env, capture_output=True, text=True, timeout=timeout_s)
            if r.returncode != 0:
                tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["?"]
                raise RuntimeError(f"bench scale: training with {n} rank(s) failed: {tail[0]}")
            card = json.loads((out / "final.json").read_text())
            world = int((card.get("distributed") or {}).get("world_size", 1))
            batch = int(card["trainer"]["batch_size"])
            wall = float(card["wall_time_s"])
            res["runs"][str(n)] = {"ranks": world, "batch_per_rank": batch, "global_batch": batch * world,
                                   "loop_seconds": wall, "process_seconds": time.perf_counter() - t0,
                                   "samples_per_s": iterations * batch * world / wall,
                                   "iterations_per_s": iterations / wall,
                                   "threads_per_rank": 1,
                                   "launcher": "python" if n == 1 else "torchrun (gloo)"}
    return res


def bench_scale(*, episodes: int = 8, workers: tuple[int, ...] = (1, 2), setting: str = "10-from-path",
                checkpoints: str | None = None, train_iterations: int = 30, cache: Cache | None = None,
                progress=print) -> dict[str, Any]:
    """``compare bench scale``: :func:`bench_eval` and :func:`bench_train` in one run, with
    flat summary keys (``learned_local_2_eps_per_s``, ``ray_startup_s_2``,
    ``train_2rank_samples_per_s``, ...)."""
    cache = cache or Cache()
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    ev = bench_eval(episodes=episodes, workers=workers, setting=setting, checkpoints=checkpoints, cache=cache,
                    progress=progress)
    tr = bench_train(ranks=workers, iterations=train_iterations, cache=cache, progress=progress)
    res: dict[str, Any] = {"eval": ev, "train": tr, "seconds": time.perf_counter() - t0,
                           "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}
    for key, c in ev["configs"].items():
        kind, ex, w = key.split("/")
        res[f"{kind}_{ex}_{w}_eps_per_s"] = c["eps_per_s"]
        if c.get("steady_eps_per_s") is not None:
            res[f"{kind}_{ex}_{w}_steady_eps_per_s"] = c["steady_eps_per_s"]
        if ex == "ray":
            res[f"ray_startup_s_{w}"] = c["ray_startup_s"]
            res[f"ray_init_s_{w}"] = c["ray_init_s"]
    for n, r in tr["runs"].items():
        res[f"train_{n}rank_samples_per_s"] = r["samples_per_s"]
    res["rows_identical"] = ev["rows_identical"]
    res["provenance"] = provenance()
    return json_safe(res)


def scale_keys(res: dict[str, Any]) -> list[str]:
    """The flat numeric keys of a :func:`bench_scale` result, in print order."""
    return [k for k, v in res.items() if isinstance(v, int | float) and not isinstance(v, bool)
            and k != "seconds"] + ["seconds"]


__all__ = ["bench_eval", "bench_scale", "bench_train", "scale_keys"]
