"""`compare sweep`: what every sweep shares: the constants, :class:`SweepConfig`, the
checked input, the episode and world helpers, the summary, the crossover and the figure."""

from __future__ import annotations

import io
import json
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache, atomic_write_bytes
from sim.config import ConfigError, json_safe, to_dict
from sim.metrics import SUCCESS_ACTIONS
from sim.splits import SplitError, resolve_buildings

from ..errors import SweepError
from ..metrics import bootstrap_ci

SWEEP_VERSION = "1"
SWEEPS: tuple[str, ...] = ("mapping", "planning", "localization", "path-following", "full-system")
RUN_SWEEPS: tuple[str, ...] = ("path-following", "full-system")
"""The sweeps made of one ``compare run`` per axis value (their episodes kept under ``runs/``)."""
TASK: dict[str, str] = {"mapping": "mapping", "planning": "mapping-planning",
                        "localization": "localization", "path-following": "path-following",
                        "full-system": "full-system"}
METRIC: dict[str, str] = {"mapping": "free_space_ap", "planning": "plan_success",
                          "localization": "localization_ap", "path-following": "success_rate",
                          "full-system": "success_rate"}
#: the methods of each sweep (path following also takes any ``compare run`` method)
METHODS: dict[str, tuple[str, ...]] = {
    "mapping": ("learned", "classical", "classical-rgbd"),
    "planning": ("learned", "learned-paper", "classical", "classical-rgbd", "gt-map"),
    "localization": ("learned", "sift"),
    "path-following": ("ours", "classical", "open-loop"),
    "full-system": ("learned+ours", "learned-paper+ours", "classical+classical", "classical-rgbd+classical"),
}
#: (reference = learned, challenger = classical) of each sweep's crossover
CROSSOVER: dict[str, tuple[str, str]] = {"mapping": ("learned", "classical"),
                                         "planning": ("learned", "classical"),
                                         "localization": ("learned", "sift"),
                                         "path-following": ("ours", "classical"),
                                         "full-system": ("learned+ours", "classical+classical")}
#: checkpoint of each learned method (path-following policies: ``policy-KIND``)
CHECKPOINT: dict[tuple[str, str], str] = {("mapping", "learned"): "mapper-free-space",
                                          ("planning", "learned"): "mapper-planner",
                                          ("planning", "learned-paper"): "mapper-planner-paper",
                                          ("localization", "learned"): "synthesizer-localization"}
#: the rows whose stage diagnostics the figure's second panel shows
CLASSICAL_ROWS: tuple[str, ...] = ("classical", "classical-rgbd", "classical-oracle-loc", "sift")
DEFAULT_IMAGES: tuple[int, ...] = (5, 10, 20, 40, 80, 160)
#: images when another axis is swept (path following)
FIXED_IMAGES = 40
#: episodes per value: each default sweep runs in a few minutes on a 2-core CPU (test building)
DEFAULT_EPISODES: dict[str, int] = {"mapping": 3, "planning": 6, "localization": 4, "path-following": 4,
                                    "full-system": 4}
DEFAULT_P_FAIL = 0.2
MAX_IMAGES = 400
AXES: tuple[str, ...] = ("images", "p_fail", "texture_richness", "texture_repetition")


def _usage(msg: str) -> SweepError:
    """A :class:`SweepError` (bad input, one line)."""
    return SweepError(msg)


