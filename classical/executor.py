"""The classical control loop: track the pose with GTSAM, replan when off the plan.

:class:`ClassicalExecutor` implements :class:`sim.types.Executor`. Its parts are
injected, so this module depends on no map or planner:

* ``tracker``: a :class:`classical.tracking.Tracker` over the sparse map (variant
  ``"track-replan"``): features of each view, guided PnP from the prediction, frame-to-frame
  motion after forwards, relocalization from scratch when tracking is lost; or a
  :class:`classical.depth_tracking.DepthTracker` (variant ``"track-rgbd"``, the RGB-D
  executor): the view's depth registered to the map's depth cloud by ICP;
* ``relocalize(rgb) -> PoseFix | None``: PnP against the whole map at every step (variant
  ``"relocalize-replan"``, the first classical draft, kept as the ``classical-unguided`` row);
* ``rejoin(start_pose, plan, from_index) -> Plan``: the shortest lattice way back onto the plan;
* ``replan(start_pose, goal_pose) -> Plan``: a planner on an occupancy grid
  (``Plan.ok = False`` on failure).

Per :meth:`~ClassicalExecutor.act`:

1. ``predict(previous action)`` on the :class:`~classical.localization.Pose2Localizer`;
2. a fix. ``"track-replan"``: after a forward, frame-to-frame motion ("moved" / "still")
   adds a between-factor; then a guided fix from the predicted pose and covariance, accepted
   only through the Mahalanobis gate, with the solver's covariance; when the prediction's
   position sigma exceeds ``lost_sigma_m`` or several strong fixes in a row were gated out,
   tracking is *lost* and the view is relocalized from scratch (a recorded event).
   ``"relocalize-replan"``: ``relocalize(obs[image_key])``; ``"oracle-loc"``: the exact
   ``obs["pose"]`` (needs ``NavEnv(expose_state=True)``); ``"open-loop"``: none;
3. compare the estimate with the pose the plan expects now; if it is more than
   ``replan_threshold_m`` / ``replan_yaw_rad`` away: first the shortest lattice way back onto
   the plan (``rejoin``), then a new plan to the goal (``replan``). A failure that cannot
   change on a fixed grid ("goal blocked") is not retried, nor is a failed start state. If
   both fail, keep the old plan, re-synchronised to the plan state nearest the estimate when
   one is within the thresholds (e.g. after a failed forward);
4. return the plan's next action, or 0 (stay) when the plan is done.

``"open-loop"`` replays the plan exactly like :class:`sim.executors.OpenLoopExecutor`
(the localizer still runs, on odometry only, for the trace). ``trace`` holds per step the
estimate, the localization outcome ``loc`` (``fix``, ``relocalized``, ``gated``, ``no fix``,
``lost``, ``odometry``), its ``loc_reason``, an accepted fix's ``fix_pose``, the frame-to-frame
``motion``, the lattice state a replan started from (``replan_from``), what it gave
(``replanned``: ``"rejoin"``, ``"replan"`` or False) and the step's ``step_ms``.

Frames: poses are world ``(x, y, yaw)``; see :mod:`classical.localization`.
Nothing here raises on a hard scene: failed fixes and replans (and exceptions raised by
the injected functions) are recorded in ``trace``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sim.config import check_choice, check_range
from sim.lattice import LatticeConfig
from sim.types import FORWARD, STAY, Plan, RegisteredImages

from .localization import LocalizerConfig, Pose2Localizer
from .threads import one_blas_thread
from .tracking import Tracker, mahalanobis

VARIANTS: tuple[str, ...] = ("track-replan", "track-rgbd", "relocalize-replan", "open-loop", "oracle-loc")
ORACLE_INLIERS = 1_000_000
"""Inlier count reported for an oracle fix."""


@dataclass(frozen=True)
class ReplanConfig:
    """When the executor leaves its plan and how it gets back (ranges inclusive)."""

    threshold_m: float = 0.2
    """Off the plan when the estimate is further than this from the pose the plan expects (0-10 m)."""
    yaw_rad: float = math.pi / 4
    """...or its heading differs by more than this (0-pi rad)."""
    needs_fix: bool = True
    """Replan only when a fix entered the graph since the last (re)plan."""
    max_replans: int = 100
    """Replans (ways back, new plans and failures) per episode at most (0-100,000)."""
    rejoin_max_actions: int = 12
    """The way back onto the plan is at most this many lattice actions (0-1,000)."""
    ompl_fallback: bool = True
    """A new OMPL plan to the goal when there is no way back onto the plan (else keep the plan)."""

    def __post_init__(self) -> None:
        o = "ReplanConfig"
        check_range(o, "threshold_m", self.threshold_m, 0.0, 10.0)
        check_range(o, "yaw_rad", self.yaw_rad, 0.0, math.pi)
        check_range(o, "max_replans", self.max_replans, 0, 100_000, integer=True)
        check_range(o, "rejoin_max_actions", self.rejoin_max_actions, 0, 1000, integer=True)
        for name in ("needs_fix", "ompl_fallback"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{o}.{name} = {getattr(self, name)!r} must be a bool")

    def executor_kwargs(self) -> dict[str, Any]:
        """The :class:`ClassicalExecutor` keyword arguments these settings give."""
        return {"replan_threshold_m": self.threshold_m, "replan_yaw_rad": self.yaw_rad,
                "replan_needs_fix": self.needs_fix, "max_replans": self.max_replans,
                "ompl_fallback": self.ompl_fallback}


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
    (steps whose view gave nothing usable), ``gated`` (fixes the gate rejected),
    ``relocalizations`` (fixes from scratch after tracking was lost), ``lost`` (steps lost),
    ``motion_still`` / ``motion_moved`` (frame-to-frame outcomes), ``rejoins`` (ways back onto
    the plan), ``replans`` (successful new plans), ``replan_failures`` (off the plan and neither
    worked), ``resyncs`` (old plan re-entered at another index). ``trace`` holds one dict per
    ``act``.
    """

    def __init__(
        self,
        *,
        lattice: LatticeConfig,
        relocalize: Callable[[np.ndarray], PoseFix | None] | None = None,
        replan: Callable[[np.ndarray, np.ndarray], Plan] | None = None,
        tracker: Tracker | None = None,
        rejoin: Callable[[np.ndarray, Plan, int], Plan] | None = None,
        variant: str = "relocalize-replan",
        localizer_cfg: LocalizerConfig | None = None,
        replan_threshold_m: float = 0.2,
        replan_yaw_rad: float = math.pi / 4,
        image_key: str = "rgb_224",
        oracle_sigma: tuple[float, float] = (1e-3, 1e-3),
        replan_needs_fix: bool = True,
        max_replans: int = 100,
        ompl_fallback: bool = True,
    ) -> None:
        """``variant`` picks which injected parts act (see the module docstring; the default is
        the one that needs only ``relocalize``, :class:`classical.pipeline.ClassicalPathFollower`
        defaults to ``"track-replan"``). ``replan_needs_fix``: only replan when a fix entered the
        graph since the last (re)plan; on odometry alone the estimate drifts by the model's mean, which is no
        evidence of leaving the plan. ``max_replans`` caps replans per episode. ``ompl_fallback``:
        a new plan to the goal when there is no way back onto the plan (else keep the plan)."""
        check_choice("ClassicalExecutor", "variant", variant, VARIANTS)
        check_range("ClassicalExecutor", "replan_threshold_m", replan_threshold_m, 0.0, 10.0)
        check_range("ClassicalExecutor", "replan_yaw_rad", replan_yaw_rad, 0.0, math.pi)
        check_range("ClassicalExecutor", "max_replans", max_replans, 0, 100_000, integer=True)
        self.lattice = lattice
        self.relocalize = relocalize
        self.replan = replan
        self.tracker = tracker
        self.rejoin = rejoin
        self.variant = variant
        self.localizer_cfg = localizer_cfg or LocalizerConfig()
        self.replan_threshold_m = float(replan_threshold_m)
        self.replan_yaw_rad = float(replan_yaw_rad)
        self.image_key = image_key
        self.oracle_sigma = tuple(float(v) for v in oracle_sigma)
        self.replan_needs_fix = bool(replan_needs_fix)
        self.max_replans = int(max_replans)
        self.ompl_fallback = bool(ompl_fallback)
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
        self.fixes = self.fix_failures = self.gated = self.relocalizations = self.lost = 0
        self.motion_still = self.motion_moved = 0
        self.replans = self.replan_failures = self.resyncs = self.rejoins = 0
        self._rejections = 0
        self._prev_feats = None
        self._tracks = None  # klt: (pixels, map points) of the last fix's inliers
        self._prev_gray = None
        self._goal_blocked = False
        self._failed_starts: set[tuple[int, int, int]] = set()
        self.goal = np.asarray(plan.poses[-1], np.float64) if plan.ok and len(plan.poses) else None
        start = np.asarray(plan.poses[0], np.float64) if len(plan.poses) else np.zeros(3)
        self.localizer.reset(start)

    def act(self, observation: dict[str, np.ndarray]) -> int:
        with one_blas_thread():  # the step's products are small: BLAS threads cost more than they save
            return self._act(observation)

    def _act(self, observation: dict[str, np.ndarray]) -> int:
        if self.plan is None:
            raise RuntimeError("call reset(plan, images) before act()")
        t_step = time.perf_counter()
        rec: dict[str, Any] = {"step": len(self.trace), "reasons": [], "fix_inliers": None,
                               "replanned": False, "loc": "odometry", "loc_reason": None, "motion": None}
        reasons: list[str] = rec["reasons"]
        # (1) odometry of the action just executed
        if self._prev is not None:
            self.localizer.predict(self._prev)
        # (2) a fix
        if self.variant in ("track-replan", "track-rgbd"):
            self._track(observation, rec)
        elif self.variant != "open-loop":
            fix = self._get_fix(observation, reasons)
            if fix is not None:
                sigma = self.oracle_sigma if self.variant == "oracle-loc" else None
                if self.localizer.add_fix(fix.pose, fix.inliers, sigma):
                    rec["fix_pose"] = np.asarray(fix.pose, np.float64).copy()
                    self.fixes += 1
                    self._fix_since_plan = True
                    rec["fix_inliers"] = int(fix.inliers)
                    rec["loc"] = "fix"
                else:
                    self.fix_failures += 1
                    rec["loc"], rec["loc_reason"] = "no fix", "too few inliers"
                    reasons.append(f"fix rejected ({fix.inliers} inliers < "
                                   f"{self.localizer_cfg.min_inliers} or bad pose)")
            else:
                self.fix_failures += 1
                rec["loc"], rec["loc_reason"] = "no fix", reasons[-1] if reasons else None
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
        rec["step_ms"] = 1000.0 * (time.perf_counter() - t_step)
        self.trace.append(rec)
        return a

    # ------------------------------------------------------------------ tracking
    def _track(self, obs: dict[str, np.ndarray], rec: dict[str, Any]) -> None:
        """Step (2) of ``"track-replan"``: motion, guided fix and gate, or relocalization. With
        ``TrackerConfig.track`` ``klt`` the previous fix's inliers are followed into the view
        first; SIFT only when too few survive (or tracking is lost)."""
        tr = self.tracker
        if tr is None:
            rec["loc"], rec["loc_reason"] = "no fix", "no tracker (no map)"
            self.fix_failures += 1
            return
        cfg = tr.cfg
        motion_done = False
        if cfg.track == "klt":
            done, motion_done = self._track_klt(obs, rec)
            if done:
                return
        try:
            feats = tr.observe(obs)
        except Exception as e:  # a bad or missing frame is data
            rec["loc"], rec["loc_reason"] = "no fix", f"features failed: {type(e).__name__}: {e}"
            self.fix_failures += 1
            return
        if cfg.motion and self._prev == FORWARD and self._prev_feats is not None and not motion_done:
            self._add_motion(*tr.motion(self._prev_feats, feats), rec)
        self._prev_feats = feats
        if not cfg.fixes:
            rec["loc"] = "odometry"
            return
        try:
            pred, pred_cov = self.localizer.estimate()
        except Exception as e:
            rec["loc"], rec["loc_reason"] = "no fix", f"localizer failed: {type(e).__name__}: {e}"
            self.fix_failures += 1
            return
        sig_p = math.sqrt(max(float(np.linalg.eigvalsh(pred_cov[:2, :2]).max()), 0.0))
        lost = cfg.guided and (sig_p > cfg.lost_sigma_m or self._rejections >= cfg.lost_after_rejections)
        from_scratch = lost or not cfg.guided
        try:
            res = tr.relocalize(feats) if from_scratch else tr.guided_fix(feats, pred, pred_cov)
        except Exception as e:  # PnP on a hard scene: data, not a crash
            res, why = None, f"{type(e).__name__}: {e}"
        else:
            why = res.reason
        self._accept(res, why, pred, pred_cov, lost=lost, gate=not from_scratch, rec=rec, sig_p=sig_p)

    def _track_klt(self, obs: dict[str, np.ndarray], rec: dict[str, Any]) -> tuple[bool, bool]:
        """The ``klt`` step: the previous fix's inliers followed into this view, the motion from
        their flow and a fix from them. ``(done, motion added)``: not done when this view needs
        SIFT (too few tracks, no fixes wanted, tracking lost, no earlier view), which refreshes
        the tracks from its fix."""
        import cv2

        tr, cfg = self.tracker, self.tracker.cfg
        key = f"rgb_{tr.res}"
        try:
            gray = cv2.cvtColor(np.ascontiguousarray(obs[key]), cv2.COLOR_RGB2GRAY)
        except Exception:  # a bad or missing frame: the SIFT path records it
            self._tracks = self._prev_gray = None
            return False, False
        prev_gray, self._prev_gray = self._prev_gray, gray
        tracks, self._tracks = self._tracks, None
        if tracks is None or prev_gray is None or not cfg.fixes:
            return False, False
        now, kept = tr.flow(prev_gray, gray, tracks[0])
        rec["tracked"] = int(kept.sum())
        if cfg.motion and self._prev == FORWARD and kept.sum() >= cfg.motion_min_matches:
            self._add_motion(*tr.flow_motion(tracks[0][kept], now[kept]), rec)
            motion_done = True
        else:
            motion_done = False
        self._prev_feats = None  # SIFT features of an earlier view are stale now
        if kept.sum() < cfg.klt_min_tracks:
            return False, motion_done
        try:
            pred, pred_cov = self.localizer.estimate()
        except Exception as e:
            rec["loc"], rec["loc_reason"] = "no fix", f"localizer failed: {type(e).__name__}: {e}"
            self.fix_failures += 1
            return True, motion_done
        sig_p = math.sqrt(max(float(np.linalg.eigvalsh(pred_cov[:2, :2]).max()), 0.0))
        if cfg.guided and (sig_p > cfg.lost_sigma_m or self._rejections >= cfg.lost_after_rejections):
            return False, motion_done  # lost: relocalized from scratch by the SIFT path
        try:
            res = tr.tracked_fix(now[kept], tracks[1][kept], pred)
        except Exception as e:  # data, not a crash
            res, why = None, f"{type(e).__name__}: {e}"
        else:
            why = res.reason
        self._accept(res, why, pred, pred_cov, lost=False, gate=True, rec=rec, sig_p=sig_p)
        return True, motion_done

    def _add_motion(self, outcome: str | None, mdiag: dict[str, Any], rec: dict[str, Any]) -> None:
        """The frame-to-frame factor of a forward command: still (a failed forward), moved (one
        step, or the essential matrix's motion), or nothing when undecided."""
        cfg = self.tracker.cfg
        rec["motion"] = outcome
        if outcome is None:
            return
        delta = mdiag.get("delta")
        if outcome == "still":
            d, sig = np.zeros(3), [cfg.motion_sigma_m, cfg.motion_sigma_m, cfg.motion_sigma_rad]
        elif delta is not None:  # the essential matrix: heading and direction of travel
            d = np.asarray(delta)
            sig = [cfg.motion_sigma_m, cfg.motion_sigma_lateral_m, cfg.motion_sigma_rad]
        else:  # moved, no geometry: the translation only, the heading stays the odometry's
            d = np.array([float(self.localizer_cfg.step_m), 0.0, 0.0])
            sig = [cfg.motion_sigma_m, cfg.motion_sigma_m, 10.0]
        self.localizer.add_between(d, np.array(sig))
        if outcome == "still":
            self.motion_still += 1
            # a failed forward seen in the images is evidence of leaving the plan
            self._fix_since_plan = True
        else:
            self.motion_moved += 1

    def _accept(self, res, why, pred, pred_cov, *, lost: bool, gate: bool, rec: dict[str, Any],
                sig_p: float) -> None:
        """Gate a fix attempt against the prediction and fuse it, recording the outcome; keeps
        its inliers as the next view's tracks (``klt``)."""
        cfg = self.tracker.cfg
        if res is None or not res.ok:
            rec["loc"], rec["loc_reason"] = ("lost" if lost else "no fix"), why
            self.fix_failures += 1
            self.lost += int(lost)
            return
        if gate and cfg.gate_chi2 > 0:
            d2 = mahalanobis(pred, pred_cov, res.pose, res.cov)
            rec["gate_d2"] = d2
            if not d2 <= cfg.gate_chi2:
                rec["loc"], rec["loc_reason"] = "gated", f"Mahalanobis d2 {d2:.1f} > {cfg.gate_chi2:g}"
                self.gated += 1
                self._rejections += 1
                self.fix_failures += 1
                return
        self.localizer.add_fix(res.pose, res.inliers, cov=res.cov)
        rec["fix_pose"] = np.asarray(res.pose, np.float64).copy()
        self._rejections = 0
        self.fixes += 1
        self._fix_since_plan = True
        rec["fix_inliers"] = int(res.inliers)
        rec["fix_sigma_m"] = math.sqrt(max(float(np.linalg.eigvalsh(np.asarray(res.cov)[:2, :2]).max()), 0.0))
        if res.inlier_uv is not None:
            self._tracks = (res.inlier_uv, res.inlier_points)
        if lost:
            self.relocalizations += 1
            rec["loc"] = "relocalized"
            rec["reasons"].append(f"tracking lost (position sigma {sig_p:.2f} m): relocalized")
        else:
            rec["loc"] = "fix"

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

    def _rejoin_from(self) -> int:
        """Index of the original plan a way back may join: where the current plan is, if it is
        the original, else the original's state nearest the current plan's expected one."""
        if self.plan is self.original_plan:
            return max(self._k - 1, 0)
        ref = self.plan.poses[min(self._k, len(self.plan.poses) - 1)]
        d = np.hypot(self.original_plan.poses[:, 0] - ref[0], self.original_plan.poses[:, 1] - ref[1])
        return int(np.argmin(d)) if len(d) else 0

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
        budget = self.replans + self.rejoins + self.replan_failures < self.max_replans
        if (self.replan is not None or self.rejoin is not None) and budget:
            snapped = tuple(int(v) for v in self.lattice.nearest_state(est))
            rec["replan_from"] = snapped
            start = np.array([*self.lattice.node_xy(snapped[0], snapped[1]),
                              snapped[2] * (math.pi / 2)], np.float64)
            whys = []
            for kind in ("rejoin", "replan"):
                fn = self.rejoin if kind == "rejoin" else (self.replan if self.ompl_fallback else None)
                if fn is None:
                    continue
                if kind == "replan" and (self._goal_blocked or snapped in self._failed_starts):
                    whys.append("goal blocked (not retried)" if self._goal_blocked
                                else "this start failed before (not retried)")
                    continue
                try:
                    new = (fn(start, self.original_plan, self._rejoin_from()) if kind == "rejoin"
                           else fn(start, self.goal.copy()))
                except Exception as e:
                    whys.append(f"{kind} raised {type(e).__name__}: {e}")
                    continue
                if new is not None and new.ok and len(new.poses):
                    self.plan, self._k = new, 0
                    self._fix_since_plan = False
                    rec["replanned"] = kind
                    if kind == "rejoin":
                        self.rejoins += 1
                    else:
                        self.replans += 1
                    reasons.append(f"{kind} from {snapped}: {len(new.actions)} actions")
                    return
                why = None if new is None else new.reason
                whys.append(f"{kind}: {why or 'no plan'}")
                if kind == "replan":
                    if why == "goal blocked":
                        self._goal_blocked = True
                    else:
                        self._failed_starts.add(snapped)
            self.replan_failures += 1
            reasons.append(f"replan failed ({'; '.join(whys)}): keeping the old plan")
        elif self.replan is None and self.rejoin is None:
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


__all__ = ["ClassicalExecutor", "ORACLE_INLIERS", "PoseFix", "ReplanConfig", "VARIANTS"]
