"""``compare bench train``: how long ``make checkpoints`` takes on this machine.

Each shipped model's training (``compare train MODEL --preset PRESET``, a per-setting
policy with ``--init`` its base) runs for a few iterations, ``jobs`` processes at
a time, as ``compare checkpoints --jobs`` runs them: with one torch thread each when
``jobs`` > 1, and with torch's default (a thread per core) when ``jobs`` = 1, as
``compare checkpoints --jobs 1`` trains in its own process. From the
runs' TensorBoard timings (``time/iteration_s``: seconds from batch to optimizer step,
the first log interval dropped as warm-up; ``time/eval_s``: the final evaluation) every
model's full run is projected as ``iterations x s/it + evaluations x eval_s + start-up``
and the scheduler of :func:`compare.schedule.run_with_dependencies` is replayed on those
minutes (:func:`project_schedule`): the makespan of ``make checkpoints``. A projection from
measured speeds, not a measured end-to-end run.
"""

from __future__ import annotations

import heapq
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from .schedule import TRAINING_ORDER, run_with_dependencies

BUDGET_HOURS = 8.0
"""The budget for retraining every shipped model on this 2-core machine."""


def project_schedule(order: Sequence[str], after: Mapping[str, str], minutes: Mapping[str, float],
                     jobs: int) -> tuple[float, list[tuple[str, float, float]]]:
    """Replay :func:`compare.schedule.run_with_dependencies` on a virtual clock: when a slot
    frees, the first task of ``order`` whose base (``after``) has finished starts and runs
    ``minutes[task]``. Returns the makespan and ``[(task, start, end)]`` in start order."""
    if jobs < 1:
        raise ValueError(f"jobs {jobs} must be at least 1")
    missing = [m for m in order if m not in minutes]
    if missing:
        raise ValueError(f"no minutes for {', '.join(missing)}")
    t, pending, running, done, rows = 0.0, list(order), [], set(), []
    while pending or running:
        for m in list(pending):
            base = after.get(m)
            if (base is None or base not in order or base in done) and len(running) < jobs:
                pending.remove(m)
                heapq.heappush(running, (t + float(minutes[m]), m))
                rows.append((m, t, t + float(minutes[m])))
        if not running:
            raise ValueError(f"tasks {', '.join(pending)} wait on each other (after = {dict(after)})")
        t, m = heapq.heappop(running)
        done.add(m)
    return t, rows


def _timing(run_dir: Path) -> tuple[float, float | None, int]:
    """(median s/it without the first log interval, the last evaluation's seconds, intervals)."""
    from learned.pretrained import read_curves

    c = read_curves(run_dir)
    its = [v for _, v in c.get("time/iteration_s", [])]
    if not its:
        raise RuntimeError(f"{run_dir}: no time/iteration_s in its TensorBoard log")
    kept = its[1:] or its
    ev = c.get("time/eval_s", [])
    return statistics.median(kept), (ev[-1][1] if ev else None), len(kept)


def _threads(run_dir: Path) -> int | None:
    """The torch thread count the run's final card records."""
    from learned.checkpoint import read_card

    try:
        return read_card(run_dir / "final").get("torch_threads")
    except (OSError, ValueError):
        return None


