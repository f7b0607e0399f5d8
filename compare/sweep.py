"""``compare sweep``: the paper's factored experiments as curves against one swept axis.

    compare sweep {mapping,planning,localization,path-following} --images 5,10,20,40,80,160
                  [--p-fail 0.0,0.1,0.2,0.3] [--texture-richness 1.0,0.5,0.0]
                  [--methods ...] [--split test|val|seeds:A-B] [--episodes N] [--seed S] --out DIR

Exactly one axis is swept: the number of registered images by default; ``--p-fail`` or
``--texture-richness`` with several values (path following only) instead. Every method
meets the same held-out episodes (``sim.episodes.episode_set``) and the same registered
images; image sets are nested (the first ``n`` of the episode's references).

Image counts above the episodes' stored 80 references (``EpisodeConfig.max_images``) draw
the area tasks' episodes with that many references instead (same areas, other references).

* **mapping** (task ``mapping``, 32 m areas): free-space average precision of
  ``learned`` (the ``mapper-free-space`` checkpoint), ``classical`` (SfM points ->
  occupancy) and ``classical-rgbd`` (rendered depth of the same poses -> occupancy).
  All three are scored on one evaluation grid over the episode's area
  (:attr:`SweepConfig.eval_cell_m` cells): a method's score of a cell is the mean of its
  free-space probability over the 5 cm samples in it (0.5 where it has no map), the label
  is "more than half of the cell's 5 cm samples are ``lattice.traversable``" (the ground
  truth of :func:`classical.occupancy.free_space_ap` and of the mapper's training target).
* **planning** (task ``mapping-planning``, 16 m areas, goals up to 20 actions): open-loop
  plan success without noise: a plan from ``n`` images is executed on the true lattice
  from the episode's start; success = final geodesic distance <= ``SUCCESS_ACTIONS``.
  ``learned`` (``mapper-planner``: learned map + value iteration read-off),
  ``classical`` (SfM occupancy + OMPL), ``gt-map`` (the lattice's optimal plan: the
  upper bound, always 1).
* **localization** (task ``localization``): average precision of the near/far decision
  for the episode's ``(theta, phi, near)`` pairs: ``learned`` (``synthesizer-
  localization``: synthesized feature at theta vs the real feature of phi's image) and
  ``sift`` (for each of the :attr:`SweepConfig.sift_candidates` reference images nearest
  to theta, the SIFT matches with phi's image consistent with the epipolar geometry of
  the reference pose and the hypothesis "phi's image was taken at theta"; the best count
  is the score). ``localization_maps.npz`` adds per-node maps for one episode.
* **path-following**: success rate from :func:`compare.run.run` per axis value (setting
  ``"<n>-from-env"``), each run stored under ``DIR/runs/<axis>=<value>/``.

Output: ``DIR/sweep.json`` (same seed, same bytes: no wall times in it; they go to
``DIR/timings.json``), ``DIR/figures/<sweep>.png`` and ``.pdf``, ``DIR/config.json``
(written first: a later run into the same DIR must be the same sweep). A learned method
without its checkpoint gets null values and a ``skipped`` reason; a corrupt checkpoint
is refused (:class:`compare.cli.UsageError`) before anything is written.
"""

from __future__ import annotations

import io
import json
import math
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache, atomic_write_bytes
from sim.config import ConfigError, json_safe, to_dict
from sim.metrics import SUCCESS_ACTIONS, average_precision
from sim.provenance import provenance
from sim.splits import SplitError, resolve_buildings

from .metrics import bootstrap_ci

SWEEP_VERSION = "1"
SWEEPS: tuple[str, ...] = ("mapping", "planning", "localization", "path-following")
TASK: dict[str, str] = {"mapping": "mapping", "planning": "mapping-planning",
                        "localization": "localization", "path-following": "path-following"}
METRIC: dict[str, str] = {"mapping": "free_space_ap", "planning": "plan_success",
                          "localization": "localization_ap", "path-following": "success_rate"}
#: the methods of each sweep (path following also takes any ``compare run`` method)
METHODS: dict[str, tuple[str, ...]] = {
    "mapping": ("learned", "classical", "classical-rgbd"),
    "planning": ("learned", "classical", "gt-map"),
    "localization": ("learned", "sift"),
    "path-following": ("ours", "classical", "open-loop"),
}
#: (reference = learned, challenger = classical) of each sweep's crossover
CROSSOVER: dict[str, tuple[str, str]] = {"mapping": ("learned", "classical"),
                                         "planning": ("learned", "classical"),
                                         "localization": ("learned", "sift"),
                                         "path-following": ("ours", "classical")}
#: checkpoint of each learned method (path-following policies: ``policy-KIND``)
CHECKPOINT: dict[tuple[str, str], str] = {("mapping", "learned"): "mapper-free-space",
                                          ("planning", "learned"): "mapper-planner",
                                          ("localization", "learned"): "synthesizer-localization"}
#: the rows whose stage diagnostics the figure's second panel shows
CLASSICAL_ROWS: tuple[str, ...] = ("classical", "classical-rgbd", "classical-oracle-loc", "sift")
DEFAULT_IMAGES: tuple[int, ...] = (5, 10, 20, 40, 80, 160)
#: images when another axis is swept (path following)
FIXED_IMAGES = 40
#: episodes per value: each default sweep takes 1.5-4 minutes on the 2-core machine (test building)
DEFAULT_EPISODES: dict[str, int] = {"mapping": 3, "planning": 6, "localization": 4, "path-following": 4}
DEFAULT_P_FAIL = 0.2
MAX_IMAGES = 400
AXES: tuple[str, ...] = ("images", "p_fail", "texture_richness")


def _usage(msg: str) -> Exception:
    from .cli import UsageError  # the cli imports this module lazily: no cycle at import time

    return UsageError(msg)


