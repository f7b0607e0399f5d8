"""Guided tracking: the upright solver, the gate, frame-to-frame motion, the per-map index and
the way back onto the plan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from classical.executor import ClassicalExecutor
from classical.occupancy import occupancy_from_world_grid
from classical.pipeline import ClassicalPathFollower
from classical.planning import OmplGridPlanner
from classical.tracking import (
    INDEX_BUILDS,
    TrackerConfig,
    TrackResult,
    mahalanobis,
    project,
    project_many,
    refine_attitude,
    refine_planar,
    rotation_parallax_px,
    upright_ransac,
)
from sim.cache import Cache
from sim.env import NavEnv
from sim.episodes import EpisodeConfig, make_episode
from sim.lattice import LatticeConfig
from sim.render import CameraConfig, intrinsics
from sim.splits import BuildingRef
from sim.types import FORWARD, MapOutput, Plan
from sim.world import episode_plan, registered_images
from tests.seeds import WORLD_SEED

CAM = CameraConfig()
K = intrinsics(224, CAM.hfov_deg)


def _scene(pose, n=60, outliers=20, seed=0):
    """Points in front of a camera at planar ``pose`` (heights away from the camera's), their
    exact projections, and ``outliers`` wrong 2-D positions."""
    rng = np.random.default_rng(seed)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    fwd, left = rng.uniform(1.5, 6.0, n), rng.uniform(-2.0, 2.0, n)
    z = np.where(rng.random(n) < 0.5, rng.uniform(0.0, 0.9, n), rng.uniform(1.5, 2.6, n))
    pts = np.stack([pose[0] + c * fwd - s * left, pose[1] + s * fwd + c * left, z], 1)
    uv, depth = project(pts, pose, CAM, K)
    keep = (depth > 0) & (uv > 0).all(1) & (uv < 224).all(1)
    pts, uv = pts[keep], uv[keep].copy()
    uv[:outliers] = rng.uniform(0, 224, (outliers, 2))
    return pts, uv


def test_upright_two_point_ransac_recovers_the_pose():
    true = np.array([1.3, -0.7, 2.4])
    pts, uv = _scene(true)
    pose, n = upright_ransac(uv, pts, CAM, K, max_error_px=2.0, max_trials=1000)
    assert pose is not None and np.allclose(pose, true, atol=1e-6), pose
    assert n == len(pts) - 20
    # a noisy view: refinement on the inliers, and a covariance that shrinks with more points
    rng = np.random.default_rng(1)
    noisy = uv[20:] + rng.normal(0, 0.5, uv[20:].shape)
    p_all, cov_all, rms = refine_planar(pose, pts[20:], noisy, CAM, K, 5, 0.1)
    p_few, cov_few, _ = refine_planar(pose, pts[20:28], noisy[:8], CAM, K, 5, 0.1)
    assert np.hypot(*(p_all[:2] - true[:2])) < 0.02 and abs(p_all[2] - true[2]) < 0.005
    assert 0.3 < rms < 0.8
    assert np.all(np.linalg.eigvalsh(cov_all) > 0) and np.trace(cov_few) > 2 * np.trace(cov_all)



def test_the_attitude_refinement_recovers_pitch_and_roll():
    """A camera pitched 1.5 deg and rolled -1 deg off its mount: the planar model leaves pixels of
    error, the five-parameter refinement (pitch and roll under a 1 deg prior) recovers the pose."""
    true5 = np.array([1.3, -0.7, 2.4, math.radians(1.5), math.radians(-1.0)])
    pts, _ = _scene(true5[:3], outliers=0)
    u, v, _ = project_many(true5[None], pts, CAM, K)
    uv = np.stack([u[0], v[0]], 1) + np.random.default_rng(2).normal(0, 0.3, (len(pts), 2))
    np.testing.assert_allclose(project_many(np.append(true5[:3], [0, 0])[None], pts, CAM, K)[0],
                               project_many(true5[:3][None], pts, CAM, K)[0])  # zero offsets: planar
    planar, _, rms_planar = refine_planar(true5[:3], pts, uv, CAM, K, 10, 0.1)
    p5, cov, rms = refine_attitude(true5[:3], pts, uv, CAM, K, 10, 0.1, math.radians(1.0))
    assert rms_planar > 1.5 and rms < 0.5, (rms_planar, rms)
    assert np.hypot(*(p5[:2] - true5[:2])) < 0.01 and abs(p5[2] - true5[2]) < 0.002
    assert np.abs(np.degrees(p5[3:] - true5[3:])).max() < 0.1
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


def test_rotation_parallax_tells_a_turned_camera_from_a_moved_one():
    """A camera turned by 1.5 deg (and rolled 1 deg) leaves no parallax; one moved 40 cm forward
    does, however little it turned."""
    pose = np.array([0.0, 0.0, 0.0])
    pts, _ = _scene(pose, outliers=0, n=200)
    a = np.stack(project_many(np.append(pose, [0, 0])[None], pts, CAM, K)[:2], -1)[0]
    turned = np.stack(project_many(np.array([[0.0, 0.0, math.radians(1.5), math.radians(0.5),
                                              math.radians(1.0)]]), pts, CAM, K)[:2], -1)[0]
    moved = np.stack(project_many(np.array([[0.4, 0.0, math.radians(1.0), 0.0, 0.0]]), pts, CAM, K)[:2],
                     -1)[0]
    flow_turned = np.median(np.linalg.norm(turned - a, axis=1))
    assert flow_turned > 3.0  # the flow test would call this camera moved
    assert rotation_parallax_px(a, turned, K) < 0.5
    assert rotation_parallax_px(a, moved, K) > 4.0


def test_adaptive_ransac_stops_early_with_the_same_pose(monkeypatch):
    """With 0.999 confidence and a good prediction the search ends after its first batch of 64
    hypotheses and finds the same pose as scoring all of them; without a prediction it still
    finds it (30 of ~100 correspondences are outliers)."""
    import classical.pose_geometry as T

    true = np.array([-0.4, 2.2, -1.1])
    pts, uv = _scene(true, n=100, outliers=30)
    scored = []
    orig = T._inlier_counts
    monkeypatch.setattr(T, "_inlier_counts", lambda H, *a: scored.append(len(H)) or orig(H, *a))
    full, n_full = upright_ransac(uv, pts, CAM, K, max_error_px=2.0, max_trials=1000)
    n_all = sum(scored)
    scored.clear()
    fast, n_fast = upright_ransac(uv, pts, CAM, K, max_error_px=2.0, max_trials=1000, init=true + 0.01,
                                  confidence=0.999)
    assert sum(scored) == 64 and n_all > 10 * 64
    assert np.allclose(fast, full, atol=1e-6) and n_fast == n_full == len(pts) - 30
    blind, n_blind = upright_ransac(uv, pts, CAM, K, max_error_px=2.0, max_trials=1000, confidence=0.999)
    assert np.allclose(blind, true, atol=1e-6) and n_blind == n_full


def _synthetic_tracker(pts, cfg):
    """A Tracker over a map of ``pts`` with one random unit descriptor per point."""
    from classical.features import FeatureConfig
    from classical.tracking import Tracker
    from classical.types import SparseMap

    rng = np.random.default_rng(3)
    desc = rng.normal(size=(len(pts), 128)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    sparse = SparseMap(pts, desc, np.arange(len(pts)), np.zeros(len(pts)), np.zeros((0, 3)), ())
    return Tracker(sparse, CAM, FeatureConfig(), cfg), desc


def test_a_loose_fix_is_refused_as_uninformative():
    """Many points all around: a tight fix, kept. Eight far points in a narrow cone: the same
    solver's fix is loose (metres along the view), refused with ``max_fix_sigma_m`` 0.2 and kept
    with 0 (no limit)."""
    from classical.features import Features

    true = np.array([0.5, 1.0, 0.3])
    pts, uv = _scene(true, n=80, outliers=0)
    c, s = math.cos(true[2]), math.sin(true[2])
    fwd, left = np.linspace(14.0, 15.0, 8), np.linspace(-0.15, 0.15, 8)
    far = np.stack([true[0] + c * fwd - s * left, true[1] + s * fwd + c * left, np.full(8, 0.2)], 1)
    far_uv, _ = project(far, true, CAM, K)
    pred_cov = np.diag([0.1**2, 0.1**2, 0.02**2])
    for points, pix, tight in ((pts, uv, True), (far, far_uv, False)):
        for limit in (0.2, 0.0):
            tr, desc = _synthetic_tracker(points, TrackerConfig(max_fix_sigma_m=limit, min_inliers=6))
            n = len(points)
            feats = Features(pix.copy(), desc.copy(), np.ones(n), np.zeros(n))
            res = tr.guided_fix(feats, true + np.array([0.03, -0.02, 0.005]), pred_cov)
            sig = res.diagnostics["sigma_m"]
            if tight:
                assert res.ok and sig < 0.05 and np.hypot(*(res.pose[:2] - true[:2])) < 0.01
            elif limit:
                assert not res.ok and sig > 0.2 and res.reason.startswith("uninformative fix"), res.reason
            else:
                assert res.ok and sig > 0.2

def test_mahalanobis_in_the_body_frame():
    pred, cov = np.array([0.0, 0.0, math.pi / 2]), np.diag([0.1**2, 0.01**2, 0.01**2])
    # along the heading (+y in the world) the prediction is loose, across it tight
    along = mahalanobis(pred, cov, np.array([0.0, 0.2, math.pi / 2]), np.zeros((3, 3)))
    across = mahalanobis(pred, cov, np.array([0.2, 0.0, math.pi / 2]), np.zeros((3, 3)))
    assert along == pytest.approx(4.0) and across == pytest.approx(400.0)


# ----------------------------------------------------------------------------- the executor's gate
class StubTracker:
    """Test-only tracker: a fix at ``offset`` from the true pose of ``truth()``; counts calls."""

    def __init__(self, truth, offset, cfg=None):
        self.truth, self.offset = truth, np.asarray(offset, np.float64)
        self.cfg = cfg or TrackerConfig(motion=False)
        self.guided = self.reloc = 0

    def observe(self, obs):
        return obs["rgb_224"]

    def motion(self, prev, cur):
        return None, {}

    def _fix(self, offset):
        return TrackResult(True, self.truth() + offset, np.diag([0.02**2, 0.02**2, 0.01**2]), 50, 60)

    def guided_fix(self, feats, pred, pred_cov):
        self.guided += 1
        return self._fix(self.offset)

    def relocalize(self, feats):
        self.reloc += 1
        return self._fix(np.zeros(3))


def _straight_plan(lat: LatticeConfig, n: int) -> Plan:
    states = [(i, 0, 0) for i in range(n + 1)]
    poses = np.array([[*lat.node_xy(i, 0), 0.0] for i in range(n + 1)])
    return Plan(tuple([FORWARD] * n), tuple(states), poses)


@pytest.mark.parametrize("offset_m, accepted", [(1.0, False), (0.02, True)])
def test_gate_rejects_a_fix_planted_1m_off(offset_m, accepted):
    lat = LatticeConfig()
    plan = _straight_plan(lat, 6)
    k = [0]
    tr = StubTracker(lambda: plan.poses[k[0]].copy(), [0.0, offset_m, 0.0],
                     TrackerConfig(motion=False, lost_after_rejections=3))
    ex = ClassicalExecutor(lattice=lat, tracker=tr, variant="track-replan")
    ex.reset(plan, None)
    obs = {"rgb_224": np.zeros((224, 224, 3), np.uint8)}
    for t in range(3):
        k[0] = t
        ex.act(obs)
    locs = [r["loc"] for r in ex.trace]
    if accepted:
        assert locs == ["fix"] * 3 and ex.gated == 0
    else:
        # 1 m across a prediction that is sure within centimetres: out, three times, then lost
        assert locs == ["gated"] * 3 and ex.gated == 3
        assert all(r["gate_d2"] > tr.cfg.gate_chi2 for r in ex.trace)
        assert np.hypot(*(ex.trace[-1]["pose"][:2] - plan.poses[2][:2])) < 0.2  # odometry only
        k[0] = 3
        ex.act(obs)  # three strong fixes gated out in a row: tracking is lost, relocalize
        assert ex.trace[-1]["loc"] == "relocalized" and tr.reloc == 1 and ex.relocalizations == 1


def test_goal_blocked_is_not_retried():
    lat = LatticeConfig()
    plan = _straight_plan(lat, 6)
    calls = []

    def replan(start, goal):
        calls.append(start)
        return Plan.failure("goal blocked")

    # every fix says the robot is 1 m to the side: off the plan at every step
    tr = StubTracker(lambda: plan.poses[0].copy(), [0.0, 1.0, 0.0],
                     TrackerConfig(motion=False, gate_chi2=0.0))
    ex = ClassicalExecutor(lattice=lat, tracker=tr, replan=replan, variant="track-replan")
    ex.reset(plan, None)
    obs = {"rgb_224": np.zeros((224, 224, 3), np.uint8)}
    for _ in range(5):
        ex.act(obs)
    off = sum(any(x.startswith("off plan") for x in r["reasons"]) for r in ex.trace)
    assert off >= 3 and len(calls) == 1 and ex.replan_failures == off
    assert "goal blocked (not retried)" in " ".join(ex.trace[-1]["reasons"])


# ----------------------------------------------------------------------------- on a rendered building
@pytest.fixture(scope="module")
def episodes(world):
    ref = BuildingRef("seeds", 0, WORLD_SEED)
    return [make_episode(world.lattice, ref, "path-following", i, EpisodeConfig()) for i in range(6)]


def _drive(env, ex, plan, images, i, actions=None):
    obs, info = env.reset(options={"episode": i})
    ex.reset(plan, images)
    true = []
    for t in range(len(actions) if actions is not None else env.unwrapped.episode.steps):
        true.append(info["pose"])
        a = ex.act(obs)
        obs, _, _, _, info = env.step(actions[t] if actions is not None else a)
    return np.array(true)


@pytest.mark.slow
def test_failed_forward_detected_from_images(world, episodes, tmp_path):
    """p_fail = 1: every forward fails; the views say so ("still") and the estimate stays at
    the start; with p_fail = 0 they say "moved"."""
    e = episodes[0]
    images = registered_images(world, e.references["all-from-path"], (224,))
    plan = episode_plan(world, e)
    n_fwd = next(i for i, a in enumerate(plan.actions) if a != FORWARD) if plan.actions[0] == FORWARD else 0
    acts = [FORWARD] * 4 if n_fwd >= 4 else list(plan.actions[:6])
    for p_fail, expect in ((1.0, "still"), (0.0, "moved")):
        env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world, p_fail=p_fail)
        ex = ClassicalPathFollower(cache=Cache(tmp_path))
        true = _drive(env, ex, plan, images, 0, acts)
        motions = [r["motion"] for r, prev in zip(ex.trace[1:], acts[:-1], strict=True) if prev == FORWARD]
        assert motions and all(m == expect for m in motions), (p_fail, motions)
        err = np.hypot(*(np.array([r["pose"] for r in ex.trace])[:, :2] - true[:, :2]).T)
        assert err.max() < 0.1, (p_fail, err)


@pytest.mark.slow
def test_tracking_follows_the_path_and_builds_its_index_once(world, episodes, tmp_path):
    """All path images: guided fixes at most steps, within 10 cm (median), every step's outcome
    recorded; the per-map index is built once for two episodes on the same map."""
    e = episodes[1]
    images = registered_images(world, e.references["all-from-path"], (224,))
    plan = episode_plan(world, e)
    env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world)
    ex = ClassicalPathFollower(cache=Cache(tmp_path))
    before = INDEX_BUILDS[0]
    errs, locs = [], []
    for _ in range(2):
        true = _drive(env, ex, plan, images, 0)
        errs += list(np.hypot(*(np.array([r["pose"] for r in ex.trace])[:, :2] - true[:, :2]).T))
        locs += [r["loc"] for r in ex.trace]
    assert INDEX_BUILDS[0] - before == 1
    assert set(locs) <= {"fix", "relocalized", "gated", "no fix", "lost"}
    assert np.mean([v == "fix" for v in locs]) >= 0.6, locs
    assert np.median(errs) < 0.1, errs


# ----------------------------------------------------------------------------- back onto the plan
@pytest.fixture(scope="module")
def gt_map(world):
    lat = world.lattice
    return MapOutput(data=occupancy_from_world_grid(lat.traversable, lat.config.cell_m, 0.0))


def test_rejoin_back_onto_the_plan_where_the_map_has_a_way(world, episodes, gt_map):
    lat = world.lattice
    planner = OmplGridPlanner(lattice=lat.config)
    n_tried = 0
    for e in episodes:
        plan = episode_plan(world, e)
        for k in range(1, len(plan.states) - 1, 3):
            s = plan.states[k]
            # displaced: turned away from the plan's heading, or one failed forward behind
            for start in ((s[0], s[1], (s[2] + 1) % 4), plan.states[k - 1]):
                p = planner.rejoin(gt_map, lat.pose(np.array(start)), plan, from_index=k)
                n_tried += 1
                assert p.ok, (p.reason, start, k)
                assert p.states[-1] == plan.states[-1] and p.states[0] == tuple(start)
                st = tuple(start)
                for a in p.actions:
                    st, collided = lat.step(st, a)
                    assert not collided
                assert st == tuple(plan.states[-1])
                assert p.info["rejoin_actions"] <= 2
    assert n_tried >= 10
    far = np.array([*lat.pose(np.array(plan.states[0]))[:2] + 50.0, 0.0])
    assert planner.rejoin(gt_map, far, plan).reason == "start blocked"


@pytest.mark.parametrize("field, value", [("max_window_px", 2.0), ("gate_chi2", -1.0), ("ratio", 1.5),
                                          ("max_trials", 0), ("motion", 1), ("max_features", 5),
                                          ("ransac_confidence", 0.2), ("max_fix_sigma_m", -1.0),
                                          ("track", "surf"), ("klt_window_px", 16),
                                          ("orb_levels", 0), ("orb_max_hamming", 300)])
def test_bad_tracker_config(field, value):
    with pytest.raises(ValueError, match=field):
        TrackerConfig(**{field: value})



@pytest.mark.slow
def test_rgbd_executor_registers_depth_and_sees_a_failed_forward(world, episodes, tmp_path):
    """The RGB-D executor: ICP fixes within 2 cm (median) on 10 path images' depth; with every
    forward failing, the per-pixel depth says "still"."""
    from classical.pipeline import ClassicalConfig

    e = episodes[2]
    images = registered_images(world, e.references["10-from-path"], (224,), depth=True)
    plan = episode_plan(world, e)
    for p_fail, expect in ((0.0, "moved"), (1.0, "still")):
        env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world, p_fail=p_fail, depth=True)
        ex = ClassicalPathFollower(ClassicalConfig(source="rgbd"), variant="track-rgbd",
                                   cache=Cache(tmp_path))
        acts = list(plan.actions[:8])
        true = _drive(env, ex, plan, images, 0, acts)
        err = np.hypot(*(np.array([r["pose"] for r in ex.trace])[:, :2] - true[:, :2]).T)
        assert np.median(err) < 0.02, err
        motions = [r["motion"] for r, prev in zip(ex.trace[1:], acts[:-1], strict=True) if prev == FORWARD]
        assert motions and all(m == expect for m in motions), (p_fail, motions)
    with pytest.raises(ValueError, match="depth"):
        ex.reset(plan, registered_images(world, e.references["10-from-path"], (224,)))


def test_relative_motion_recovers_a_known_relative_pose(world):
    """Two rendered views one step apart with a known heading change and sideways offset: the
    essential matrix gives the heading within 2 degrees and the direction within 10 degrees in
    most pairs (the accuracy ``TrackerConfig.motion_geometry`` quotes)."""
    from classical.features import FeatureConfig
    from classical.tracking import Tracker, _ratio_unique
    from classical.types import SparseMap

    lat = world.lattice
    vs = lat.valid_states()
    rng = np.random.default_rng(0)
    # the full pyramid (first octave -1), as the accuracy in the docstring was measured
    tr = Tracker(SparseMap.empty(1, "no map"), CAM, FeatureConfig(), TrackerConfig(first_octave=-1),
                 step_m=0.4)
    good = n = 0
    for _ in range(12):
        p1 = lat.pose(vs[rng.integers(len(vs))])
        dyaw, left = rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.05)
        c, s = math.cos(p1[2]), math.sin(p1[2])
        p2 = np.array([p1[0] + c * 0.4 - s * left, p1[1] + s * 0.4 + c * left, p1[2] + dyaw])
        im = world.renderer.render(np.stack([p1, p2]), 224).rgb
        a, b = tr.extract(im[0]), tr.extract(im[1])
        qi, ci = _ratio_unique(np.maximum(2 - 2 * a.descriptors @ b.descriptors.T, 0), 0.8, np.arange(len(b)))
        rel = tr.relative_motion(a.keypoints[qi], b.keypoints[ci])
        if rel is None:
            continue
        n += 1
        (fwd, lft, dy), _ = rel
        assert math.hypot(fwd, lft) == pytest.approx(0.4)
        heading_ok = abs(dy - dyaw) < math.radians(2)
        good += heading_ok and abs(math.atan2(lft, fwd) - math.atan2(left, 0.4)) < math.radians(10)
    assert n >= 8 and good >= 0.75 * n, (good, n)


@pytest.mark.slow
def test_klt_tracking_follows_the_path_on_flow_and_sees_a_failed_forward(world, episodes, tmp_path):
    """``track="klt"``: after the first SIFT fix most views are fixed from points followed by
    optical flow (no SIFT), within 10 cm (median); with p_fail = 1 the flow says "still"."""
    import dataclasses

    from classical.pipeline import ClassicalConfig

    base = ClassicalConfig()
    cfg = dataclasses.replace(base, tracker=dataclasses.replace(base.tracker, track="klt"))
    e = episodes[1]
    images = registered_images(world, e.references["all-from-path"], (224,))
    plan = episode_plan(world, e)
    env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world)
    ex = ClassicalPathFollower(cfg, cache=Cache(tmp_path))
    true = _drive(env, ex, plan, images, 0)
    err = np.hypot(*(np.array([r["pose"] for r in ex.trace])[:, :2] - true[:, :2]).T)
    on_flow = [r.get("tracked", 0) >= cfg.tracker.klt_min_tracks for r in ex.trace]
    assert np.mean(on_flow) >= 0.5, [r.get("tracked") for r in ex.trace]
    assert np.mean([r["loc"] == "fix" for r in ex.trace]) >= 0.6
    assert np.median(err) < 0.1, err
    _assert_failed_forwards_seen(world, episodes[0], cfg, tmp_path)


def _assert_failed_forwards_seen(world, e, cfg, tmp_path):
    """With p_fail = 1 the views say "still" after every forward of the episode's first steps."""
    plan = episode_plan(world, e)
    env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world, p_fail=1.0)
    ex = ClassicalPathFollower(cfg, cache=Cache(tmp_path))
    acts = [FORWARD] * 4 if plan.actions[:4] == (FORWARD,) * 4 else list(plan.actions[:6])
    _drive(env, ex, plan, registered_images(world, e.references["all-from-path"], (224,)), 0, acts)
    motions = [r["motion"] for r, prev in zip(ex.trace[1:], acts[:-1], strict=True) if prev == FORWARD]
    assert motions and all(m == "still" for m in motions), motions


