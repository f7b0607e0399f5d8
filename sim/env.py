"""A Gymnasium environment for lattice navigation under noisy actuation.

Observations are a dict: ``rgb_<res>`` (res, res, 3) uint8 for every resolution
asked for (all from the same camera pose) and, when asked, ``depth_<res>``
(res, res) float32 z-depth in metres (``inf`` where nothing was hit). The true
state never appears in the observation, only in ``info``:

* ``state`` (ix, iy, theta), ``pose`` (x, y, yaw), ``distance`` (geodesic
  distance to the goal in actions), ``collision`` (a blocked forward),
  ``forward_failed`` (actuation noise), ``step``, ``episode_id``.

``terminated`` never fires (the paper runs a fixed number of steps);
``truncated`` fires at the episode's step budget. The reward is the decrease
of the geodesic distance (a convenience: the paper uses none).

Noise: a forward fails with probability ``p_fail`` (the agent stays). Step
``t``'s draw is fixed by the episode's noise seed and ``t``
(:func:`sim.lattice.forward_fail_draws`), so every method meets the same
failures at the same steps.

Sensing and actuation (:mod:`sim.sensing`): ``sensing`` ``ideal`` (the default) renders the
state's pose exactly; ``realistic`` jitters each frame's camera and adds photometric noise,
drawn from the noise seed and the step (so a failed forward's frame differs from the one
before). ``actuation`` ``lattice`` (the default) moves on the lattice; ``drift`` keeps a
continuous true pose (``info["pose"]``, and ``obs["pose"]`` with ``expose_state``) and reports
the valid lattice state nearest it as ``state`` (distance, success and the expert use it).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .config import check_range
from .episodes import Episode
from .lattice import UNREACHABLE, forward_fail_draws
from .sensing import (
    FRAME_STREAM,
    ActuationConfig,
    SensingConfig,
    apply_photometric,
    camera_world_from_cam,
    drift_draws,
    drift_step,
    frame_noise,
)
from .types import FORWARD, NUM_ACTIONS


class NavEnv(gym.Env):
    """Navigate a procedural building on the 40 cm lattice from first-person RGB."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        episodes: Sequence[Episode],
        *,
        resolutions: Sequence[int] = (64,),
        depth: bool = False,
        p_fail: float = 0.2,
        world_loader: Callable[[int], Any] | None = None,
        render_mode: str | None = None,
        max_worlds: int = 2,
        expose_state: bool = False,
        sensing: SensingConfig | None = None,
        actuation: ActuationConfig | None = None,
    ) -> None:
        """``episodes``: the episodes ``reset`` draws from (or picks with
        ``options={"episode": Episode | int}``). ``world_loader(seed) -> World``
        defaults to :func:`sim.world.load_world` with the default config.
        ``expose_state=True`` adds the true ``state`` (3,) int64 and ``pose`` (3,)
        float64 to observations: only for oracle baselines (e.g. oracle localization).
        ``resolutions=()``: observations without images, and nothing rendered (an agent that
        reads no images: an oracle, open loop; the draws are the same, keyed by seed and step).
        ``sensing`` / ``actuation``: :class:`~sim.sensing.SensingConfig` and
        :class:`~sim.sensing.ActuationConfig` (default ``ideal`` and ``lattice``, the paper's)."""
        if len(episodes) == 0:
            raise ValueError("NavEnv needs at least one episode")
        check_range("NavEnv", "p_fail", p_fail, 0.0, 1.0)
        res = tuple(int(r) for r in resolutions)
        for r in res:
            check_range("NavEnv", "resolutions", r, 8, 1024, integer=True)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r} is not supported; use None or 'rgb_array'")
        self.episodes = list(episodes)
        self.resolutions = res
        self.depth = bool(depth)
        self.p_fail = float(p_fail)
        self.sensing = sensing or SensingConfig()
        self.actuation = actuation or ActuationConfig()
        self.render_mode = render_mode
        if world_loader is None:
            from .world import load_world

            world_loader = load_world
        self._load = world_loader
        self._worlds: OrderedDict[int, Any] = OrderedDict()
        self._max_worlds = max_worlds
        obs = {f"rgb_{r}": spaces.Box(0, 255, (r, r, 3), np.uint8) for r in res}
        if self.depth:
            obs.update({f"depth_{r}": spaces.Box(0.0, np.inf, (r, r), np.float32) for r in res})
        self.expose_state = bool(expose_state)
        if self.expose_state:
            obs["state"] = spaces.Box(-(2**31), 2**31 - 1, (3,), np.int64)
            obs["pose"] = spaces.Box(-np.inf, np.inf, (3,), np.float64)
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.episode: Episode | None = None
        self._obs: dict[str, np.ndarray] | None = None

    # ---------------------------------------------------------------- helpers
    def world(self, seed: int):
        """The loaded world of building ``seed`` (an LRU of ``max_worlds``)."""
        if seed in self._worlds:
            self._worlds.move_to_end(seed)
            return self._worlds[seed]
        w = self._load(seed)
        self._worlds[seed] = w
        while len(self._worlds) > self._max_worlds:
            self._worlds.popitem(last=False)
        return w

    def observe(self, state, pose=None) -> dict[str, np.ndarray]:
        """The observation at a lattice state of the current episode's building (at the
        continuous ``pose`` (x, y, yaw) instead, when given), sensed as ``sensing`` says for
        the current step."""
        w = self._world
        pose = (w.lattice.pose(np.asarray(state)) if pose is None else np.asarray(pose, np.float64))[None]
        noise = None
        if self.episode is not None:
            noise = frame_noise(self.sensing, self.episode.noise_seed, FRAME_STREAM, self.t, 0)
        wc = None if noise is None else camera_world_from_cam(pose[0], w.config.camera, noise)[None]
        out: dict[str, np.ndarray] = {}
        for r in self.resolutions:
            ro = w.renderer.render(pose, r, depth=self.depth, world_from_cam=wc)
            out[f"rgb_{r}"] = apply_photometric(ro.rgb[0], self.sensing, noise)
            if self.depth:
                out[f"depth_{r}"] = ro.depth[0].astype(np.float32)
        if self.expose_state:
            out["state"] = np.asarray(state, np.int64)
            out["pose"] = pose[0].astype(np.float64)
        return out

    def _info(self, collided=False, failed=False) -> dict[str, Any]:
        return {
            "state": self.state,
            "pose": self._pose(),
            "distance": int(self._dist[self._world.lattice.index(self.state)]),
            "collision": bool(collided),
            "forward_failed": bool(failed),
            "step": self.t,
            "episode_id": self.episode.episode_id,
        }

    def _pose(self) -> np.ndarray:
        """The true pose: the continuous one under ``drift``, else the state's."""
        if self.actuation.drift:
            return self.pose.copy()
        return self._world.lattice.pose(np.asarray(self.state))

    def _drift(self, a: int, failed: bool) -> bool:
        """Move the continuous pose by action ``a`` (step ``t``'s draws); True on a collision."""
        z = self._drift_z[self.t] if self.t < len(self._drift_z) else np.zeros(4)
        self.pose, collided = drift_step(self._world.lattice, self.pose, a, failed, z, self.actuation)
        return collided

    # ---------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        ep = (options or {}).get("episode")
        if ep is None:
            ep = self.episodes[int(self.np_random.integers(len(self.episodes)))]
        elif isinstance(ep, int | np.integer):
            if not 0 <= ep < len(self.episodes):
                raise ValueError(f"episode index {ep} is out of range [0, {len(self.episodes) - 1}]")
            ep = self.episodes[int(ep)]
        self.episode = ep
        self._world = self.world(ep.building_seed)
        lat = self._world.lattice
        if not lat.is_valid(ep.start):
            raise ValueError(f"episode {ep.episode_id}: start {ep.start} is not a valid state "
                             f"(was it made with another lattice config?)")
        self._dist = lat.distances(ep.goal[:2])
        self._draws = forward_fail_draws(ep.noise_seed, max(ep.steps, 1))
        self.state = tuple(ep.start)
        self.t = 0
        self.collisions = 0
        if self.actuation.drift:
            self._drift_z = drift_draws(ep.noise_seed, max(ep.steps, 1))
            self.pose = lat.pose(np.asarray(self.state)).astype(np.float64)
            self._obs = self.observe(self.state, self.pose)
        else:
            self._obs = self.observe(self.state)
        return self._obs, self._info()

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"action {action!r} is not one of 0 stay, 1 left, 2 right, 3 forward")
        lat = self._world.lattice
        d_before = int(self._dist[lat.index(self.state)])
        u = self._draws[self.t] if self.t < len(self._draws) else 1.0
        failed = a == FORWARD and u < self.p_fail
        if self.actuation.drift:
            collided = self._drift(a, failed)
            self.state = lat.nearest_valid_state(self.pose)
        else:
            self.state, collided = lat.step(self.state, a, fail=failed)
        self.collisions += int(collided)
        self.t += 1
        self._obs = self.observe(self.state, self.pose if self.actuation.drift else None)
        info = self._info(collided, failed)
        d_after = info["distance"]
        reward = float(d_before - d_after) if max(d_before, d_after) < UNREACHABLE else 0.0
        truncated = self.t >= self.episode.steps
        return self._obs, reward, False, truncated, info

    def render(self):
        if self.render_mode == "rgb_array" and self._obs is not None and self.resolutions:
            return self._obs[f"rgb_{max(self.resolutions)}"]
        return None