@dataclass(frozen=True)
class SweepConfig:
    """One sweep, resolved (recorded in ``sweep.json`` and ``config.json``)."""

    sweep: str
    """mapping, planning, localization or path-following."""
    axis: str
    """The swept axis: images, p_fail or texture_richness."""
    values: tuple[float, ...]
    """The axis values, ascending."""
    images: tuple[int, ...]
    """Registered images per value (one value when another axis is swept)."""
    p_fail: tuple[float, ...] = (DEFAULT_P_FAIL,)
    """Forward failure rate(s) (path following)."""
    texture_richness: tuple[float, ...] | None = None
    """Texture richness(es) of the buildings (path following); None: the generator default."""
    methods: tuple[str, ...] = ()
    """Methods compared."""
    split: str = "test"
    """Held-out buildings: val, test or seeds:A-B."""
    episodes: int = 3
    """Episodes per axis value (the same episodes for every value)."""
    seed: int = 0
    """Root seed: the bootstrap intervals and ``compare run``'s seed (episodes, images and noise
    draws are fixed by the split and the episode index)."""
    eval_cell_m: float = 0.5
    """Mapping: side of the evaluation grid's cells (metres)."""
    sift_candidates: int = 3
    """Localization: reference images nearest to theta that the SIFT baseline tries."""
    sift_max_dist_m: float = 6.0
    """Localization: a reference farther than this from theta (or turned more than 90 deg
    from it) is no SIFT candidate."""
    maps_images: int = 0
    """Localization maps: reference images used (0: the largest value <= 40, else the smallest)."""
    checkpoints: dict[str, Any] = field(default_factory=dict)
    """Learned methods: checkpoint name, weights SHA-256 and iterations (from the cards)."""


# ----------------------------------------------------------------------------- input
def _parse_list(name: str, spec, kind: type, lo: float, hi: float) -> tuple | None:
    """``"5,10"`` (or a sequence) -> a tuple of ``kind`` in ``[lo, hi]``; None if ``spec`` is None."""
    if spec is None:
        return None
    parts = [s.strip() for s in spec.split(",")] if isinstance(spec, str) else list(spec)
    what = "integers" if kind is int else "numbers"
    allowed = f"comma-separated {what} in [{lo:g}, {hi:g}]"
    if not parts or any(p == "" for p in parts):
        raise _usage(f"{name} {spec!r} is empty or has an empty item; give {allowed}")
    out = []
    for p in parts:
        try:
            if kind is int:
                if isinstance(p, bool) or (isinstance(p, float) and not p.is_integer()):
                    raise ValueError
                v = int(p) if not isinstance(p, str) else int(p, 10)
            else:
                if isinstance(p, bool):
                    raise ValueError
                v = float(p)
        except (TypeError, ValueError):
            raise _usage(f"{name} item {p!r} is not {'an integer' if kind is int else 'a number'}; "
                         f"give {allowed}") from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise _usage(f"{name} value {p} is out of range; give {allowed}")
        out.append(v)
    if len(set(out)) != len(out):
        raise _usage(f"{name} {spec!r} repeats a value; give {allowed}, each once")
    return tuple(sorted(out))


def _load_checked(stem: Path, name: str | None = None) -> tuple[Any, dict]:
    """The model and card of an existing checkpoint (once per process: :func:`compare.methods.
    load_cached`); a corrupt or partial checkpoint -> UsageError (one line)."""
    from learned.checkpoint import CheckpointError

    from . import methods as M

    try:
        return M.load_cached(stem, name)
    except (CheckpointError, OSError, ValueError, RuntimeError) as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise _usage(f"checkpoint {stem}: {first}") from None


def _missing(stem: Path) -> bool:
    """Neither file of the checkpoint is there (one without the other is corrupt, not missing)."""
    from learned.checkpoint import checkpoint_paths

    w, c, _ = checkpoint_paths(stem)
    return not w.exists() and not c.exists()


def _card_entry(stem: Path, card: dict) -> dict:
    return {"name": stem.name, "sha256": (card.get("weights") or {}).get("sha256"),
            "iterations": card.get("iterations")}


def _world_config(texture: float | None):
    from sim.world import WorldConfig

    cfg = WorldConfig()
    if texture is not None:
        cfg = replace(cfg, building=replace(cfg.building, texture_richness=float(texture)))
    return cfg


def _episode_config(cfg: SweepConfig):
    from sim.episodes import EpisodeConfig

    d = EpisodeConfig()
    if cfg.sweep == "path-following":
        return d
    return replace(d, max_images=max(d.max_images, max(cfg.images)))


