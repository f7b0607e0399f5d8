"""``compare run``: every method on the same episodes, registered images and noise draws.

Path-following rows so far: ``initial``, ``oracle`` (the expert acting from the true
state: the upper bound under this noise), ``open-loop``, ``classical``
(relocalize-and-replan) and ``classical-oracle-loc``; researchers add their own with
``--methods mypkg.mod:make_executor`` (a factory returning a :class:`sim.types.Executor`).
Learned rows join when trained checkpoints exist (issue 6).

Results are appended to ``DIR/episodes.jsonl`` as each episode finishes (a crash loses
only the episode in flight); ``--resume`` skips the (method, episode) pairs already there.
At the end ``episodes.parquet``, ``summary.json`` and ``config.json`` are written
atomically.
"""

from __future__ import annotations

import importlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd
from tqdm import tqdm

from sim.cache import Cache, atomic_write_bytes
from sim.config import json_safe, to_dict
from sim.env import NavEnv
from sim.episodes import PATH_SETTINGS, episode_set
from sim.executors import OpenLoopExecutor
from sim.metrics import SUCCESS_ACTIONS
from sim.splits import resolve_buildings
from sim.types import FORWARD, STAY
from sim.world import WorldConfig, episode_plan, load_world, registered_images

from .metrics import paired_difference, summarize
from .provenance import provenance

SETTINGS: tuple[str, ...] = (*PATH_SETTINGS, "40-from-env")
RUN_VERSION = "1"


class RunError(ValueError):
    """Bad input to ``compare run`` (one line, names the value and what is allowed)."""


class ExpertExecutor:
    """The oracle row: the expert's optimal action from the TRUE state (needs
    ``observation["state"]``; the environment exposes it for this method only)."""

    needs_state = True

    def __init__(self, lattice) -> None:
        self.lattice = lattice

    def reset(self, plan, images, *, seed=None) -> None:
        goal = plan.states[-1] if plan.states else None
        self.dist = None if goal is None else self.lattice.distances(goal[:2])
        self.opt = None if self.dist is None else self.lattice.optimal_actions(self.dist)

    def act(self, observation) -> int:
        if self.opt is None:
            return STAY
        i = int(self.lattice.index(tuple(int(v) for v in observation["state"])))
        if self.dist[i] == 0:
            return STAY
        return next(a for a in (FORWARD, 1, 2, STAY) if self.opt[i, a])


def _classical(variant: str):
    def make(world, cache):
        from classical.pipeline import ClassicalPathFollower

        return ClassicalPathFollower(variant=variant, cache=cache)

    return make


#: The named methods (no import-time registry): name -> factory(world, cache) -> Executor.
METHODS: dict[str, Callable[..., Any] | None] = {
    "initial": None,  # no action at all: the start distance
    "oracle": lambda world, cache: ExpertExecutor(world.lattice),
    "open-loop": lambda world, cache: OpenLoopExecutor(),
    "classical": _classical("relocalize-replan"),
    "classical-oracle-loc": _classical("oracle-loc"),
}
NEEDS_STATE = {"oracle", "classical-oracle-loc"}


def resolve_methods(spec: str | None) -> list[str]:
    """Method names from ``--methods`` (comma-separated names or ``pkg.mod:factory``)."""
    if not spec:
        return list(METHODS)
    out = []
    for m in (s.strip() for s in spec.split(",")):
        if not m:
            continue
        if m not in METHODS and ":" not in m:
            raise RunError(f"unknown method {m!r}; choose from {', '.join(METHODS)} "
                           f"or give a factory as pkg.module:function")
        if ":" in m:
            _load_factory(m)
        out.append(m)
    if not out:
        raise RunError("--methods is empty")
    return out


def _load_factory(spec: str):
    mod, _, fn = spec.partition(":")
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise RunError(f"cannot load method factory {spec!r}: {e}") from None


