"""``compare tune classical``: the classical pipeline's settings chosen on val, like a model.

The learned side selects its checkpoints on val; the classical side gets the same: a
declared search space (:data:`SPACE`, a :class:`classical.pipeline.ClassicalConfig` field path
to its candidate values), a seeded random search of ``budget`` configurations (the code's
defaults first), each run on the same val path-following episodes (``40-from-env``, p_fail
0.2: the setting of the tables), ranked by success rate, then mean final distance, then the
cost of an episode (the executor's time plus its map configuration's build time, measured by
the first trial that built those maps in the search's own cache). The best becomes a card,
``checkpoints/classical.json``: the chosen values, the resolved config, the search (every trial
and its metrics), the wall time (the classical
side's "training" cost in the tables), commit, versions and seeds.

``compare run`` builds ``classical`` (and its ablation rows) from the card when there is one
(:func:`load_card`), the code's defaults otherwise. A card whose fields no longer match the
code's :class:`ClassicalConfig` is refused with one line. Trials are appended to
``WORKDIR/trials.jsonl`` as they finish, so an interrupted search goes on with ``--resume``.
Test is never read here.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache, atomic_write_bytes
from sim.config import json_safe, to_dict
from sim.provenance import provenance
from sim.splits import SPLITS, resolve_buildings

from .errors import TuneError
from .metrics import ClassicalStepTally

CARD = "classical.json"
SETTING = "40-from-env"

SPACE: dict[str, tuple] = {
    "sfm.features.max_features": (2000, 4000),
    "tracker.first_octave": (0, -1),
    "tracker.max_features": (0, 150, 100),
    "tracker.ratio": (0.8, 0.9, 0.95),
    "tracker.min_inliers": (6, 8, 12),
    "tracker.max_error_px": (2.0, 4.0, 6.0),
    "tracker.max_trials": (300, 1000),
    "tracker.gate_chi2": (11.34, 16.27, 30.0),
    "tracker.max_fix_sigma_m": (0.0, 0.2, 0.5),
    "tracker.fix_cov_scale": (1.0, 4.0, 16.0),
    "tracker.still_px": (0.5, 1.0, 2.0),
    "tracker.still_test": ("flow", "parallax"),
    "tracker.attitude_sigma_deg": (0.0, 1.0),
    "tracker.search_sigmas": (2.0, 3.0, 4.0),
    "replan.threshold_m": (0.2, 0.3),
    "replan.needs_fix": (True, False),
    "replan.ompl_fallback": (True, False),
}
"""The declared search space: feature budgets (the map's, the tracked views') and the tracked
views' first octave, ratio test, minimum inliers, RANSAC threshold and trials, gate, the loosest
fix kept, fix noise, frame-to-frame threshold and test, the camera attitude's uncertainty,
matching window, replanning policy."""

NEUTRAL_FIELDS: tuple[str, ...] = ("tracker.still_test", "tracker.still_parallax_px",
                                   "tracker.attitude_sigma_deg", "tracker.track", "tracker.klt_min_tracks",
                                   "tracker.klt_window_px", "tracker.klt_levels", "tracker.klt_fb_px",
                                   "tracker.orb_levels", "tracker.orb_scale", "tracker.orb_max_hamming")
"""ClassicalConfig fields added after cards were tuned whose defaults are the behaviour from
before they existed: a card without them loads, with their defaults (any other difference of
fields refuses the card)."""


@dataclass(frozen=True)
class TuneConfig:
    """One ``compare tune classical`` search (ranges inclusive)."""

    split: str = "val"
    """Where the trials run: val or a seed range inside it (anything else is refused: a decision
    read off test is a defect)."""
    budget: int = 16
    """Configurations tried, the code's defaults first (1-1,000)."""
    buildings: int = 10
    """Val buildings the episodes come from (1-1,000)."""
    episodes: int = 4
    """Path-following episodes per building (1-1,000)."""
    p_fail: float = 0.2
    """Forward-failure probability of the trials' environment (0-1)."""
    seed: int = 0
    """Seed of the random search (0-2^31-1)."""
    sensing: str = "ideal"
    """How the trials' observations and registered images are sensed: ideal or realistic
    (:data:`sim.sensing.SENSING_PRESETS`)."""

    def __post_init__(self) -> None:
        from sim.sensing import SENSING_PRESETS

        if self.sensing not in SENSING_PRESETS:
            raise TuneError(f"--sensing {self.sensing!r} is not one of {', '.join(SENSING_PRESETS)}")
        for name, lo, hi in (("budget", 1, 1000), ("buildings", 1, 1000), ("episodes", 1, 1000)):
            v = getattr(self, name)
            if not isinstance(v, int) or not lo <= v <= hi:
                raise TuneError(f"--{name} {v!r} is out of range [{lo}, {hi}]")
        if not 0.0 <= self.p_fail <= 1.0:
            raise TuneError(f"--p-fail {self.p_fail} is out of range [0, 1]")
        if not 0 <= self.seed < 2**31:
            raise TuneError(f"--seed {self.seed} is out of range [0, 2^31-1]")
        seeds = [r.seed for r in resolve_buildings(self.split, self.buildings, for_eval=True)]
        if any(s not in SPLITS["val"] for s in seeds):
            raise TuneError(f"--split {self.split!r} reaches buildings outside val: tuning reads val only "
                            "(test is for the tables)")


