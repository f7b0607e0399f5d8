"""On-the-fly training data from the simulator (images from the sim's render cache).

The worlds every sampler draws from (:class:`WorldData`, :class:`WorldPool`) and the
policies' samplers. A sampler is a callable ``batcher(rng, it) -> dict of numpy arrays``
that :class:`learned.trainer.Trainer` uses as its ``batch_fn``; every draw comes from the
explicit ``np.random.Generator`` passed in, so a batch is a function of the generator's
state only (data workers use :func:`worker_generator`):

* :class:`PathFollowBatcher` / :func:`dagger_rollout`: path-following episodes rolled
  out under noisy actuation by a policy mixed with the expert, every visited TRUE state
  labelled with the expert's optimal actions (DAgger; the policy);
* the mappers' samplers, :class:`~learned.mapper_data.FreeSpaceBatcher` and
  :class:`~learned.mapper_data.MapPlanBatcher`, live in :mod:`learned.mapper_data`.

Frames (see :mod:`learned`): an **area frame** has its origin at the centre of the
area's square, axes along the world's (x east, y north); map cell ``(row, col)`` of an
``M x M`` map of ``cell_m`` cells has its centre at ``x = (col + 0.5) * cell_m - M *
cell_m / 2`` (same for ``y`` with ``row``). An **episode frame** is the world frame
translated to the episode's start position (no rotation).

Images come from :func:`sim.world.state_renders` (every valid lattice state rendered
once per building and resolution, cached on disk), looked up with ``np.searchsorted`` on
the flat indices of ``lattice.valid_states()``; ``render_cache=False`` renders live.
Under ``realistic`` sensing (:mod:`sim.sensing`) a view is one of ``variants`` renders of
its state from jittered cameras (:func:`sim.world.sensed_state_renders`, drawn per view)
with photometric noise added live (:func:`sim.sensing.photometric_batch`), registered at
that camera's pose (:meth:`WorldData.sense`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from sim.cache import Cache
from sim.episodes import SETTING_FAMILIES, Episode, setting_reference_states
from sim.lattice import Lattice, forward_fail_draws
from sim.sensing import (
    FRAME_STREAM,
    ActuationConfig,
    SensingConfig,
    apply_photometric,
    cameras_world_from_cam,
    drift_draws,
    drift_step,
    frame_noise,
    photometric_batch,
)
from sim.types import FORWARD, LEFT, RIGHT, STAY
from sim.world import World, WorldConfig, load_world, registered_images, sensed_state_renders, state_renders


# ----------------------------------------------------------------------------- seeds
def worker_generator(seed: int, worker_id: int, epoch: int = 0) -> np.random.Generator:
    """A generator for data worker ``worker_id`` in ``epoch``: ``SeedSequence(seed,
    spawn_key=(worker_id, epoch))``. Distinct ids or epochs give independent streams,
    none equal to the trainer's own ``SeedSequence(seed)`` stream."""
    for n, v in (("seed", seed), ("worker_id", worker_id), ("epoch", epoch)):
        if int(v) < 0:
            raise ValueError(f"worker_generator: {n} = {v} must be non-negative")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(worker_id), int(epoch))))


def _draw_count(rng: np.random.Generator, n: int | tuple[int, int] | Sequence[int] | range) -> int:
    """``n`` itself, or uniform in an inclusive ``(lo, hi)`` pair / a ``range``."""
    if isinstance(n, int | np.integer):
        if n < 1:
            raise ValueError(f"n_images = {n} must be at least 1")
        return int(n)
    if isinstance(n, range):
        return int(n[rng.integers(len(n))])
    lo, hi = (int(v) for v in n)
    if not 1 <= lo <= hi:
        raise ValueError(f"n_images range {n!r} must be (lo, hi) with 1 <= lo <= hi")
    return int(rng.integers(lo, hi + 1))


# ----------------------------------------------------------------------------- setting families
FAMILY_EVAL_COUNTS: dict[str, tuple[int | None, ...]] = {"env": (5, 10, 20, 40, 80, 160),
                                                         "path": (5, 10, None)}
"""The counts a family policy is validated on, one per val episode in turn (``None``: all
the path's states): the sweep's image counts for ``env``, the paper's settings for ``path``."""