@dataclass(frozen=True)
class SweepConfig:
    """One sweep, resolved (recorded in ``sweep.json`` and ``config.json``)."""

    sweep: str
    """mapping, planning, localization, path-following or full-system."""
    axis: str
    """The swept axis: images, p_fail, texture_richness or texture_repetition."""
    values: tuple[float, ...]
    """The axis values, ascending."""
    images: tuple[int, ...]
    """Registered images per value (one value when another axis is swept)."""
    p_fail: tuple[float, ...] = (DEFAULT_P_FAIL,)
    """Forward failure rate(s) (path following)."""
    texture_richness: tuple[float, ...] | None = None
    """Texture richness(es) of the buildings (path following); None: the generator default."""
    texture_repetition: tuple[float, ...] | None = None
    """Share(s) of surface panels reusing one repetitive tile (path following), in [0, 1]; None:
    the generator default (0)."""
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
    served: dict[str, Any] = field(default_factory=dict)
    """Path following: the policy checkpoint each learned method runs at each axis value (name,
    weights SHA-256, what it was trained on), one entry per value."""
    sensing: str = "ideal"
    """How registered images and observations are sensed: ``ideal`` or ``realistic``
    (:data:`sim.sensing.SENSING_PRESETS`)."""
    actuation: str = "lattice"
    """Path following: ``lattice`` or ``drift`` (:data:`sim.sensing.ACTUATION_PRESETS`)."""

    @property
    def sensing_config(self):
        from sim.sensing import SENSING_PRESETS

        return SENSING_PRESETS[self.sensing]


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
    load_cached`); a corrupt or partial checkpoint -> SweepError (one line)."""
    from learned.checkpoint import CheckpointError

    from .. import methods as M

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


def _world_config(texture: float | None, repetition: float | None = None):
    from sim.world import WorldConfig

    cfg = WorldConfig()
    if texture is not None:
        cfg = replace(cfg, building=replace(cfg.building, texture_richness=float(texture)))
    if repetition is not None:
        cfg = replace(cfg, building=replace(cfg.building, texture_repetition=float(repetition)))
    return cfg


def _episode_config(cfg: SweepConfig):
    from sim.episodes import EpisodeConfig

    d = EpisodeConfig()
    if cfg.sweep in RUN_SWEEPS:
        return d
    return replace(d, max_images=max(d.max_images, max(cfg.images)))


def _resolve(kind, images, p_fail, texture_richness, split, episodes, seed, methods, checkpoints,
             sensing="ideal", actuation="lattice", texture_repetition=None):
    """Validate everything (nothing is written before this returns); returns
    ``(config, models, skipped, run_configs)``."""
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    if kind not in SWEEPS:
        raise _usage(f"unknown sweep {kind!r}; choose one of {', '.join(SWEEPS)}")
    if sensing not in SENSING_PRESETS:
        raise _usage(f"--sensing {sensing!r} is not one of {', '.join(SENSING_PRESETS)}")
    if actuation not in ACTUATION_PRESETS:
        raise _usage(f"--actuation {actuation!r} is not one of {', '.join(ACTUATION_PRESETS)}")
    if kind not in RUN_SWEEPS and actuation != "lattice":
        raise _usage(f"--actuation applies to the path-following and full-system sweeps only, not {kind!r}")
    imgs = _parse_list("--images", images, int, 1, MAX_IMAGES)
    pf = _parse_list("--p-fail", p_fail, float, 0.0, 1.0)
    tr = _parse_list("--texture-richness", texture_richness, float, 0.0, 1.0)
    rep = _parse_list("--texture-repetition", texture_repetition, float, 0.0, 1.0)
    if kind not in RUN_SWEEPS:
        for name, v in (("--p-fail", pf), ("--texture-richness", tr), ("--texture-repetition", rep)):
            if v is not None:
                raise _usage(f"{name} applies to the path-following and full-system sweeps only, "
                             f"not {kind!r}")
    multi = [n for n, v in (("--images", imgs), ("--p-fail", pf), ("--texture-richness", tr),
                            ("--texture-repetition", rep)) if v is not None and len(v) > 1]
    if len(multi) > 1:
        raise _usage(f"{' and '.join(multi)} both have several values; sweep one axis at a time "
                     f"(give the others one value)")
    if multi == ["--p-fail"]:
        axis, values = "p_fail", pf
    elif multi == ["--texture-richness"]:
        axis, values = "texture_richness", tr
    elif multi == ["--texture-repetition"]:
        axis, values = "texture_repetition", rep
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
    if kind in RUN_SWEEPS:
        from .. import methods as M
        from ..run import EXTRA_METHODS

        allowed = (*M.methods_for(TASK[kind]), *(EXTRA_METHODS if kind == "path-following" else ()))
        bad = [m for m in meths if m not in allowed and ":" not in m]
        if bad:
            raise _usage(f"unknown method {bad[0]!r} for the {kind} sweep; choose from "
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
                      texture_richness=tr, texture_repetition=rep, methods=tuple(meths), split=split,
                      episodes=n_eps, seed=seed,
                      sensing=sensing, actuation=actuation)
    run_cfgs: list[Any] = []
    if kind in RUN_SWEEPS:
        from learned.catalog import IMAGE_FREE_KINDS, trained_references
        from learned.checkpoint import CheckpointError

        from .. import methods as M
        from ..run import RunConfig, RunError

        served: dict[str, list] = {}
        for v in cfg.values:
            n, p, t, r = _point(cfg, v)
            setting = f"{n}-from-env"
            here = []
            for m in meths:
                try:
                    stems = M.checkpoints_needed(m, TASK[kind], setting, ck) if ":" not in m else []
                except CheckpointError as e:
                    raise _usage(f"{m} at {axis} = {_fmt(v)}: {e}") from None
                gone = next((st for st in stems if _missing(st)), None)
                if gone is not None:
                    skipped.setdefault(m, f"no checkpoint {gone.name} in {gone.parent} "
                                          f"(run `make checkpoints`)")
                    continue
                for st in stems:
                    card = _load_checked(st)[1]
                    cards.setdefault(m, _card_entry(st, card))
                    pkind = st.name.removeprefix("policy-").split("@")[0]
                    if not st.name.startswith("policy-") or pkind in IMAGE_FREE_KINDS:
                        continue
                    family, counts = trained_references(card)
                    if family != "env":  # a sweep over N must not run a model of the path family
                        raise _usage(f"{m} at {axis} = {_fmt(v)} would run {st.name}, trained on "
                                     f"{'all-from-path' if counts is None else f'{counts[0]}-{counts[1]}'} "
                                     f"path images, not environment images; give it a policy-{pkind}@env or "
                                     f"policy-{pkind}@N-from-env")
                    served.setdefault(m, []).append(
                        {"value": v, "setting": setting, **_card_entry(st, card),
                         "trained_on": {"family": family, "counts": list(counts)}})
                here.append(m)
            if not here:
                raise _usage(f"no method left to run at {axis} = {_fmt(v)}: "
                             + "; ".join(f"{m}: {w}" for m, w in skipped.items()))
            try:
                run_cfgs.append(RunConfig(setting=setting, task=TASK[kind], methods=tuple(here),
                                          episodes=n_eps, split=split, p_fail=p, seed=seed,
                                          world=_world_config(t, r),
                                          checkpoints=None if ck is None else str(ck),
                                          sensing=SENSING_PRESETS[sensing],
                                          actuation=ACTUATION_PRESETS[actuation]))
            except (RunError, ConfigError) as e:
                raise _usage(f"{kind} at {axis} = {_fmt(v)}: {e}") from None
        cfg = replace(cfg, served=served)
    cfg = replace(cfg, checkpoints=cards)
    return cfg, models, skipped, run_cfgs


def _point(cfg: SweepConfig, v) -> tuple[int, float, float | None, float | None]:
    """``(images, p_fail, texture_richness, texture_repetition)`` at axis value ``v``."""
    n = int(v) if cfg.axis == "images" else cfg.images[0]
    p = float(v) if cfg.axis == "p_fail" else cfg.p_fail[0]
    t = float(v) if cfg.axis == "texture_richness" else (
        None if cfg.texture_richness is None else cfg.texture_richness[0])
    r = float(v) if cfg.axis == "texture_repetition" else (
        None if cfg.texture_repetition is None else cfg.texture_repetition[0])
    return n, p, t, r


def _fmt(v) -> str:
    return str(v) if isinstance(v, int | np.integer) else format(float(v), "g")


def _config_doc(cfg: SweepConfig) -> dict:
    d = to_dict(cfg)
    if not d.get("served"):  # sweeps without policies resume as they were
        d.pop("served", None)
    if d.get("texture_repetition") is None:  # sweeps from before the axis resume as they were
        d.pop("texture_repetition", None)
    for k, default in (("sensing", "ideal"), ("actuation", "lattice")):
        if d.get(k) == default:  # the paper's: sweeps from before the fields resume as they were
            d.pop(k)
    d["sweep_version"] = SWEEP_VERSION
    d["task"] = TASK[cfg.sweep]
    d["metric"] = METRIC[cfg.sweep]
    if cfg.sweep not in RUN_SWEEPS:
        d["episode_config"] = to_dict(_episode_config(cfg))
        d["classical"] = to_dict(_classical_config("sfm", cfg.sensing))
    fixed = _point(cfg, cfg.values[0])  # the world's fixed settings (the swept one: its default)
    d["world"] = to_dict(_world_config(None if cfg.axis == "texture_richness" else fixed[2],
                                       None if cfg.axis == "texture_repetition" else fixed[3]))
    d["success_actions"] = SUCCESS_ACTIONS
    return json_safe(d)


def _classical_config(source: str = "sfm", sensing: str = "ideal"):
    """The classical pipeline's settings as ``compare run`` uses them: the tuned card for
    ``sensing`` (:func:`compare.methods.classical_card_path`) or the code's defaults, with the
    map's ``source``."""
    from ..methods import classical_config

    return replace(classical_config(None, sensing == "realistic"), source=source)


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


# ----------------------------------------------------------------------------- results
def _r(x: float | None, nd: int = 6) -> float | None:
    if x is None or not math.isfinite(float(x)):
        return None
    return round(float(x), nd)


def _summarize(cfg: SweepConfig, scores: dict[str, np.ndarray], groups: Sequence[int]) -> tuple[dict, dict]:
    """Per method: the mean over episodes per value (NaN episodes left out) and its 95% interval
    (:func:`compare.metrics.bootstrap_ci`: buildings, then episodes; ``groups``: the building of
    each episode, in the order of the scores' columns)."""
    vals: dict[str, list] = {m: [None] * len(cfg.values) for m in cfg.methods}
    cis: dict[str, list] = {m: [None] * len(cfg.values) for m in cfg.methods}
    g = np.asarray(groups)
    for m, s in scores.items():
        for vi in range(len(cfg.values)):
            ok = np.isfinite(s[vi])
            x = s[vi][ok]
            if x.size:
                vals[m][vi] = _r(x.mean())
                lo, hi = bootstrap_ci(x, g[ok], seed=cfg.seed)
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
             "texture_richness": "texture richness", "texture_repetition": "texture repetition"}[doc["axis"]]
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
