"""The ``compare`` command line: a thin layer over importable functions.

Bad input exits with status 2 and one line ``compare: error: ...`` naming the
value and what is allowed; nothing is written before the input is validated.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from sim.cache import Cache
from sim.config import ConfigError, json_safe
from sim.splits import SplitError, resolve_buildings


class UsageError(Exception):
    """Bad command-line input (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        raise UsageError(message)


def _positive(name: str, lo: int = 1, hi: int = 10**6):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {s!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name} {v} is out of range [{lo}, {hi}]")
        return v

    return parse


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="compare", description=__doc__.splitlines()[0])
    p.add_argument("--cache-dir", type=Path, default=None,
                   help="cache directory (default: $NAVCOMPARE_CACHE or ~/.cache/navcompare)")
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    s = sub.add_parser("scenes", help="pictures and statistics of generated buildings")
    s.add_argument("--split", default="test", help="train, val, test or seeds:A-B")
    s.add_argument("--count", type=_positive("--count", 1, 1000), default=3)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--resolution", type=_positive("--resolution", 16, 1024), default=224,
                   help="first-person view resolution for views.png")
    s.add_argument("--texture-richness", type=float, default=None)
    s.add_argument("--texture-repetition", type=float, default=None)

    r = sub.add_parser("run", help="every method on the same episodes, images and noise draws")
    r.add_argument("--setting", required=True,
                   help="5-from-path, 10-from-path, all-from-path, 40-from-env (or N-from-env)")
    r.add_argument("--task", default=None,
                   help="path-following, full-system, long or all (default: path-following, plus "
                        "full-system for env settings)")
    r.add_argument("--methods", default=None,
                   help="comma-separated names (see README) or pkg.module:factory (default: every "
                        "method of the task whose checkpoints exist)")
    r.add_argument("--episodes", type=_positive("--episodes", 1, 100_000), default=50)
    r.add_argument("--split", default="test", help="val, test or seeds:A-B (not overlapping train)")
    r.add_argument("--p-fail", type=float, default=0.2)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--workers", type=_positive("--workers", 1, 64), default=None,
                   help="worker processes (episodes are sharded; the results do not depend on it; "
                        "default: one per core; 1 runs in this process)")
    r.add_argument("--executor", choices=["inprocess", "local", "ray"], default="local",
                   help="where the shards run: this process, a local process pool (default) or Ray "
                        "(needs pip install -e .[ray])")
    r.add_argument("--address", default=None,
                   help="ray: a running cluster, auto or HOST:PORT (default: start a local Ray instance)")
    r.add_argument("--checkpoints", type=Path, default=None,
                   help="checkpoint directory (default: $NAVCOMPARE_CHECKPOINTS or checkpoints/)")
    r.add_argument("--vi-iterations", type=_positive("--vi-iterations", 1, 1000), default=None, metavar="K",
                   help="full system: the learned planner's value-iteration steps at planning time "
                        "(default: the mapper-planner card's, as trained)")
    r.add_argument("--perturbation", choices=["episode", "step"], default="episode",
                   help="the NAME-perturbed rows: one camera change drawn per episode (episode; the "
                        "paper's) or a new one before every step's observation (step; not in the paper)")
    r.add_argument("--out", type=Path, default=None, help="default: runs/<setting>")
    r.add_argument("--resume", action="store_true")

    e = sub.add_parser("episodes", help="generate (or read from the cache) an episode set")
    e.add_argument("--split", default="test")
    e.add_argument("--task", default="path-following")
    e.add_argument("--count", type=_positive("--count", 1, 10**6), default=8000)
    e.add_argument("--buildings", type=_positive("--buildings", 1, 10**5), default=None)
    e.add_argument("--out", type=Path, default=None, help="also write the set here (.json.gz)")
    e.add_argument("--sanity", action="store_true",
                   help="also run open-loop replay and the expert (no rendering) and print the "
                        "environment's sanity figures")
    e.add_argument("--p-fail", type=float, default=0.2, help="forward failure rate for --sanity")

    t = sub.add_parser("train", help="train a learned model (resumes an interrupted run in --out)")
    from .train_args import add_train_arguments

    add_train_arguments(t)

    ck = sub.add_parser("checkpoints", help="train (resuming) and ship every model the comparison loads: "
                                            "what `make checkpoints` runs")
    ck.add_argument("--preset", default="cpu", help="smoke, cpu or gpu")
    ck.add_argument("--models", default=None, help="comma-separated subset (default: all shipped models)")
    ck.add_argument("--out", type=Path, default=Path("checkpoints"), help="where NAME.pt/.json go")
    ck.add_argument("--workdir", type=Path, default=Path("runs/train"),
                    help="training runs (resumable) go to WORKDIR/MODEL")
    ck.add_argument("--curves", type=Path, default=None, help="also plot the training curves here (PNG)")
    ck.add_argument("--jobs", type=_positive("--jobs", 1, 64), default=1,
                    help="train this many models at once, each in its own process with one torch "
                         "thread and its log in WORKDIR/MODEL.log (default 1: in this process)")
    ck.add_argument("--unfinished", action="store_true",
                    help="only the models whose checkpoint in --out is missing or unfinished (the "
                         "finished ones stay as shipped); unfinished ones continue from their state")
    ck.add_argument("--select", default="final",
                    help="what a finished run ships: final (its last iteration, the default) or best "
                         "(its best validation checkpoint, `best` in the run)")
    ck.add_argument("--ship-only", action="store_true",
                    help="train nothing: ship what WORKDIR holds now (finished runs, and unfinished "
                         "ones with their training state, so that a later `compare checkpoints` on "
                         "any machine continues them exactly)")

    pb = sub.add_parser("probe", help="does a policy checkpoint use its signature (feature spread, "
                                      "synthesis quality, logit changes), does a mapper use its images "
                                      "(metric with real, gray, shuffled images)? on held-out data (JSON)")
    pb.add_argument("checkpoint", type=Path, help="a policy or mapper checkpoint stem, .pt or .json")
    pb.add_argument("--episodes", type=_positive("--episodes", 2, 4096), default=32,
                    help="policies: episodes; mappers: items (in batches of 8)")
    pb.add_argument("--split", default="test")
    pb.add_argument("--plans", action="store_true",
                    help="mapper-planner: execute its full-system plans (no noise) as trained and with "
                         "blocked forwards from the true walls, the true nodes, a free-space estimate")
    pb.add_argument("--sensitivity", action="store_true",
                    help="how much the checkpoint's image encoder feature changes under blur, sub-pixel "
                         "shifts and the perturbation family, against a move of one action")
    pb.add_argument("--free-space", type=Path, default=None, metavar="CKPT",
                    help="with --plans: also block the cells a mapper-free-space checkpoint calls occupied")
    pb.add_argument("--thresholds", default="0.5",
                    help="with --plans: free-space probabilities at or below which a cell is blocked "
                         "(comma-separated, in [0, 1])")

    pb.add_argument("--vi-iterations", type=_positive("--vi-iterations", 1, 1000), default=None, metavar="K",
                    help="with --plans: value-iteration steps at planning time (default: the card's, "
                         "as trained)")

    tg = sub.add_parser("targets", help="run the rows and sweeps the paper's bars need (1,000 episodes "
                                        "per row) and check each bar: targets.json, targets.md")
    tg.add_argument("--split", default="test", help="test, val or seeds:A-B (buildings nobody tuned to)")
    tg.add_argument("--episodes", type=_positive("--episodes", 1, 100_000), default=1000,
                    help="episodes per row (default 1000)")
    tg.add_argument("--parts", default=",".join(("path-following", "full-system", "localization", "mapping")),
                    help="comma-separated subset of path-following, full-system, localization, mapping")
    tg.add_argument("--sweep-episodes", type=_positive("--sweep-episodes", 1, 10_000), default=None,
                    help="episodes per image count in the sweeps (default: compare sweep's)")
    tg.add_argument("--out", type=Path, default=None, help="default runs/targets-SPLIT")
    tg.add_argument("--resume", action="store_true",
                    help="add to --out: rows already run with the current weights are kept")
    tg.add_argument("--checkpoints", type=Path, default=None)
    tg.add_argument("--seed", type=int, default=0)
    tg.add_argument("--workers", type=_positive("--workers", 1, 64), default=None,
                    help="worker processes for the per-episode rows (default: one per core)")
    tg.add_argument("--executor", default="local", help="inprocess, local or ray")

    from . import report as report_mod
    from . import sweep as sweep_mod

    sw = sub.add_parser("sweep", help="factored sweeps (mapping, planning, localization, path-following) "
                                      "against the number of images, the noise or the texture richness")
    sweep_mod.add_arguments(sw)

    rp = sub.add_parser("report", help="paper-ready tables, figures, report.md and report.html from run "
                                       "and sweep directories")
    report_mod.add_arguments(rp)

    b = sub.add_parser("bench", help="speed benchmarks")
    b.add_argument("target", choices=["sim", "classical", "learned", "compare", "scale", "train"])
    b.add_argument("--learned-episodes", type=_positive("--learned-episodes", 0, 10**6), default=8000,
                   help="compare: learned rows' evaluation on this many episodes (0 skips it)")
    b.add_argument("--workers", type=_positive("--workers", 1, 64), default=1, help="compare: run workers")
    b.add_argument("--out", type=Path, default=None, help="write the results here (JSON)")
    b.add_argument("--buildings", type=_positive("--buildings", 1, 100), default=3)
    b.add_argument("--repeats", type=_positive("--repeats", 1, 1000), default=5)
    b.add_argument("--episodes", type=_positive("--episodes", 0, 10**6), default=0,
                   help="sim: also time generating this many test episodes into a fresh cache; "
                        "classical: episodes to time (default 5)")
    b.add_argument("--iterations", type=_positive("--iterations", 1, 10**6), default=40,
                   help="train: iterations timed per model (the first log interval is warm-up)")
    b.add_argument("--jobs", type=_positive("--jobs", 1, 64), default=2,
                   help="train: training processes at a time, as `compare checkpoints --jobs` "
                        "runs them: one torch thread each, or torch's default threads with 1")
    b.add_argument("--models", default=None,
                   help="train: comma-separated shipped models (default: all of them)")
    b.add_argument("--preset", default="cpu", help="train: the preset projected (smoke, cpu, gpu)")
    return p