def _resolve(kind, images, p_fail, texture_richness, split, episodes, seed, methods, checkpoints):
    """Validate everything (nothing is written before this returns); returns
    ``(config, models, skipped, run_configs)``."""
    if kind not in SWEEPS:
        raise _usage(f"unknown sweep {kind!r}; choose one of {', '.join(SWEEPS)}")
    imgs = _parse_list("--images", images, int, 1, MAX_IMAGES)
    pf = _parse_list("--p-fail", p_fail, float, 0.0, 1.0)
    tr = _parse_list("--texture-richness", texture_richness, float, 0.0, 1.0)
    if kind != "path-following":
        for name, v in (("--p-fail", pf), ("--texture-richness", tr)):
            if v is not None:
                raise _usage(f"{name} applies to the path-following sweep only, not {kind!r}")
    multi = [n for n, v in (("--images", imgs), ("--p-fail", pf), ("--texture-richness", tr))
             if v is not None and len(v) > 1]
    if len(multi) > 1:
        raise _usage(f"{' and '.join(multi)} both have several values; sweep one axis at a time "
                     f"(give the others one value)")
    if multi == ["--p-fail"]:
        axis, values = "p_fail", pf
    elif multi == ["--texture-richness"]:
        axis, values = "texture_richness", tr
    else:
        axis = "images"
    if imgs is None:
        imgs = DEFAULT_IMAGES if axis == "images" else (FIXED_IMAGES,)
    if axis == "images":
        values = imgs
    if pf is None:
        pf = (DEFAULT_P_FAIL,)
    if isinstance(episodes, bool) or not isinstance(episodes, int | None) or not (
            episodes is None or 1 <= episodes <= 100_000):
        raise _usage(f"--episodes {episodes!r} must be an integer in [1, 100000]")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
        raise _usage(f"--seed {seed!r} must be an integer in [0, {2**31 - 1}]")
    try:
        resolve_buildings(split, 1, for_eval=True)
    except SplitError as e:
        raise _usage(f"--split: {e}") from None
    n_eps = DEFAULT_EPISODES[kind] if episodes is None else episodes

    # methods
    if methods is None:
        meths = list(METHODS[kind])
    else:
        meths = [m.strip() for m in (methods.split(",") if isinstance(methods, str) else methods)]
        if not meths or any(not m for m in meths):
            raise _usage(f"--methods {methods!r} is empty or has an empty item")
        if len(set(meths)) != len(meths):
            raise _usage(f"--methods {methods!r} repeats a method")
    models: dict[str, Any] = {}
    skipped: dict[str, str] = {}
    cards: dict[str, Any] = {}
    ck = None if checkpoints is None else Path(checkpoints)
    if kind == "path-following":
        from . import methods as M
        from .run import EXTRA_METHODS

        allowed = (*M.methods_for("path-following"), *EXTRA_METHODS)
        bad = [m for m in meths if m not in allowed and ":" not in m]
        if bad:
            raise _usage(f"unknown method {bad[0]!r} for the path-following sweep; choose from "
                         f"{', '.join(allowed)} or give a factory as pkg.module:function")
    else:
        bad = [m for m in meths if m not in METHODS[kind]]
        if bad:
            raise _usage(f"unknown method {bad[0]!r} for the {kind} sweep; choose from "
                         f"{', '.join(METHODS[kind])}")
        from learned.pretrained import checkpoint_path

        for m in meths:
            name = CHECKPOINT.get((kind, m))
            if name is None:
                continue
            stem = checkpoint_path(name, ck)
            if _missing(stem):
                skipped[m] = f"no checkpoint {name} in {stem.parent} (run `make checkpoints`)"
                continue
            models[m], card = _load_checked(stem, name)
            cards[m] = _card_entry(stem, card)
    cfg = SweepConfig(sweep=kind, axis=axis, values=tuple(values), images=tuple(imgs), p_fail=tuple(pf),
                      texture_richness=tr, methods=tuple(meths), split=split, episodes=n_eps, seed=seed)
    run_cfgs: list[Any] = []
    if kind == "path-following":
        from . import methods as M
        from .run import RunConfig, RunError

        for v in cfg.values:
            n, p, t = _point(cfg, v)
            setting = f"{n}-from-env"
            here = []
            for m in meths:
                stems = M.checkpoints_needed(m, "path-following", setting, ck) if ":" not in m else []
                gone = next((st for st in stems if _missing(st)), None)
                if gone is not None:
                    skipped.setdefault(m, f"no checkpoint {gone.name} in {gone.parent} "
                                          f"(run `make checkpoints`)")
                    continue
                for st in stems:
                    cards.setdefault(m, _card_entry(st, _load_checked(st)[1]))
                here.append(m)
            if not here:
                raise _usage(f"no method left to run at {axis} = {_fmt(v)}: "
                             + "; ".join(f"{m}: {w}" for m, w in skipped.items()))
            try:
                run_cfgs.append(RunConfig(setting=setting, task="path-following", methods=tuple(here),
                                          episodes=n_eps, split=split, p_fail=p, seed=seed,
                                          world=_world_config(t),
                                          checkpoints=None if ck is None else str(ck)))
            except (RunError, ConfigError) as e:
                raise _usage(f"path-following at {axis} = {_fmt(v)}: {e}") from None
    cfg = replace(cfg, checkpoints=cards)
    return cfg, models, skipped, run_cfgs


def _point(cfg: SweepConfig, v) -> tuple[int, float, float | None]:
    """``(images, p_fail, texture_richness)`` at axis value ``v``."""
    n = int(v) if cfg.axis == "images" else cfg.images[0]
    p = float(v) if cfg.axis == "p_fail" else cfg.p_fail[0]
    t = float(v) if cfg.axis == "texture_richness" else (
        None if cfg.texture_richness is None else cfg.texture_richness[0])
    return n, p, t


def _fmt(v) -> str:
    return str(v) if isinstance(v, int | np.integer) else format(float(v), "g")


def _config_doc(cfg: SweepConfig) -> dict:
    d = to_dict(cfg)
    d["sweep_version"] = SWEEP_VERSION
    d["task"] = TASK[cfg.sweep]
    d["metric"] = METRIC[cfg.sweep]
    if cfg.sweep != "path-following":
        d["episode_config"] = to_dict(_episode_config(cfg))
        d["classical"] = to_dict(_classical_config())
    d["world"] = to_dict(_world_config(None if cfg.texture_richness is None or cfg.axis == "texture_richness"
                                       else cfg.texture_richness[0]))
    d["success_actions"] = SUCCESS_ACTIONS
    return json_safe(d)


def _classical_config(source: str = "sfm"):
    """The classical pipeline's settings (the defaults, as ``compare run`` uses them)."""
    from classical.pipeline import ClassicalConfig

    return ClassicalConfig(source=source)


def _check_out(out: Path, doc: dict) -> None:
    """Refuse an ``out`` holding another sweep or files that are no sweep."""
    if not out.exists():
        return
    if not out.is_dir():
        raise _usage(f"--out {out} is a file; give a directory")
    if not any(out.iterdir()):
        return
    for name in ("config.json", "sweep.json"):
        p = out / name
        if p.is_file():
            try:
                old = json.loads(p.read_text()).get("config")
            except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
                old = None
            if old != doc:
                raise _usage(f"--out {out} holds a different sweep (its {name} differs); choose another "
                             f"directory")
            return
    raise _usage(f"--out {out} holds files that are not a sweep; choose an empty directory")


# ----------------------------------------------------------------------------- helpers
class _Worlds:
    """The world of the current building (one kept at a time)."""

    def __init__(self, cache: Cache, config=None) -> None:
        self.cache, self.config, self._w = cache, config, {}

    def __call__(self, seed: int):
        from sim.world import load_world

        if seed not in self._w:
            self._w.clear()
            self._w[seed] = load_world(int(seed), self.config, cache=self.cache)
        return self._w[seed]


def _subset(im, n: int):
    from sim.types import RegisteredImages

    return RegisteredImages(poses=im.poses[:n], states=im.states[:n], camera=im.camera,
                            rgb={r: a[:n] for r, a in im.rgb.items()},
                            depth={r: a[:n] for r, a in im.depth.items()})


