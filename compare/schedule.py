"""The training scheduler of ``compare checkpoints --jobs``: which model trains when.

:func:`run_with_dependencies` runs tasks at most ``jobs`` at a time, each after the task
it depends on (a per-setting policy after its all-from-path base); :func:`train_in_processes`
runs ``compare train MODEL --resume`` for every model that way, each in its own process
(none for a run that has finished on the preset).
:mod:`compare.bench_train` replays the same scheduler on measured iteration times.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from pathlib import Path

from .errors import TrainingError

# Start order when a slot frees (the first whose base is trained goes): the longest chains
# of work first. The four bases with per-setting fine-tunes go first (policy-ours, then the
# baselines that get the same fine-tunes and the paper's policy), each setting's fine-tunes
# right behind them so that they start as soon as their base is done; the runs without
# dependants fill in at the end, the longest first.
_FINETUNED = ("ours", "gru", "ours-paper", "nearest-neighbor")
TRAINING_ORDER = (*(f"policy-{k}" for k in _FINETUNED),
                  *(f"policy-{k}@{s}" for s in ("40-from-env", "5-from-path", "10-from-path", "all-from-path")
                    for k in _FINETUNED),
                  *(f"policy-{k}@env" for k in ("ours", "gru", "nearest-neighbor")),
                  "synthesizer-localization", "mapper-planner", "policy-learned-action",
                  "mapper-planner-paper", "mapper-free-space")


def run_with_dependencies(tasks, after: dict[str, str], jobs: int, run, on_done=None) -> dict[str, bool]:
    """Run ``run(task)`` for every task in ``tasks``, at most ``jobs`` at a time, starting
    a task only once the task it comes ``after`` (if that is one of ``tasks``) has
    succeeded; when a slot frees, the first ready task in ``tasks`` order starts. ``run``
    returns whether the task succeeded, or a tuple whose first item says so. A task whose
    prerequisite failed does not run and counts as failed; a cycle in ``after`` is a
    ValueError. ``on_done(task, ok, result)`` is called as each task ends (``result``: what
    ``run`` returned, or None for a task that never ran). Returns ``{task: succeeded}``."""
    pending = list(tasks)
    done: dict[str, bool] = {}

    def ready(t: str) -> bool | None:  # True: can start; None: never will; False: wait
        base = after.get(t)
        if base is None or base not in tasks:
            return True
        return None if done.get(base) is False else done.get(base, False)

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        running: dict = {}
        while pending or running:
            before = len(pending)
            for t in list(pending):
                r = ready(t)
                if r is None:
                    pending.remove(t)
                    done[t] = False
                    if on_done:
                        on_done(t, False, None)
                elif r and len(running) < jobs:
                    pending.remove(t)
                    running[pool.submit(run, t)] = t
            if not running:
                if len(pending) == before:  # nothing ran, started or settled: they wait on each other
                    raise ValueError(f"tasks {', '.join(pending)} wait on each other (after = {after})")
                continue  # what is left waits on a failed base: settled on the next pass
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                t = running.pop(fut)
                res = fut.result()
                ok = bool(res[0] if isinstance(res, tuple) else res)
                done[t] = ok
                if on_done:
                    on_done(t, ok, res)
    return done


def train_in_processes(models: tuple[str, ...], args) -> None:
    """Run ``compare train MODEL --resume`` for every model, ``args.jobs`` at a time, each
    with one torch thread (more threads per process oversubscribe the cores); a
    per-setting policy starts as soon as its all-from-path base has trained (or at once
    when the base is not being trained). A bar counts the finished models and each run's
    own progress goes to ``WORKDIR/MODEL.log``. A run that fails is a :class:`TrainingError`
    naming every failed model (after the others have finished)."""
    from tqdm import tqdm

    from learned.loops import PER_SETTING
    from learned.pretrained import checkpoint_path, is_finished

    order = sorted(models, key=lambda m: TRAINING_ORDER.index(m) if m in TRAINING_ORDER else -1)
    after = {m: PER_SETTING[m].base_model for m in order if m in PER_SETTING}
    args.workdir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

    def one(m: str) -> tuple[bool, float | None, Path]:
        log = args.workdir / f"{m}.log"
        act = getattr(args, "actuation", "lattice") if m.startswith("policy-") else "lattice"
        if is_finished(args.workdir / m / "final", args.preset, getattr(args, "sensing", "ideal"), act):
            return True, None, log
        cmd = [sys.executable, "-m", "compare.cli"]
        if args.cache_dir is not None:
            cmd += ["--cache-dir", str(args.cache_dir)]
        cmd += ["train", m, "--preset", args.preset, "--out", str(args.workdir / m), "--resume"]
        if getattr(args, "sensing", "ideal") != "ideal":
            cmd += ["--sensing", args.sensing]
        if getattr(args, "actuation", "lattice") != "lattice" and m.startswith("policy-"):
            cmd += ["--actuation", args.actuation]
        if m in PER_SETTING:
            base = PER_SETTING[m].base_model
            run = args.workdir / base / "final"
            cmd += ["--init", str(run if (args.workdir / base / "final.json").is_file()
                                  else checkpoint_path(base, args.out))]
        t0 = time.perf_counter()
        with open(log, "a") as f:
            rc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
        return rc == 0, time.perf_counter() - t0, log

    failed = []
    desc = f"train {len(order)} models, {args.jobs} at a time"
    with tqdm(total=len(order), desc=desc, unit="model") as bar:
        def report(m: str, ok: bool, res) -> None:
            if res is None:
                bar.write(f"{m}: not trained: {after[m]} failed")
                failed.append(f"{m} (after {after[m]})")
            else:
                _, dt, log = res
                if dt is None:
                    bar.write(f"{m}: finished in {args.workdir / m} before; nothing to train")
                else:
                    bar.write(f"{m}: {'done' if ok else 'FAILED'} in {dt / 60:.1f} min; log {log}")
                if not ok:
                    failed.append(f"{m} (see {log})")
            bar.update()

        run_with_dependencies(order, after, args.jobs, one, on_done=report)
    if failed:
        raise TrainingError(f"training failed for {', '.join(failed)}; rerun to resume")