def _world_config(args):
    from dataclasses import replace

    from sim.world import WorldConfig

    cfg = WorldConfig()
    changes = {}
    if getattr(args, "texture_richness", None) is not None:
        changes["texture_richness"] = args.texture_richness
    if getattr(args, "texture_repetition", None) is not None:
        changes["texture_repetition"] = args.texture_repetition
    if changes:
        cfg = replace(cfg, building=replace(cfg.building, **changes))
    return cfg


def cmd_scenes(args) -> int:
    refs = resolve_buildings(args.split, args.count)
    cfg = _world_config(args)
    from .scenes import write_scenes

    stats = write_scenes(refs, args.out, resolution=args.resolution, config=cfg,
                         cache=Cache(args.cache_dir))
    for s in stats:
        print(f"{s['building_id']}  {s['width_m']:.1f} x {s['depth_m']:.1f} m  rooms {s['rooms']:3d}  "
              f"doors {s['doors']:3d}  states {s['lattice_states']:6d}  free {s['free_fraction']:.2f}  "
              f"SIFT/224 {s['mean_sift_keypoints_224']:.0f}")
    print(f"wrote {len(stats)} building(s) to {args.out}")
    return 0


def cmd_episodes(args) -> int:
    from sim.cache import atomic_write_bytes
    from sim.episodes import TASKS, episode_set

    if args.task not in TASKS:
        raise UsageError(f"unknown task {args.task!r}; choose one of {', '.join(TASKS)}")
    resolve_buildings(args.split, 1)  # validate before any work
    if not 0.0 <= args.p_fail <= 1.0:
        raise UsageError(f"--p-fail {args.p_fail} is out of range [0, 1]")
    es = episode_set(args.split, args.task, args.count, num_buildings=args.buildings,
                     cache=Cache(args.cache_dir))
    d = [e.start_distance for e in es.episodes]
    print(f"{len(es)} {args.task} episodes over {es.num_buildings} buildings of {args.split}; "
          f"start distance {min(d)}-{max(d)} actions")
    if args.sanity:
        from sim.sanity import sanity_rollouts
        from sim.world import load_world

        if not es.episodes[0].plan_actions:
            raise UsageError(f"--sanity needs a task with plans; {args.task!r} has none")
        cache = Cache(args.cache_dir)
        r = sanity_rollouts(es.episodes, lambda seed: load_world(seed, cache=cache).lattice,
                            p_fail=args.p_fail)
        print(f"{'method':<10} {'mean':>6} {'p75':>5} {'success':>8} {'collisions':>10}")
        for k, v in r.items():
            print(f"{k:<10} {v['mean_distance']:6.2f} {v['p75_distance']:5.1f} "
                  f"{100 * v['success_rate']:7.1f}% {v['collisions']:10.2f}")
    if args.out:
        atomic_write_bytes(args.out, es.to_bytes())
        print(f"wrote {args.out}")
    return 0


