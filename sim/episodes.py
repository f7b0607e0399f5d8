"""Deterministic episode sets: path following, long paths, full system, mapping,
mapping+planning and localization pairs.

Episode ``index`` of ``(split, task)`` lives in building ``index % num_buildings``
of the split and is drawn from ``SeedSequence([task code, building seed, index])``:
the first ``n`` episodes of a set do not depend on how many are generated.
Sets are stored as versioned ``.json.gz`` files in the cache.

Reference ("registered") images per episode, as lattice states:

* ``k-from-path`` (k = 5, 10): k distinct states sampled along the optimal path;
  ``all-from-path``: every state of the path;
* ``N-from-env`` (default 40): random valid states (random orientation) in an
  ``env_area_m`` square centred on the trajectory's bounding box.

The settings form two families (:func:`setting_family`): ``path`` (``k-from-path``,
``all-from-path``) and ``env`` (``N-from-env``); a count outside the stored sets is drawn by
:func:`path_reference_states` / :func:`env_reference_states`.
"""

from __future__ import annotations

import gzip
import json
import logging
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from .cache import Cache, config_key
from .config import check_pair, check_range, to_dict
from .lattice import UNREACHABLE, Lattice
from .scans import is_scene_seed, scene_digest, stored_pointnav
from .splits import BuildingRef, resolve_buildings
from .types import State

log = logging.getLogger(__name__)

EPISODE_VERSION = "1"
TASKS: tuple[str, ...] = (
    "path-following", "long", "full-system", "mapping", "mapping-planning", "localization",
)
_TASK_CODE = {t: i + 1 for i, t in enumerate(TASKS)}
PATH_SETTINGS: tuple[str, ...] = ("5-from-path", "10-from-path", "all-from-path")
SETTING_FAMILIES: tuple[str, ...] = ("path", "env")
"""The two families of reference settings: images along the path (``k-from-path``,
``all-from-path``) and images of the environment around it (``N-from-env``)."""
_SETTING = re.compile(r"^(?:([0-9]+)|all)-from-(path|env)$")


def parse_setting(setting: str) -> tuple[str, int | None]:
    """``(family, count)`` of a reference setting: ``("path", 5)`` for ``5-from-path``,
    ``("path", None)`` for ``all-from-path``, ``("env", 40)`` for ``40-from-env``; ValueError
    naming the setting otherwise (``all-from-env`` and a count of 0 included)."""
    m = _SETTING.fullmatch(str(setting))
    if m is None or (m.group(1) is None and m.group(2) == "env") or (m.group(1) is not None
                                                                      and int(m.group(1)) < 1):
        raise ValueError(f"reference setting {setting!r} is not k-from-path, all-from-path or N-from-env "
                         f"(k, N >= 1)")
    return m.group(2), None if m.group(1) is None else int(m.group(1))


def setting_family(setting: str) -> str:
    """The family (:data:`SETTING_FAMILIES`) of a reference setting (see :func:`parse_setting`)."""
    return parse_setting(setting)[0]


@dataclass(frozen=True)
class EpisodeConfig:
    """How episodes are drawn (the paper's settings by default)."""

    path_distance: tuple[int, int] = (16, 18)
    """Start-to-goal geodesic distance (actions) for path following and full system."""
    path_steps: int = 20
    """Step budget for path following and full system."""
    long_distance: tuple[int, int] = (32, 36)
    """Start-to-goal distance for long paths."""
    long_steps: int = 60
    """Step budget for long paths."""
    env_images: int = 40
    """N of the N-from-env reference set."""
    env_area_m: float = 8.0
    """Side of the square around the trajectory that N-from-env images are drawn from."""
    long_env_area_m: float = 12.0
    """The same for long paths (their trajectories span more)."""
    mapping_area_m: float = 32.0
    """Side of the mapping and localization areas (clipped to the building)."""
    mapping_planning_area_m: float = 16.0
    """Side of the mapping+planning areas."""
    mapping_planning_max_goal: int = 20
    """Goals up to this many actions from the start in mapping+planning episodes."""
    max_images: int = 80
    """Reference images stored per mapping/localization episode (use any prefix)."""
    localization_pairs: int = 64
    """(theta, phi) query pairs per localization episode (half near, half far)."""
    near_m: float = 0.8
    """Two states are "near" if they share orientation and lie within this distance."""

    def __post_init__(self) -> None:
        o = "EpisodeConfig"
        check_pair(o, "path_distance", self.path_distance, 1, 200)
        check_range(o, "path_steps", self.path_steps, 1, 1000, integer=True)
        check_pair(o, "long_distance", self.long_distance, 1, 400)
        check_range(o, "long_steps", self.long_steps, 1, 2000, integer=True)
        check_range(o, "env_images", self.env_images, 1, 1000, integer=True)
        check_range(o, "env_area_m", self.env_area_m, 1.0, 100.0)
        check_range(o, "long_env_area_m", self.long_env_area_m, 1.0, 100.0)
        check_range(o, "mapping_area_m", self.mapping_area_m, 2.0, 200.0)
        check_range(o, "mapping_planning_area_m", self.mapping_planning_area_m, 2.0, 200.0)
        check_range(o, "mapping_planning_max_goal", self.mapping_planning_max_goal, 1, 200,
                    integer=True)
        check_range(o, "max_images", self.max_images, 1, 1000, integer=True)
        check_range(o, "localization_pairs", self.localization_pairs, 2, 10000, integer=True)
        check_range(o, "near_m", self.near_m, 0.0, 10.0)