PERTURBATION_AMOUNTS = dict(color=0.15, brightness=0.1, rotate_deg=5.0, scale=0.05, translate=0.05)
"""The default amounts of :class:`PerturbObservation` (the paper's robustness test)."""


def draw_perturbation(rng: np.random.Generator, *, color: float, brightness: float, rotate_deg: float,
                      scale: float, translate: float) -> dict[str, Any]:
    """One perturbation (see :class:`PerturbObservation`): ``gain (3,)``, ``shift``,
    ``angle`` (degrees), ``zoom`` and ``offset (2,)`` (share of the image size)."""
    return dict(gain=1.0 + rng.uniform(-color, color, 3),
                shift=255.0 * rng.uniform(-brightness, brightness),
                angle=rng.uniform(-rotate_deg, rotate_deg),
                zoom=1.0 + rng.uniform(-scale, scale),
                offset=rng.uniform(-translate, translate, 2))


def apply_perturbation(img: np.ndarray, p: dict[str, Any]) -> np.ndarray:
    """``img (H, W, 3)`` uint8 warped (rotation, zoom, shift; reflected borders), then
    colour-gained and brightness-shifted by the perturbation ``p``."""
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D((w / 2, h / 2), float(p["angle"]), float(p["zoom"]))
    m[:, 2] += np.asarray(p["offset"]) * np.array([w, h])
    out = cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    out = out.astype(np.float32) * p["gain"] + p["shift"]
    return np.clip(out, 0, 255).astype(np.uint8)