def draw_family_count(rng: np.random.Generator, counts: tuple[int, int]) -> int:
    """An image count drawn log-uniformly from the inclusive range ``counts`` (as many draws
    between 5 and 10 as between 80 and 160): one draw from ``rng``."""
    lo, hi = (int(v) for v in counts)
    if not 1 <= lo <= hi:
        raise ValueError(f"image counts {counts!r} must be (lo, hi) with 1 <= lo <= hi")
    return int(np.clip(np.rint(np.exp(rng.uniform(np.log(lo), np.log(hi)))), lo, hi))


def family_setting(family: str, count: int | None) -> str:
    """The reference setting of ``count`` images of ``family`` (``None``: all the path's)."""
    if family not in SETTING_FAMILIES:
        raise ValueError(f"setting family {family!r} is not one of {', '.join(SETTING_FAMILIES)}")
    if count is None:
        if family != "path":
            raise ValueError("only the path family has an all-images setting")
        return "all-from-path"
    return f"{int(count)}-from-{family}"


def family_eval_settings(family: str, counts: tuple[int, int]) -> tuple[str, ...]:
    """The settings a ``family`` policy trained on ``counts`` is validated on, in turn
    (:data:`FAMILY_EVAL_COUNTS` within the range; all of the path's states always)."""
    lo, hi = (int(v) for v in counts)
    return tuple(family_setting(family, n) for n in FAMILY_EVAL_COUNTS[family]
                 if n is None or lo <= n <= hi)