@dataclass(frozen=True)
class Episode:
    """One episode. States are lattice ``(ix, iy, theta)``; see :mod:`sim.types`.

    ``plan_actions``/``plan_states`` hold the optimal plan (given to the agent in
    path following and long paths; hidden in full system, where it only serves
    metrics). ``references`` maps a setting name to its registered-image states.
    ``area`` is ``(xmin, ymin, xmax, ymax)`` metres for area tasks. ``pairs``
    are localization queries ``(theta_state, phi_state, near)``.
    """

    episode_id: str
    split: str
    task: str
    index: int
    building_seed: int
    start: State
    goal: State
    start_distance: int
    steps: int
    noise_seed: int
    plan_actions: tuple[int, ...] = ()
    plan_states: tuple[State, ...] = ()
    references: dict[str, tuple[State, ...]] = field(default_factory=dict)
    area: tuple[float, float, float, float] | None = None
    pairs: tuple[tuple[State, State, bool], ...] = ()

    @property
    def plan_given(self) -> bool:
        return self.task in ("path-following", "long")

    def reference_states(self, setting: str) -> tuple[State, ...]:
        """Registered-image states of ``setting`` (e.g. ``"10-from-path"``, ``"40-from-env"``)."""
        if setting not in self.references:
            raise KeyError(f"episode {self.episode_id} has no reference setting {setting!r}; "
                           f"it has {', '.join(self.references)}")
        return self.references[setting]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Episode:
        st = lambda s: tuple(int(v) for v in s)  # noqa: E731
        return cls(
            **{k: d[k] for k in ("episode_id", "split", "task", "index", "building_seed",
                                 "start_distance", "steps", "noise_seed")},
            start=st(d["start"]), goal=st(d["goal"]),
            plan_actions=tuple(int(a) for a in d["plan_actions"]),
            plan_states=tuple(st(s) for s in d["plan_states"]),
            references={k: tuple(st(s) for s in v) for k, v in d["references"].items()},
            area=None if d["area"] is None else tuple(float(v) for v in d["area"]),
            pairs=tuple((st(a), st(b), bool(n)) for a, b, n in d["pairs"]),
        )


# ----------------------------------------------------------------------------- sampling
def _states_in_box(lat: Lattice, box: tuple[float, float, float, float]) -> np.ndarray:
    """(M, 3) valid states whose node lies in ``box`` = (xmin, ymin, xmax, ymax)."""
    s = lat.valid_states()
    xy = lat.node_xy(s[:, 0], s[:, 1])
    m = (xy[:, 0] >= box[0]) & (xy[:, 0] <= box[2]) & (xy[:, 1] >= box[1]) & (xy[:, 1] <= box[3])
    return s[m]


def _centred_box(cx: float, cy: float, side: float) -> tuple[float, float, float, float]:
    h = side / 2
    return (cx - h, cy - h, cx + h, cy + h)


def _sample_states(rng: np.random.Generator, pool: np.ndarray, n: int) -> tuple[State, ...]:
    replace = len(pool) < n
    idx = rng.choice(len(pool), size=n, replace=replace)
    return tuple(tuple(int(v) for v in pool[i]) for i in idx)


def _sample_start(lat: Lattice, rng, goals: np.ndarray, starts: np.ndarray, lo: int, hi: int):
    """A goal node drawn from ``goals`` and a start drawn from ``starts`` that lies
    ``lo..hi`` actions from it; returns ``(start, distances to the goal)``."""
    for _ in range(200):
        g = goals[rng.integers(len(goals))]
        d = lat.distances((int(g[0]), int(g[1])))
        dv = d[lat.index(starts)]
        cand = starts[(dv >= lo) & (dv <= hi)]
        if len(cand):
            return tuple(int(v) for v in cand[rng.integers(len(cand))]), d
    raise RuntimeError(f"building {lat.building_id}: no start {lo}-{hi} actions from any goal tried")


