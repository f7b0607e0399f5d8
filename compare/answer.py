"""``compare answer``: every sweep of the suite's answer (issue 43) into one directory, resumable.

Where sparse views break geometry and where learning wins, measured: path following against
the registered images, the texture richness, its repetition and the forward-failure rate;
images sweeps at lower texture richnesses for the images x texture map; the planners' plan
success without noise (the planning sweep) and the full systems' success with noise (the
full-system sweep) against the images; and one full-system run with each pipeline's oracle
substitutions for the stage attribution (:mod:`compare.attribution`). Each goes to
``OUT/NAME`` (a ``compare sweep`` or ``compare run`` directory, resumed where it stopped) and
``OUT/answer.json`` indexes them with the resolved config, versions and commit, ``OUT/cost.json``
holds what each side cost (:mod:`compare.cost`);
``compare report OUT --out DIR`` renders the "Where learning wins" section from them.

Which executor each planner's full system runs with is decided on **val** (``executors="val"``:
the full-system grid at 40-from-env on val, the executor with the highest success per planner,
a tie going to the planner's own pipeline's executor) before anything runs on the split; the
decision and its run are recorded."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sim.cache import Cache, atomic_write_bytes
from sim.config import ConfigError, check_choice, check_range, json_safe, to_dict
from sim.metrics import SUCCESS_ACTIONS
from sim.provenance import provenance
from sim.splits import SplitError, resolve_buildings

from . import methods as M
from .attribution import chain_methods
from .errors import SweepError

PLANNERS: tuple[str, ...] = ("learned", "learned-paper", "classical", "classical-rgbd")
"""The planners whose full systems the answer compares (issue 43)."""
OWN_EXECUTOR: dict[str, str] = {"learned": "ours", "learned-paper": "ours-paper", "classical": "classical",
                                "classical-rgbd": "classical"}
"""Each planner's own pipeline's executor: what serves without a val decision, and a tie."""


def _check_values(owner: str, name: str, values, lo: float, hi: float, integer: bool = False) -> None:
    if not values:
        raise ConfigError(f"{owner}.{name} is empty; give at least one value")
    for v in values:
        check_range(owner, name, v, lo, hi, integer=integer)


@dataclass(frozen=True)
class AnswerConfig:
    """The sweeps ``compare answer`` runs (defaults: issue 43's list)."""

    split: str = "test"
    """Buildings the sweeps run on: test, val or seeds:A-B."""
    images: tuple[int, ...] = (5, 10, 20, 40, 80, 160)
    """Registered-image counts of the images sweeps, each in [1, 400]."""
    image_episodes: int = 200
    """Episodes per image count (path following, planning, full system), in [1, 100000]."""
    texture_richness: tuple[float, ...] = (1.0, 0.5, 0.25, 0.0)
    """Texture richnesses of the texture sweep (at 40 images), each in [0, 1]."""
    texture_repetition: tuple[float, ...] = (0.0, 0.5, 1.0)
    """Texture repetitions of the repetition sweep (at 40 images), each in [0, 1]."""
    p_fail: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3)
    """Forward-failure rates of the noise sweep (at 40 images), each in [0, 1]."""
    axis_episodes: int = 100
    """Episodes per value of the texture, repetition and noise sweeps, in [1, 100000]."""
    map_textures: tuple[float, ...] = (0.5, 0.25, 0.0)
    """Texture richnesses of the images sweeps beside the default one (the images x texture map),
    each in [0, 1]; () for none."""
    map_episodes: int = 100
    """Episodes per image count of those sweeps, in [1, 100000]."""
    path_methods: tuple[str, ...] = ("classical", "classical-oracle-loc", "ours", "ours-paper", "gru",
                                     "open-loop", "oracle")
    """Path-following methods of the sweeps (the map's sweeps run ``ours`` and ``classical``)."""
    executors: str = "val"
    """The full systems' executors: ``val`` (each planner's best executor on val, decided first)
    or ``own`` (each planner's own pipeline's: :data:`OWN_EXECUTOR`)."""
    val_episodes: int = 200
    """Val episodes of the executor decision, in [1, 100000]."""
    attribution_episodes: int = 200
    """Episodes of the stage-attribution run (40-from-env), in [1, 100000]; 0 for none."""
    sensing: str = "ideal"
    """ideal or realistic (:data:`sim.sensing.SENSING_PRESETS`)."""
    actuation: str = "lattice"
    """lattice or drift (:data:`sim.sensing.ACTUATION_PRESETS`)."""
    seed: int = 0
    """Root seed of every sweep and run, in [0, 2**31 - 1]."""

    def __post_init__(self) -> None:
        from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

        o = "AnswerConfig"
        _check_values(o, "images", self.images, 1, 400, integer=True)
        for name in ("texture_richness", "texture_repetition", "p_fail"):
            _check_values(o, name, getattr(self, name), 0.0, 1.0)
        for v in self.map_textures:
            check_range(o, "map_textures", v, 0.0, 1.0)
        for name in ("image_episodes", "axis_episodes", "map_episodes", "val_episodes"):
            check_range(o, name, getattr(self, name), 1, 100_000, integer=True)
        check_range(o, "attribution_episodes", self.attribution_episodes, 0, 100_000, integer=True)
        check_choice(o, "executors", self.executors, ("val", "own"))
        check_choice(o, "sensing", self.sensing, tuple(SENSING_PRESETS))
        check_choice(o, "actuation", self.actuation, tuple(ACTUATION_PRESETS))
        check_range(o, "seed", self.seed, 0, 2**31 - 1, integer=True)
        try:
            resolve_buildings(self.split, 1, for_eval=True)
        except SplitError as e:
            raise ConfigError(f"AnswerConfig.split: {e}") from None
        if not self.path_methods:
            raise ConfigError("AnswerConfig.path_methods is empty; give at least one method")


