"""Pose tracking on the plane with GTSAM: commanded-action odometry plus robust pose fixes.

Frames: every pose is ``(x, y, yaw)`` in the **world** frame of :mod:`sim.scene`
(metres; yaw in radians, counter-clockwise from +x). Poses are ``gtsam.Pose2``
internally, so yaw wraps on the circle (``Pose2`` keeps it in ``(-pi, pi]``).

The graph is a chain ``x0 - x1 - ... - xn``, one variable per executed action:

* ``reset(start)`` puts a Gaussian prior on ``x0``;
* ``predict(action)`` adds a ``BetweenFactorPose2`` expressed in the **body**
  frame of the previous pose (x forward, y left): forward is a mean motion of
  ``(1 - p_fail) * step_m`` along body x with variance
  ``p_fail (1 - p_fail) step_m^2 + sigma_forward_m^2`` (the Bernoulli failure of
  :class:`sim.env.NavEnv` matched in its first two moments), rotations are
  ``+-pi/2`` about z with a small yaw noise, stay is the identity;
* ``add_fix(pose, inliers)`` adds a Huber-robust ``PriorFactorPose2`` on the
  newest pose (a PnP relocalization or an oracle pose);
* ``update()`` hands ISAM2 only the factors and values added since the last
  update, then clears them;
* ``estimate()`` returns the newest pose and its marginal covariance. The
  covariance is GTSAM's: in the tangent space of the pose, i.e. the pose's own
  body frame, ordered ``(x forward, y left, yaw)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import gtsam
import numpy as np

from sim.config import ConfigError, check_range
from sim.types import FORWARD, LEFT, RIGHT, STAY


@dataclass(frozen=True)
class LocalizerConfig:
    """Noise models of the planar pose tracker (all sigmas are standard deviations)."""

    p_fail: float = 0.2
    """Probability that a forward command does not move the robot (the env's actuation noise)."""
    step_m: float = 0.40
    """Commanded forward step (metres): the lattice spacing."""
    sigma_forward_m: float = 0.02
    """Extra along-track noise of a forward move, on top of the failure term (metres)."""
    sigma_lateral_m: float = 0.02
    """Cross-track noise of a forward move (metres)."""
    sigma_turn_rad: float = 0.02
    """Yaw noise of any action (radians)."""
    sigma_stay_m: float = 0.005
    """Position noise of a stay or a turn in place (metres)."""
    start_sigma_m: float = 0.01
    """Prior on the start position (metres)."""
    start_sigma_rad: float = 0.01
    """Prior on the start yaw (radians)."""
    fix_sigma_m: float = 0.05
    """Default position sigma of a pose fix (metres)."""
    fix_sigma_rad: float = 0.05
    """Default yaw sigma of a pose fix (radians)."""
    huber_k: float = 1.345
    """Huber threshold on the whitened fix residual."""
    min_inliers: int = 12
    """Fixes with fewer PnP inliers are ignored."""
    relinearize_threshold: float = 0.01
    """ISAM2 relinearization threshold (tangent-space units)."""

    def __post_init__(self) -> None:
        o = "LocalizerConfig"
        check_range(o, "p_fail", self.p_fail, 0.0, 0.99)
        check_range(o, "step_m", self.step_m, 0.01, 5.0)
        for name in ("sigma_forward_m", "sigma_lateral_m", "sigma_stay_m", "start_sigma_m",
                     "fix_sigma_m"):
            check_range(o, name, getattr(self, name), 1e-6, 10.0)
        for name in ("sigma_turn_rad", "start_sigma_rad", "fix_sigma_rad"):
            check_range(o, name, getattr(self, name), 1e-6, math.pi)
        check_range(o, "huber_k", self.huber_k, 1e-3, 100.0)
        check_range(o, "min_inliers", self.min_inliers, 0, 100_000, integer=True)
        check_range(o, "relinearize_threshold", self.relinearize_threshold, 1e-6, 10.0)

    # ------------------------------------------------------------------ model
    def odometry(self, action: int) -> tuple[np.ndarray, np.ndarray]:
        """``(mean (dx, dy, dyaw) in the body frame, sigmas (3,))`` of a commanded action."""
        p, s = self.p_fail, self.step_m
        if action == FORWARD:
            mean = np.array([(1.0 - p) * s, 0.0, 0.0])
            sx = math.sqrt(p * (1.0 - p) * s * s + self.sigma_forward_m**2)
            return mean, np.array([sx, self.sigma_lateral_m, self.sigma_turn_rad])
        if action in (LEFT, RIGHT):
            dyaw = math.pi / 2 if action == LEFT else -math.pi / 2
            return (np.array([0.0, 0.0, dyaw]),
                    np.array([self.sigma_stay_m, self.sigma_stay_m, self.sigma_turn_rad]))
        if action == STAY:
            return np.zeros(3), np.array([self.sigma_stay_m, self.sigma_stay_m, self.sigma_turn_rad])
        raise ValueError(f"action {action!r} is not one of 0 stay, 1 left, 2 right, 3 forward")


def _pose2(p) -> gtsam.Pose2:
    x, y, yaw = (float(v) for v in np.asarray(p, np.float64).reshape(3))
    return gtsam.Pose2(x, y, yaw)


def _arr(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()], np.float64)