def cmd_bench(args) -> int:
    from sim.cache import atomic_write_bytes

    from .bench import bench_classical, bench_compare, bench_learned, bench_sim

    if args.target == "train":
        from .bench_train import bench_train, format_bench_train

        models = [m.strip() for m in args.models.split(",") if m.strip()] if args.models else None
        try:
            res = bench_train(models=models, iterations=args.iterations, jobs=args.jobs, preset=args.preset,
                              cache_dir=args.cache_dir)
        except (ValueError, RuntimeError) as e:  # bad input, or a training that failed (its log's last line)
            raise UsageError(str(e)) from None
        print(format_bench_train(res))
        if args.out:
            atomic_write_bytes(args.out, (json.dumps(json_safe(res), indent=2) + "\n").encode())
            print(f"wrote {args.out}")
        return 0
    if args.target == "scale":
        from .bench_scale import bench_scale, scale_keys

        res = bench_scale(episodes=args.episodes or 8, cache=Cache(args.cache_dir))
        keys = scale_keys(res)
    elif args.target == "compare":
        res = bench_compare(episodes=args.episodes or 50, learned_episodes=args.learned_episodes,
                            workers=args.workers, cache=Cache(args.cache_dir))
        keys = ["default_run_seconds"] + (["learned_eval_seconds", "learned_eval_eps_per_s"]
                                          if "learned_eval" in res else [])
        if "learned_eval" in res:
            res["learned_eval_seconds"] = res["learned_eval"]["seconds"]
            res["learned_eval_eps_per_s"] = res["learned_eval"]["episodes_per_second"]
        for t, v in res["tasks"].items():
            res[f"{t}_seconds"] = v["seconds"]
            keys.append(f"{t}_seconds")
    elif args.target == "learned":
        res = bench_learned()
        keys = ["dagger_iters_per_second", "eval_episodes_per_second", "mapper_planner_ms_40",
                "render_all_states_64_seconds"]
    elif args.target == "classical":
        res = bench_classical(episodes=args.episodes or 5)
        keys = ["map_build_seconds_40", "map_build_seconds_40_max", "closed_loop_step_ms",
                "closed_loop_step_ms_p90", "ompl_query_ms", "ompl_query_ms_failed", "points_40_median"]
    else:
        res = bench_sim(buildings=args.buildings, episodes=args.episodes, repeats=args.repeats)
        keys = [k for k in res if k.startswith(("fps_", "raycast_fps_", "frame_over_raycast"))]
        keys += ["building_seconds", "building_seconds_max", "bfs_seconds"]
        keys += [k for k in ("episodes_generate_seconds", "episodes_read_seconds") if k in res]
    w = max(len(k) for k in keys)
    for k in keys:
        print(f"{k:<{w}}  {res[k]:10.4g}")
    if args.out:
        atomic_write_bytes(args.out, (json.dumps(json_safe(res), indent=2) + "\n").encode())
        print(f"wrote {args.out}")
    return 0


