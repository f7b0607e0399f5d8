"""``compare run``: every method on the same episodes, registered images and noise draws.

Tasks: ``path-following`` and ``long`` (the optimal plan is given; rows ``initial``,
``oracle``, ``open-loop``, ``learned-action``, ``gru``, ``nearest-neighbor``, ``ours``,
``classical``, ``classical-oracle-loc``) and ``full-system`` (the plan comes from a
planning stack given the registered images: ``PLANNER+EXECUTOR`` with planners
``learned``, ``classical``, ``classical-rgbd``, ``gt-map`` and executors ``open-loop``,
``ours``, ``classical``, plus ``learned+open-loop-no-noise``); see
:mod:`compare.methods`. Researchers add an executor with ``--methods
mypkg.mod:make_executor`` (a zero-argument factory returning a
:class:`sim.types.Executor`; it follows the given plan, or in full system the
``gt-map`` plan).

Episodes are sharded over ``workers`` processes (one episode, all its methods, per
task); rows are appended to ``DIR/episodes.jsonl`` as each episode finishes (a crash
loses only the episodes in flight) and ``--resume`` skips the (method, episode) pairs
already there. At the end ``episodes.parquet``, ``summary.json`` and ``config.json`` are
written atomically; results do not depend on the number of workers.
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from sim.cache import Cache, atomic_write_bytes
from sim.config import json_safe, to_dict
from sim.episodes import PATH_SETTINGS, episode_set
from sim.metrics import SUCCESS_ACTIONS
from sim.provenance import provenance
from sim.sensing import ActuationConfig, SensingConfig
from sim.splits import resolve_buildings
from sim.world import WorldConfig

from . import methods as M
from .errors import RunError
from .metrics import bootstrap_info, paired_difference, summarize
from .worker import Worker, load_factory

SETTINGS: tuple[str, ...] = (*PATH_SETTINGS, "40-from-env")
"""The paper's memory settings; ``N-from-env`` for any N in 1..400 is accepted too."""
RUN_TASKS: tuple[str, ...] = ("path-following", "full-system", "long")
RUN_VERSION = "3"  # 3: ours runs behind its start-view calibration (sim.calibration)
ENV_SETTING = re.compile(r"^(\d+)-from-env$")
EXTRA_METHODS = (*M.EXTRA_PATH_METHODS, *M.perturbed_methods())
"""Opt-in path-following rows: ``ours-uncalibrated`` (the network of ``ours`` without its
start-view calibration) and ``NAME-perturbed`` for every path method (perturbed observations:
colour changes, small affine warps drawn once per episode; the registered images stay fixed)."""


def env_images(setting: str) -> int | None:
    """N of an ``N-from-env`` setting, else None."""
    m = ENV_SETTING.match(setting)
    return int(m.group(1)) if m else None


def check_setting(setting: str, task: str) -> None:
    n = env_images(setting)
    if setting not in SETTINGS and not (n is not None and 1 <= n <= 400):
        raise RunError(f"unknown setting {setting!r}; choose one of {', '.join(SETTINGS)} "
                       f"(or N-from-env with N in 1..400)")
    if task == "full-system" and n is None:
        raise RunError(f"--task full-system plans from environment images; setting {setting!r} is a "
                       f"path setting (use N-from-env, e.g. 40-from-env)")
    if task == "long" and setting in ("5-from-path", "10-from-path"):
        raise RunError(f"--task long has no {setting!r} references; use all-from-path or N-from-env")


def default_tasks(setting: str, task: str | None) -> tuple[str, ...]:
    """``--task`` -> the tasks to run: default path following, plus full system for env
    settings; ``all`` = every task that applies to the setting."""
    env = env_images(setting) is not None
    if task is None:
        return ("path-following", "full-system") if env else ("path-following",)
    if task == "all":
        return ("path-following", "full-system", "long") if env else ("path-following", "long")
    if task not in RUN_TASKS:
        raise RunError(f"unknown task {task!r}; choose one of {', '.join(RUN_TASKS)} or all")
    return (task,)