def _csv(values) -> str:
    return ",".join(str(v) for v in values)


def plan(cfg: AnswerConfig, full_methods: tuple[str, ...]) -> list[tuple[str, str, dict[str, Any]]]:
    """``[(name, kind, keywords)]``: every sweep (kind: a ``compare sweep`` kind; keywords of
    :func:`compare.sweep.sweep`) and the attribution run (kind ``run``), in running order."""
    common = dict(split=cfg.split, seed=cfg.seed, sensing=cfg.sensing)
    pf = dict(common, actuation=cfg.actuation)
    out = [("path-following-images", "path-following",
            dict(pf, images=_csv(cfg.images), methods=_csv(cfg.path_methods), episodes=cfg.image_episodes)),
           ("path-following-texture-richness", "path-following",
            dict(pf, images="40", texture_richness=_csv(cfg.texture_richness), methods=_csv(cfg.path_methods),
                 episodes=cfg.axis_episodes)),
           ("path-following-texture-repetition", "path-following",
            dict(pf, images="40", texture_repetition=_csv(cfg.texture_repetition),
                 methods=_csv(cfg.path_methods), episodes=cfg.axis_episodes)),
           ("path-following-p-fail", "path-following",
            dict(pf, images="40", p_fail=_csv(cfg.p_fail), methods=_csv(cfg.path_methods),
                 episodes=cfg.axis_episodes))]
    out += [(f"path-following-images-texture-{t:g}", "path-following",
             dict(pf, images=_csv(cfg.images), texture_richness=str(t), methods="ours,classical",
                  episodes=cfg.map_episodes)) for t in cfg.map_textures]
    out += [("planning-images", "planning",
             dict(common, images=_csv(cfg.images), episodes=cfg.image_episodes,
                  methods="learned,learned-paper,classical,classical-rgbd,gt-map")),
            ("full-system-images", "full-system",
             dict(pf, images=_csv(cfg.images), methods=_csv(full_methods), episodes=cfg.image_episodes))]
    if cfg.attribution_episodes:
        out.append(("attribution-40-from-env", "run", dict(episodes=cfg.attribution_episodes)))
    return out


def _run_config(cfg: AnswerConfig, *, split: str, episodes: int, methods, checkpoints):
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    from .run import RunConfig

    return RunConfig(setting="40-from-env", task="full-system", methods=tuple(methods), episodes=episodes,
                     split=split, seed=cfg.seed, sensing=SENSING_PRESETS[cfg.sensing],
                     actuation=ACTUATION_PRESETS[cfg.actuation],
                     checkpoints=None if checkpoints is None else str(checkpoints))