def cmd_run(args) -> int:
    from .executors import check_executor, default_workers
    from .run import RunConfig, RunError, default_tasks, resolve_methods, run, split_methods, table

    out = args.out or Path("runs") / args.setting
    try:
        check_executor(args.executor)
    except ValueError as e:
        raise UsageError(str(e)) from None
    if args.address is not None and args.executor != "ray":
        raise UsageError(f"--address {args.address!r} is for --executor ray only")
    workers = args.workers if args.workers is not None else default_workers()
    try:
        tasks = default_tasks(args.setting, args.task)
        cfgs = []
        ck = None if args.checkpoints is None else str(args.checkpoints)
        for task in tasks:  # validate every task's config before anything is printed or run
            RunConfig(setting=args.setting, task=task, methods=("initial",), episodes=args.episodes,
                      split=args.split, p_fail=args.p_fail, seed=args.seed, checkpoints=ck,
                      vi_iterations=args.vi_iterations, perturbation=args.perturbation)
        specs = split_methods(args.methods, tasks)
        tasks = tuple(specs)
        for task in tasks:
            methods = resolve_methods(specs[task], task, args.setting, args.checkpoints,
                                      warn=lambda m: print(m, file=sys.stderr))
            if not methods:
                raise RunError(f"{task}: no method can run (every one needs a missing checkpoint)")
            cfgs.append(RunConfig(setting=args.setting, task=task, methods=tuple(methods),
                                  episodes=args.episodes, split=args.split, p_fail=args.p_fail,
                                  seed=args.seed, checkpoints=ck, vi_iterations=args.vi_iterations,
                                  perturbation=args.perturbation))
        dirs = [out if len(cfgs) == 1 else out / c.task for c in cfgs]
        if out.exists() and any(out.iterdir()) and not args.resume:
            raise RunError(f"--out {out} already holds files; pass --resume to continue that run "
                           f"or choose an empty directory")
        summaries = [run(c, d, resume=args.resume, cache=Cache(args.cache_dir), workers=workers,
                         executor=args.executor, address=args.address)
                     for c, d in zip(cfgs, dirs, strict=True)]
    except RunError as e:
        raise UsageError(str(e)) from None
    for s, d in zip(summaries, dirs, strict=True):
        print(table(s))
        print(f"wrote {d}/episodes.parquet, summary.json, config.json")
    return 0


