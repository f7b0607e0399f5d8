"""``compare sweep``: the paper's factored experiments as curves against one swept axis.

    compare sweep {mapping,planning,localization,path-following,full-system} --images 5,10,20,40,80,160
                  [--p-fail 0.0,0.1,0.2,0.3] [--texture-richness 1.0,0.5,0.0]
                  [--texture-repetition 0,0.5,1]
                  [--methods ...] [--split test|val|seeds:A-B] [--episodes N] [--seed S] --out DIR

Exactly one axis is swept: the number of registered images by default; ``--p-fail``,
``--texture-richness`` or ``--texture-repetition`` with several values (path following only)
instead. Every method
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
  ``learned-paper`` (the paper's ``mapper-planner-paper``), ``classical`` (SfM occupancy +
  OMPL), ``classical-rgbd`` (rendered-depth occupancy + OMPL), ``gt-map`` (the lattice's
  optimal plan: the upper bound, always 1).
* **localization** (task ``localization``): average precision of the near/far decision
  for the episode's ``(theta, phi, near)`` pairs: ``learned`` (``synthesizer-
  localization``: synthesized feature at theta vs the real feature of phi's image) and
  ``sift`` (for each of the :attr:`SweepConfig.sift_candidates` reference images nearest
  to theta, the SIFT matches with phi's image consistent with the epipolar geometry of
  the reference pose and the hypothesis "phi's image was taken at theta"; the best count
  is the score). ``localization_maps.npz`` adds per-node maps for one episode.
* **path-following**: success rate from :func:`compare.run.run` per axis value (setting
  ``"<n>-from-env"``), each run stored under ``DIR/runs/<axis>=<value>/``.
* **full-system**: the same with ``compare run --task full-system``: success with noise of
  planner+executor methods (default ``learned+ours``, ``learned-paper+ours``,
  ``classical+classical``, ``classical-rgbd+classical``) per axis value.

Output: ``DIR/sweep.json`` (per method and value the metric's mean and its 95% interval,
``ci95``, from a two-stage bootstrap over buildings, then episodes within them, recorded as
``bootstrap``: :func:`compare.metrics.bootstrap_ci`; same seed, same bytes: no wall times in
it; they go to ``DIR/timings.json``), ``DIR/figures/<sweep>.png`` and ``.pdf``, ``DIR/config.json``
(written first: a later run into the same DIR must be the same sweep). A learned method
without its checkpoint gets null values and a ``skipped`` reason; a corrupt checkpoint
is refused (:class:`compare.errors.SweepError`) before anything is written.

The package: :mod:`~compare.sweep.common` (config, input, helpers, results) and one module
per sweep kind (:mod:`~compare.sweep.mapping`, :mod:`~compare.sweep.planning`,
:mod:`~compare.sweep.localization`, :mod:`~compare.sweep.path_following`); ``compare
sweep`` itself is :mod:`compare.commands.sweep`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache, atomic_write_bytes
from sim.config import json_safe
from sim.provenance import provenance

from ..crossover import CrossoverConfig, crossovers
from ..errors import SweepError
from ..metrics import bootstrap_info
from .common import (
    AXES,
    CHECKPOINT,
    CLASSICAL_ROWS,
    CROSSOVER,
    DEFAULT_EPISODES,
    DEFAULT_IMAGES,
    DEFAULT_P_FAIL,
    FIXED_IMAGES,
    MAX_IMAGES,
    METHODS,
    METRIC,
    RUN_SWEEPS,
    SWEEP_VERSION,
    SWEEPS,
    TASK,
    SweepConfig,
    _axis_value,
    _check_out,
    _config_doc,
    _figure,
    _fmt,
    _npz_bytes,
    _r,
    _resolve,
    _summarize,
    crossover,
)
from .localization import _sweep_localization
from .mapping import _sweep_mapping
from .path_following import _sweep_path_following
from .planning import _sweep_planning


# ----------------------------------------------------------------------------- entry points
def sweep(kind: str, *, images=None, p_fail=None, texture_richness=None, texture_repetition=None,
          split: str = "test",
          episodes: int | None = None, seed: int = 0, out, cache: Cache | None = None, checkpoints=None,
          progress: bool = True, methods=None, sensing: str = "ideal", actuation: str = "lattice") -> dict:
    """Run one sweep into ``out`` and return the ``sweep.json`` document.

    ``images``/``p_fail``/``texture_richness``/``texture_repetition``: comma-separated strings or
    sequences (see
    the module docstring for which is swept); ``episodes``: per axis value (default
    :data:`DEFAULT_EPISODES`); ``checkpoints``: the learned checkpoints' directory (default
    :func:`learned.pretrained.checkpoint_dir`); ``methods``: a subset of :data:`METHODS`
    (path following: also any ``compare run`` method); ``sensing``/``actuation``: the presets of
    :mod:`sim.sensing` by name. Bad input -> SweepError, nothing written.
    """
    t_start = time.perf_counter()
    cfg, models, skipped, run_cfgs = _resolve(kind, images, p_fail, texture_richness, split, episodes, seed,
                                              methods, checkpoints, sensing, actuation, texture_repetition)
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
    if kind in RUN_SWEEPS:
        ep_ids, seeds_b, vals, cis, counters, more = _sweep_path_following(cfg, run_cfgs, out, cache,
                                                                           progress)
        extra["other_metrics"] = {k: {m: [_r(x) for x in v] for m, v in d.items()} for k, d in more.items()}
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
        vals, cis = _summarize(cfg, scores, [int(e.building_seed) for e in eps])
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
        "bootstrap": bootstrap_info(seeds_b),
        "crossover": crossover(values, vals, ref, ch),
        "diagnostics": counters,
        "skipped": dict(skipped),
        "checkpoint_per_value": {m: [e["name"] for e in es] for m, es in cfg.served.items()},
        "config": doc_cfg,
        "versions": prov["versions"], "git_commit": prov["git_commit"],
        "seeds": {"seed": cfg.seed, "split": cfg.split, "buildings": seeds_b, "episodes": ep_ids},
    }
    if "other_metrics" in extra:  # SPL and mean final distance beside the success rate
        doc.update(extra["other_metrics"])
    if kind in RUN_SWEEPS:  # every pair's crossover with its interval, from the runs' episodes
        doc["crossovers"] = crossovers(doc, _run_files(out, doc), config=CrossoverConfig(seed=cfg.seed))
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


def _run_files(out: Path, doc: dict) -> list[Path]:
    """Each axis value's ``episodes.parquet`` of a path-following or full-system sweep in ``out``."""
    return [out / "runs" / f"{doc['axis']}={_fmt(v)}" / "episodes.parquet" for v in doc["values"]]