def _path_episode(lat, rng, dist_range, area_m, cfg: EpisodeConfig, with_subsets: bool, fixed=None):
    if fixed is None:
        valid = lat.valid_states()
        # computed once per lattice: np.unique's sort per episode took 3/4 of generating a set
        start, d = _sample_start(lat, rng, lat.valid_nodes(), valid, dist_range[0], dist_range[1])
    else:  # a given start state and goal node (a scene's imported PointNav episode)
        start = tuple(int(v) for v in fixed[0])
        d = lat.distances((int(fixed[1][0]), int(fixed[1][1])))
        if d[lat.index(start)] >= UNREACHABLE:
            raise RuntimeError(f"building {lat.building_id}: goal {tuple(fixed[1])} is not reachable "
                               f"from {start}")
    actions = lat.expert_plan(start, d)
    states = lat.rollout(start, actions)
    pool = _states_in_box(lat, path_area_box(lat, states, area_m))
    refs: dict[str, tuple[State, ...]] = {}
    if with_subsets:
        for k in (5, 10):
            idx = np.sort(rng.choice(len(states), size=min(k, len(states)), replace=False))
            refs[f"{k}-from-path"] = tuple(states[i] for i in idx)
        refs["all-from-path"] = tuple(states)
    refs[f"{cfg.env_images}-from-env"] = _sample_states(rng, pool, cfg.env_images)
    return start, states[-1], int(d[lat.index(start)]), tuple(actions), tuple(states), refs


def _area(lat: Lattice, rng, side: float) -> tuple[float, float, float, float]:
    """A square of ``side`` around a random valid node, shifted and clipped to the building."""
    valid = lat.valid_states()
    xy = lat.node_xy(valid[:, 0], valid[:, 1])
    lo, hi = xy.min(0), xy.max(0)
    c = xy[rng.integers(len(xy))]
    half = side / 2
    cx = float(np.clip(c[0], lo[0] + half, hi[0] - half)) if hi[0] - lo[0] > side else (lo[0] + hi[0]) / 2
    cy = float(np.clip(c[1], lo[1] + half, hi[1] - half)) if hi[1] - lo[1] > side else (lo[1] + hi[1]) / 2
    return _centred_box(cx, cy, side)