def cmd_train(args) -> int:
    from .train_args import TrainArgsError, run_train

    try:
        return run_train(args.model, list(args.options), Cache(args.cache_dir))
    except TrainArgsError as e:
        raise UsageError(str(e)) from None


def cmd_checkpoints(args) -> int:
    from learned.checkpoint import CheckpointError
    from learned.loops import LOCALIZATION_PRESETS, POLICY_PRESETS
    from learned.pretrained import SHIPPED, plot_curves, seed_run, ship_current, train_shipped

    models = tuple(m.strip() for m in args.models.split(",")) if args.models else SHIPPED
    bad = [m for m in models if m not in SHIPPED]
    if bad:
        raise UsageError(f"unknown model {bad[0]!r}; choose from {', '.join(SHIPPED)}")
    if args.preset not in POLICY_PRESETS or args.preset not in LOCALIZATION_PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose one of {', '.join(POLICY_PRESETS)}")
    from learned.pretrained import SELECTIONS

    if args.select not in SELECTIONS:
        raise UsageError(f"unknown --select {args.select!r}; choose one of {', '.join(SELECTIONS)}")
    if args.unfinished:
        from learned.pretrained import checkpoint_path, is_finished

        done = [m for m in models if is_finished(checkpoint_path(m, args.out), args.preset)]
        for m in done:
            print(f"{m}: finished in {args.out}; left as it is")
        models = tuple(m for m in models if m not in done)
        if not models:
            return 0
    try:
        if args.ship_only:
            got = ship_current(args.workdir, models, args.out, select=args.select)
            for m in models:
                if m in got:
                    stem, done = got[m]
                    print(f"{m}: {stem}.pt ({'finished' if done else 'unfinished, with its training state'})")
                else:
                    print(f"{m}: no run in {args.workdir / m}; left as it is")
        else:
            if args.jobs > 1:
                for m in models:  # continue unfinished shipped runs (the processes then resume)
                    seed_run(m, args.workdir / m, args.out, preset=args.preset)
                _train_in_processes(models, args)
            # with --jobs the runs are finished: this resumes each (no training left) and ships it
            shipped = train_shipped(args.preset, args.out, workdir=args.workdir, models=models,
                                    cache=Cache(args.cache_dir), select=args.select)
            for m, p in shipped.items():
                print(f"{m}: {p}.pt")
    except CheckpointError as e:
        raise UsageError(str(e)) from None
    if args.curves:
        from learned.pretrained import checkpoint_path

        runs = {m: args.workdir / m if (args.workdir / m / "tb").is_dir() else checkpoint_path(m, args.out)
                for m in models}
        try:
            print(f"wrote {plot_curves(runs, args.curves)}")
        except ValueError as e:
            raise UsageError(f"--curves {args.curves}: {e}") from None
    return 0