class PerturbObservation(gym.ObservationWrapper):
    """The paper's robustness test: colour changes and small affine transforms of
    the agent's RGB observations (the signature images stay fixed).

    Per episode (at ``reset``) a perturbation is drawn from the wrapper's own
    generator, seeded by ``seed`` and the reset's seed: a per-channel gain
    (``1 +- color``), a brightness shift (``+- brightness`` of 255), and an affine
    warp with rotation ``+- rotate_deg``, scale ``1 +- scale`` and translation
    ``+- translate`` of the image size. Every ``rgb_*`` key gets the same one.
    ``per_step=True`` (not in the paper): a new one is drawn before every step's
    observation as well, so that no two frames share a camera.
    """

    def __init__(self, env: gym.Env, *, seed: int = 0, color: float = 0.15,
                 brightness: float = 0.1, rotate_deg: float = 5.0, scale: float = 0.05,
                 translate: float = 0.05, per_step: bool = False) -> None:
        super().__init__(env)
        self.per_step = bool(per_step)
        for name, v, hi in (("color", color, 1.0), ("brightness", brightness, 1.0),
                            ("rotate_deg", rotate_deg, 45.0), ("scale", scale, 0.5),
                            ("translate", translate, 0.5)):
            check_range("PerturbObservation", name, v, 0.0, hi)
        self._base_seed = int(seed)
        self._rng = np.random.default_rng(self._base_seed)
        self.amounts = dict(color=color, brightness=brightness, rotate_deg=rotate_deg,
                            scale=scale, translate=translate)
        self._draw()

    def _draw(self) -> None:
        p = draw_perturbation(self._rng, **self.amounts)
        self.gain, self.shift, self.angle, self.zoom, self.offset = (
            p["gain"], p["shift"], p["angle"], p["zoom"], p["offset"])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng([self._base_seed, int(seed)])
        self._draw()
        return super().reset(seed=seed, options=options)

    def step(self, action):
        if self.per_step:
            self._draw()
        return super().step(action)

    def perturb(self, img: np.ndarray) -> np.ndarray:
        return apply_perturbation(img, dict(gain=self.gain, shift=self.shift, angle=self.angle,
                                            zoom=self.zoom, offset=self.offset))

    def observation(self, observation: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: self.perturb(v) if k.startswith("rgb_") else v for k, v in observation.items()}