@dataclass(frozen=True)
class RunConfig:
    """One ``compare run``."""

    setting: str = "40-from-env"
    task: str = "path-following"
    methods: tuple[str, ...] = tuple(METHODS)
    episodes: int = 50
    split: str = "test"
    p_fail: float = 0.2
    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        if self.setting not in SETTINGS:
            raise RunError(f"unknown setting {self.setting!r}; choose one of {', '.join(SETTINGS)}")
        if self.task != "path-following":
            raise RunError(f"task {self.task!r} is not available yet; choose path-following")
        if not 1 <= self.episodes <= 100_000:
            raise RunError(f"--episodes {self.episodes} is out of range [1, 100000]")
        if not 0.0 <= self.p_fail <= 1.0:
            raise RunError(f"--p-fail {self.p_fail} is out of range [0, 1]")
        resolve_buildings(self.split, 1, for_eval=True)


def _config_doc(cfg: RunConfig) -> dict:
    d = to_dict(cfg)
    d["run_version"] = RUN_VERSION
    return d


def run(cfg: RunConfig, out: Path, *, resume: bool = False, cache: Cache | None = None,
        progress: bool = True) -> dict:
    """Run ``cfg`` into ``out``; returns the summary."""
    out = Path(out)
    cache = cache or Cache()
    rows_path = out / "episodes.jsonl"
    conf_path = out / "config.json"
    doc = _config_doc(cfg)
    if out.exists() and any(out.iterdir()):
        if not resume:
            raise RunError(f"--out {out} already holds files; pass --resume to continue that run "
                           f"or choose an empty directory")
        if not conf_path.exists() or json.loads(conf_path.read_text())["config"] != json_safe(doc):
            raise RunError(f"--out {out} holds another run (its config.json differs); choose another "
                           f"directory")
    out.mkdir(parents=True, exist_ok=True)
    prov = provenance()
    atomic_write_bytes(conf_path, (json.dumps({"config": json_safe(doc), **prov}, indent=2) + "\n").encode())
    done: set[tuple[str, str]] = set()
    if rows_path.exists():
        lines = rows_path.read_text().splitlines()
        good = []
        for line in lines:
            try:
                r = json.loads(line)
                good.append(line)
                done.add((r["method"], r["episode_id"]))
            except json.JSONDecodeError:
                break  # a line cut by a crash: drop it and what follows
        rows_path.write_text("".join(x + "\n" for x in good))
    es = episode_set(cfg.split, cfg.task, cfg.episodes, world_config=cfg.world, cache=cache,
                     progress=progress).episodes
    factories = {m: (METHODS[m] if m in METHODS else _load_factory(m)) for m in cfg.methods}
    todo = [(e, m) for e in es for m in cfg.methods if (m, e.episode_id) not in done]
    bar = tqdm(total=len(todo), desc=f"run {cfg.setting}", unit="ep", disable=not progress)
    worlds: dict[int, Any] = {}
    with open(rows_path, "a") as f:
        for e in es:
            pending = [m for m in cfg.methods if (m, e.episode_id) not in done]
            if not pending:
                continue
            if e.building_seed not in worlds:
                worlds.clear()
                worlds[e.building_seed] = load_world(e.building_seed, cfg.world, cache=cache)
            world = worlds[e.building_seed]
            images = registered_images(world, e.reference_states(cfg.setting), (64, 224))
            plan = episode_plan(world, e)
            for m in pending:
                row = _run_one(m, factories[m], world, e, plan, images, cfg, cache)
                f.write(json.dumps(json_safe(row)) + "\n")
                f.flush()
                bar.update(1)
    bar.close()
    rows = [json.loads(x) for x in rows_path.read_text().splitlines()]
    return _finish(rows, cfg, out, prov)