def _allowed_text(names) -> str:
    """The names a path task takes, with the perturbed rows as one pattern."""
    return ", ".join((*names, *M.EXTRA_PATH_METHODS, f"NAME{M.PERTURBED} for any of them"))


def resolve_methods(spec: str | None, task: str = "path-following", setting: str = "40-from-env",
                    checkpoints: Path | None = None, *, warn=print, selection: str = "val") -> list[str]:
    """Method names from ``--methods`` (comma-separated names or ``pkg.mod:factory``).
    Default: every named method of the task whose checkpoints exist (the others are named
    in one ``warn`` line); a method asked for by name whose checkpoint is missing is an
    error."""
    named = M.methods_for(task)
    allowed = (*named, *EXTRA_METHODS) if task != "full-system" else (*named, *M.EXTRA_FULL_METHODS)
    if not spec:
        missing = _missing(named, task, setting, checkpoints, selection)
        if missing:
            stems = sorted({str(p) for p in missing.values()})
            warn(f"{task}: skipping {', '.join(missing)} (no checkpoint {', '.join(stems)}; "
                 f"run `make checkpoints`)")
        return [m for m in named if m not in missing]
    out = []
    for m in (s.strip() for s in spec.split(",")):
        if not m:
            continue
        if m not in allowed and ":" not in m:
            raise RunError(f"unknown method {m!r} for {task}; choose from "
                           f"{_allowed_text(named) if task != 'full-system' else ', '.join(allowed)} "
                           f"or give a factory as pkg.module:function")
        if ":" in m:
            load_factory(m)
        out.append(m)
    if not out:
        raise RunError("--methods is empty")
    missing = _missing(out, task, setting, checkpoints, selection)
    if missing:
        m, stem = next(iter(missing.items()))
        raise RunError(f"method {m!r} needs checkpoint {stem} (.pt and .json), which is missing; "
                       f"run `make checkpoints` or set NAVCOMPARE_CHECKPOINTS")
    return out


def _missing(methods, task, setting, checkpoints, selection) -> dict[str, Path]:
    from learned.checkpoint import CheckpointError

    try:
        return M.missing_checkpoints(methods, task, setting, checkpoints, selection)
    except CheckpointError as e:  # a stale selection.json
        raise RunError(str(e)) from None


def split_methods(spec: str | None, tasks: tuple[str, ...]) -> dict[str, str | None]:
    """``--methods`` over several tasks: each name goes to the task it belongs to
    (full-system names to full-system, the others to the plan-given tasks); tasks left
    without a name are dropped. ``None`` (all methods) for every task."""
    if spec is None or len(tasks) == 1:
        return {t: spec for t in tasks}
    names = [m.strip() for m in spec.split(",") if m.strip()]
    out: dict[str, list[str]] = {t: [] for t in tasks}
    for m in names:
        full = M.is_full(m)
        if not full and m not in M.PATH_METHODS and m not in EXTRA_METHODS and ":" not in m:
            full_names = (*M.FULL_METHODS, *M.EXTRA_FULL_METHODS)
            allowed = f"{_allowed_text(M.PATH_METHODS)}, {', '.join(full_names)}"
            raise RunError(f"unknown method {m!r}; choose from {allowed} or give a factory as "
                           f"pkg.module:function")
        for t in tasks:
            if (t == "full-system") == full:
                out[t].append(m)
    return {t: ",".join(v) for t, v in out.items() if v}



PERTURBATIONS = ("episode", "step")