# Start order when a slot frees (the first whose base is trained goes): longest chain of work
# first, from the per-model wall times in the README ("Training"). policy-ours (169 min) goes
# first because its three fine-tunes (51-68 min) wait for it; the short ones fill in at the end.
_TRAINING_ORDER = ("policy-ours", "policy-gru", "synthesizer-localization", "policy-learned-action",
                   "policy-ours@40-from-env", "policy-ours@5-from-path", "mapper-planner",
                   "policy-nearest-neighbor", "policy-ours@10-from-path", "policy-ours@all-from-path",
                   "mapper-free-space")


def run_with_dependencies(tasks, after: dict[str, str], jobs: int, run, on_done=None) -> dict[str, bool]:
    """Run ``run(task)`` for every task in ``tasks``, at most ``jobs`` at a time, starting
    a task only once the task it comes ``after`` (if that is one of ``tasks``) has
    succeeded; when a slot frees, the first ready task in ``tasks`` order starts. ``run``
    returns whether the task succeeded, or a tuple whose first item says so. A task whose
    prerequisite failed does not run and counts as failed; a cycle in ``after`` is a
    ValueError. ``on_done(task, ok, result)`` is called as each task ends (``result``: what
    ``run`` returned, or None for a task that never ran). Returns ``{task: succeeded}``."""
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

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


def _train_in_processes(models: tuple[str, ...], args) -> None:
    """Run ``compare train MODEL --resume`` for every model, ``args.jobs`` at a time, each
    with one torch thread (more threads per process oversubscribe the cores); a
    per-setting policy starts as soon as its all-from-path base has trained (or at once
    when the base is not being trained). A bar counts the finished models and each run's
    own progress goes to ``WORKDIR/MODEL.log``."""
    import os
    import subprocess
    import time

    from tqdm import tqdm

    from learned.loops import PER_SETTING
    from learned.pretrained import checkpoint_path

    order = sorted(models, key=lambda m: _TRAINING_ORDER.index(m) if m in _TRAINING_ORDER else -1)
    after = {m: f"policy-{PER_SETTING[m].kind}" for m in order if m in PER_SETTING}
    args.workdir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

    def one(m: str) -> tuple[bool, float, Path]:
        cmd = [sys.executable, "-m", "compare.cli"]
        if args.cache_dir is not None:
            cmd += ["--cache-dir", str(args.cache_dir)]
        cmd += ["train", m, "--preset", args.preset, "--out", str(args.workdir / m), "--resume"]
        if m in PER_SETTING:
            base = f"policy-{PER_SETTING[m].kind}"
            run = args.workdir / base / "final"
            cmd += ["--init", str(run if (args.workdir / base / "final.json").is_file()
                                  else checkpoint_path(base, args.out))]
        log = args.workdir / f"{m}.log"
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
                bar.write(f"{m}: {'done' if ok else 'FAILED'} in {dt / 60:.1f} min; log {log}")
                if not ok:
                    failed.append(f"{m} (see {log})")
            bar.update()

        run_with_dependencies(order, after, args.jobs, one, on_done=report)
    if failed:
        raise UsageError(f"training failed for {', '.join(failed)}; rerun to resume")