def _run_one(method, factory, world, e, plan, images, cfg: RunConfig, cache) -> dict:
    t0 = time.perf_counter()
    row: dict[str, Any] = {"method": method, "episode_id": e.episode_id, "building_seed": e.building_seed,
                           "start_distance": e.start_distance, "setting": cfg.setting}
    if factory is None:  # initial
        row.update(final_distance=e.start_distance, actions_taken=0, collisions=0, forward_failures=0,
                   wall_s=0.0, status="ok", reason=None)
        return row
    env = NavEnv([e], resolutions=(64, 224), p_fail=cfg.p_fail, world_loader=lambda s: world,
                 expose_state=method in NEEDS_STATE or getattr(factory, "needs_state", False))
    ex = factory(world, cache) if method in METHODS else factory()
    try:
        obs, info = env.reset(options={"episode": 0})
        ex.reset(plan, images, seed=cfg.seed)
        taken = fails = 0
        for _ in range(e.steps):
            a = int(ex.act(obs))
            obs, _, _, trunc, info = env.step(a)
            taken += int(a != STAY)
            fails += int(info["forward_failed"])
        row.update(final_distance=info["distance"], actions_taken=taken, collisions=env.collisions,
                   forward_failures=fails, status="ok", reason=None)
    except Exception as err:  # a method's failure on a hard scene is data, never a crash
        row.update(final_distance=info["distance"] if "info" in locals() else e.start_distance,
                   actions_taken=0, collisions=0, forward_failures=0, status="error",
                   reason=f"{type(err).__name__}: {err}")
    diag = getattr(ex, "diagnostics", None)
    if isinstance(diag, dict):
        row["diagnostics"] = json.dumps(json_safe(diag))
    row["wall_s"] = time.perf_counter() - t0
    return row


def _finish(rows: list[dict], cfg: RunConfig, out: Path, prov: dict) -> dict:
    import io

    df = pd.DataFrame(rows).sort_values(["method", "episode_id"], kind="stable").reset_index(drop=True)
    df["success"] = df["final_distance"] <= SUCCESS_ACTIONS
    buf = io.BytesIO()
    df.to_parquet(buf, index=False)
    atomic_write_bytes(out / "episodes.parquet", buf.getvalue())
    methods = {}
    for m in cfg.methods:
        d = df[df["method"] == m]
        if len(d):
            methods[m] = summarize(d["final_distance"], d["start_distance"], d["actions_taken"],
                                   d["collisions"], d["wall_s"], seed=cfg.seed)
            methods[m]["errors"] = int((d["status"] != "ok").sum())
    ref = "open-loop" if "open-loop" in methods else None
    if ref:
        a = df[df["method"] == ref].set_index("episode_id")["success"]
        for m in methods:
            if m != ref:
                b = df[df["method"] == m].set_index("episode_id")["success"].reindex(a.index)
                if b.notna().all():
                    methods[m]["vs_open_loop"] = paired_difference(b.astype(float), a.astype(float),
                                                                   seed=cfg.seed)
    summary = {"setting": cfg.setting, "task": cfg.task, "split": cfg.split,
               "episodes": int(df["episode_id"].nunique()), "config": json_safe(_config_doc(cfg)),
               "versions": prov["versions"], "git_commit": prov["git_commit"], "methods": methods}
    atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary


def table(summary: dict) -> str:
    """The terminal table of a summary."""
    lines = [f"{summary['task']} / {summary['setting']} / {summary['split']}: {summary['episodes']} episodes",
             f"{'method':<22} {'mean':>6} {'p75':>5} {'success':>8} {'95% CI':>15} {'SPL':>6} {'coll':>5}"]
    for m, s in summary["methods"].items():
        lo, hi = s["success_ci95"]
        lines.append(f"{m:<22} {s['mean_distance']:6.2f} {s['p75_distance']:5.1f} "
                     f"{100 * s['success_rate']:7.1f}% [{100 * lo:5.1f}, {100 * hi:5.1f}] "
                     f"{s['spl']:6.3f} {s['collisions']:5.2f}")
    return "\n".join(lines)