@dataclass(frozen=True)
class RunConfig:
    """One ``compare run`` of one task."""

    setting: str = "40-from-env"
    task: str = "path-following"
    methods: tuple[str, ...] = ("initial", "oracle", "open-loop", "classical", "classical-oracle-loc")
    episodes: int = 50
    split: str = "test"
    p_fail: float = 0.2
    seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)
    checkpoints: str | None = None
    """Checkpoint directory (None: ``$NAVCOMPARE_CHECKPOINTS`` or ``checkpoints/``)."""
    batched: bool = True
    """Evaluate the learned path-following rows in batches of episodes (the same lattice,
    noise draws and images as the environment; ``tests/compare`` checks they match the
    one-episode-at-a-time :class:`learned.policy.LearnedExecutor`)."""
    batch_size: int = 256
    vi_iterations: int | None = None
    """Full system: value-iteration steps K of the learned planner at planning time (None:
    the mapper-planner card's, as trained); the weights are the same."""
    perturbation: str = "episode"
    """The ``NAME-perturbed`` rows: one camera change per episode (``episode``, the paper's) or
    a new one before every step's observation (``step``; :class:`sim.env.PerturbObservation`)."""
    sensing: SensingConfig = field(default_factory=SensingConfig)
    """How the observations and the registered images are sensed (``--sensing``,
    :mod:`sim.sensing`): ``ideal`` (the paper's deterministic renders) or ``realistic``."""
    actuation: ActuationConfig = field(default_factory=ActuationConfig)
    """How actions move the robot (``--actuation``): ``lattice`` (the paper's) or ``drift``."""
    selection: str = "val"
    """Which of a policy's two checkpoints a setting serves (``--checkpoint-selection``, one of
    :data:`learned.catalog.SELECTIONS`): ``val`` (the base or the per-setting fine-tune, as
    the checkpoint directory's ``selection.json`` decided on val; the fine-tune where it is
    silent), ``fine-tune`` (the fine-tune whenever it exists) or ``base``."""

    def __post_init__(self) -> None:
        if self.task not in RUN_TASKS:
            raise RunError(f"unknown task {self.task!r}; choose one of {', '.join(RUN_TASKS)}")
        check_setting(self.setting, self.task)
        if not 1 <= self.episodes <= 100_000:
            raise RunError(f"--episodes {self.episodes} is out of range [1, 100000]")
        if not 0.0 <= self.p_fail <= 1.0:
            raise RunError(f"--p-fail {self.p_fail} is out of range [0, 1]")
        if not self.methods:
            raise RunError("no method to run")
        if self.vi_iterations is not None and not 1 <= self.vi_iterations <= 1000:
            raise RunError(f"--vi-iterations {self.vi_iterations} is out of range [1, 1000]")
        from learned.catalog import SELECTIONS

        if self.selection not in SELECTIONS:
            raise RunError(f"--checkpoint-selection {self.selection!r} is not one of {', '.join(SELECTIONS)}")
        if self.perturbation not in PERTURBATIONS:
            raise RunError(f"--perturbation {self.perturbation!r} is not one of {', '.join(PERTURBATIONS)}")
        resolve_buildings(self.split, 1, for_eval=True)


TIMING_COLUMNS: tuple[str, ...] = ("wall_s", "plan_s", "map_s", "executor_s", "step_ms")
"""The columns of ``episodes.parquet`` that are measured times: everything else is the same
bytes for the same seed."""


def _config_doc(cfg: RunConfig) -> dict:
    d = to_dict(cfg)
    if d.get("vi_iterations") is None:  # as trained: the card (its SHA-256 is in config.json) says K;
        d.pop("vi_iterations", None)  # runs from before the field resume as they were
    if d.get("perturbation") == "episode":  # the same: one camera change per episode
        d.pop("perturbation", None)
    if cfg.sensing == SensingConfig():  # the paper's renders: runs from before the field resume
        d.pop("sensing", None)
    if cfg.actuation == ActuationConfig():
        d.pop("actuation", None)
    if cfg.selection == "val":  # runs from before the field resume (their cards name what they loaded)
        d.pop("selection", None)
    d["run_version"] = RUN_VERSION
    return d


def _checkpoint_cards(cfg: RunConfig) -> dict:
    """Name, iterations and SHA-256 of every checkpoint the run loads (provenance)."""
    from learned.checkpoint import read_card

    out = {}
    ck = None if cfg.checkpoints is None else Path(cfg.checkpoints)
    for m in cfg.methods:
        for stem in M.checkpoints_needed(m, cfg.task, cfg.setting, ck, cfg.selection):
            c = read_card(stem)
            M.load_cached(stem)  # verifies sizes, hashes, class and config before anything is written
            out[stem.name] = {"path": str(stem), "iterations": c.get("iterations"),
                              "sha256": c.get("weights", {}).get("sha256"), "metrics": c.get("metrics")}
    if any("classical" in m for m in cfg.methods):
        out["classical"] = _classical_card(ck, cfg.sensing.realistic)
    return out