def sweep_crossovers(sweep_dir, pairs=None, config: CrossoverConfig | None = None) -> dict:
    """:func:`compare.crossover.crossovers` of a finished path-following or full-system sweep (its
    ``sweep.json`` and runs), e.g. with another metric or other pairs than ``sweep.json``'s."""
    d = Path(sweep_dir)
    p = d / "sweep.json"
    if not p.is_file():
        raise SweepError(f"{d}: no sweep.json (not a finished `compare sweep` directory)")
    doc = json.loads(p.read_text())
    try:
        return crossovers(doc, _run_files(d, doc), pairs, config)
    except SweepError as e:
        raise SweepError(f"{d}: {e}") from None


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
    for r in (doc.get("crossovers") or {}).get("pairs", []):
        lines.append(r["sentence"])
    for m, why in doc.get("skipped", {}).items():
        lines.append(f"skipped {m}: {why}")
    return "\n".join(lines)


__all__ = ["AXES", "CHECKPOINT", "CLASSICAL_ROWS", "CROSSOVER", "DEFAULT_EPISODES", "DEFAULT_IMAGES",
           "DEFAULT_P_FAIL", "FIXED_IMAGES", "MAX_IMAGES", "METHODS", "METRIC", "SWEEPS", "SWEEP_VERSION",
           "TASK", "RUN_SWEEPS", "SweepConfig", "SweepError", "crossover", "sweep", "sweep_crossovers",
           "table"]