def make_episode(
    lat: Lattice, ref: BuildingRef, task: str, index: int, cfg: EpisodeConfig, fixed=None,
) -> Episode:
    """Episode ``index`` of ``task`` in the building of ``ref`` (deterministic). ``fixed``:
    ``(start state, goal node)`` instead of drawn ones (path tasks only; a scene's imported
    PointNav episode): its step budget keeps the drawn episodes' slack over the distance."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    rng = np.random.default_rng(np.random.SeedSequence([_TASK_CODE[task], ref.seed, index]))
    noise_seed = int(rng.integers(2**31 - 1))
    eid = f"{ref.split}/{task}/{index:05d}"
    base = dict(episode_id=eid, split=ref.split, task=task, index=index,
                building_seed=ref.seed, noise_seed=noise_seed)
    if task in ("path-following", "full-system", "long"):
        long = task == "long"
        dist = cfg.long_distance if long else cfg.path_distance
        start, goal, d0, actions, states, refs = _path_episode(
            lat, rng, dist, cfg.long_env_area_m if long else cfg.env_area_m, cfg, with_subsets=not long,
            fixed=fixed)
        steps = cfg.long_steps if long else cfg.path_steps
        if fixed is not None:
            steps = max(steps, d0 + steps - dist[1])
        return Episode(**base, start=start, goal=goal, start_distance=d0, steps=steps,
                       plan_actions=actions, plan_states=states, references=refs)
    side = cfg.mapping_planning_area_m if task == "mapping-planning" else cfg.mapping_area_m
    area = _area(lat, rng, side)
    pool = _states_in_box(lat, area)
    refs = {"area": _sample_states(rng, pool, min(cfg.max_images, max(len(pool), 1)))}
    if task == "mapping":
        s = refs["area"][0]
        return Episode(**base, start=s, goal=s, start_distance=0, steps=0, references=refs,
                       area=area)
    if task == "mapping-planning":
        start, d = _sample_start(lat, rng, pool, pool, 1, cfg.mapping_planning_max_goal)
        actions = lat.expert_plan(start, d)
        states = lat.rollout(start, actions)
        return Episode(**base, start=start, goal=states[-1], start_distance=len(actions),
                       steps=cfg.mapping_planning_max_goal, plan_actions=tuple(actions),
                       plan_states=tuple(states), references=refs, area=area)
    # localization: half near pairs, half far pairs
    xy = lat.node_xy(pool[:, 0], pool[:, 1])
    pairs = []
    n = cfg.localization_pairs
    for k in range(n):
        i = int(rng.integers(len(pool)))
        a = pool[i]
        dd = np.linalg.norm(xy - xy[i], axis=1)
        same = pool[:, 2] == a[2]
        if k % 2 == 0:
            cand = np.flatnonzero(same & (dd <= cfg.near_m + 1e-9))
        else:
            cand = np.flatnonzero(~(same & (dd <= cfg.near_m + 1e-9)))
        if len(cand) == 0:
            continue
        b = pool[cand[rng.integers(len(cand))]]
        pairs.append((tuple(int(v) for v in a), tuple(int(v) for v in b), k % 2 == 0))
    s = refs["area"][0]
    return Episode(**base, start=s, goal=s, start_distance=0, steps=0, references=refs,
                   area=area, pairs=tuple(pairs))


# ----------------------------------------------------------------------------- sets
_PATH_TASKS = ("path-following", "full-system", "long")
DEFAULT_BUILDINGS: dict[str, int] = {"train": 50, "val": 20, "test": 50}


@dataclass(frozen=True)
class EpisodeSet:
    """A list of episodes plus everything that produced them (stored with the set)."""

    split: str
    task: str
    num_buildings: int
    config: dict[str, Any]
    versions: dict[str, str]
    episodes: tuple[Episode, ...]

    def __len__(self) -> int:
        return len(self.episodes)

    def to_bytes(self) -> bytes:
        doc = {"split": self.split, "task": self.task, "num_buildings": self.num_buildings,
               "config": self.config, "versions": self.versions,
               "episodes": [e.to_json() for e in self.episodes]}
        return gzip.compress(json.dumps(doc, separators=(",", ":")).encode(), mtime=0)

    @classmethod
    def from_bytes(cls, data: bytes) -> EpisodeSet:
        try:
            doc = json.loads(gzip.decompress(data))
            eps = tuple(Episode.from_json(e) for e in doc["episodes"])
            return cls(doc["split"], doc["task"], int(doc["num_buildings"]), doc["config"],
                       doc["versions"], eps)
        except Exception as e:
            raise ValueError(f"malformed episode set: {e}") from e


def episode_set(
    split: str,
    task: str,
    count: int,
    *,
    num_buildings: int | None = None,
    config: EpisodeConfig | None = None,
    world_config=None,
    cache: Cache | None = None,
    progress: bool = True,
    lattice_loader: Callable[[int], Lattice] | None = None,
) -> EpisodeSet:
    """The first ``count`` episodes of ``(split, task)`` over ``num_buildings`` buildings,
    read from the cache or generated (and cached). ``split`` may be ``seeds:A-B``."""
    from .building import GENERATOR_VERSION
    from .world import WorldConfig, load_world

    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    cfg = config or EpisodeConfig()
    wcfg = world_config or WorldConfig()
    c = cache or Cache()
    nb = num_buildings or DEFAULT_BUILDINGS.get(split, 10)
    refs = resolve_buildings(split, nb)
    nb = len(refs)
    versions = {"generator": GENERATOR_VERSION, "episodes": EPISODE_VERSION}
    conf = {"episodes": to_dict(cfg), "building": to_dict(wcfg.building),
            "lattice": to_dict(wcfg.lattice)}
    scenes = [[scene_digest(r.seed, c), stored_pointnav(r.seed, c)] for r in refs if is_scene_seed(r.seed)]
    if scenes:  # an imported scene's episodes follow its mesh (imported again: new episodes)
        conf["scenes"] = scenes
    name = f"episodes-{split.replace(':', '_')}-{task}-{count}-{nb}-{config_key(versions, conf)}.json.gz"

    def build() -> EpisodeSet:
        load = lattice_loader or (lambda seed: load_world(seed, wcfg, cache=c).lattice)
        eps: list[Episode | None] = [None] * count
        bar = tqdm(total=count, desc=f"episodes {split}/{task}", unit="ep", disable=not progress)
        for b, ref in enumerate(refs):
            idx = range(b, count, nb)
            if not len(idx):
                continue
            lat = load(ref.seed)
            given = stored_pointnav(ref.seed, c) if is_scene_seed(ref.seed) and task in _PATH_TASKS else None
            for k, i in enumerate(idx):
                fixed = None
                if given:  # a scene's imported PointNav episodes, in their order, round and round
                    g = given[k % len(given)]
                    fixed = (g["start"], g["goal"])
                eps[i] = make_episode(lat, ref, task, i, cfg, fixed=fixed)
                bar.update(1)
        bar.close()
        return EpisodeSet(split, task, nb, conf, versions, tuple(eps))  # type: ignore[arg-type]

    return c.get_or_build(name, build, EpisodeSet.to_bytes, EpisodeSet.from_bytes)


def path_area_box(lat: Lattice, states, area_m: float) -> tuple[float, float, float, float]:
    """The ``area_m`` square ``(xmin, ymin, xmax, ymax)`` centred on the bounding box of the
    poses of ``states`` (a path's): where ``N-from-env`` images are drawn."""
    poses = lat.pose(np.asarray(states, np.int64).reshape(-1, 3))
    lo, hi = poses[:, :2].min(0), poses[:, :2].max(0)
    cx, cy = (lo + hi) / 2
    return _centred_box(float(cx), float(cy), float(area_m))


def env_reference_states(
    lat: Lattice, episode: Episode, n: int, *, area_m: float = 8.0
) -> tuple[State, ...]:
    """``n``-from-env reference states for any ``n`` (the factored sweeps over image counts).

    Random valid states in an ``area_m`` square centred on the bounding box of the
    episode's plan, drawn from a fixed permutation seeded by the episode: the set
    for ``n`` is a prefix of the set for any larger ``n`` (nested sweeps), and the
    same episode always gets the same states. Draws repeat only when the area
    holds fewer than ``n`` states.
    """
    if n < 1:
        raise ValueError(f"n = {n} reference images must be at least 1")
    pool = _states_in_box(lat, path_area_box(lat, episode.plan_states or (episode.start,), area_m))
    if len(pool) == 0:
        raise ValueError(f"episode {episode.episode_id}: no valid state within the {area_m} m area")
    rng = np.random.default_rng(np.random.SeedSequence(
        [_TASK_CODE[episode.task], episode.building_seed, episode.index, 0x454E56]))
    order = rng.permutation(len(pool))
    if n > len(order):
        order = np.concatenate([order, rng.integers(len(pool), size=n - len(order))])
    return tuple(tuple(int(v) for v in pool[i]) for i in order[:n])


def path_reference_states(episode: Episode, k: int) -> tuple[State, ...]:
    """``k``-from-path reference states for any ``k``: ``k`` distinct states of the episode's
    plan in path order, drawn from a permutation seeded by the episode (the same episode always
    gets the same states); every state of the plan when it has at most ``k``."""
    if k < 1:
        raise ValueError(f"k = {k} reference images must be at least 1")
    states = tuple(episode.plan_states) or (tuple(episode.start),)
    if k >= len(states):
        return tuple(states)
    rng = np.random.default_rng(np.random.SeedSequence(
        [_TASK_CODE[episode.task], episode.building_seed, episode.index, 0x504154]))
    return tuple(states[i] for i in np.sort(rng.permutation(len(states))[:k]))


def setting_reference_states(lat: Lattice, episode: Episode, setting: str) -> tuple[State, ...]:
    """The registered-image states of ``setting`` for ``episode``, as ``compare run`` uses
    them: the episode's stored ones, the plan's states for ``all-from-path``, else
    :func:`path_reference_states` for any ``k-from-path`` and :func:`env_reference_states` for
    any ``N-from-env`` (in an 8 m area, 12 m for long paths). ValueError naming the setting
    otherwise."""
    if setting in episode.references:
        return tuple(episode.references[setting])
    try:
        family, n = parse_setting(setting)
    except ValueError:
        raise ValueError(f"episode {episode.episode_id} has no reference setting {setting!r}; it has "
                         f"{', '.join(episode.references) or 'none'} (or use k-from-path, all-from-path or "
                         f"N-from-env)") from None
    if family == "path":
        return tuple(episode.plan_states) if n is None else path_reference_states(episode, n)
    return env_reference_states(lat, episode, n, area_m=12.0 if episode.task == "long" else 8.0)


def registered_states(episode: Episode, setting: str) -> Sequence[State]:
    """Alias of :meth:`Episode.reference_states` for readability at call sites."""
    return episode.reference_states(setting)