def _served(cfg: RunConfig) -> tuple[dict, list[str]]:
    """Which policy checkpoint each method runs at the run's setting: ``{method: {checkpoint,
    trained_on, note}}`` (``trained_on``: the card's reference setting and counts), and the
    one-line notes for those trained for another image count or setting family."""
    from learned.catalog import served_note, trained_references
    from learned.checkpoint import read_card

    out, notes = {}, []
    ck = None if cfg.checkpoints is None else Path(cfg.checkpoints)
    for m in cfg.methods:
        for stem in M.checkpoints_needed(m, cfg.task, cfg.setting, ck, cfg.selection):
            if not stem.name.startswith("policy-"):
                continue
            kind = stem.name.removeprefix("policy-").split("@")[0]
            family, counts = trained_references(read_card(stem))
            note = served_note(kind, cfg.setting, stem)
            out[m] = {"setting": cfg.setting, "checkpoint": stem.name,
                      "trained_on": {"family": family, "counts": None if counts is None else list(counts)},
                      "note": note}
            factory = _executor_factory(m, cfg.task)
            if getattr(factory, "calibrated", False):  # ours' start-view calibration, as served
                out[m]["start_view_calibration"] = M.runs_calibrated(factory, cfg.setting, ck, cfg.selection,
                                                                     cfg.sensing.realistic)
            if getattr(factory, "decided_window", False):  # ours' matched-pointer window, as served
                out[m]["pointer_match_ahead"] = M.served_options(factory, cfg.setting, ck, cfg.selection,
                                                                 cfg.sensing.realistic).get(
                    "pointer_match_ahead", "card")
            if note is not None:
                notes.append(f"{m}: {note}")
    return out, notes


def _executor_factory(method: str, task: str):
    """The executor factory a named row runs (its path method, or a full system's executor);
    None for a name without one."""
    try:
        if task in ("path-following", "long"):
            return M.path_factory(method)[0]
        return M.EXECUTORS.get(M.split_full(method)[1])
    except KeyError:
        return None