# ----------------------------------------------------------------------------- configs
def _replace_path(cfg: Any, path: str, value: Any, full: str) -> Any:
    head, _, rest = path.partition(".")
    if not dataclasses.is_dataclass(cfg) or head not in {f.name for f in dataclasses.fields(cfg)}:
        raise TuneError(f"{full!r} is not a field of ClassicalConfig")
    inner = getattr(cfg, head)
    return dataclasses.replace(cfg, **{head: _replace_path(inner, rest, value, full) if rest else value})


def with_values(values: dict[str, Any], base=None):
    """``base`` (default: the code's :class:`ClassicalConfig`) with each ``path: value`` set."""
    from classical.pipeline import ClassicalConfig

    cfg = base or ClassicalConfig()
    for path, v in values.items():
        cfg = _replace_path(cfg, path, v, path)
    return cfg


def _leaves(d: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_leaves(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def schema() -> str:
    """A hash of the code's ClassicalConfig field paths: a card tuned for other fields is refused."""
    from classical.pipeline import ClassicalConfig

    return hashlib.sha256(" ".join(sorted(_leaves(to_dict(ClassicalConfig())))).encode()).hexdigest()[:16]


def candidates(budget: int, seed: int) -> list[dict[str, Any]]:
    """The code's defaults (``{}``), then distinct random draws from :data:`SPACE`."""
    rng = np.random.default_rng(seed)
    out: list[dict[str, Any]] = [{}]
    seen = {json.dumps({}, sort_keys=True)}
    tries = 0
    while len(out) < budget and tries < 100 * budget:
        tries += 1
        v = {k: vals[int(rng.integers(len(vals)))] for k, vals in SPACE.items()}
        v = {k: (x.item() if hasattr(x, "item") else x) for k, x in v.items()}
        key = json.dumps(v, sort_keys=True)
        if key not in seen:
            seen.add(key)
            out.append(v)
    return out


# ----------------------------------------------------------------------------- trials
def evaluate(cfg, episodes: list, *, p_fail: float, cache=None, progress=None,
             sensing=None) -> dict[str, Any]:
    """Run ``classical`` with ``cfg`` on ``episodes`` ((world, episode) pairs); metrics. ``sensing``:
    a :class:`sim.sensing.SensingConfig` (None: ideal)."""
    from classical.pipeline import ClassicalPathFollower
    from sim.env import NavEnv
    from sim.metrics import success
    from sim.world import episode_plan, registered_images

    finals, exec_s, map_s = [], [], []
    tally = ClassicalStepTally()
    for world, e in episodes:
        lat = world.lattice
        env = NavEnv([e], resolutions=(224,), world_loader=lambda s, w=world: w, p_fail=p_fail,
                     sensing=sensing)
        images = registered_images(world, e.references[SETTING], (224,), sensing=sensing,
                                   noise_seed=e.noise_seed)
        ex = ClassicalPathFollower(cfg, cache=cache)
        obs, info = env.reset(options={"episode": 0})
        ex.reset(episode_plan(world, e), images)
        map_s.append(ex.map_s or 0.0)
        dist_goal = lat.distances(tuple(int(v) for v in e.goal[:2]))
        t0 = time.perf_counter()
        for _ in range(e.steps):
            true = np.asarray(info["pose"], np.float64)
            a = ex.act(obs)
            tally.add(ex.trace[-1], true, lat, dist_goal)
            obs, _, _, _, info = env.step(a)
        exec_s.append(time.perf_counter() - t0)
        finals.append(int(info["distance"]))
        if progress is not None:
            progress.update(1)
    f = np.array(finals)
    return {"success_rate": float(success(f).mean()), "mean_distance": float(f.mean()),
            "fix_rate": tally.fix_rate, "wrong_fix_rate": tally.wrong_fix_rate,
            "replan_success_rate": tally.replan_success_rate, "replan_attempts": tally.attempts,
            "executor_s_per_episode": statistics.median(exec_s), "map_s_median": statistics.median(map_s),
            "episodes": len(finals)}


MAP_FIELDS = ("sfm", "occupancy", "source", "depth_stride")
"""The :class:`ClassicalConfig` fields a map depends on (its cache key's)."""


def _map_config(values: dict[str, Any]) -> str:
    d = to_dict(with_values(values))
    return json.dumps({k: d[k] for k in MAP_FIELDS if k in d}, sort_keys=True)


def map_costs(trials: list[dict]) -> dict[str, float]:
    """Seconds to build one map, per map configuration: the median map time of the first trial
    with it (maps live in the search's own cache, so that trial built every one of them)."""
    out: dict[str, float] = {}
    for t in sorted(trials, key=lambda t: t["trial"]):
        out.setdefault(_map_config(t["values"]), float(t["metrics"]["map_s_median"]))
    return out


def _rank_key(trial: dict, costs: dict[str, float]) -> tuple:
    """Success, then mean final distance, then the cost of an episode: the executor's time and
    the map's build time of the trial's map configuration (:func:`map_costs`)."""
    m = trial["metrics"]
    cost = m["executor_s_per_episode"] + costs[_map_config(trial["values"])]
    return (-m["success_rate"], m["mean_distance"], cost, trial["trial"])


def _episodes(cfg: TuneConfig) -> list:
    from sim.episodes import EpisodeConfig, make_episode
    from sim.world import load_world

    out = []
    for ref in resolve_buildings(cfg.split, cfg.buildings, for_eval=True):
        world = load_world(ref.seed)
        out += [(world, make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()))
                for i in range(cfg.episodes)]
    return out


def _tune_doc(cfg: TuneConfig) -> dict:
    """The search's config as recorded (``sensing`` only when not ideal: older searches resume)."""
    d = to_dict(cfg)
    if d.get("sensing") == "ideal":
        d.pop("sensing")
    return d


def tune(cfg: TuneConfig, workdir: Path, card_path: Path, *, resume: bool = False) -> dict:
    """Run the search (appending to ``workdir/trials.jsonl``; maps cached in ``workdir/maps``)
    and write the card; returns it."""
    from tqdm import tqdm

    from sim.sensing import SENSING_PRESETS

    workdir = Path(workdir)
    log = workdir / "trials.jsonl"
    if log.exists() and not resume:
        raise TuneError(f"{log} exists: pass --resume to go on with it, or another --workdir")
    workdir.mkdir(parents=True, exist_ok=True)
    meta_path = workdir / "search.json"
    meta = {"tune": _tune_doc(cfg), "space": {k: list(v) for k, v in SPACE.items()}, "schema": schema()}
    if resume and meta_path.exists():
        old = json.loads(meta_path.read_text())
        if old != json_safe(meta):
            raise TuneError(f"{meta_path} is another search (its split, budget, seed or space differ): "
                            "use another --workdir")
    atomic_write_bytes(meta_path, json.dumps(json_safe(meta), indent=2).encode())
    done = [json.loads(x) for x in log.read_text().splitlines() if x.strip()] if log.exists() else []
    # the search's own map cache: the first trial of each map configuration builds its maps (their
    # time is that configuration's map cost), later ones load them
    maps = Cache(workdir / "maps")
    cands = candidates(cfg.budget, cfg.seed)
    eps = _episodes(cfg)
    t_start = time.perf_counter()
    wall_before = sum(t["wall_s"] for t in done)
    bar = tqdm(total=len(cands) * len(eps), initial=len(done) * len(eps), desc="tune classical",
               unit="ep", dynamic_ncols=True)
    with bar:
        for i, values in enumerate(cands):
            if i < len(done):
                continue
            t0 = time.perf_counter()
            metrics = evaluate(with_values(values), eps, p_fail=cfg.p_fail, cache=maps, progress=bar,
                               sensing=SENSING_PRESETS[cfg.sensing])
            trial = {"trial": i, "values": values, "metrics": metrics, "wall_s": time.perf_counter() - t0}
            with log.open("a") as fh:
                fh.write(json.dumps(json_safe(trial)) + "\n")
            done.append(trial)
    costs = map_costs(done)
    for t in done:
        t["map_build_s"] = costs[_map_config(t["values"])]
    best = min(done, key=lambda t: _rank_key(t, costs))
    chosen = with_values(best["values"])
    card = {
        "kind": "classical-config",
        "schema": schema(),
        "values": best["values"],
        "config": to_dict(chosen),
        "val_metrics": best["metrics"],
        "default_metrics": done[0]["metrics"],
        "search": {"space": {k: list(v) for k, v in SPACE.items()}, "trials": done,
                   "rank": "success_rate, then mean_distance, then executor_s_per_episode + map_build_s "
                           "(the first trial's median map build time of the trial's map configuration)"},
        "wall_s": wall_before + time.perf_counter() - t_start,
        "tune": _tune_doc(cfg),
        "sensing": to_dict(SENSING_PRESETS[cfg.sensing]),
        "setting": SETTING,
        "seeds": {"search": cfg.seed, "buildings": [int(w.building.seed) for w, _ in eps[:: cfg.episodes]]},
    }
    card.update(provenance())
    card_path = Path(card_path)
    card_path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(card_path, (json.dumps(json_safe(card), indent=2) + "\n").encode())
    return card


def load_card(path: Path):
    """The :class:`ClassicalConfig` of a card, or None when there is no card at ``path``.

    Raises :class:`TuneError` (one line) when the card was tuned for other config fields."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise TuneError(f"{path}: not a readable classical card ({type(e).__name__})") from e
    if card.get("kind") != "classical-config":
        raise TuneError(f"{path}: not a classical card (kind {card.get('kind')!r})")
    leaves = _leaves(card["config"])
    if card.get("schema") != schema():
        from classical.pipeline import ClassicalConfig

        code = set(_leaves(to_dict(ClassicalConfig())))
        added = code - set(leaves)
        if not (set(leaves) <= code and added and added <= set(NEUTRAL_FIELDS)):
            raise TuneError(f"{path} was tuned for another ClassicalConfig (schema {card.get('schema')} != "
                            f"{schema()}): run `compare tune classical` again or remove it")
    try:
        return with_values({k: _as_field(k, v) for k, v in leaves.items()})
    except (TypeError, ValueError) as e:
        raise TuneError(f"{path}: {e}") from e


def _as_field(path: str, v: Any) -> Any:
    """JSON lists back to the tuples the dataclasses hold."""
    return tuple(v) if isinstance(v, list) else v


__all__ = ["CARD", "SPACE", "TuneConfig", "candidates", "evaluate", "load_card", "schema", "tune",
           "with_values"]
