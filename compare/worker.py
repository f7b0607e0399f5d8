"""One process's share of a ``compare run``: its world, its cache and the rows of one
episode (every method on it) or of a batch of episodes (a learned path-following row).

:func:`compare.run.run` uses one :class:`Worker` in its own process for the batched
rows; the executors (:mod:`compare.executors`) build one per worker process or Ray
actor for the per-episode shards.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache
from sim.config import json_safe
from sim.env import NavEnv, PerturbObservation
from sim.episodes import setting_reference_states
from sim.types import STAY
from sim.world import episode_plan, load_world, registered_images

from . import methods as M
from .errors import RunError

CLASSICAL_RES = 224
"""The image resolution every worker renders for the classical pipeline."""


def load_factory(spec: str):
    """The factory ``pkg.module:function`` names (a bad spec: :class:`RunError`)."""
    mod, _, fn = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise RunError(f"cannot load method factory {spec!r}: {e}") from None



def _needs_depth(method: str) -> bool:
    """A path row or a full-system executor with a depth camera (``methods.NEEDS_DEPTH``)."""
    executor = method.split("+", 1)[1] if "+" in method else M.base_method(method)
    return executor in M.NEEDS_DEPTH


def _localization_record(trace: list[dict], true_poses: list[np.ndarray], lattice=None,
                         goal=None) -> dict[str, list]:
    """Per step of a tracking executor: the localization outcome and its reason, the estimate's
    position (m) and yaw (rad) error against the true pose the harness saw before that step
    (the executor never sees the true poses), the accepted fix's position error (None without
    one), and the outcome of a replan started at that step (``replan``: None, ``"ok"`` or
    ``"failed"``, with ``", no true way"`` appended where the true lattice has no way to the
    goal from the replan's start state; needs ``lattice`` and ``goal``). The steps' times go to
    their own column (``step_ms``: timings are not part of the reproducible record)."""
    est = np.array([t["pose"] for t in trace], np.float64).reshape(-1, 3)
    true = np.stack(true_poses)
    dyaw = np.abs((est[:, 2] - true[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    fix_err = [None if t.get("fix_pose") is None
               else round(float(np.hypot(*(np.asarray(t["fix_pose"], np.float64)[:2] - true[k, :2]))), 4)
               for k, t in enumerate(trace)]
    out = {"loc": [str(t["loc"]) for t in trace],
           "loc_reason": [t.get("loc_reason") for t in trace],
           "loc_error_m": [round(float(v), 4) for v in np.hypot(*(est[:, :2] - true[:, :2]).T)],
           "loc_yaw_error_rad": [round(float(v), 4) for v in dyaw],
           "fix_error_m": fix_err}
    if lattice is not None and goal is not None:
        from sim.lattice import UNREACHABLE

        dist = lattice.distances(tuple(int(v) for v in goal[:2]))
        replan: list[str | None] = []
        for t in trace:
            s0 = t.get("replan_from")
            if s0 is None:
                replan.append(None)
                continue
            s0 = tuple(int(v) for v in s0)
            way = lattice.is_valid(s0) and dist[int(lattice.index(s0))] != UNREACHABLE
            outcome = "ok" if bool(t.get("replanned")) else "failed"
            replan.append(outcome if way else f"{outcome}, no true way")
        out["replan"] = replan
    return out


@contextlib.contextmanager
def one_torch_thread() -> Iterator[None]:
    """One torch intra-op thread inside the block (the number before it restored after).

    An episode's executors and planners run the networks on one view or one set of registered
    images at a time, and a batched row on a few dozen views: small convolutions that a second
    thread does not speed up (on the quiet machine the batched rows took as long with one
    thread), and whose threads wait on a core that another process holds. Measured beside the
    two training jobs (the shipped `policy-ours@40-from-env`'s encoder, one 64 x 64 view): 139 ms
    a forward with torch's default two threads against 1.2 ms with one
    (docs/notes/2026-12-22-torch-threads.md).
    The pool's workers run on one thread already (``torch_threads=1``); this gives the
    in-process executor (``--workers 1``) the same. Setting the count costs under a microsecond."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


class Worker:
    """Per-process state: the loaded world (one building at a time) and the cache."""

    def __init__(self, cfg, cache_root: str | None, torch_threads: int | None = None) -> None:
        self.cfg = cfg
        self.cache = Cache(cache_root)
        self.world = None
        self._pools: dict[int, Any] = {}
        self.ckpt = None if cfg.checkpoints is None else Path(cfg.checkpoints)
        if torch_threads:
            import torch

            torch.set_num_threads(int(torch_threads))
        self.res = sorted({64, CLASSICAL_RES} | M.model_resolutions(
            cfg.methods, cfg.task, cfg.setting, self.ckpt, cfg.selection))

    def load(self, seed: int, render_threads: int = 0):
        if self.world is None or self.world.building.seed != seed:
            self.world = None
            self.world = load_world(seed, self.cfg.world, cache=self.cache, render_threads=render_threads)
        return self.world

    def references(self, world, e):
        return setting_reference_states(world.lattice, e, self.cfg.setting)

    def episode(self, e, methods) -> list[dict]:
        """Every method's row on episode ``e``, its networks on one torch thread
        (:func:`one_torch_thread`)."""
        with one_torch_thread():
            return self._episode(e, methods)

    def _episode(self, e, methods) -> list[dict]:
        cfg = self.cfg
        world = self.load(e.building_seed)
        ctx = M.Context(world, self.cache, cfg.setting, self.ckpt, cfg.vi_iterations, cfg.sensing.realistic,
                        cfg.selection)
        depth = (cfg.task == "full-system" and any(m.startswith("classical-rgbd+") for m in methods)) or any(
            _needs_depth(m) for m in methods)
        # a path-following episode whose rows read no images gets the registered states alone
        seen = cfg.task == "full-system" or any(M.reads_frames(m) for m in methods)
        images = registered_images(world, self.references(world, e), self.res if seen else (), depth=depth,
                                   sensing=cfg.sensing, noise_seed=e.noise_seed)
        rows = []
        if cfg.task == "full-system":
            plans: dict[str, Any] = {}
            for m in methods:
                p, ex, noisy = M.split_full(m) if M.is_full(m) else ("gt-map", None, True)
                if p not in plans:
                    t0 = time.perf_counter()
                    try:
                        plans[p] = (M.planner(p)(ctx, e, images), time.perf_counter() - t0)
                    except Exception as err:  # a planning stack's failure is data
                        from sim.types import Plan

                        plans[p] = (Plan.failure(f"{type(err).__name__}: {err}"), time.perf_counter() - t0)
                plan, plan_s = plans[p]
                factory = M.EXECUTORS[ex] if ex is not None else load_factory(m)
                row = self._run_one(m, factory, ctx, e, plan, images, p_fail=cfg.p_fail if noisy else 0.0,
                                    user=ex is None)
                row.update(planner=p, executor=ex or m, plan_ok=bool(plan.ok), plan_reason=plan.reason,
                           plan_length=len(plan.actions), plan_s=plan_s,
                           plan_info=json.dumps(json_safe(plan.info)))
                rows.append(row)
            return rows
        plan = episode_plan(world, e)
        for m in methods:
            try:
                factory, perturb = M.path_factory(m)
                user = False
            except KeyError:
                factory, perturb, user = load_factory(m), False, True
            rows.append(self._run_one(m, factory, ctx, e, plan, images, p_fail=cfg.p_fail, user=user,
                                      perturb=perturb))
        return rows

    def _run_one(self, method, factory, ctx, e, plan, images, *, p_fail: float, user: bool,
                 perturb: bool = False) -> dict:
        cfg = self.cfg
        t0 = time.perf_counter()
        row: dict[str, Any] = {"method": method, "episode_id": e.episode_id, "building_seed": e.building_seed,
                               "start_distance": e.start_distance, "setting": cfg.setting, "task": cfg.task}
        if factory is None:  # initial
            row.update(final_distance=e.start_distance, actions_taken=0, collisions=0, forward_failures=0,
                       wall_s=0.0, status="ok", reason=None, trajectory=None)
            return row
        world = ctx.world
        needs_state = (M.base_method(method) in M.NEEDS_STATE or getattr(factory, "needs_state", False)
                       or (M.is_full(method) and M.split_full(method)[1] in M.ORACLE_EXECUTORS))
        res = tuple(self.res) if M.reads_frames(method) else ()  # the oracle, open loop: no frames
        env = NavEnv([e], resolutions=res, p_fail=p_fail, world_loader=lambda s: world,
                     expose_state=needs_state, depth=_needs_depth(method), sensing=cfg.sensing,
                     actuation=cfg.actuation)
        if perturb:
            env = PerturbObservation(env, seed=e.noise_seed, per_step=cfg.perturbation == "step")
        traj: dict[str, Any] = {"states": [list(e.start)], "actions": [], "forward_failed": [],
                                "collided": [], "distance": [], "plan_states": [list(s) for s in plan.states],
                                "plan_ok": bool(plan.ok), "eta": None}
        info: dict[str, Any] = {"distance": e.start_distance}
        try:
            ex = factory() if user else factory(ctx)
            obs, info = env.reset(options={"episode": 0})
            traj["distance"].append(int(info["distance"]))
            t_reset = time.perf_counter()
            ex.reset(plan, images, seed=cfg.seed)
            reset_s = time.perf_counter() - t_reset
            taken = fails = 0
            true_poses = []
            step_ms = None
            for _ in range(e.steps):
                true_poses.append(np.asarray(info["pose"], np.float64))
                a = int(ex.act(obs))
                obs, _, _, _, info = env.step(a)
                taken += int(a != STAY)
                fails += int(info["forward_failed"])
                traj["actions"].append(a)
                traj["forward_failed"].append(bool(info["forward_failed"]))
                traj["collided"].append(bool(info["collision"]))
                traj["states"].append([int(v) for v in info["state"]])
                traj["distance"].append(int(info["distance"]))
            tr = getattr(ex, "trace", None)
            if isinstance(tr, list) and tr and isinstance(tr[0], dict) and "eta" in tr[0]:
                traj["eta"] = [float(t["eta"]) for t in tr]
            if isinstance(tr, list) and len(tr) == len(true_poses) and tr and "loc" in tr[0]:
                traj.update(_localization_record(tr, true_poses, world.lattice, e.goal))
                step_ms = [round(float(t.get("step_ms", float("nan"))), 3) for t in tr]
            row.update(final_distance=int(info["distance"]), actions_taken=taken,
                       collisions=env.unwrapped.collisions, forward_failures=fails, status="ok", reason=None)
        except Exception as err:  # a method's failure on a hard scene is data, never a crash
            row.update(final_distance=int(info["distance"]), actions_taken=0, collisions=0,
                       forward_failures=0, status="error", reason=f"{type(err).__name__}: {err}")
            ex = locals().get("ex")
        diag = getattr(ex, "diagnostics", None) if ex is not None else None
        if isinstance(diag, dict):
            row["diagnostics"] = json.dumps(json_safe(diag))
        row["trajectory"] = json.dumps(traj)
        row["wall_s"] = time.perf_counter() - t0
        # a classical executor builds (or loads) its map in reset(): its own column, not the
        # executor's per-episode time
        map_s = getattr(ex, "map_s", None) if ex is not None else None
        row["map_s"] = float(map_s) if isinstance(map_s, (int, float)) else None
        row["executor_s"] = row["wall_s"] - (row["map_s"] or 0.0)
        step_ms = locals().get("step_ms")
        row["step_ms"] = None if step_ms is None else json.dumps(step_ms)
        return row

    def batch(self, method: str, eps) -> list[dict]:
        """A learned path-following row for a batch of episodes at once: the policy steps
        all of them together on the lattice (:func:`learned.data.dagger_rollout` with the
        episodes' own noise draws, no expert), on one torch thread (:func:`one_torch_thread`)."""
        with one_torch_thread():
            return self._batch(method, eps)

    def _batch(self, method: str, eps) -> list[dict]:
        import dataclasses

        import numpy as np

        from learned.data import PathFollowBatcher, WorldPool, dagger_rollout
        from learned.policy import BatchedPolicy

        cfg = self.cfg
        t0 = time.perf_counter()
        # options as the executor's
        model = M.policy_parts(M.path_factory(method)[0], cfg.setting, self.ckpt, cfg.selection,
                               cfg.sensing.realistic)
        res = int(model.encoder.cfg.resolution)
        seeds = sorted({e.building_seed for e in eps})
        pool = self._pools.get(res)
        if pool is None or not set(seeds) <= set(pool.seeds):
            # one pool per resolution for the whole run: worlds and their cached renders of
            # every state are loaded once, not once per batch
            known = set(pool.seeds) if pool is not None else set()
            sensed = cfg.sensing.realistic or cfg.actuation.drift  # views rendered live, as the env does
            pool = WorldPool(sorted(known | set(seeds)), image_res=res, cache=self.cache,
                             world_config=cfg.world, max_worlds=64, sensing=cfg.sensing,
                             actuation=cfg.actuation, live_views=sensed)
            self._pools[res] = pool
        key = f"_run:{cfg.setting}"
        eps = [dataclasses.replace(e, references={
            **e.references, key: tuple(self.references(pool[e.building_seed].world, e))}) for e in eps]
        batcher = PathFollowBatcher(eps, pool, reference_setting=key, image_res=res, p_fail=cfg.p_fail,
                                    fresh_noise=False)
        policy = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
        policy.reset(batcher.references(eps))
        r = dagger_rollout(eps, policy, np.random.default_rng(0), pool, p_fail=cfg.p_fail, beta=0.0,
                           fresh_noise=False)
        wall = (time.perf_counter() - t0) / len(eps)
        eta = np.stack(policy.eta, 1) if policy.eta else None  # (B, T)
        rows = []
        for b, e in enumerate(eps):
            t = e.steps
            acts = r["actions"][b, :t]
            traj = {"states": r["states"][b, : t + 1].tolist(), "actions": acts.tolist(),
                    "forward_failed": r["forward_failed"][b, :t].tolist(),
                    "collided": r["collided"][b, :t].tolist(), "distance": r["distance"][b, : t + 1].tolist(),
                    "plan_states": [list(x) for x in e.plan_states], "plan_ok": True,
                    "eta": None if eta is None else [float(x) for x in eta[b, :t]]}
            rows.append({"method": method, "episode_id": e.episode_id, "building_seed": e.building_seed,
                         "start_distance": e.start_distance, "setting": cfg.setting, "task": cfg.task,
                         "final_distance": int(r["distance"][b, t]),
                         "actions_taken": int((acts != STAY).sum()),
                         "collisions": int(r["collided"][b, :t].sum()),
                         "forward_failures": int(r["forward_failed"][b, :t].sum()), "status": "ok",
                         "reason": None, "trajectory": json.dumps(traj), "wall_s": wall})
        return rows