def decide_executors(cfg: AnswerConfig, out: Path, *, checkpoints=None, cache=None,
                     progress: bool = True) -> dict[str, Any]:
    """Each planner's full-system row: under ``executors="val"`` the grid's executor with the
    highest val success at 40-from-env (``OUT/val-executors``, a ``compare run`` on val; a tie
    goes to :data:`OWN_EXECUTOR`), else its own pipeline's. Returns ``{"rows", "rule",
    "val_success"?, "run"?}``."""
    import pandas as pd

    from .run import run

    if cfg.executors == "own":
        return {"rule": "each planner's own pipeline's executor",
                "rows": [f"{p}+{OWN_EXECUTOR[p]}" for p in PLANNERS]}
    cands = {p: [m for m in M.FULL_METHODS if m != M.NO_NOISE and M.split_full(m)[0] == p] for p in PLANNERS}
    d = out / "val-executors"
    every = [m for ms in cands.values() for m in ms]
    run(_run_config(cfg, split="val", episodes=cfg.val_episodes, methods=every, checkpoints=checkpoints), d,
        resume=True, cache=cache, progress=progress)
    df = pd.read_parquet(d / "episodes.parquet", columns=["method", "final_distance"])
    succ = {m: float((g["final_distance"] <= SUCCESS_ACTIONS).mean()) for m, g in df.groupby("method")}
    rows = []
    for p, ms in cands.items():
        own = f"{p}+{OWN_EXECUTOR[p]}"
        rows.append(max(ms, key=lambda m: (succ.get(m, -1.0), m == own)))
    return {"rule": "each planner's executor with the highest val success at 40-from-env (a tie: its own "
                    "pipeline's)", "rows": rows, "val_success": succ, "run": str(d)}


def answer(cfg: AnswerConfig, out: str | Path, *, checkpoints=None, cache: Cache | None = None,
           progress: bool = True, only: tuple[str, ...] | None = None, log=print) -> dict[str, Any]:
    """Run :func:`plan` into ``out`` (each item resumed; a finished sweep is kept) and write
    ``answer.json``; returns it. ``only``: the names of the items to run (the others are left as
    they are)."""
    from .run import RunError, run
    from .sweep import sweep

    out = Path(out)
    cache = cache or Cache()
    prov = provenance()
    names = [n for n, _, _ in plan(cfg, ())]
    if only is not None:
        bad = [n for n in only if n not in names]
        if bad:
            raise SweepError(f"unknown answer item {bad[0]!r}; choose from {', '.join(names)}")
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "answer.json"
    prev = json.loads(index_path.read_text()) if index_path.is_file() else {}
    if prev and prev.get("config") != json_safe(to_dict(cfg)):
        raise SweepError(f"{out} holds an answer of another config (answer.json); choose another directory")
    try:
        execs = decide_executors(cfg, out, checkpoints=checkpoints, cache=cache, progress=progress)
    except RunError as e:
        raise SweepError(f"deciding the executors on val: {e}") from None
    items = {**(prev.get("items") or {})}
    times_path = out / "timings.json"
    times = json.loads(times_path.read_text()) if times_path.is_file() else {}
    for name, kind, kw in plan(cfg, tuple(execs["rows"])):
        if only is not None and name not in only:
            continue
        d = out / name
        t0 = time.perf_counter()
        if kind == "run":
            try:
                run(_run_config(cfg, split=cfg.split, episodes=kw["episodes"], methods=chain_methods(),
                                checkpoints=checkpoints), d, resume=True, cache=cache, progress=progress)
            except RunError as e:
                raise SweepError(f"{name}: {e}") from None
        elif (d / "sweep.json").is_file() and kind not in ("path-following", "full-system"):
            log(f"answer: {name} is finished; kept")
        else:
            sweep(kind, out=d, cache=cache, checkpoints=checkpoints, progress=progress, **kw)
        items[name] = {"kind": kind, "dir": name, "arguments": kw}
        times[name] = times.get(name, 0.0) + time.perf_counter() - t0  # apart: same seed, same bytes
        doc = json_safe({"format": "navcompare-answer/1", "config": to_dict(cfg), "executors": execs,
                         "items": items, "versions": prov["versions"], "git_commit": prov["git_commit"]})
        atomic_write_bytes(index_path, (json.dumps(doc, indent=2) + "\n").encode())
        atomic_write_bytes(times_path, (json.dumps(times, indent=2) + "\n").encode())
        log(f"answer: {name} done ({time.perf_counter() - t0:.0f} s)")
    _write_cost(cfg, out, checkpoints)
    return json.loads(index_path.read_text()) if index_path.is_file() else {}