# ----------------------------------------------------------------------------- worlds
@dataclass(eq=False)
class WorldData:
    """A loaded world plus the look-ups samplers need (valid states, renders, distances)."""

    world: World
    image_res: int = 64
    cache: Cache | None = None
    render_cache: bool = True
    max_goals: int = 64
    sensing: SensingConfig = field(default_factory=SensingConfig)
    """How the views are sensed (``realistic``: jittered renders and photometric noise)."""
    variants: int = 2
    """Realistic sensing: jittered renders per state to draw from (1-16)."""
    _dist: OrderedDict = field(default_factory=OrderedDict, repr=False)

    def __post_init__(self) -> None:
        if not 1 <= int(self.variants) <= 16:
            raise ValueError(f"WorldData.variants = {self.variants} is out of range [1, 16]")
        if self.sensing.realistic and not self.render_cache:
            raise ValueError("realistic sensing reads the jittered render banks: render_cache must be True")

    @property
    def lattice(self) -> Lattice:
        return self.world.lattice

    @property
    def seed(self) -> int:
        return int(self.world.building.seed)

    @cached_property
    def valid(self) -> np.ndarray:
        """(V, 3) int64 valid states (flat-index order)."""
        return self.lattice.valid_states()

    @cached_property
    def valid_idx(self) -> np.ndarray:
        """(V,) sorted flat indices of :attr:`valid`."""
        return self.lattice.index(self.valid)

    @cached_property
    def valid_xy(self) -> np.ndarray:
        """(V, 2) world xy of the valid states' nodes."""
        return self.lattice.node_xy(self.valid[:, 0], self.valid[:, 1])

    @cached_property
    def renders(self) -> np.ndarray:
        """(V, R, R, 3) uint8 renders of every valid state (from the sim cache)."""
        return state_renders(self.world, self.image_res, cache=self.cache)

    def rows(self, states) -> np.ndarray:
        """Rows of ``states`` (..., 3) in :attr:`valid` (refuses invalid states)."""
        s = np.asarray(states, dtype=np.int64)
        idx = self.lattice.index(s)
        r = np.searchsorted(self.valid_idx, idx)
        rc = np.minimum(r, len(self.valid_idx) - 1)
        if not np.all(self.valid_idx[rc] == idx):
            bad = s.reshape(-1, 3)[(self.valid_idx[rc] != idx).reshape(-1)][0]
            raise ValueError(f"state {tuple(int(v) for v in bad)} is not a valid lattice state of "
                             f"{self.lattice.building_id}")
        return rc

    def images(self, states) -> np.ndarray:
        """(..., R, R, 3) uint8 images at lattice ``states`` (..., 3)."""
        s = np.asarray(states, dtype=np.int64)
        if self.render_cache:
            return self.renders[self.rows(s)]
        self.rows(s)
        poses = self.lattice.pose(s.reshape(-1, 3))
        rgb = self.world.renderer.render(poses, self.image_res, depth=False).rgb
        return rgb.reshape(*s.shape[:-1], self.image_res, self.image_res, 3)

    @cached_property
    def banks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Realistic sensing: ``variants`` pairs ``(renders (V, R, R, 3), poses (V, 3))`` of every
        valid state from the jittered cameras of :func:`sim.world.sensed_state_renders`."""
        return [sensed_state_renders(self.world, self.image_res, self.sensing, k, cache=self.cache)
                for k in range(int(self.variants))]

    def sense_rows(self, rows, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``(images (..., R, R, 3) uint8, poses (..., 3) float64)`` of valid-state ``rows``
        (...,) as the robot's camera senses them: under ``ideal`` the renders and the states'
        poses (``rng`` unused); under ``realistic`` for each view a bank drawn from ``rng``,
        its jittered camera's pose and live photometric noise."""
        rows = np.asarray(rows, np.int64)
        if not self.sensing.realistic:
            return self.renders[rows], self.lattice.pose(self.valid[rows])
        banks = self.banks
        k = rng.integers(len(banks), size=rows.shape)
        r = self.image_res
        img = np.empty((*rows.shape, r, r, 3), np.uint8)
        pose = np.empty((*rows.shape, 3), np.float64)
        for v, (renders, poses) in enumerate(banks):
            m = k == v
            img[m] = renders[rows[m]]
            pose[m] = poses[rows[m]]
        flat = photometric_batch(img.reshape(-1, r, r, 3), self.sensing, rng)
        return flat.reshape(img.shape), pose

    def render_views(self, poses, noise_seeds, step: int) -> np.ndarray:
        """(n, R, R, 3) uint8 views rendered live at continuous robot poses (n, 3) (``drift``
        rollouts), sensed as ``sensing`` says with each view's noise drawn from its episode's
        noise seed and ``step`` (:func:`sim.sensing.frame_noise`)."""
        p = np.asarray(poses, np.float64).reshape(-1, 3)
        cam = self.world.config.camera
        if not self.sensing.realistic:
            return self.world.renderer.render(p, self.image_res, depth=False).rgb
        noises = [frame_noise(self.sensing, int(s), FRAME_STREAM, int(step), 0) for s in noise_seeds]
        wc = cameras_world_from_cam(p, cam, np.stack([z.jitter for z in noises]))
        rgb = self.world.renderer.render(p, self.image_res, depth=False, world_from_cam=wc).rgb
        return np.stack([apply_photometric(im, self.sensing, z) for im, z in zip(rgb, noises, strict=True)])

    def sense(self, states, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sense_rows` of lattice ``states`` (..., 3); under ``ideal`` without the render
        cache the views are rendered live (as :meth:`images`)."""
        s = np.asarray(states, dtype=np.int64)
        if not self.render_cache:
            return self.images(s), self.lattice.pose(s)
        return self.sense_rows(self.rows(s), rng)

    def distances(self, goal_xy: tuple[int, int]) -> np.ndarray:
        """(S,) int32 distances to goal node ``goal_xy`` (an LRU of ``max_goals``)."""
        key = (int(goal_xy[0]), int(goal_xy[1]))
        if key in self._dist:
            self._dist.move_to_end(key)
            return self._dist[key]
        d = self.lattice.distances(key)
        self._dist[key] = d
        while len(self._dist) > self.max_goals:
            self._dist.popitem(last=False)
        return d

    def optimal(self, dist: np.ndarray, idx) -> np.ndarray:
        """(..., 4) bool optimal-action masks at flat indices ``idx``; equals
        ``lattice.optimal_actions(dist)[idx]`` without computing every state."""
        idx = np.asarray(idx, dtype=np.int64)
        nd = dist[self.lattice.successors()[idx]].astype(np.int64)
        return nd == nd.min(axis=-1, keepdims=True)


class WorldPool:
    """Worlds by building seed, loaded lazily (an LRU of ``max_worlds``; worlds passed in
    directly are kept). ``buildings``: seeds and/or loaded :class:`~sim.world.World` s."""

    def __init__(
        self,
        buildings: Sequence[int | World] | WorldPool,
        *,
        image_res: int = 64,
        cache: Cache | str | Path | None = None,
        world_config: WorldConfig | None = None,
        world_loader: Callable[[int], World] | None = None,
        max_worlds: int = 4,
        render_cache: bool = True,
        render_threads: int = 0,
        sensing: SensingConfig | None = None,
        variants: int = 2,
        actuation: ActuationConfig | None = None,
        live_views: bool = False,
    ) -> None:
        self.image_res = int(image_res)
        self.sensing = sensing or SensingConfig()
        self.variants = int(variants)
        self.actuation = actuation or ActuationConfig()
        """How the rollouts move the robot (``drift``: continuous poses, views rendered live)."""
        self.live_views = bool(live_views)
        """Rollouts render every view live, sensed from the rollout's noise seed and the step as
        :class:`sim.env.NavEnv` senses it (evaluation), instead of reading the render banks."""
        self.cache = cache if isinstance(cache, Cache) or cache is None else Cache(cache)
        self.render_cache = render_cache
        self._fixed: dict[int, WorldData] = {}
        seeds: list[int] = []
        for b in buildings:
            if isinstance(b, World):
                self._fixed[int(b.building.seed)] = self._wrap(b)
                seeds.append(int(b.building.seed))
            else:
                seeds.append(int(b))
        if not seeds:
            raise ValueError("WorldPool needs at least one building")
        self.seeds: tuple[int, ...] = tuple(seeds)
        self._load = world_loader or (lambda s: load_world(s, world_config, cache=self.cache,
                                                           render_threads=render_threads))
        self._lru: OrderedDict[int, WorldData] = OrderedDict()
        self.max_worlds = max_worlds

    def _wrap(self, w: World) -> WorldData:
        return WorldData(w, self.image_res, self.cache, self.render_cache, sensing=self.sensing,
                         variants=self.variants)

    def __len__(self) -> int:
        return len(self.seeds)

    def __getitem__(self, seed: int) -> WorldData:
        seed = int(seed)
        if seed in self._fixed:
            return self._fixed[seed]
        if seed in self._lru:
            self._lru.move_to_end(seed)
            return self._lru[seed]
        wd = self._wrap(self._load(seed))
        self._lru[seed] = wd
        while len(self._lru) > self.max_worlds:
            self._lru.popitem(last=False)
        return wd

    def sample(self, rng: np.random.Generator) -> WorldData:
        return self[self.seeds[int(rng.integers(len(self.seeds)))]]


def sensing_kw(config: Any) -> dict[str, Any]:
    """``{"sensing", "variants"[, "actuation"]}`` keywords of a batcher or pool for a training
    config's ``sensing`` / ``sensing_variants`` (/ ``actuation``) fields (the paper's ideal
    renders and lattice moves when it has none)."""
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    out = {"sensing": SENSING_PRESETS[getattr(config, "sensing", "ideal")],
           "variants": int(getattr(config, "sensing_variants", 2))}
    if getattr(config, "actuation", "lattice") != "lattice":
        out["actuation"] = ACTUATION_PRESETS[config.actuation]
    return out


def sensing_seeds(config: Any) -> dict[str, Any]:
    """The card's record of a realistic training run's sensing (nothing for the paper's ideal
    renders, so that runs from before the field resume as they were)."""
    mode = getattr(config, "sensing", "ideal")
    out = {} if mode == "ideal" else {"sensing": mode, "sensing_variants": int(config.sensing_variants)}
    if getattr(config, "actuation", "lattice") != "lattice":
        out["actuation"] = config.actuation
    return out


def _pool(buildings, **kw) -> WorldPool:
    if isinstance(buildings, WorldPool):
        if buildings.image_res != kw.get("image_res", buildings.image_res):
            raise ValueError(f"WorldPool renders at {buildings.image_res} px, the batcher wants "
                             f"{kw['image_res']} px")
        if kw.get("sensing") is not None and kw["sensing"] != buildings.sensing:
            raise ValueError(f"WorldPool senses {buildings.sensing.mode}, the batcher wants "
                             f"{kw['sensing'].mode}")
        return buildings
    return WorldPool(buildings, **kw)


# ----------------------------------------------------------------------------- DAgger
def expert_action(optimal: np.ndarray) -> np.ndarray:
    """One optimal action per (…, 4) mask: stay if optimal (only at the goal), else
    forward, then left, then right (as :meth:`sim.lattice.Lattice.expert_plan`)."""
    opt = np.asarray(optimal, bool)
    out = np.full(opt.shape[:-1], FORWARD, np.int64)
    for a in (RIGHT, LEFT, FORWARD, STAY):  # later assignments win: highest priority last
        out = np.where(opt[..., a], a, out)
    return out


PolicyFn = Callable[[np.ndarray, int], Any]


def dagger_rollout(
    episodes: Sequence[Episode],
    policy: PolicyFn | None,
    rng: np.random.Generator,
    pool: WorldPool,
    *,
    steps: int | None = None,
    p_fail: float = 0.2,
    beta: float = 0.0,
    fresh_noise: bool = True,
) -> dict[str, Any]:
    """Roll out ``episodes`` (B) for ``steps`` (default: the largest episode budget) under
    noisy actuation, labelling every visited TRUE state with the expert's optimal actions.

    ``policy(obs, t) -> actions``: ``obs`` (B, R, R, 3) uint8 observations at step ``t``;
    returns (B,) actions (anything ``np.asarray`` takes; ``None`` policy = expert only). A policy
    with an ``observe_states(states)`` method is handed the (B, 3) true states before each call
    (for diagnostic oracles such as :class:`learned.probe.OraclePointerPolicy`).
    With probability ``beta`` (per episode and step) the expert's action (from the true
    state) is executed instead of the policy's. Forward ``t`` of an episode fails iff
    ``forward_fail_draws(noise_seed, T)[t] < p_fail``; the noise seed is drawn from ``rng``
    (``fresh_noise``) or is the episode's own (the evaluation's failures).

    Returns (T steps):

    * ``obs`` (B, T, R, R, 3) uint8: observation at ``states[:, t]``;
    * ``states`` (B, T + 1, 3) int64 true states (``states[:, T]`` the final one);
      ``distance`` (B, T + 1) int32 geodesic distance to the goal;
    * ``optimal`` (B, T, 4) bool: expert's optimal actions at the true ``states[:, t]``;
    * ``actions`` (B, T) int64 executed; ``policy_actions`` (B, T) int64 (-1 without a
      policy); ``expert_actions`` (B, T) int64; ``expert_used`` (B, T) bool;
    * ``forward_failed`` (B, T) bool (noise); ``collided`` (B, T) bool (blocked forward);
    * ``noise_seed`` (B,) int64; ``building`` (B,) int64;
    * under ``pool.actuation`` ``drift`` (or ``pool.live_views``): ``poses`` (B, T + 1, 3)
      float64 the true poses, continuous under drift (the states are the valid lattice states
      nearest them); the views are rendered live there, sensed as ``pool.sensing`` says from
      each rollout's noise seed and the step, as :class:`sim.env.NavEnv` senses them.
    """
    bsz = len(episodes)
    if bsz == 0:
        raise ValueError("dagger_rollout needs at least one episode")
    if not 0.0 <= beta <= 1.0 or not 0.0 <= p_fail <= 1.0:
        raise ValueError(f"beta = {beta} and p_fail = {p_fail} must lie in [0, 1]")
    t_max = int(steps if steps is not None else max(e.steps for e in episodes))
    r = pool.image_res
    wds = [pool[e.building_seed] for e in episodes]
    dists = [wd.distances(tuple(e.goal[:2])) for wd, e in zip(wds, episodes, strict=True)]
    seeds = np.array([int(rng.integers(2**31 - 1)) if fresh_noise else int(e.noise_seed)
                      for e in episodes], np.int64)
    fails = np.stack([forward_fail_draws(int(s), t_max) for s in seeds]) < p_fail  # (B, T)
    mix = rng.random((bsz, t_max)) < beta
    out = {
        "obs": np.empty((bsz, t_max, r, r, 3), np.uint8),
        "states": np.empty((bsz, t_max + 1, 3), np.int64),
        "distance": np.empty((bsz, t_max + 1), np.int32),
        "optimal": np.empty((bsz, t_max, 4), bool),
        "actions": np.empty((bsz, t_max), np.int64),
        "policy_actions": np.full((bsz, t_max), -1, np.int64),
        "expert_actions": np.empty((bsz, t_max), np.int64),
        "expert_used": np.empty((bsz, t_max), bool),
        "forward_failed": np.zeros((bsz, t_max), bool),
        "collided": np.zeros((bsz, t_max), bool),
        "noise_seed": seeds,
        "building": np.array([e.building_seed for e in episodes], np.int64),
    }
    idx = np.empty(bsz, np.int64)
    for b, (wd, e) in enumerate(zip(wds, episodes, strict=True)):
        if not wd.lattice.is_valid(e.start):
            raise ValueError(f"episode {e.episode_id}: start {e.start} is not a valid state")
        idx[b] = wd.lattice.index(e.start)
    act_cfg = getattr(pool, "actuation", None)
    drift = act_cfg is not None and act_cfg.drift
    live = drift or bool(getattr(pool, "live_views", False))
    if live:  # the true poses (continuous under drift); the state is the valid lattice state nearest each
        zs = np.stack([drift_draws(int(s), t_max) for s in seeds]) if drift else None  # (B, T, 4)
        cont = np.stack([wd.lattice.pose(np.asarray(e.start)) for wd, e in zip(wds, episodes, strict=True)])
        out["poses"] = np.empty((bsz, t_max + 1, 3), np.float64)
    rows = np.empty(bsz, np.int64)
    for t in range(t_max + 1):
        for b, wd in enumerate(wds):
            st = wd.lattice.state_of(idx[b])
            out["states"][b, t] = st
            out["distance"][b, t] = dists[b][idx[b]]
            if live:
                out["poses"][b, t] = cont[b]
            if t < t_max:
                rows[b] = wd.rows(st)
                if live:
                    pass  # rendered live below, one call per building
                elif wd.sensing.realistic:  # the view as sensed: a jittered render, photometric noise
                    out["obs"][b, t] = wd.sense_rows(rows[b : b + 1], rng)[0][0]
                else:
                    out["obs"][b, t] = wd.renders[rows[b]] if wd.render_cache else wd.images(st)
                out["optimal"][b, t] = wd.optimal(dists[b], idx[b])
        if live and t < t_max:
            for seed_b in sorted({e.building_seed for e in episodes}):
                bs = [b for b, e in enumerate(episodes) if e.building_seed == seed_b]
                out["obs"][bs, t] = wds[bs[0]].render_views(cont[bs], seeds[bs], t)
        if t == t_max:
            break
        exp = expert_action(out["optimal"][:, t])
        out["expert_actions"][:, t] = exp
        if policy is None:
            act = exp.copy()
            out["expert_used"][:, t] = True
        else:
            if hasattr(policy, "observe_states"):  # diagnostics only (an oracle pointer): never trained on
                policy.observe_states(out["states"][:, t])
            pa = np.asarray(policy(out["obs"][:, t], t)).astype(np.int64).reshape(-1)
            if pa.shape != (bsz,) or pa.min() < 0 or pa.max() > 3:
                raise ValueError(f"policy returned {pa!r}; expected {bsz} actions in 0..3")
            out["policy_actions"][:, t] = pa
            out["expert_used"][:, t] = mix[:, t]
            act = np.where(mix[:, t], exp, pa)
        out["actions"][:, t] = act
        for b, wd in enumerate(wds):
            a = int(act[b])
            if drift:
                cont[b], coll = drift_step(wd.lattice, cont[b], a, bool(fails[b, t]), zs[b, t], act_cfg)
                out["forward_failed"][b, t] = a == FORWARD and bool(fails[b, t])
                out["collided"][b, t] = coll
                idx[b] = int(wd.lattice.index(wd.lattice.nearest_valid_state(cont[b])))
                continue
            nxt = int(wd.lattice.successors()[idx[b], a])
            if a == FORWARD:
                if fails[b, t]:
                    out["forward_failed"][b, t] = True
                    nxt = int(idx[b])
                elif nxt == idx[b]:
                    out["collided"][b, t] = True
            idx[b] = nxt
            if live:
                cont[b] = wd.lattice.pose(wd.lattice.state_of(nxt))
    return out


class PathFollowBatcher:
    """DAgger batches for the path-following policy: ``batch_size`` episodes drawn from
    ``episodes`` (with replacement), their reference images, and a :func:`dagger_rollout`
    by ``policy`` mixed with the expert at ``beta`` (a number or ``beta(it)``).

    ``reference_setting`` is a setting (``40-from-env``) or a family (``env``, ``path``:
    :data:`sim.episodes.SETTING_FAMILIES`); a family batch draws its count from ``counts``
    (:func:`draw_family_count`, once per batch, from the batch's generator) and
    :meth:`references` then needs the settings given.

    Before each rollout, ``policy.reset(refs)`` is called when the policy has a ``reset``
    method (``refs``: the reference part of the batch below), so that a recurrent policy can
    build its path signature and zero its state. ``policy=None`` rolls out the expert.

    Batch = the rollout's arrays plus (K = most reference states in the batch):

    * ``ref_images`` (B, K, R, R, 3) uint8, ``ref_states`` (B, K, 3) int64 (padding: the
      last state repeated), ``ref_poses`` (B, K, 3) float32 in the episode frame,
      ``ref_mask`` (B, K) bool;
    * ``plan_actions`` (B, L) int64 padded with -1, ``plan_len`` (B,) int64;
      ``plan_states`` (B, L + 1, 3) int64 (start to goal) padded with -1;
    * ``goal_pose`` (B, 3) float32 and ``start_pose`` (B, 3) float32 in the episode frame;
      ``episode`` (B,) int64 indices into ``episodes``;
    * with ``path_images=True``: ``path_images`` (B, L + 1, R, R, 3) uint8, the views at
      ``plan_states`` (padding: the goal's view), the real features the auxiliary loss ties
      the synthesized ones to when the references are not the path's own images.
    """

    def __init__(
        self,
        episodes: Sequence[Episode],
        buildings: Sequence[int | World] | WorldPool,
        *,
        policy: PolicyFn | None = None,
        beta: float | Callable[[int], float] = 1.0,
        batch_size: int = 16,
        steps: int | None = None,
        p_fail: float = 0.2,
        fresh_noise: bool = True,
        reference_setting: str | None = "all-from-path",
        image_res: int = 64,
        cache: Cache | str | Path | None = None,
        world_config: WorldConfig | None = None,
        world_loader: Callable[[int], World] | None = None,
        max_worlds: int = 4,
        render_cache: bool = True,
        path_images: bool = False,
        sensing: SensingConfig | None = None,
        variants: int = 2,
        actuation: ActuationConfig | None = None,
        counts: tuple[int, int] = (5, 160),
    ) -> None:
        if len(episodes) == 0:
            raise ValueError("PathFollowBatcher needs at least one episode")
        self.family = reference_setting if reference_setting in SETTING_FAMILIES else None
        self.counts = (int(counts[0]), int(counts[1]))
        if self.family is not None:
            draw_family_count(np.random.default_rng(0), self.counts)  # ValueError on a bad range
        self.path_images = bool(path_images)
        self.episodes = list(episodes)
        self.pool = _pool(buildings, image_res=image_res, cache=cache, world_config=world_config,
                          world_loader=world_loader, max_worlds=max_worlds, render_cache=render_cache,
                          sensing=sensing, variants=variants, actuation=actuation)
        self.policy, self.beta = policy, beta
        self.batch_size, self.steps, self.p_fail = int(batch_size), steps, float(p_fail)
        self.fresh_noise, self.reference_setting = fresh_noise, reference_setting

    def references(self, eps: Sequence[Episode], rng: np.random.Generator | None = None,
                   settings: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """The reference part of a batch for ``eps`` (see the class docstring); ``rng`` draws the
        realistic sensing of the images (needed only under ``realistic``); ``settings``: each
        episode's reference setting (default: the batcher's; a family batcher needs them)."""
        bsz, r = len(eps), self.pool.image_res
        if settings is None:
            if self.family is not None:
                raise ValueError(f"a {self.family}-family batcher needs each episode's setting")
            settings = [self.reference_setting] * bsz
        if len(settings) != bsz:
            raise ValueError(f"{len(settings)} settings for {bsz} episodes")
        refs = [setting_reference_states(self.pool[e.building_seed].lattice, e, st) if st
                else (tuple(e.start),) for e, st in zip(eps, settings, strict=True)]
        k = max(len(s) for s in refs)
        lmax = max(max(len(e.plan_actions) for e in eps), 1)
        out = {
            "ref_images": np.empty((bsz, k, r, r, 3), np.uint8),
            "ref_states": np.empty((bsz, k, 3), np.int64),
            "ref_poses": np.empty((bsz, k, 3), np.float32),
            "ref_mask": np.zeros((bsz, k), bool),
            "plan_actions": np.full((bsz, lmax), -1, np.int64),
            "plan_len": np.array([len(e.plan_actions) for e in eps], np.int64),
            "plan_states": np.full((bsz, lmax + 1, 3), -1, np.int64),
            "start_pose": np.empty((bsz, 3), np.float32),
            "goal_pose": np.empty((bsz, 3), np.float32),
        }
        if self.path_images:
            out["path_images"] = np.empty((bsz, lmax + 1, r, r, 3), np.uint8)
        for b, (e, s) in enumerate(zip(eps, refs, strict=True)):
            wd = self.pool[e.building_seed]
            st = np.array(list(s) + [s[-1]] * (k - len(s)), np.int64)
            origin = wd.lattice.pose(np.array(e.start))
            shift = np.array([origin[0], origin[1], 0.0])
            out["ref_states"][b] = st
            if wd.sensing.realistic and getattr(self.pool, "live_views", False):
                # evaluation: the registered images as compare run senses them (the episode's noise
                # seed, image by image), registered where their camera was
                reg = registered_images(wd.world, s, (r,), sensing=wd.sensing, noise_seed=e.noise_seed)
                n = len(s)
                out["ref_images"][b, :n], out["ref_images"][b, n:] = reg.rgb[r], reg.rgb[r][-1]
                out["ref_poses"][b, :n], out["ref_poses"][b, n:] = reg.poses - shift, reg.poses[-1] - shift
            elif wd.sensing.realistic:  # registered where the jittered camera was
                out["ref_images"][b], pose = wd.sense(st, rng)
                out["ref_poses"][b] = pose - shift
            else:
                out["ref_images"][b] = wd.images(st)
                out["ref_poses"][b] = wd.lattice.pose(st) - shift
            out["ref_mask"][b, : len(s)] = True
            out["plan_actions"][b, : len(e.plan_actions)] = e.plan_actions
            if e.plan_states:
                out["plan_states"][b, : len(e.plan_states)] = np.asarray(e.plan_states, np.int64)
            if self.path_images:
                ps = list(e.plan_states) or [tuple(e.start)]
                ps = np.array(ps + [ps[-1]] * (lmax + 1 - len(ps)), np.int64)
                out["path_images"][b] = wd.sense(ps, rng)[0] if wd.sensing.realistic else wd.images(ps)
            out["start_pose"][b] = wd.lattice.pose(np.array(e.start)) - shift
            out["goal_pose"][b] = wd.lattice.pose(np.array(e.goal)) - shift
        return out

    def sample(self, rng: np.random.Generator, it: int = 0) -> dict[str, Any]:
        pick = rng.integers(len(self.episodes), size=self.batch_size)
        eps = [self.episodes[i] for i in pick]
        settings = None
        if self.family is not None:  # one count per batch, drawn after the episodes
            settings = [family_setting(self.family, draw_family_count(rng, self.counts))] * len(eps)
        refs = self.references(eps, rng, settings)
        if self.policy is not None and hasattr(self.policy, "reset"):
            self.policy.reset(refs)
        beta = float(self.beta(it)) if callable(self.beta) else float(self.beta)
        roll = dagger_rollout(eps, self.policy, rng, self.pool, steps=self.steps, p_fail=self.p_fail,
                              beta=beta, fresh_noise=self.fresh_noise)
        return {**roll, **refs, "episode": pick.astype(np.int64)}

    def __call__(self, rng: np.random.Generator, it: int = 0) -> dict[str, Any]:
        return self.sample(rng, it)


OBS_AUGMENTS = ("none", "perturb", "perturb-half")
"""Training-time augmentation of the policies' observations: "none", "perturb" (each
episode of a batch gets one perturbation of the family of ``sim.env.PerturbObservation``,
with its default amounts, on all its observations; the signature images stay clean) or
"perturb-half" (each episode perturbed with probability 1/2, the others left clean)."""

OBS_AUGMENT_P = {"perturb": 1.0, "perturb-half": 0.5}
"""The share of a batch's episodes each perturbing augmentation perturbs."""


def perturb_observations(obs: np.ndarray, rng: np.random.Generator,
                         amounts: dict | None = None, p: float = 1.0) -> np.ndarray:
    """``obs (B, T, H, W, 3)`` uint8 with one perturbation drawn per episode ``b`` and applied
    to its ``T`` frames, as ``PerturbObservation`` does to an episode's observations.
    ``p`` < 1: each episode is perturbed with probability ``p`` (drawn first, for the whole
    batch) and copied unchanged otherwise; ``p = 1`` draws nothing more (the same bytes as
    before the argument existed)."""
    from sim.env import PERTURBATION_AMOUNTS, apply_perturbation, draw_perturbation

    obs = np.asarray(obs)
    if obs.ndim != 5 or obs.shape[-1] != 3 or obs.dtype != np.uint8:
        raise ValueError(f"perturb_observations expects (B, T, H, W, 3) uint8, got {obs.shape} {obs.dtype}")
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"perturbation probability p={p} is out of range [0, 1]")
    a = PERTURBATION_AMOUNTS if amounts is None else amounts
    pick = np.ones(obs.shape[0], bool) if p >= 1.0 else rng.random(obs.shape[0]) < p
    out = obs.copy()
    for b in np.flatnonzero(pick):
        q = draw_perturbation(rng, **a)
        for t in range(obs.shape[1]):
            out[b, t] = apply_perturbation(obs[b, t], q)
    return out


__all__ = [
    "FAMILY_EVAL_COUNTS", "OBS_AUGMENTS", "OBS_AUGMENT_P", "PathFollowBatcher", "draw_family_count",
    "family_eval_settings", "family_setting", "WorldData",
    "WorldPool", "dagger_rollout", "expert_action", "perturb_observations", "sensing_kw", "sensing_seeds",
    "worker_generator",
]