def _learned_res(model, kind: str) -> int:
    if kind == "mapping":
        return int(model.cfg.encoder.resolution)
    if kind == "planning":
        return int(model.cfg.mapper.encoder.resolution)
    return int(model.cfg.encoder.resolution)


def _resolutions(cfg: SweepConfig, models: dict) -> tuple[int, ...]:
    from classical.pipeline import ClassicalConfig

    res = {ClassicalConfig().sfm.features.resolution}
    res |= {_learned_res(m, cfg.sweep) for m in models.values()}
    return tuple(sorted(res))


def _episodes(cfg: SweepConfig, cache: Cache, progress: bool):
    from sim.episodes import episode_set

    return episode_set(cfg.split, TASK[cfg.sweep], cfg.episodes, config=_episode_config(cfg), cache=cache,
                       progress=progress).episodes


def _order(eps) -> list[int]:
    """Episode indices grouped by building (each world loads once)."""
    return sorted(range(len(eps)), key=lambda i: (eps[i].building_seed, i))


def _bar(total: int, desc: str, progress: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="ep", disable=not progress)


@contextmanager
def _torch_inference() -> Iterator[None]:
    import torch

    with torch.inference_mode():
        yield


# ----------------------------------------------------------------------------- mapping
def _area_samples(area, cell_m: float, fine_m: float) -> tuple[int, int, np.ndarray, np.ndarray]:
    """The evaluation grid over ``area``: ``(M, k, xs, ys)``: M x M cells of ``cell_m``, each
    sampled by k x k points ``fine_m`` apart (``xs``, ``ys``: (M * k,) world coordinates)."""
    x0, y0, x1, y1 = (float(v) for v in area)
    m = max(int(round((x1 - x0) / cell_m)), 1)
    k = max(int(round(cell_m / fine_m)), 1)
    off = (np.arange(m * k) + 0.5) * (cell_m / k)
    return m, k, x0 + off, y0 + off


def _sample(grid: np.ndarray, origin, cell: float, xs: np.ndarray, ys: np.ndarray, fill: float) -> np.ndarray:
    """``grid`` (H, W) (rows along +y, cell (0, 0)'s corner at ``origin``) at the points
    ``ys x xs`` (nearest cell; ``fill`` outside)."""
    g = np.asarray(grid, np.float64)
    col = np.floor((xs - origin[0]) / cell).astype(np.int64)
    row = np.floor((ys - origin[1]) / cell).astype(np.int64)
    out = np.full((len(ys), len(xs)), fill, np.float64)
    okc = (col >= 0) & (col < g.shape[1])
    okr = (row >= 0) & (row < g.shape[0])
    if okc.any() and okr.any():
        out[np.ix_(okr, okc)] = g[np.ix_(row[okr], col[okc])]
    return out


def _blocks(a: np.ndarray, m: int, k: int) -> np.ndarray:
    return a.reshape(m, k, m, k).mean(axis=(1, 3))


def _map_scores(free: np.ndarray | None, extent, samples) -> np.ndarray | None:
    """A method's (M, M) cell scores from its free-space grid over ``extent`` (0.5 without a map)."""
    m, k, xs, ys = samples
    if free is None or extent is None:
        return np.full((m, m), 0.5)
    f = np.asarray(free, np.float64)
    cell = (float(extent[2]) - float(extent[0])) / f.shape[1]
    return _blocks(_sample(f, (extent[0], extent[1]), cell, xs, ys, 0.5), m, k)


