"""``compare bench sim``: rendering, building and BFS speed on this machine.

Numbers are medians over repeats; ratios are measured within one run.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim.building import generate_building
from sim.cache import Cache
from sim.config import to_dict
from sim.episodes import episode_set
from sim.lattice import Lattice
from sim.provenance import provenance
from sim.render import bench_render
from sim.sensing import SensingConfig
from sim.splits import resolve_buildings
from sim.world import WorldConfig

from .metrics import ClassicalStepTally


def bench_building(seeds: list[int], cfg: WorldConfig) -> dict[str, Any]:
    """Seconds for one building from scratch: geometry + textures + traversability +
    lattice + BFS from one goal (no cache), and BFS alone (median of 20 goals)."""
    totals, stages = [], []
    bfs: list[float] = []
    for seed in seeds:
        t0 = time.perf_counter()
        b = generate_building(seed, cfg.building)
        t1 = time.perf_counter()
        lat = Lattice.from_building(b, cfg.lattice)
        t2 = time.perf_counter()
        nodes = np.argwhere(lat.node_valid)
        lat.distances((int(nodes[0, 1]), int(nodes[0, 0])))
        t3 = time.perf_counter()
        totals.append(t3 - t0)
        stages.append({"seed": seed, "geometry_textures_s": t1 - t0, "lattice_s": t2 - t1,
                       "bfs_s": t3 - t2, "total_s": t3 - t0, "lattice_states": lat.num_valid_states,
                       "triangles": b.num_triangles})
        rng = np.random.default_rng(seed)
        for i in rng.choice(len(nodes), size=min(20, len(nodes)), replace=False):
            s = time.perf_counter()
            lat.distances((int(nodes[i, 1]), int(nodes[i, 0])))
            bfs.append(time.perf_counter() - s)
    return {"building_seconds": statistics.median(totals), "building_seconds_max": max(totals),
            "bfs_seconds": statistics.median(bfs), "per_building": stages, "_last": b}


def bench_episodes(count: int, cfg: WorldConfig) -> dict[str, float]:
    """Generate ``count`` test path-following episodes into a fresh cache, then read them back."""
    with tempfile.TemporaryDirectory(prefix="navbench-") as d:
        c = Cache(d)
        t0 = time.perf_counter()
        episode_set("test", "path-following", count, world_config=cfg, cache=c)
        t1 = time.perf_counter()
        episode_set("test", "path-following", count, world_config=cfg, cache=c, progress=False)
        t2 = time.perf_counter()
    return {"episodes": count, "episodes_generate_seconds": t1 - t0,
            "episodes_read_seconds": t2 - t1}


def bench_sim(*, buildings: int = 3, episodes: int = 0, repeats: int = 5,
              config: WorldConfig | None = None) -> dict[str, Any]:
    cfg = config or WorldConfig()
    seeds = [r.seed for r in resolve_buildings("test", buildings)]
    bb = bench_building(seeds, cfg)
    building = bb.pop("_last")
    out: dict[str, Any] = {}
    out.update(bench_render(building, resolutions=(64, 128), repeats=repeats))
    out.update(bench_scenes(building, repeats=repeats))
    out.update(bb)
    if episodes:
        out.update(bench_episodes(episodes, cfg))
    out["config"] = {"building": to_dict(cfg.building), "lattice": to_dict(cfg.lattice),
                     "camera": to_dict(cfg.camera), "buildings": seeds, "repeats": repeats}
    out.update(provenance())
    return out


def bench_scenes(building, *, repeats: int = 7, resolution: int = 64, subdivide: int = 2,
                 batch: int = 64) -> dict[str, Any]:
    """Rendering an imported scene against the generated building it came from: ``building``
    exported (:func:`sim.export.export_mesh`) as ``.glb`` (its textures in one atlas: shaded
    per pixel, magnified pixels bilinear) and as ``.ply`` (vertex colours), each imported back
    (:func:`sim.scene_import.import_scene`, default options), and the ``.glb`` again with every
    triangle split in 4^``subdivide`` (a scan's triangle count; 0: not measured). One process,
    ``batch`` random poses, RGB+depth; the renderers take turns within each of ``repeats`` rounds, so that a
    ratio compares frames rendered side by side. Keys ``scene_<kind>_fps_R_1proc``,
    ``scene_<kind>_triangles`` and ``scene_<kind>_cost_R`` (median over the rounds of the
    generated building's frames/s over the scene's; target <= 1.5)."""
    import tempfile

    import trimesh

    from sim.cache import Cache
    from sim.export import export_mesh
    from sim.render_bench import random_poses
    from sim.renderer import Renderer
    from sim.scans import ImportConfig
    from sim.scene_import import import_scene
    from sim.world import load_world

    out: dict[str, Any] = {}
    renderers = {"reference": Renderer(building)}
    with tempfile.TemporaryDirectory() as d:
        c = Cache(Path(d) / "cache")
        glb = export_mesh(building, Path(d) / "b.glb", image_format="jpeg")
        files = {"glb": (glb, "y"), "ply": (export_mesh(building, Path(d) / "b.ply"), "z")}
        if subdivide:  # 0: no fine kind
            fine = trimesh.load(str(glb), force="mesh", process=False)
            for _ in range(subdivide):
                fine = fine.subdivide()
            fine.export(str(Path(d) / "fine.glb"))
            files["glb_fine"] = (Path(d) / "fine.glb", "y")
        for kind, (path, up) in files.items():
            card = import_scene(path, kind.replace("_", "-"), ImportConfig(up=up), cache=c)
            renderers[kind] = Renderer(load_world(card["seed"], cache=c).building)
    poses = random_poses(building, batch)
    for r in renderers.values():
        r.render(poses, resolution)  # warm-up: atlases, rays
    times: dict[str, list[float]] = {k: [] for k in renderers}
    for _ in range(repeats):
        for k, r in renderers.items():
            t0 = time.perf_counter()
            r.render(poses, resolution, depth=True)
            times[k].append(time.perf_counter() - t0)
    ref = np.asarray(times["reference"])
    for k in files:
        t = np.asarray(times[k])
        out[f"scene_{k}_fps_{resolution}_1proc"] = batch / float(np.median(t))
        out[f"scene_{k}_triangles"] = renderers[k].building.num_triangles
        out[f"scene_{k}_cost_{resolution}"] = float(np.median(t / ref))
    out[f"scene_reference_fps_{resolution}_1proc"] = batch / float(np.median(ref))
    return out


def _median(v: list[float]) -> float:
    return statistics.median(v) if v else float("nan")


def _nan_if_none(x: float | None) -> float:
    return float("nan") if x is None else x


def bench_classical(*, episodes: int = 5, queries: int = 20, config=None, split: str = "val",
                    buildings: int = 1, variant: str = "track-replan", sensing=None) -> dict[str, Any]:
    """Classical pipeline speed and localization quality for 40 registered 224x224 images
    (``40-from-env`` sets of ``split`` path-following episodes, ``episodes`` on each of the first
    ``buildings``; p_fail 0.2): map building (features, matching, triangulation, occupancy; no
    cache), one closed-loop step (SIFT, tracking, ISAM2, replanning when needed) and the
    executor's time per episode without the map, OMPL queries with lattice conversion on the
    built maps between pairs of registered camera poses (solved and failed reported apart).

    Localization keys, over every step: ``fix_rate`` (steps with an accepted fix),
    ``wrong_fix_rate`` (accepted fixes more than 0.5 m from the true pose, of all accepted),
    ``position_error_m_median``; replanning: ``replan_success_rate`` over the replans attempted
    from a state from which the true lattice has a way to the goal (``replan_attempts`` of them).
    The true poses are the harness's, read after each step; the executor never sees them.
    Unknown poses (episode 0 of each building): ``classical.sfm.reconstruct_unknown_poses`` on the
    same 40 views (:class:`classical.sfm.UnknownPoseConfig`'s defaults), the poses only as position
    priors and for alignment: ``unknown_pose_registered_fraction`` and
    ``unknown_pose_alignment_rmse_m`` (medians over the buildings), ``unknown_pose_seconds``,
    ``unknown_pose`` (per building). Timings are medians. ``sensing``: how the observations and
    the registered images are sensed (a :class:`sim.sensing.SensingConfig`; None: ideal)."""
    from classical.pipeline import ClassicalConfig, ClassicalMapper, ClassicalPathFollower
    from classical.sfm import UnknownPoseConfig, reconstruct_unknown_poses
    from sim.env import NavEnv
    from sim.episodes import EpisodeConfig, make_episode
    from sim.world import episode_plan, load_world, registered_images

    cfg = config or ClassicalConfig()
    build_s, step_ms, ompl_ms, points, stage, episode_s = [], [], [], [], [], []
    outcomes: dict[str, int] = {}
    final: list[int] = []
    errors: list[float] = []
    tally = ClassicalStepTally()
    loc_outcomes: dict[str, int] = {}
    unknown: list[dict[str, Any]] = []
    rng = np.random.default_rng(0)
    refs = resolve_buildings(split, buildings, for_eval=True)
    for ref in refs:
        world = load_world(ref.seed)
        lat = world.lattice
        eps = [make_episode(lat, ref, "path-following", i, EpisodeConfig()) for i in range(episodes)]
        env = NavEnv(eps, resolutions=(224,), world_loader=lambda s, w=world: w, sensing=sensing)
        for i, e in enumerate(eps):
            images = registered_images(world, e.references["40-from-env"], (224,), sensing=sensing,
                                       noise_seed=e.noise_seed)
            t0 = time.perf_counter()
            m = ClassicalMapper(cfg).build_map(images)
            build_s.append(time.perf_counter() - t0)
            points.append(m.info.get("points", 0))
            stage.append(m.info.get("timings_s", {}))
            if i == 0:
                t0 = time.perf_counter()
                _, up = reconstruct_unknown_poses(images, cfg.sfm, unknown=UnknownPoseConfig())
                keys = ("registered_images", "registered_fraction", "models", "model_sizes", "models_aligned",
                        "alignment_rmse_m", "rotation_error_deg_median", "error")
                unknown.append({"building": ref.seed, "seconds": time.perf_counter() - t0,
                                **{k: up.get(k) for k in keys}})
            ex = ClassicalPathFollower(cfg, variant=variant)
            ex.mapper.build_map = lambda _images, m=m: m  # reuse the map just timed
            obs, info = env.reset(options={"episode": i})
            ex.reset(episode_plan(world, e), images)
            ep_ms = 0.0
            dist_goal = lat.distances(tuple(int(v) for v in e.goal[:2]))
            for _ in range(e.steps):
                true = np.asarray(info["pose"], np.float64)
                t = time.perf_counter()
                a = ex.act(obs)
                ms = 1000 * (time.perf_counter() - t)
                step_ms.append(ms)
                ep_ms += ms
                rec = ex.trace[-1]
                tally.add(rec, true, lat, dist_goal)
                errors.append(float(np.hypot(*(rec["pose"][:2] - true[:2]))))
                loc = rec.get("loc", "fix" if rec.get("fix_inliers") is not None else "no fix")
                loc_outcomes[loc] = loc_outcomes.get(loc, 0) + 1
                obs, _, _, _, info = env.step(a)
            episode_s.append(ep_ms / 1000.0)
            final.append(int(info["distance"]))
            if m.data.occupancy is not None:
                # queries between the registered camera poses: places the map has seen
                rp = np.array(e.references["40-from-env"])
                for _ in range(queries // max(episodes * len(refs), 1) + 1):
                    s, g = rp[rng.choice(len(rp), 2, replace=False)]
                    t = time.perf_counter()
                    p = ex.planner.plan(m, lat.pose(s), lat.pose(g))
                    ompl_ms.append((1000 * (time.perf_counter() - t), p.ok))
                    outcomes[p.reason or "ok"] = outcomes.get(p.reason or "ok", 0) + 1
    out = {
        "map_build_seconds_40": statistics.median(build_s),
        "map_build_seconds_40_max": max(build_s),
        "closed_loop_step_ms": statistics.median(step_ms),
        "closed_loop_step_ms_p90": float(np.percentile(step_ms, 90)),
        "executor_s_per_episode": statistics.median(episode_s),
        # a solved query (with lattice conversion); failed ones spend OMPL's whole budget
        "ompl_query_ms": _median([t for t, ok in ompl_ms if ok]),
        "ompl_query_ms_failed": _median([t for t, ok in ompl_ms if not ok]),
        "points_40_median": statistics.median(points),
        "fix_rate": tally.fix_rate,
        "wrong_fix_rate": _nan_if_none(tally.wrong_fix_rate),
        "position_error_m_median": _median(errors),
        "replan_success_rate": _nan_if_none(tally.replan_success_rate),
        "replan_attempts": tally.attempts,
        "localization_outcomes": loc_outcomes,
        "ompl_query_outcomes": outcomes,
        "closed_loop_final_distances": final,
        "map_stage_seconds": stage,
        "unknown_pose_registered_fraction": _median([u["registered_fraction"] for u in unknown]),
        "unknown_pose_alignment_rmse_m": _median([u["alignment_rmse_m"] for u in unknown
                                                  if u["alignment_rmse_m"] is not None]),
        "unknown_pose_seconds": _median([u["seconds"] for u in unknown]),
        "unknown_pose": unknown,
        "config": {"classical": to_dict(cfg), "unknown_pose": to_dict(UnknownPoseConfig()),
                   "variant": variant, "episodes": episodes, "split": split,
                   "buildings": [r.seed for r in refs],
                   "sensing": to_dict(sensing or SensingConfig())},
    }
    out.update(provenance())
    return out


def bench_learned(*, dagger_iters: int = 4, eval_episodes: int = 64, repeats: int = 10) -> dict[str, Any]:
    """Learned-side speed on this machine (untrained weights; speed does not depend on them):

    * ``dagger_iters_per_second``: DAgger iterations of the path-signature policy with a
      batch of 16 episodes x 20 steps at 64x64 (rollout of the current policy with
      observations read from the cached renders of every lattice state, labels, signature
      synthesis, forward, backward, Adam step), after one warm-up iteration;
    * ``eval_episodes_per_second``: path-following episodes evaluated per second by the
      batched policy (rollouts of 16 episodes x 20 steps, no expert);
    * ``mapper_planner_ms_40``: mapper + planner inference for one episode with 40 images
      at 64x64 (M = 40, K = 40), median of ``repeats``.
    """
    import tempfile

    import torch

    from learned.data import WorldPool, dagger_rollout
    from learned.encoder import EncoderConfig
    from learned.loops import MapPlanConfig, MapPlanModel, PolicyModel, PolicyModelConfig, train
    from learned.mapper import MapperConfig
    from learned.planner import PlannerConfig
    from learned.policy import BatchedPolicy, PolicyConfig
    from learned.synthesizer import SynthesizerConfig
    from sim.episodes import EpisodeConfig, make_episode
    from sim.world import load_world, state_renders

    torch.set_num_threads(2)
    ref = resolve_buildings("test", 1)[0]
    world = load_world(ref.seed)
    t0 = time.perf_counter()
    state_renders(world, 64)
    render_all_s = time.perf_counter() - t0
    eps = [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(64)]
    out: dict[str, Any] = {"render_all_states_64_seconds": render_all_s, "building": ref.seed}

    # DAgger: time iterations 2..n of a run (iteration 1 warms up)
    with tempfile.TemporaryDirectory() as d:
        t = {}

        def timed(n):
            s = time.perf_counter()
            train("policy-ours", "cpu", f"{d}/{n}", resume=False, buildings=[ref.seed], iterations=n,
                  episodes=eps)
            t[n] = time.perf_counter() - s

        timed(1)
        timed(1 + dagger_iters)
    out["dagger_iters_per_second"] = dagger_iters / max(t[1 + dagger_iters] - t[1], 1e-9)

    # batched evaluation of the policy
    enc = EncoderConfig()
    cfg = PolicyModelConfig(kind="ours", encoder=enc, policy=PolicyConfig(feature_dim=enc.feature_dim),
                            synthesizer=SynthesizerConfig(feature_dim=enc.feature_dim))
    model = PolicyModel(cfg).eval()
    pool = WorldPool([world], image_res=64)
    from learned.data import PathFollowBatcher

    refs_of = PathFollowBatcher(eps, pool, batch_size=16)
    policy = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    rng = np.random.default_rng(0)
    s = time.perf_counter()
    done = 0
    for b in range(0, eval_episodes, 16):
        chunk = eps[b : b + 16]
        policy.reset(refs_of.references(chunk))
        dagger_rollout(chunk, policy, rng, pool, steps=20, beta=0.0)
        done += len(chunk)
    out["eval_episodes_per_second"] = done / (time.perf_counter() - s)

    # mapper + planner inference, 40 images
    mp = MapPlanModel(MapPlanConfig(mapper=MapperConfig(map_size=40, cell_m=0.4),
                                    planner=PlannerConfig(map_size=40, cell_m=0.4, iterations=40))).eval()
    images = torch.rand(1, 40, 3, 64, 64)
    poses = torch.rand(1, 40, 3) * 6 - 3
    goal = torch.zeros(1, 1, 40, 40)
    goal[0, 0, 20, 20] = 1
    times = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            s = time.perf_counter()
            mp(images, poses, goal)
            times.append(1000 * (time.perf_counter() - s))
    out["mapper_planner_ms_40"] = statistics.median(times[1:])
    out["config"] = {"dagger_batch": 16, "steps": 20, "resolution": 64, "eval_episodes": done,
                     "torch_threads": torch.get_num_threads()}
    out.update(provenance())
    return out


def bench_compare(*, episodes: int = 50, learned_episodes: int = 8000, workers: int = 1,
                  checkpoints=None, out_dir=None, cache=None) -> dict[str, Any]:
    """``compare bench compare``: wall time of the default ``compare run --setting 40-from-env``
    (path following and full system, every method whose checkpoint exists, ``episodes``
    each) into a fresh directory (the episode sets and buildings come from the cache, as
    for a user's second run), and the learned path-following rows' evaluation speed on
    ``learned_episodes`` test episodes (batched; ``0`` skips it). Per-task and per-method
    wall times come from the rows."""
    import pandas as pd

    from .run import RunConfig, default_tasks, resolve_methods, run

    cache = cache or Cache()
    ck = None if checkpoints is None else str(checkpoints)
    root = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="bench-compare-"))
    res: dict[str, Any] = {"episodes": episodes, "workers": workers, "tasks": {}, "per_method_s": {},
                           "skipped": []}
    t_all = time.perf_counter()
    for task in default_tasks("40-from-env", None) if episodes else ():
        methods = resolve_methods(None, task, "40-from-env", checkpoints, warn=res["skipped"].append)
        cfg = RunConfig(setting="40-from-env", task=task, methods=tuple(methods), episodes=episodes,
                        checkpoints=ck)
        episode_set(cfg.split, task, episodes, world_config=cfg.world, cache=cache, progress=False)
        t0 = time.perf_counter()
        run(cfg, root / "default" / task, cache=cache, progress=True, workers=workers)
        res["tasks"][task] = {"seconds": time.perf_counter() - t0, "methods": list(methods)}
        df = pd.read_parquet(root / "default" / task / "episodes.parquet")
        for m, g in df.groupby("method"):
            res["per_method_s"][f"{task}/{m}"] = float(g["wall_s"].sum())
    if episodes:
        res["default_run_seconds"] = time.perf_counter() - t_all
    if learned_episodes:
        have = resolve_methods(None, "path-following", "40-from-env", checkpoints, warn=lambda m: None)
        learned = [m for m in ("learned-action", "gru", "nearest-neighbor", "ours") if m in have]
        if learned:
            cfg = RunConfig(setting="40-from-env", task="path-following", methods=tuple(learned),
                            episodes=learned_episodes, checkpoints=ck)
            episode_set(cfg.split, cfg.task, learned_episodes, world_config=cfg.world, cache=cache,
                        progress=True)
            t0 = time.perf_counter()
            run(cfg, root / "learned", cache=cache, progress=True)
            dt = time.perf_counter() - t0
            res["learned_eval"] = {"episodes": learned_episodes, "methods": learned, "seconds": dt,
                                   "episodes_per_second": learned_episodes * len(learned) / dt}
    res["provenance"] = provenance()
    return res