def _write_cost(cfg: AnswerConfig, out: Path, checkpoints) -> None:
    """``OUT/cost.json``: the training and tuning cost of the models the answer ran
    (:func:`compare.cost.training_cost`) and the seconds an episode took per method at each image
    count of the path-following images sweep. Wall times: not part of ``answer.json``."""
    from .cost import eval_compute, training_cost

    runs = {f"{n} images": out / "path-following-images" / "runs" / f"images={n}" / "episodes.parquet"
            for n in cfg.images}
    doc = json_safe({"training": training_cost(checkpoints), "eval_seconds_per_episode": eval_compute(runs)})
    atomic_write_bytes(out / "cost.json", (json.dumps(doc, indent=2) + "\n").encode())


SHIP_DROP_COLUMNS: tuple[str, ...] = ("trajectory",)
"""Episode columns a shipped run leaves out (the states of every step: most of the bytes)."""


def ship(out: str | Path, dest: str | Path) -> dict[str, Any]:
    """Copy the finished answer in ``out`` to ``dest`` in the form that ships in ``bench/answer``:
    its records (``answer.json``, ``cost.json``, ``timings.json``), each sweep's ``sweep.json``
    (means, intervals, counters and every pair's crossover: all that the report reads) and
    ``config.json`` without its per-value runs, and each run's ``summary.json``, ``config.json``
    and episodes without :data:`SHIP_DROP_COLUMNS`. ``compare report dest`` gives the same "Where
    learning wins" section as ``compare report out``. Refuses, writing nothing, an answer with an
    item not finished; ``dest`` is replaced as a whole (written beside it, then renamed)."""
    import shutil

    import pandas as pd

    out, dest = Path(out), Path(dest)
    try:
        doc = json.loads((out / "answer.json").read_text())
        cfg = AnswerConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc["config"].items()})
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SweepError(f"{out}: no answer to ship ({e}); run compare answer --out {out} first") from None
    planned = [(n, k) for n, k, _ in plan(cfg, tuple(doc["executors"]["rows"]))]
    done = {n: (out / n / ("summary.json" if k == "run" else "sweep.json")).is_file() for n, k in planned}
    missing = [n for n, ok in done.items() if not ok or n not in doc.get("items", {})]
    if missing:
        raise SweepError(f"{out}: not finished: {', '.join(missing)}; run the same compare answer command "
                         f"without --ship to finish it")
    tmp = dest.parent / f".{dest.name}.shipping"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for f in ("answer.json", "cost.json", "timings.json"):
        if (out / f).is_file():
            shutil.copy2(out / f, tmp / f)
    runs = [n for n, k in planned if k == "run"] + [doc["executors"]["run"]] * (cfg.executors == "val")
    for name in [n for n, k in planned if k != "run"]:
        (tmp / name).mkdir()
        for f in ("sweep.json", "config.json", "timings.json"):
            if (out / name / f).is_file():
                shutil.copy2(out / name / f, tmp / name / f)
    for rel in runs:
        src = out / Path(rel).name
        (tmp / src.name).mkdir()
        for f in ("summary.json", "config.json"):
            if (src / f).is_file():
                shutil.copy2(src / f, tmp / src.name / f)
        eps = pd.read_parquet(src / "episodes.parquet")
        eps.drop(columns=[c for c in SHIP_DROP_COLUMNS if c in eps.columns]).to_parquet(
            tmp / src.name / "episodes.parquet", index=False)
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return {"items": len(planned), "runs": len(runs),
            "bytes": sum(p.stat().st_size for p in dest.rglob("*") if p.is_file())}