def _sweep_mapping(cfg: SweepConfig, models, cache: Cache, progress: bool):
    from classical.pipeline import ClassicalMapper
    from sim.world import registered_images

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if m != "learned" or "learned" in models]
    mappers = {"classical": ClassicalMapper(_classical_config("sfm"), cache=cache),
               "classical-rgbd": ClassicalMapper(_classical_config("rgbd"), cache=cache)}
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    diag = {m: {"points": np.zeros((nv, ne)), "map_failures": np.zeros((nv, ne))}
            for m in methods if m.startswith("classical")}
    nmax = max(cfg.images)
    bar = _bar(ne, "sweep mapping", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        lat = world.lattice
        refs = e.references["area"][:nmax]
        allim = registered_images(world, refs, res, depth="classical-rgbd" in methods)
        samples = _area_samples(e.area, cfg.eval_cell_m, lat.config.cell_m)
        mm, k, xs, ys = samples
        gt = _blocks(_sample(lat.traversable, (0.0, 0.0), lat.config.cell_m, xs, ys, 0.0), mm, k) > 0.5
        cx, cy = (e.area[0] + e.area[2]) / 2, (e.area[1] + e.area[3]) / 2
        for vi, v in enumerate(cfg.values):
            im = _subset(allim, _point(cfg, v)[0])
            for m in methods:
                if m == "learned":
                    with _torch_inference():
                        out = models[m].mapper.build_map(im, origin=(cx, cy))
                    s = _map_scores(out.free_space, out.free_space_extent, samples)
                else:
                    try:
                        out = mappers[m].build_map(im)
                    except ValueError:  # the rgbd source raises on images without depth: a failure
                        out = None
                    ok = out is not None and out.ok and out.free_space is not None
                    diag[m]["map_failures"][vi, ei] = float(not ok)
                    if out is not None:
                        diag[m]["points"][vi, ei] = float(out.info.get("points") or 0)
                    s = _map_scores(out.free_space if out is not None else None,
                                    out.free_space_extent if out is not None else None, samples)
                if gt.any():
                    scores[m][vi, ei] = average_precision(s, gt)
        bar.update(1)
    bar.close()
    # the rgbd variant's occupancy comes from depth: its SfM point count says nothing about it
    counters = {m: ({"points": d["points"].mean(1)} if m == "classical" else {})
                | {"map_failures": d["map_failures"].sum(1)} for m, d in diag.items()}
    return eps, scores, counters, {}


# ----------------------------------------------------------------------------- planning
def _final_distance(lat, e, actions) -> int:
    """Geodesic distance (actions) to ``e``'s goal after ``actions`` from its start, no noise."""
    final = lat.rollout(e.start, actions)[-1]
    d = lat.distances(tuple(e.goal[:2]))
    return int(d[lat.index(final)])


def _sweep_planning(cfg: SweepConfig, models, cache: Cache, progress: bool, checkpoints):
    """The planners of ``compare run``'s full-system grid (:data:`compare.methods.PLANNERS`), each
    plan executed open loop without noise."""
    from sim.types import Plan
    from sim.world import registered_images

    from . import methods as M

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if m != "learned" or "learned" in models]
    ck = None if checkpoints is None else Path(checkpoints)
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    reasons: dict[str, list[list[str | None]]] = {m: [[None] * ne for _ in range(nv)] for m in methods}
    points = np.zeros((nv, ne))
    nmax = max(cfg.images)
    bar = _bar(ne, "sweep planning", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        ctx = M.Context(world, cache, "area", ck)
        needs_images = bool(set(methods) - {"gt-map"})
        allim = registered_images(world, e.references["area"][:nmax], res) if needs_images else None
        for vi, v in enumerate(cfg.values):
            im = None if allim is None else _subset(allim, _point(cfg, v)[0])
            for m in methods:
                try:
                    with _torch_inference():
                        plan = M.PLANNERS[m](ctx, e, im)
                except Exception as err:  # a planning stack's failure is data (as in compare run)
                    plan = Plan.failure(f"{type(err).__name__}: {err}")
                reason = plan.reason
                if plan.ok and plan.info.get("ended") is not None:
                    reason = f"read-off ended ({plan.info['ended']}) off the goal"
                if m == "classical":
                    points[vi, ei] = float(plan.info.get("points") or 0)
                d = _final_distance(world.lattice, e, plan.actions if plan.ok else ())
                scores[m][vi, ei] = float(d <= SUCCESS_ACTIONS)
                reasons[m][vi][ei] = reason
        bar.update(1)
    bar.close()
    counters: dict[str, dict[str, np.ndarray]] = {}
    for m in methods:
        if m == "gt-map":
            continue
        c = {"plan_failures": np.array([sum(r is not None for r in row) for row in reasons[m]], float)}
        for r in sorted({r for row in reasons[m] for r in row if r is not None}):
            c[f"reason: {r}"] = np.array([sum(x == r for x in row) for row in reasons[m]], float)
        if m == "classical":
            c["points"] = points.mean(1)
        counters[m] = c
    return eps, scores, counters, {}


# ----------------------------------------------------------------------------- localization
def _images_tensor(rgb: np.ndarray):
    from learned.encoder import to_tensor

    return to_tensor(rgb)


def _sift_candidates(ref_poses: np.ndarray, theta: np.ndarray, k: int, max_dist: float) -> np.ndarray:
    """Indices of up to ``k`` references nearest ``theta`` (distance + 1 m per radian of turn),
    turned at most 90 deg from it and within ``max_dist``."""
    d = np.hypot(ref_poses[:, 0] - theta[0], ref_poses[:, 1] - theta[1])
    dyaw = np.abs((ref_poses[:, 2] - theta[2] + np.pi) % (2 * np.pi) - np.pi)
    ok = (dyaw <= np.pi / 2 + 1e-9) & (d <= max_dist)
    idx = np.flatnonzero(ok)
    cost = d[idx] + dyaw[idx]
    return idx[np.argsort(cost, kind="stable")[:k]]


def _sweep_localization(cfg: SweepConfig, models, cache: Cache, progress: bool):
    import torch

    from classical.features import extract_one
    from classical.sift_baseline import SiftBaselineConfig, pair_score_features
    from sim.world import registered_images

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if m != "learned" or "learned" in models]
    scfg = SiftBaselineConfig()
    sres = scfg.features.resolution
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    no_cand = np.zeros((nv, ne))
    inliers = np.zeros((nv, ne))
    nmax = max(cfg.images)
    maps = None
    bar = _bar(ne, "sweep localization", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        lat = world.lattice
        refs = e.references["area"][:nmax]
        th = np.array([p[0] for p in e.pairs], np.int64)
        ph = np.array([p[1] for p in e.pairs], np.int64)
        near = np.array([p[2] for p in e.pairs], bool)
        ref_im = registered_images(world, refs, res)
        phi_im = registered_images(world, [tuple(s) for s in ph], res)
        theta_pose = lat.pose(th)
        shift = np.array([(e.area[0] + e.area[2]) / 2, (e.area[1] + e.area[3]) / 2, 0.0])
        f_ref = f_phi = None
        if "sift" in methods:
            f_ref = [extract_one(x, scfg.features) for x in ref_im.rgb[sres]]
            f_phi = [extract_one(x, scfg.features) for x in phi_im.rgb[sres]]
        for vi, v in enumerate(cfg.values):
            n = min(_point(cfg, v)[0], len(refs))
            for m in methods:
                if m == "learned":
                    model = models[m]
                    r = _learned_res(model, "localization")
                    with torch.inference_mode():
                        ref_poses = torch.as_tensor(ref_im.poses[:n] - shift, dtype=torch.float32)[None]
                        logits, _ = model(_images_tensor(ref_im.rgb[r][:n])[None], ref_poses,
                                          torch.as_tensor(theta_pose - shift, dtype=torch.float32)[None],
                                          _images_tensor(phi_im.rgb[r])[None])
                    s = logits[0].double().numpy()
                else:
                    s = np.zeros(len(th))
                    for q in range(len(th)):
                        cand = _sift_candidates(ref_im.poses[:n], theta_pose[q], cfg.sift_candidates,
                                                cfg.sift_max_dist_m)
                        if len(cand) == 0:
                            no_cand[vi, ei] += 1
                            continue
                        s[q] = max(pair_score_features(f_ref[i], ref_im.poses[i], f_phi[q], theta_pose[q],
                                                       ref_im.camera, scfg, resolution=sres) for i in cand)
                    inliers[vi, ei] = float(s.mean()) if len(s) else 0.0
                if near.any():
                    scores[m][vi, ei] = average_precision(s, near)
        if maps is None and "learned" in methods:
            maps = _localization_maps(cfg, models["learned"], world, e, refs, cache)
        bar.update(1)
    bar.close()
    counters = {}
    if "sift" in methods:
        counters["sift"] = {"queries_without_candidate": no_cand.sum(1),
                            "mean_consistent_matches": inliers.mean(1)}
    return eps, scores, counters, {"maps": maps}


def _maps_images(cfg: SweepConfig) -> int:
    if cfg.maps_images:
        return cfg.maps_images
    small = [int(v) for v in cfg.images if v <= 40]
    return max(small) if small else min(cfg.images)


def _localization_maps(cfg: SweepConfig, model, world, e, refs, cache: Cache) -> dict[str, Any]:
    """Per lattice node of ``e``'s area: ``quality`` (4, H, W) the model's near-logit of the real
    image at each state vs the feature synthesized there from the first ``n`` references,
    ``contribution`` (N, H, W) each reference's synthesizer weight (mean over the 4
    orientations); NaN at invalid nodes. Rows along +y, columns along +x."""
    import torch

    from learned.synthesizer import encode_images
    from sim.world import registered_images, state_renders

    lat = world.lattice
    r = _learned_res(model, "localization")
    renders = state_renders(world, r, cache=cache)  # every valid state, cached per building
    valid_idx = lat.index(lat.valid_states())
    n = min(_maps_images(cfg), len(refs))
    ref = registered_images(world, refs[:n], (r,))
    x0, y0, x1, y1 = e.area
    ny, nx = lat.shape
    node = lat.node_xy(np.arange(nx), np.zeros(nx, np.int64))[:, 0]
    cols = np.flatnonzero((node >= x0) & (node <= x1))
    nodey = lat.node_xy(np.zeros(ny, np.int64), np.arange(ny))[:, 1]
    rows = np.flatnonzero((nodey >= y0) & (nodey <= y1))
    h, w = len(rows), len(cols)
    quality = np.full((4, h, w), np.nan, np.float32)
    contrib = np.full((n, h, w), np.nan, np.float32)
    iy, ix = np.meshgrid(rows, cols, indexing="ij")
    valid = lat.node_valid[iy, ix]
    vr, vc = np.nonzero(valid)
    shift = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    half = lat.config.step_m / 2
    ext = tuple(float(v) for v in e.area)
    if h and w:  # the node cells: node (col, row) is the centre of cell (col, row)
        ext = (float(node[cols[0]] - half), float(nodey[rows[0]] - half), float(node[cols[-1]] + half),
               float(nodey[rows[-1]] + half))
    with torch.inference_mode():
        feats = encode_images(model.encoder, _images_tensor(ref.rgb[r])[None])
        ref_poses = torch.as_tensor(ref.poses - shift, dtype=torch.float32)[None]
        chunk = max(1, 16384 // max(n, 1))
        wsum = np.zeros((n, len(vr)), np.float64)
        for t in range(4):
            states = np.stack([ix[vr, vc], iy[vr, vc], np.full(len(vr), t)], 1)
            for s in range(0, len(states), chunk):
                st = states[s : s + chunk]
                real = renders[np.searchsorted(valid_idx, lat.index(st))]
                f_real = encode_images(model.encoder, _images_tensor(real)[None])
                pose = torch.as_tensor(lat.pose(st) - shift, dtype=torch.float32)[None]
                f_hat, wts = model.synthesizer(feats, ref_poses, pose)
                logit = model.head(f_hat, f_real)[0].numpy()
                quality[t, vr[s : s + chunk], vc[s : s + chunk]] = logit
                wsum[:, s : s + chunk] += wts[0].double().numpy().T
        contrib[:, vr, vc] = (wsum / 4.0).astype(np.float32)
    return {"quality": quality, "extent": np.array(ext, np.float64),
            "ref_poses": ref.poses.astype(np.float64), "contribution": contrib,
            "building_seed": np.int64(e.building_seed),
            "_info": {"episode_id": e.episode_id, "images": n, "building_seed": int(e.building_seed)}}


# ----------------------------------------------------------------------------- path following
def _run_dir(cfg: SweepConfig, v) -> str:
    return f"{cfg.axis}={_fmt(v)}"


def _sweep_path_following(cfg: SweepConfig, run_cfgs, out: Path, cache: Cache, progress: bool):
    import pandas as pd

    from .run import RunError, run

    nv = len(cfg.values)
    rates: dict[str, list] = {m: [None] * nv for m in cfg.methods}
    cis: dict[str, list] = {m: [None] * nv for m in cfg.methods}
    keys = ("points", "map_failures", "fix_failures", "replan_failures")
    diag: dict[str, dict[str, list]] = {}
    episodes_used: set[str] = set()
    buildings: set[int] = set()
    for vi, (v, rc) in enumerate(zip(cfg.values, run_cfgs, strict=True)):
        sub = out / "runs" / _run_dir(cfg, v)
        try:
            summary = run(rc, sub, resume=True, cache=cache, progress=progress)
        except RunError as e:
            raise _usage(f"path-following at {cfg.axis} = {_fmt(v)}: {e}") from None
        for m, s in summary["methods"].items():
            if m in rates:
                rates[m][vi] = float(s["success_rate"])
                cis[m][vi] = [float(x) for x in s["success_ci95"]]
        df = pd.read_parquet(sub / "episodes.parquet")
        episodes_used |= {str(x) for x in df["episode_id"]}
        buildings |= {int(x) for x in df["building_seed"]}
        if "diagnostics" in df:
            for m, d in df.groupby("method", sort=True):
                rows = [json.loads(x) for x in d["diagnostics"] if isinstance(x, str)]
                if not rows or not any("map_ok" in r or "fixes" in r for r in rows):
                    continue
                c = diag.setdefault(m, {k: [None] * nv for k in keys})
                pts = [r["points"] for r in rows if r.get("points") is not None]
                c["points"][vi] = float(np.mean(pts)) if pts else 0.0
                c["map_failures"][vi] = float(sum(r.get("map_ok") is False for r in rows))
                c["fix_failures"][vi] = float(sum(r.get("fix_failures") or 0 for r in rows))
                c["replan_failures"][vi] = float(sum(r.get("replan_failures") or 0 for r in rows))
    return sorted(episodes_used), sorted(buildings), rates, cis, diag


# ----------------------------------------------------------------------------- results
def _r(x: float | None, nd: int = 6) -> float | None:
    if x is None or not math.isfinite(float(x)):
        return None
    return round(float(x), nd)


def _summarize(cfg: SweepConfig, scores: dict[str, np.ndarray]) -> tuple[dict, dict]:
    """Per method: the mean over episodes per value (NaN episodes left out) and its 95% bootstrap interval."""
    vals: dict[str, list] = {m: [None] * len(cfg.values) for m in cfg.methods}
    cis: dict[str, list] = {m: [None] * len(cfg.values) for m in cfg.methods}
    for m, s in scores.items():
        for vi in range(len(cfg.values)):
            x = s[vi][np.isfinite(s[vi])]
            if x.size:
                vals[m][vi] = _r(x.mean())
                lo, hi = bootstrap_ci(x, seed=cfg.seed)
                cis[m][vi] = [_r(lo), _r(hi)]
    return vals, cis


def crossover(values: Sequence, methods: dict[str, list], reference: str, challenger: str) -> dict:
    """The smallest axis value at which ``challenger``'s metric is >= ``reference``'s
    (both known there), or ``"not reached"``; ``compared`` lists the values where both are known."""
    ref, ch = methods.get(reference) or [None] * len(values), methods.get(challenger) or [None] * len(values)
    both = [v for v, a, b in zip(values, ref, ch, strict=True) if a is not None and b is not None]
    hit = next((v for v, a, b in zip(values, ref, ch, strict=True)
                if a is not None and b is not None and b >= a), None)
    return {"classical_vs_learned": "not reached" if hit is None else hit, "reference": reference,
            "challenger": challenger, "compared": list(both)}


def _axis_value(cfg: SweepConfig, v):
    return int(v) if cfg.axis == "images" else float(v)


def _figure(doc: dict, figdir: Path) -> list[Path]:
    """``figdir/<sweep>.png`` and ``.pdf``: the metric against the axis per method (95% bands,
    crossover marked) and the classical stage diagnostics against the same axis."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    x = np.asarray(doc["values"], float)
    fig = Figure(figsize=(11, 5.0), layout="constrained")
    ax, ax2 = fig.subplots(1, 2)
    for m, ys in doc["methods"].items():
        ok = [i for i, y in enumerate(ys) if y is not None]
        if not ok:
            ax.plot([], [], label=f"{m} (skipped)")
            continue
        line, = ax.plot(x[ok], [ys[i] for i in ok], marker="o", label=m)
        ci = doc["ci95"].get(m) or []
        band = [i for i in ok if i < len(ci) and ci[i] is not None]
        if band:
            ax.fill_between(x[band], [ci[i][0] for i in band], [ci[i][1] for i in band],
                            color=line.get_color(), alpha=0.18, linewidth=0)
    c = doc["crossover"]
    if c["classical_vs_learned"] != "not reached":
        ax.axvline(float(c["classical_vs_learned"]), color="k", linestyle="--", linewidth=1,
                   label=f"crossover ({c['challenger']} >= {c['reference']})")
    else:
        ax.text(0.02, 0.02, f"crossover ({c['challenger']} vs {c['reference']}): not reached",
                transform=ax.transAxes, fontsize=8)
    label = {"images": "registered images", "p_fail": "forward failure rate p_fail",
             "texture_richness": "texture richness"}[doc["axis"]]
    for a in (ax, ax2):
        if doc["axis"] == "images" and len(x) > 1:
            a.set_xscale("log", base=2)
            a.set_xticks(x, [str(int(v)) for v in x])
            a.minorticks_off()
        a.set_xlabel(label)
        a.grid(alpha=0.3)
    ax.set_ylabel(doc["metric"].replace("_", " "))
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(f"{doc['sweep']}: {doc['metric'].replace('_', ' ')}")
    ax.legend(fontsize=8)
    any_diag = False
    for m, counters in doc["diagnostics"].items():
        if m not in CLASSICAL_ROWS:
            continue
        for k, ys in counters.items():
            ok = [i for i, y in enumerate(ys) if y is not None]
            if ok:
                lab = f"{m}: {k}"
                lab = lab if len(lab) <= 60 else lab[:57] + "..."
                ax2.plot(x[ok], [ys[i] for i in ok], marker=".", label=lab)
                any_diag = True
    ax2.set_yscale("symlog", linthresh=1.0)
    ax2.set_ylabel("count (points: mean per episode)")
    ax2.set_title("classical stage diagnostics" + ("" if any_diag else " (none)"))
    if any_diag:
        ax2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    figdir.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in ("png", "pdf"):
        buf = io.BytesIO()
        fig.savefig(buf, format=fmt, dpi=120, metadata={"CreationDate": None} if fmt == "pdf" else None)
        p = figdir / f"{doc['sweep']}.{fmt}"
        atomic_write_bytes(p, buf.getvalue())
        paths.append(p)
    return paths


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


# ----------------------------------------------------------------------------- entry points
def sweep(kind: str, *, images=None, p_fail=None, texture_richness=None, split: str = "test",
          episodes: int | None = None, seed: int = 0, out, cache: Cache | None = None, checkpoints=None,
          progress: bool = True, methods=None) -> dict:
    """Run one sweep into ``out`` and return the ``sweep.json`` document.

    ``images``/``p_fail``/``texture_richness``: comma-separated strings or sequences (see
    the module docstring for which is swept); ``episodes``: per axis value (default
    :data:`DEFAULT_EPISODES`); ``checkpoints``: the learned checkpoints' directory (default
    :func:`learned.pretrained.checkpoint_dir`); ``methods``: a subset of :data:`METHODS`
    (path following: also any ``compare run`` method). Bad input -> UsageError, nothing written.
    """
    t_start = time.perf_counter()
    cfg, models, skipped, run_cfgs = _resolve(kind, images, p_fail, texture_richness, split, episodes, seed,
                                              methods, checkpoints)
    out = Path(out)
    doc_cfg = _config_doc(cfg)
    _check_out(out, doc_cfg)
    prov = provenance()
    cache = cache or Cache()
    for m, why in skipped.items():
        print(f"sweep {kind}: {m} skipped: {why}")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "config.json", (json.dumps({"config": doc_cfg, "versions": prov["versions"],
                                                         "git_commit": prov["git_commit"]}, indent=2)
                                             + "\n").encode())
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if kind == "path-following":
        ep_ids, seeds_b, vals, cis, counters = _sweep_path_following(cfg, run_cfgs, out, cache, progress)
        vals = {m: [_r(x) for x in v] for m, v in vals.items()}
        cis = {m: [None if c is None else [_r(c[0]), _r(c[1])] for c in v] for m, v in cis.items()}
        counters = {m: {k: [_r(x) for x in ys] for k, ys in c.items()} for m, c in counters.items()}
    else:
        if kind == "mapping":
            eps, scores, counters, extra = _sweep_mapping(cfg, models, cache, progress)
        elif kind == "planning":
            eps, scores, counters, extra = _sweep_planning(cfg, models, cache, progress, checkpoints)
        else:
            eps, scores, counters, extra = _sweep_localization(cfg, models, cache, progress)
        vals, cis = _summarize(cfg, scores)
        counters = {m: {k: [_r(x) for x in np.asarray(ys, float)] for k, ys in c.items()}
                    for m, c in counters.items()}
        ep_ids = [e.episode_id for e in eps]
        seeds_b = sorted({int(e.building_seed) for e in eps})
    t_compute = time.perf_counter() - t0
    values = [_axis_value(cfg, v) for v in cfg.values]
    ref, ch = CROSSOVER[kind]
    doc = {
        "sweep": kind, "axis": cfg.axis, "values": values, "metric": METRIC[kind],
        "methods": {m: vals.get(m, [None] * len(values)) for m in cfg.methods},
        "ci95": {m: cis.get(m, [None] * len(values)) for m in cfg.methods},
        "crossover": crossover(values, vals, ref, ch),
        "diagnostics": counters,
        "skipped": dict(skipped),
        "config": doc_cfg,
        "versions": prov["versions"], "git_commit": prov["git_commit"],
        "seeds": {"seed": cfg.seed, "split": cfg.split, "buildings": seeds_b, "episodes": ep_ids},
    }
    maps = extra.get("maps")
    if kind == "localization":
        doc["maps"] = None if maps is None else {"file": "localization_maps.npz", **maps["_info"]}
    doc = json_safe(doc)
    # everything is computed: write the files (sweep.json last: its presence means complete)
    t1 = time.perf_counter()
    _figure(doc, out / "figures")
    if maps is not None:
        atomic_write_bytes(out / "localization_maps.npz",
                           _npz_bytes({k: v for k, v in maps.items() if not k.startswith("_")}))
    atomic_write_bytes(out / "timings.json", (json.dumps(
        {"compute_s": t_compute, "figures_s": time.perf_counter() - t1,
         "total_s": time.perf_counter() - t_start}, indent=2) + "\n").encode())
    atomic_write_bytes(out / "sweep.json", (json.dumps(doc, indent=2) + "\n").encode())
    return doc


def add_arguments(parser) -> None:
    """The ``compare sweep`` options (the lead wires ``sub.add_parser("sweep")`` to these)."""
    parser.add_argument("kind", help=f"which sweep: {', '.join(SWEEPS)}")
    parser.add_argument("--images", default=None,
                        help=f"comma-separated image counts in [1, {MAX_IMAGES}] "
                             f"(default {','.join(map(str, DEFAULT_IMAGES))}; {FIXED_IMAGES} when another "
                             f"axis is swept)")
    parser.add_argument("--p-fail", default=None,
                        help=f"path-following: forward failure rate(s) in [0, 1] (default {DEFAULT_P_FAIL}); "
                             f"several values sweep it")
    parser.add_argument("--texture-richness", default=None,
                        help="path-following: texture richness(es) in [0, 1]; several values sweep it")
    parser.add_argument("--methods", default=None,
                        help="comma-separated methods (default per sweep: "
                             + "; ".join(f"{k}: {','.join(v)}" for k, v in METHODS.items()) + ")")
    parser.add_argument("--split", default="test", help="val, test or seeds:A-B (not overlapping train)")
    parser.add_argument("--episodes", default=None,
                        help="episodes per axis value (default: "
                             + ", ".join(f"{k} {v}" for k, v in DEFAULT_EPISODES.items()) + ")")
    parser.add_argument("--seed", default="0", help="root seed (bootstrap intervals, compare run)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")


def _int_arg(name: str, s, lo: int, hi: int) -> int | None:
    if s is None:
        return None
    try:
        v = int(str(s), 10)
    except ValueError:
        raise _usage(f"{name} {s!r} is not an integer; give an integer in [{lo}, {hi}]") from None
    if not lo <= v <= hi:
        raise _usage(f"{name} {v} is out of range [{lo}, {hi}]")
    return v


def cmd(args) -> int:
    """``compare sweep``: run the sweep, print its table, return 0 (bad input: UsageError)."""
    doc = sweep(args.kind, images=args.images, p_fail=args.p_fail, texture_richness=args.texture_richness,
                split=args.split, episodes=_int_arg("--episodes", args.episodes, 1, 100_000),
                seed=_int_arg("--seed", args.seed, 0, 2**31 - 1), out=args.out,
                cache=Cache(getattr(args, "cache_dir", None)), methods=args.methods)
    print(table(doc))
    print(f"wrote {args.out}/sweep.json and figures/{doc['sweep']}.png, .pdf")
    return 0


def table(doc: dict) -> str:
    """The terminal table of a sweep document."""
    vals = doc["values"]
    w = max([len(m) for m in doc["methods"]] + [8])
    lines = [f"{doc['sweep']}: {doc['metric']} against {doc['axis']}",
             f"{'method':<{w}} " + " ".join(f"{_fmt(v):>8}" for v in vals)]
    for m, ys in doc["methods"].items():
        lines.append(f"{m:<{w}} " + " ".join(f"{'-' if y is None else f'{y:.3f}':>8}" for y in ys))
    c = doc["crossover"]
    lines.append(f"crossover ({c['challenger']} >= {c['reference']}): {c['classical_vs_learned']}")
    for m, why in doc.get("skipped", {}).items():
        lines.append(f"skipped {m}: {why}")
    return "\n".join(lines)


__all__ = ["CROSSOVER", "METHODS", "METRIC", "SWEEPS", "SweepConfig", "add_arguments", "cmd", "crossover",
           "sweep", "table"]