class Pose2Localizer:
    """Incremental (ISAM2) tracker of the robot's planar pose; see the module docstring."""

    def __init__(self, cfg: LocalizerConfig | None = None) -> None:
        self.cfg = cfg or LocalizerConfig()
        self._odom = {a: self.cfg.odometry(a) for a in (STAY, LEFT, RIGHT, FORWARD)}
        self._odom_noise = {a: gtsam.noiseModel.Diagonal.Sigmas(s) for a, (_, s) in self._odom.items()}
        self._huber = gtsam.noiseModel.mEstimator.Huber.Create(self.cfg.huber_k)
        self._default_fix = self._robust(self.cfg.fix_sigma_m, self.cfg.fix_sigma_rad)
        self.update_ms: list[float] = []
        self._isam: gtsam.ISAM2 | None = None

    def _robust(self, sigma_m: float, sigma_rad: float):
        base = gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_m, sigma_m, sigma_rad], np.float64))
        return gtsam.noiseModel.Robust.Create(self._huber, base)

    @staticmethod
    def key(i: int) -> int:
        return gtsam.symbol("x", i)

    @property
    def index(self) -> int:
        """Index of the newest pose variable (0 at the start)."""
        return self._i

    def reset(self, start_pose) -> None:
        """Start a new chain at ``start_pose`` (3,) world (x, y, yaw) with the start prior."""
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = 1
        self._isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._i = 0
        self._guess = _pose2(start_pose)  # current best guess of the newest pose
        self._pending_new_key = True       # x_i is in _values, not yet in ISAM2
        s = gtsam.noiseModel.Diagonal.Sigmas(
            np.array([self.cfg.start_sigma_m, self.cfg.start_sigma_m, self.cfg.start_sigma_rad]))
        self._graph.add(gtsam.PriorFactorPose2(self.key(0), self._guess, s))
        self._values.insert(self.key(0), self._guess)
        self.update_ms = []
        self._estimate: tuple[np.ndarray, np.ndarray] | None = None

    def _check(self) -> None:
        if self._isam is None:
            raise RuntimeError("call Pose2Localizer.reset(start_pose) first")

    def predict(self, action: int) -> None:
        """Add the odometry factor of a commanded ``action`` and a new pose variable."""
        self._check()
        mean, _ = self._odom[int(action)] if int(action) in self._odom else self.cfg.odometry(action)
        delta = gtsam.Pose2(float(mean[0]), float(mean[1]), float(mean[2]))
        i, j = self.key(self._i), self.key(self._i + 1)
        self._graph.add(gtsam.BetweenFactorPose2(i, j, delta, self._odom_noise[int(action)]))
        self._guess = self._guess.compose(delta)
        self._i += 1
        self._values.insert(j, self._guess)
        self._pending_new_key = True
        self._estimate = None

    def add_between(self, delta, sigmas) -> None:
        """A between-factor from the previous to the newest pose: ``delta`` (3,) in the previous
        pose's body frame with standard deviations ``sigmas`` (3,) (a visual-odometry measurement
        beside the commanded action's factor)."""
        self._check()
        if self._i == 0:
            raise RuntimeError("add_between needs a previous pose: call predict(action) first")
        d = np.asarray(delta, np.float64).reshape(3)
        noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(sigmas, np.float64).reshape(3))
        self._graph.add(gtsam.BetweenFactorPose2(self.key(self._i - 1), self.key(self._i), _pose2(d), noise))
        self._estimate = None

    def add_fix(self, pose, inliers: int, sigma: tuple[float, float] | None = None,
                cov: np.ndarray | None = None) -> bool:
        """A robust (Huber) prior on the newest pose at world ``pose`` (3,).

        ``sigma`` = (position m, yaw rad) overrides the config's fix sigmas; ``cov`` (3, 3), in
        the pose's body frame (x forward, y left, yaw), overrides both (a solver's covariance).
        Returns False (and adds nothing) when the pose is not finite or, without ``cov``, when
        ``inliers < min_inliers`` (a fix with its solver's covariance was judged by its solver).
        """
        self._check()
        p = np.asarray(pose, np.float64).reshape(-1)
        too_few = cov is None and int(inliers) < self.cfg.min_inliers  # a solver's cov judged itself
        if too_few or p.shape != (3,) or not np.isfinite(p).all():
            return False
        if cov is not None:
            c = np.asarray(cov, np.float64).reshape(3, 3)
            if not np.isfinite(c).all():
                return False
            noise = gtsam.noiseModel.Robust.Create(self._huber, gtsam.noiseModel.Gaussian.Covariance(c))
        else:
            noise = self._default_fix if sigma is None else self._robust(float(sigma[0]), float(sigma[1]))
        fix = _pose2(p)
        self._graph.add(gtsam.PriorFactorPose2(self.key(self._i), fix, noise))
        if self._pending_new_key:
            # Linearize a new pose at its fix: a Huber fix linearized far from the
            # odometry guess would be down-weighted before the solver saw it.
            self._guess = fix
            self._values.update(self.key(self._i), fix)
        self._estimate = None
        return True

    def update(self) -> float:
        """Run one ISAM2 update with the factors added since the last one; returns its ms."""
        self._check()
        t0 = time.perf_counter()
        self._isam.update(self._graph, self._values)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._pending_new_key = False
        self._guess = self._isam.calculateEstimatePose2(self.key(self._i))
        ms = (time.perf_counter() - t0) * 1e3
        self.update_ms.append(ms)
        self._estimate = None
        return ms

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """``(pose (3,) world (x, y, yaw), covariance (3, 3) in the pose's body frame)`` of the
        newest pose. Pending factors are flushed with :meth:`update` first."""
        self._check()
        if self._graph.size() or self._values.size():
            self.update()
        if self._estimate is None:
            k = self.key(self._i)
            pose = _arr(self._isam.calculateEstimatePose2(k))
            cov = np.asarray(self._isam.marginalCovariance(k), np.float64)
            self._estimate = (pose, cov)
        pose, cov = self._estimate
        return pose.copy(), cov.copy()

    def trajectory(self) -> np.ndarray:
        """(index + 1, 3) smoothed world poses of every variable ``x0 .. x_index``."""
        self._check()
        if self._graph.size() or self._values.size():
            self.update()
        return np.stack([_arr(self._isam.calculateEstimatePose2(self.key(i)))
                         for i in range(self._i + 1)])


__all__ = ["ConfigError", "LocalizerConfig", "Pose2Localizer"]