@pytest.mark.slow
def test_orb_tracking_follows_the_path_and_sees_a_failed_forward(world, episodes, tmp_path):
    """``track="orb"`` on all path images: fixes at most steps within 10 cm (median), the map's
    ORB index built once for two episodes on one reference set, relocalization by SIFT; with
    p_fail = 1 the views say "still" after every forward."""
    import dataclasses

    from classical.orb import ORB_INDEX_BUILDS
    from classical.pipeline import ClassicalConfig

    base = ClassicalConfig()
    cfg = dataclasses.replace(base, tracker=dataclasses.replace(base.tracker, track="orb"))
    e = episodes[1]
    images = registered_images(world, e.references["all-from-path"], (224,))
    plan = episode_plan(world, e)
    env = NavEnv([e], resolutions=(224,), world_loader=lambda s: world)
    before = ORB_INDEX_BUILDS[0]
    errs, locs = [], []
    for _ in range(2):
        ex = ClassicalPathFollower(cfg, cache=Cache(tmp_path))
        true = _drive(env, ex, plan, images, 0)
        errs += list(np.hypot(*(np.array([r["pose"] for r in ex.trace])[:, :2] - true[:, :2]).T))
        locs += [r["loc"] for r in ex.trace]
    assert ORB_INDEX_BUILDS[0] - before == 1
    tr = ex._inner.tracker  # relocalization from scratch describes the view by SIFT
    feats = tr.observe(env._obs)  # the view at the end of the path
    assert feats.descriptors.dtype == np.uint8 and tr.relocalize(feats).ok
    assert np.mean([v == "fix" for v in locs]) >= 0.6, locs
    assert np.median(errs) < 0.1, errs
    _assert_failed_forwards_seen(world, episodes[0], cfg, tmp_path)
