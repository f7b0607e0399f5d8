"""The classical control loop: track the pose with GTSAM, relocalize, replan when off the plan.

:class:`ClassicalExecutor` implements :class:`sim.types.Executor`. Its parts are
injected, so this module depends on no map or planner:

* ``relocalize(rgb) -> PoseFix | None``: a PnP localizer against a sparse map
  (``None`` when PnP fails);
* ``replan(start_pose, goal_pose) -> Plan``: a planner on an occupancy grid
  (``Plan.ok = False`` on failure).

Per :meth:`~ClassicalExecutor.act`:

1. ``predict(previous action)`` on the :class:`~classical.localization.Pose2Localizer`;
2. a fix: ``relocalize(obs[image_key])`` in ``"relocalize-replan"``, the exact
   ``obs["pose"]`` in ``"oracle-loc"`` (needs ``NavEnv(expose_state=True)``),
   none in ``"open-loop"``; fixes with enough inliers go into the graph; ``update()``;
3. compare the estimate with the pose the plan expects now; if it is more than
   ``replan_threshold_m`` / ``replan_yaw_rad`` away, replan from the lattice state
   nearest the estimate to the plan's goal. If replanning is impossible or fails,
   keep the old plan, re-synchronised to the plan state nearest the estimate
   when one is within the thresholds (e.g. after a failed forward);
4. return the plan's next action, or 0 (stay) when the plan is done.

``"open-loop"`` replays the plan exactly like :class:`sim.executors.OpenLoopExecutor`
(the localizer still runs, on odometry only, for the trace).

Frames: poses are world ``(x, y, yaw)``; see :mod:`classical.localization`.
Nothing here raises on a hard scene: failed relocalizations and replans (and
exceptions raised by the injected functions) are recorded in ``trace``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.config import check_choice, check_range
from sim.lattice import LatticeConfig
from sim.types import STAY, Plan, RegisteredImages

from .localization import LocalizerConfig, Pose2Localizer

VARIANTS: tuple[str, ...] = ("relocalize-replan", "open-loop", "oracle-loc")
ORACLE_INLIERS = 1_000_000
"""Inlier count reported for an oracle fix."""


@dataclass(frozen=True)
class PoseFix:
    """A relocalization result: world ``pose`` (3,) = (x, y, yaw) and the PnP inlier count."""

    pose: np.ndarray
    inliers: int


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class ClassicalExecutor:
    """Follow a plan with pose tracking, relocalization and replanning (see the module docstring).

    Counters (per episode): ``fixes`` (fixes added to the graph), ``fix_failures``
    (relocalizations that gave nothing usable), ``replans`` (successful replans),
    ``replan_failures``, ``resyncs`` (old plan re-entered at another index).
    ``trace`` holds one dict per ``act``.
    """

    def __init__(
        self,
        *,
        lattice: LatticeConfig,
        relocalize: Callable[[np.ndarray], PoseFix | None] | None = None,
        replan: Callable[[np.ndarray, np.ndarray], Plan] | None = None,
        variant: str = "relocalize-replan",
        localizer_cfg: LocalizerConfig | None = None,
        replan_threshold_m: float = 0.2,
        replan_yaw_rad: float = math.pi / 4,
        image_key: str = "rgb_224",
        oracle_sigma: tuple[float, float] = (1e-3, 1e-3),
        replan_needs_fix: bool = True,
        max_replans: int = 100,
    ) -> None:
        """``replan_needs_fix``: only replan when a fix entered the graph since the last
        (re)plan; on odometry alone the estimate drifts by the model's mean, which is no
        evidence of leaving the plan. ``max_replans`` caps replans per episode."""
        check_choice("ClassicalExecutor", "variant", variant, VARIANTS)
        check_range("ClassicalExecutor", "replan_threshold_m", replan_threshold_m, 0.0, 10.0)
        check_range("ClassicalExecutor", "replan_yaw_rad", replan_yaw_rad, 0.0, math.pi)
        check_range("ClassicalExecutor", "max_replans", max_replans, 0, 100_000, integer=True)
        self.lattice = lattice
        self.relocalize = relocalize
        self.replan = replan
        self.variant = variant
        self.localizer_cfg = localizer_cfg or LocalizerConfig()
        self.replan_threshold_m = float(replan_threshold_m)
        self.replan_yaw_rad = float(replan_yaw_rad)
        self.image_key = image_key
        self.oracle_sigma = tuple(float(v) for v in oracle_sigma)
        self.replan_needs_fix = bool(replan_needs_fix)
        self.max_replans = int(max_replans)
        self.localizer = Pose2Localizer(self.localizer_cfg)
        self.trace: list[dict[str, Any]] = []
        self.plan: Plan | None = None

    # ------------------------------------------------------------------ protocol
    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self.original_plan = plan
        self.plan = plan
        self.images = images
        self.seed = seed
        self._k = 0  # the plan expects the robot at plan.states[_k] now
        self._prev: int | None = None
        self._fix_since_plan = False
        self.trace = []
        self.fixes = self.fix_failures = 0
        self.replans = self.replan_failures = self.resyncs = 0
        self.goal = np.asarray(plan.poses[-1], np.float64) if plan.ok and len(plan.poses) else None
        start = np.asarray(plan.poses[0], np.float64) if len(plan.poses) else np.zeros(3)
        self.localizer.reset(start)

    def act(self, observation: dict[str, np.ndarray]) -> int:
        if self.plan is None:
            raise RuntimeError("call reset(plan, images) before act()")
        rec: dict[str, Any] = {"step": len(self.trace), "reasons": [], "fix_inliers": None,
                               "replanned": False}
        reasons: list[str] = rec["reasons"]
        # (1) odometry of the action just executed
        if self._prev is not None:
            self.localizer.predict(self._prev)
        # (2) relocalization
        if self.variant != "open-loop":
            fix = self._get_fix(observation, reasons)
            if fix is not None:
                sigma = self.oracle_sigma if self.variant == "oracle-loc" else None
                if self.localizer.add_fix(fix.pose, fix.inliers, sigma):
                    self.fixes += 1
                    self._fix_since_plan = True
                    rec["fix_inliers"] = int(fix.inliers)
                else:
                    self.fix_failures += 1
                    reasons.append(f"fix rejected ({fix.inliers} inliers < "
                                   f"{self.localizer_cfg.min_inliers} or bad pose)")
            else:
                self.fix_failures += 1
        try:
            est, cov = self.localizer.estimate()
        except Exception as e:  # a degenerate graph must not end the episode
            reasons.append(f"localizer failed: {type(e).__name__}: {e}")
            est, cov = (np.asarray(self.plan.poses[min(self._k, len(self.plan.poses) - 1)])
                        if len(self.plan.poses) else np.zeros(3)), np.full((3, 3), np.nan)
        rec["pose"] = est.copy()
        rec["cov_diag"] = np.diag(cov).copy()
        # (3) on the plan?
        if self.variant != "open-loop" and self.goal is not None:
            self._check_plan(est, rec, reasons)
        # (4) next action
        if self._k < len(self.plan.actions):
            a = int(self.plan.actions[self._k])
            self._k += 1
        else:
            a = STAY
            if self.goal is not None and self._off(est, self.goal)[0] > self.replan_threshold_m:
                reasons.append("plan done away from the goal")
        rec["action"] = a
        rec["plan_index"] = self._k
        self._prev = a
        self.trace.append(rec)
        return a

    # ------------------------------------------------------------------ helpers
    def _get_fix(self, obs: dict[str, np.ndarray], reasons: list[str]) -> PoseFix | None:
        if self.variant == "oracle-loc":
            if "pose" not in obs:
                reasons.append("oracle-loc: no 'pose' in the observation (NavEnv(expose_state=True))")
                return None
            return PoseFix(np.asarray(obs["pose"], np.float64), ORACLE_INLIERS)
        if self.relocalize is None:
            reasons.append("no relocalizer")
            return None
        if self.image_key not in obs:
            reasons.append(f"no {self.image_key!r} in the observation")
            return None
        try:
            fix = self.relocalize(obs[self.image_key])
        except Exception as e:  # PnP on a hard scene: data, not a crash
            reasons.append(f"relocalize raised {type(e).__name__}: {e}")
            return None
        if fix is None:
            reasons.append("relocalization failed")
            return None
        try:  # a PoseFix, or a plain (pose, inliers) pair
            pose, inl = (fix.pose, fix.inliers) if isinstance(fix, PoseFix) else fix
            pose, inl = np.asarray(pose, dtype=np.float64).reshape(-1), int(inl)
        except (TypeError, ValueError):
            pose, inl = np.zeros(0), 0
        if pose.shape != (3,) or not np.isfinite(pose).all():
            reasons.append("relocalization returned a malformed pose")
            return None
        return PoseFix(pose, inl)

    def _off(self, est: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
        return (float(np.hypot(est[0] - ref[0], est[1] - ref[1])),
                abs(_wrap(float(est[2]) - float(ref[2]))))

    def _on(self, est: np.ndarray, ref: np.ndarray) -> bool:
        dpos, dyaw = self._off(est, ref)
        return dpos <= self.replan_threshold_m and dyaw <= self.replan_yaw_rad

    def _check_plan(self, est: np.ndarray, rec: dict[str, Any], reasons: list[str]) -> None:
        poses = self.plan.poses
        expected = poses[min(self._k, len(poses) - 1)]
        if self._on(est, expected):
            return
        dpos, dyaw = self._off(est, expected)
        reasons.append(f"off plan: {dpos:.2f} m, {dyaw:.2f} rad")
        if self.replan_needs_fix and not self._fix_since_plan:
            reasons.append("no fix since the last plan: not replanning on odometry alone")
            return
        new = None
        if self.replan is not None and self.replans + self.replan_failures < self.max_replans:
            snapped = self.lattice.nearest_state(est)
            start = np.array([*self.lattice.node_xy(snapped[0], snapped[1]),
                              snapped[2] * (math.pi / 2)], np.float64)
            try:
                new = self.replan(start, self.goal.copy())
            except Exception as e:
                reasons.append(f"replan raised {type(e).__name__}: {e}")
                new = None
            if new is not None and new.ok and len(new.poses):
                self.plan, self._k = new, 0
                self.replans += 1
                self._fix_since_plan = False
                rec["replanned"] = True
                reasons.append(f"replanned from {snapped}: {len(new.actions)} actions")
                return
            self.replan_failures += 1
            why = None if new is None else new.reason
            reasons.append(f"replan failed ({why or 'no plan'}): keeping the old plan")
        elif self.replan is None:
            reasons.append("no replanner: keeping the old plan")
        else:
            reasons.append("replan budget spent: keeping the old plan")
        # keep the old plan, entered where the estimate is (if anywhere)
        d = np.hypot(poses[:, 0] - est[0], poses[:, 1] - est[1])
        yaw = np.abs((poses[:, 2] - est[2] + math.pi) % (2 * math.pi) - math.pi)
        ok = np.flatnonzero((d <= self.replan_threshold_m) & (yaw <= self.replan_yaw_rad))
        if ok.size:
            # the on-plan state nearest the current index (ties: the later one)
            j = int(ok[np.argmin(np.abs(ok - self._k) - 1e-3 * ok)])
            if j != self._k:
                reasons.append(f"resynced plan index {self._k} -> {j}")
                self._k = j
                self.resyncs += 1


__all__ = ["ClassicalExecutor", "ORACLE_INLIERS", "PoseFix", "VARIANTS"]