def bench_train(*, models: Sequence[str] | None = None, iterations: int = 40, jobs: int = 2,
                preset: str = "cpu", checkpoints: str | Path | None = None,
                workdir: str | Path | None = None, cache_dir: str | Path | None = None,
                progress: bool = True) -> dict[str, Any]:
    """Time ``iterations`` iterations of each model's training (see the module docstring)
    and project ``make checkpoints`` (every model's full run on ``preset``) with ``jobs``
    processes. A per-setting policy starts from the bench's short run of its base, or, when
    that is not among ``models``, from the base in ``checkpoints`` (default: the shipped
    ones); ``workdir``: the short runs' folders (default: a temporary one,
    removed after)."""
    from tqdm import tqdm

    from learned.loops import PER_SETTING
    from learned.pretrained import SHIPPED, checkpoint_path, preset_trainer
    from sim.provenance import provenance

    models = tuple(models or SHIPPED)
    bad = [m for m in models if m not in SHIPPED]
    if bad:
        raise ValueError(f"unknown model {bad[0]!r}; choose from {', '.join(SHIPPED)}")
    if not 1 <= int(iterations) <= 10**6:
        raise ValueError(f"iterations {iterations} is out of range [1, 1000000]")
    if not 1 <= int(jobs) <= 64:
        raise ValueError(f"jobs {jobs} is out of range [1, 64]")
    full = {m: preset_trainer(m, preset) for m in models}  # unknown preset: ValueError before any run
    order = sorted(models, key=lambda m: TRAINING_ORDER.index(m) if m in TRAINING_ORDER else -1)
    after = {m: PER_SETTING[m].base_model for m in order if m in PER_SETTING}
    env = dict(os.environ)
    if int(jobs) > 1:  # as compare checkpoints --jobs N > 1 starts its processes
        env.update(OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    else:  # compare checkpoints --jobs 1 trains in process, on torch's default threads
        env.pop("OMP_NUM_THREADS", None)
        env.pop("MKL_NUM_THREADS", None)
    tmp = tempfile.TemporaryDirectory(prefix="bench-train-") if workdir is None else None
    work = Path(tmp.name if tmp is not None else workdir)
    work.mkdir(parents=True, exist_ok=True)
    measured: dict[str, dict[str, Any]] = {}

    def one(m: str) -> tuple[bool, float]:
        out = work / m
        cmd = [sys.executable, "-m", "compare.cli"]
        if cache_dir is not None:
            cmd += ["--cache-dir", str(cache_dir)]
        cmd += ["train", m, "--preset", preset, "--iterations", str(int(iterations)), "--out", str(out)]
        if m in PER_SETTING:  # from the bench's own short run of its base, as make checkpoints does
            base = PER_SETTING[m].base_model
            init = work / base / "final" if base in order else checkpoint_path(base, checkpoints)
            cmd += ["--init", str(init)]
        t0 = time.perf_counter()
        with open(work / f"{m}.log", "w") as f:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
        return rc == 0, time.perf_counter() - t0

    try:
        with tqdm(total=len(order), desc=f"bench train: {len(order)} models, {jobs} at a time",
                  unit="model", disable=not progress) as bar:
            def done(m: str, ok: bool, res) -> None:
                bar.update()
                if not ok:
                    log = (work / f"{m}.log").read_text().strip().splitlines()
                    measured[m] = {"error": log[-1] if log else "no output"}
                    return
                s_it, eval_s, n = _timing(work / m)
                loop_s = s_it * int(iterations) + (eval_s or 0.0)
                measured[m] = {"process_s": res[1], "s_per_iteration": s_it, "intervals": n,
                               "eval_s": eval_s, "startup_s": max(0.0, res[1] - loop_s),
                               "torch_threads": _threads(work / m)}

            run_with_dependencies(order, after, int(jobs), one, on_done=done)
    finally:
        if tmp is not None:
            tmp.cleanup()
    failed = {m: r["error"] for m, r in measured.items() if "error" in r}
    if failed:
        raise RuntimeError("bench train: " + "; ".join(f"{m} failed: {e}" for m, e in failed.items()))
    rows = {}
    for m in order:
        r, tc = measured[m], full[m]
        its, every = int(tc["iterations"]), int(tc.get("eval_every") or 0)
        evals = (len(range(every, its, every)) if every else 0) + 1  # and the final one
        minutes = (its * r["s_per_iteration"] + evals * (r["eval_s"] or 0.0) + r["startup_s"]) / 60.0
        rows[m] = {**r, "iterations": its, "evaluations": evals, "projected_minutes": minutes}
    minutes = {m: r["projected_minutes"] for m, r in rows.items()}
    makespan, sched = project_schedule(order, after, minutes, int(jobs))
    total = sum(minutes.values())
    return {
        "config": {"models": list(order), "iterations": int(iterations), "jobs": int(jobs), "preset": preset,
                   "checkpoints": str(checkpoints) if checkpoints is not None else None,
                   "threads_per_job": sorted({r["torch_threads"] for r in rows.values()} - {None})},
        "models": rows,
        "schedule": [{"model": m, "start_min": a, "end_min": b} for m, a, b in sched],
        "projected_sum_hours": total / 60.0,
        "projected_makespan_hours": makespan / 60.0,
        "budget_hours": BUDGET_HOURS,  # for the cpu preset on this 2-core machine
        "within_budget": makespan / 60.0 <= BUDGET_HOURS if preset == "cpu" else None,
        "provenance": provenance(),
    }


def format_bench_train(res: Mapping[str, Any]) -> str:
    """A table of the measured speeds and the projection."""
    lines = [f"{'model':<26} {'s/it':>6} {'eval s':>7} {'start s':>8} {'iters':>6} {'proj. min':>9}"]
    for m, r in res["models"].items():
        ev = "-" if r["eval_s"] is None else f"{r['eval_s']:.1f}"
        lines.append(f"{m:<26} {r['s_per_iteration']:6.3f} {ev:>7} {r['startup_s']:8.1f} "
                     f"{r['iterations']:6d} {r['projected_minutes']:9.1f}")
    c = res["config"]
    verdict = ("" if res["within_budget"] is None else
               f" (budget {res['budget_hours']:.0f} h: {'within' if res['within_budget'] else 'over'})")
    lines.append(f"{c['preset']} preset: sum {res['projected_sum_hours']:.2f} h; makespan with {c['jobs']} "
                 f"job(s) {res['projected_makespan_hours']:.2f} h{verdict}; projected from "
                 f"{c['iterations']} timed iterations per model")
    return "\n".join(lines)


__all__ = ["BUDGET_HOURS", "bench_train", "format_bench_train", "project_schedule"]
