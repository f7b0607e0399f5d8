"""``compare bench TARGET``: speed benchmarks (:mod:`compare.bench`, :mod:`compare.bench_scale`,
:mod:`compare.bench_train`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim.cache import Cache
from sim.config import json_safe

from .common import UsageError, add_sensing_arguments, positive, sensed_checkpoints, sensing_configs

HELP = "speed benchmarks"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    b = parser
    b.add_argument("target", choices=["sim", "classical", "learned", "compare", "scale", "train"])
    b.add_argument("--learned-episodes", type=positive("--learned-episodes", 0, 10**6), default=8000,
                   help="compare: learned rows' evaluation on this many episodes (0 skips it)")
    b.add_argument("--workers", type=positive("--workers", 1, 64), default=1, help="compare: run workers")
    b.add_argument("--out", type=Path, default=None, help="write the results here (JSON)")
    b.add_argument("--buildings", type=positive("--buildings", 1, 100), default=3)
    b.add_argument("--repeats", type=positive("--repeats", 1, 1000), default=5)
    b.add_argument("--episodes", type=positive("--episodes", 0, 10**6), default=0,
                   help="sim: also time generating this many test episodes into a fresh cache; "
                        "classical: episodes to time (default 5)")
    b.add_argument("--iterations", type=positive("--iterations", 1, 10**6), default=40,
                   help="train: iterations timed per model (the first log interval is warm-up)")
    b.add_argument("--jobs", type=positive("--jobs", 1, 64), default=2,
                   help="train: training processes at a time, as `compare checkpoints --jobs` "
                        "runs them: one torch thread each, or torch's default threads with 1")
    b.add_argument("--models", default=None,
                   help="train: comma-separated shipped models (default: all of them)")
    b.add_argument("--preset", default="cpu", help="train: the preset projected (smoke, cpu, gpu)")
    b.add_argument("--split", default="val",
                   help="classical: the first --buildings buildings of this split (val, test, seeds:A-B)")
    b.add_argument("--checkpoints", type=Path, default=None,
                   help="classical: the directory of the tuned card classical.json (default checkpoints/; "
                        "without a card, the code's defaults)")
    add_sensing_arguments(b, actuation=False)
    b.add_argument("--track", choices=["card", "sift", "klt", "orb"], default="card",
                   help="classical: how map points are found in each view (TrackerConfig.track): as the "
                        "card says (default), sift, klt (optical flow, SIFT to refresh) or orb (upright "
                        "ORB against the map points' ORB descriptors)")
    b.add_argument("--variant", default="track-replan",
                   choices=("track-replan", "relocalize-replan", "oracle-loc", "open-loop"),
                   help="classical: the executor variant (track-replan is `classical`, relocalize-replan "
                        "is `classical-unguided`)")


def run(args) -> int:
    from sim.cache import atomic_write_bytes

    from ..bench import bench_classical, bench_compare, bench_learned, bench_sim

    if args.target == "train":
        from ..bench_train import bench_train, format_bench_train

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
        from ..bench_scale import bench_scale, scale_keys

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
        from ..methods import classical_card_path, classical_config
        from ..tune import TuneError

        args.checkpoints = sensed_checkpoints(args.checkpoints, args.sensing,
                                              warn=lambda m: print(m, file=sys.stderr))
        realistic = sensing_configs(args)[0].realistic
        try:  # what `compare run` runs: the tuned card when there is one
            ccfg = classical_config(args.checkpoints, realistic)
        except TuneError as e:
            raise UsageError(str(e)) from None
        if args.track != "card":
            import dataclasses

            ccfg = dataclasses.replace(ccfg, tracker=dataclasses.replace(ccfg.tracker, track=args.track))
        res = bench_classical(config=ccfg, episodes=args.episodes or 5, split=args.split,
                              buildings=args.buildings, variant=args.variant,
                              sensing=sensing_configs(args)[0])
        card = classical_card_path(args.checkpoints, realistic)
        res["config"]["card"] = str(card) if card.exists() else None
        keys = ["map_build_seconds_40", "map_build_seconds_40_max", "closed_loop_step_ms",
                "closed_loop_step_ms_p90", "executor_s_per_episode", "ompl_query_ms", "ompl_query_ms_failed",
                "points_40_median", "fix_rate", "wrong_fix_rate", "position_error_m_median",
                "replan_success_rate", "replan_attempts", "unknown_pose_registered_fraction",
                "unknown_pose_alignment_rmse_m", "unknown_pose_seconds"]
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