def cmd_probe(args) -> int:
    from learned.checkpoint import CheckpointError, read_card
    from learned.probe import probe_mapper, probe_plans, probe_policy, probe_sensitivity

    try:
        if args.sensitivity:
            if args.plans or args.free_space is not None or args.vi_iterations is not None:
                raise UsageError("--sensitivity takes no --plans, --free-space or --vi-iterations")
            doc = probe_sensitivity(args.checkpoint, episodes=args.episodes, split=args.split,
                                    cache=Cache(args.cache_dir))
        elif args.plans or args.free_space is not None:
            try:
                th = tuple(float(t) for t in args.thresholds.split(",") if t.strip())
            except ValueError:
                raise UsageError(f"--thresholds {args.thresholds!r} is not a comma-separated list of "
                                 f"numbers in [0, 1]") from None
            if not th or any(not 0.0 <= t <= 1.0 for t in th):
                raise UsageError(f"--thresholds {args.thresholds!r}: each must be in [0, 1]")
            if not args.plans:
                raise UsageError("--free-space needs --plans")
            doc = probe_plans(args.checkpoint, episodes=args.episodes, split=args.split,
                              free_space=args.free_space, thresholds=th, vi_iterations=args.vi_iterations,
                              cache=Cache(args.cache_dir))
        elif args.vi_iterations is not None:
            raise UsageError("--vi-iterations needs --plans")
        elif str(read_card(args.checkpoint).get("name", "")).startswith("mapper-"):
            doc = probe_mapper(args.checkpoint, batches=max(1, args.episodes // 8), split=args.split,
                               cache=Cache(args.cache_dir))
        else:
            doc = probe_policy(args.checkpoint, episodes=args.episodes, split=args.split,
                               cache=Cache(args.cache_dir))
    except (CheckpointError, ValueError) as e:
        raise UsageError(str(e).splitlines()[0]) from None
    print(json.dumps(doc, indent=2))
    return 0


def cmd_targets(args) -> int:
    from .executors import check_executor, default_workers
    from .run import RunError
    from .targets import TargetsError, markdown, targets

    try:
        check_executor(args.executor)
    except ValueError as e:
        raise UsageError(str(e)) from None
    out = args.out or Path("runs") / f"targets-{args.split.replace(':', '-')}"
    parts = tuple(p.strip() for p in args.parts.split(",") if p.strip())
    try:
        doc = targets(split=args.split, episodes=args.episodes, out=out, parts=parts,
                      checkpoints=args.checkpoints, seed=args.seed,
                      workers=args.workers or default_workers(), executor=args.executor,
                      resume=args.resume, sweep_episodes=args.sweep_episodes, cache=Cache(args.cache_dir),
                      log=lambda m: print(m, file=sys.stderr))
    except (TargetsError, RunError) as e:
        raise UsageError(str(e)) from None
    print(markdown(doc["targets"], f"targets on {args.split}, {args.episodes} episodes per row"))
    print(f"wrote {out}/targets.json, targets.md")
    return 0


def cmd_report(args) -> int:
    from . import report as report_mod

    return report_mod.cmd(args)


def cmd_sweep(args) -> int:
    from . import sweep as sweep_mod

    return sweep_mod.cmd(args)


COMMANDS = {"scenes": cmd_scenes, "episodes": cmd_episodes, "run": cmd_run, "train": cmd_train,
            "bench": cmd_bench, "report": cmd_report, "sweep": cmd_sweep, "checkpoints": cmd_checkpoints,
            "targets": cmd_targets, "probe": cmd_probe}


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                            format="%(levelname)s %(name)s: %(message)s")
        return COMMANDS[args.command](args)
    except (UsageError, ConfigError, SplitError) as e:
        print(f"compare: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