def _selection_record(cfg: RunConfig) -> dict:
    """How the run picked between each policy's base and fine-tune: the mode and, under ``val``,
    the selection file it read (path and SHA-256; None where the directory has none)."""
    import hashlib

    from learned.catalog import selection_path

    p = selection_path(cfg.checkpoints)
    if cfg.selection != "val" or not p.is_file():
        return {"mode": cfg.selection, "path": None, "sha256": None}
    return {"mode": cfg.selection, "path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest()}


def _classical_card(ck: Path | None, realistic: bool = False) -> dict:
    """The classical settings the run uses: the tuned card (path, SHA-256, chosen values) or the
    code's defaults; a card that does not match the code raises here, before anything is written."""
    import hashlib

    path = M.classical_card_path(ck, realistic)
    cfg = M.classical_config(ck, realistic)
    if not path.exists():
        return {"path": None, "sha256": None, "values": "defaults", "config": to_dict(cfg)}
    values = json.loads(path.read_text()).get("values")
    return {"path": str(path), "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "values": values,
            "config": to_dict(cfg)}


def stale_checkpoints(old_config: dict, cards: dict) -> list[str]:
    """Names of the checkpoints whose SHA-256 in a run's ``config.json`` differs from ``cards``
    (what the run would load now)."""
    before = old_config.get("checkpoints") or {}
    return sorted(n for n in set(before) | set(cards)
                  if (before.get(n) or {}).get("sha256") != (cards.get(n) or {}).get("sha256"))


def batched_methods(cfg: RunConfig) -> set[str]:
    """The rows ``run`` evaluates in batches (learned policies on a given plan, unperturbed
    observations). A calibrated policy's start-view calibration is the identity on ideal
    observations (the first equals the start view byte for byte), so its batch skips it; under
    realistic sensing or drift the batch renders every view live and calibrated rows run one
    episode at a time (``tests/compare`` checks the batch against the one-episode executor)."""
    if not cfg.batched or cfg.task not in ("path-following", "long"):
        return set()
    sensed = cfg.sensing.realistic or cfg.actuation.drift
    ck = None if cfg.checkpoints is None else Path(cfg.checkpoints)
    out = set()
    for m in cfg.methods:
        try:
            f, perturbed = M.path_factory(m)
        except KeyError:
            continue
        # sensed frames: the batch renders every view live as the environment does, but a
        # start-view calibration is no longer the identity, so calibrated rows run one by one
        if not perturbed and hasattr(f, "kind") and not (
                sensed and M.runs_calibrated(f, cfg.setting, ck, cfg.selection, cfg.sensing.realistic)):
            out.add(m)
    return out




# ----------------------------------------------------------------------------- the run
def run(cfg: RunConfig, out: Path, *, resume: bool = False, cache: Cache | None = None,
        progress: bool = True, workers: int = 1, executor: str = "local",
        address: str | None = None, warn: Callable[[str], None] | None = None) -> dict:
    """Run ``cfg`` into ``out`` with ``workers`` processes; returns the summary. ``warn``: where
    the one-line notes go (a method running a model trained for another image count; default
    stderr); ``config.json`` records them with the checkpoint each method ran
    (``checkpoint_served``).
    ``executor``: ``inprocess``, ``local`` (a process pool; one worker runs in this
    process) or ``ray`` (``address``: None for a local Ray instance, ``auto`` or
    ``HOST:PORT`` for a cluster); see :mod:`compare.executors`."""
    out = Path(out)
    cache = cache or Cache()
    if not 1 <= int(workers) <= 64:
        raise RunError(f"--workers {workers} is out of range [1, 64]")
    from .executors import check_executor

    try:  # before anything is written to ``out``
        check_executor(executor)
        if address is not None and executor != "ray":
            raise ValueError(f"--address {address!r} is for --executor ray only")
    except ValueError as err:
        raise RunError(str(err)) from None
    rows_path = out / "episodes.jsonl"
    conf_path = out / "config.json"
    doc = _config_doc(cfg)
    try:
        cards = _checkpoint_cards(cfg)
        served, notes = _served(cfg)
    except Exception as e:  # a corrupt card
        raise RunError(str(e).splitlines()[0]) from None
    if out.exists() and any(out.iterdir()):
        if not resume:
            raise RunError(f"--out {out} already holds files; pass --resume to continue that run "
                           f"or choose an empty directory")
        old = json.loads(conf_path.read_text()) if conf_path.exists() else None
        if old is None or old["config"] != json_safe(doc):
            raise RunError(f"--out {out} holds another run (its config.json differs); choose another "
                           f"directory")
        changed = stale_checkpoints(old, cards)
        if changed:
            raise RunError(f"--out {out} was run with other weights of {', '.join(changed)} (SHA-256 "
                           f"differs); choose another directory")
    out.mkdir(parents=True, exist_ok=True)
    for note in notes:  # a model trained for another N (or family) is never used silently
        (warn or (lambda msg: print(msg, file=sys.stderr)))(f"run: {note}")
    prov = {**provenance(), "checkpoints": cards, "checkpoint_selection": _selection_record(cfg),
            "checkpoint_served": served}
    atomic_write_bytes(conf_path, (json.dumps({"config": json_safe(doc), **json_safe(prov)}, indent=2)
                                   + "\n").encode())
    done: set[tuple[str, str]] = set()
    if rows_path.exists():
        good = []
        for line in rows_path.read_text().splitlines():
            try:
                r = json.loads(line)
                good.append(line)
                done.add((r["method"], r["episode_id"]))
            except json.JSONDecodeError:
                break  # a line cut by a crash: drop it and what follows
        rows_path.write_text("".join(x + "\n" for x in good))
    es = episode_set(cfg.split, cfg.task, cfg.episodes, world_config=cfg.world, cache=cache,
                     progress=progress).episodes
    batched = batched_methods(cfg)
    todo = [(e, [m for m in cfg.methods if (m, e.episode_id) not in done and m not in batched]) for e in es]
    todo = [(e, ms) for e, ms in todo if ms]
    chunks = []
    for m in sorted(batched):
        left = [e for e in es if (m, e.episode_id) not in done]
        chunks += [(m, left[i: i + cfg.batch_size]) for i in range(0, len(left), cfg.batch_size)]
    total = sum(len(ms) for _, ms in todo) + sum(len(c) for _, c in chunks)
    bar = tqdm(total=total, desc=f"run {cfg.task} {cfg.setting}", unit="ep", disable=not progress)
    with open(rows_path, "a") as f:
        def write(rows):
            for row in rows:
                f.write(json.dumps(json_safe(row)) + "\n")
            f.flush()
            bar.update(len(rows))

        # -- dispatch: batched learned rows here, then the per-episode shards on the executor
        # (compare/executors.py: inprocess, local pool, ray); rows are written as each finishes
        w = Worker(cfg, str(cache.root)) if chunks else None
        for m, c in chunks:
            write(w.batch(m, c))
        if todo:
            from .executors import make_executor

            n = 1 if executor == "local" and len(todo) <= 1 else int(workers)
            try:
                ex = make_executor(executor, cfg, str(cache.root), workers=n, address=address, worker=w)
            except ValueError as err:
                raise RunError(str(err)) from None
            with ex:
                for rows in ex.map(todo):
                    write(rows)
        # -- end dispatch
    bar.close()
    rows = [json.loads(x) for x in rows_path.read_text().splitlines()]
    return _finish(rows, cfg, out, prov)


REFERENCE = {"path-following": ("open-loop",), "long": ("open-loop",),
             "full-system": ("learned+open-loop", "gt-map+open-loop")}
"""The method each row's paired difference is taken against (the first present)."""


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
                                   d["collisions"], d["wall_s"], groups=d["building_seed"], seed=cfg.seed)
            methods[m]["errors"] = int((d["status"] != "ok").sum())
            if "map_s" in d and d["map_s"].notna().any():  # a classical executor's map, apart
                methods[m]["wall_map_s_per_episode"] = float(d["map_s"].fillna(0.0).mean())
                methods[m]["wall_executor_s_per_episode"] = float(d["executor_s"].mean())
            if "plan_ok" in d and d["plan_ok"].notna().all():
                methods[m]["plan_failures"] = int((~d["plan_ok"].astype(bool)).sum())
    ref = next((r for r in REFERENCE[cfg.task] if r in methods), None)
    if ref:
        r = df[df["method"] == ref].set_index("episode_id")
        a, where = r["success"], r["building_seed"]
        for m in methods:
            if m != ref:
                b = df[df["method"] == m].set_index("episode_id")["success"].reindex(a.index)
                if b.notna().all():
                    methods[m]["vs_reference"] = {"reference": ref, **paired_difference(
                        b.astype(float), a.astype(float), groups=where, seed=cfg.seed)}
    summary = {"setting": cfg.setting, "task": cfg.task, "split": cfg.split,
               "sensing": json_safe(to_dict(cfg.sensing)), "actuation": json_safe(to_dict(cfg.actuation)),
               "episodes": int(df["episode_id"].nunique()),
               "bootstrap": bootstrap_info(df["building_seed"]),
               "config": json_safe(_config_doc(cfg)),
               "versions": prov["versions"], "git_commit": prov["git_commit"], "methods": methods}
    atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    return summary


def table(summary: dict) -> str:
    """The terminal table of a summary."""
    lines = [f"{summary['task']} / {summary['setting']} / {summary['split']}: {summary['episodes']} episodes",
             f"{'method':<28} {'mean':>6} {'p75':>5} {'success':>8} {'95% CI':>15} {'SPL':>6} {'coll':>5}"]
    for m, s in summary["methods"].items():
        lo, hi = s["success_ci95"]
        lines.append(f"{m:<28} {s['mean_distance']:6.2f} {s['p75_distance']:5.1f} "
                     f"{100 * s['success_rate']:7.1f}% [{100 * lo:5.1f}, {100 * hi:5.1f}] "
                     f"{s['spl']:6.3f} {s['collisions']:5.2f}")
    return "\n".join(lines)
