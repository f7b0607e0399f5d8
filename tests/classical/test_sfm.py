"""Sparse SfM front end, PnP localisation and the SIFT pair-score baseline on test building 0."""

from __future__ import annotations

import math
import tempfile
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.ndimage import uniform_filter

from classical.features import (
    FeatureConfig,
    epipolar_filter,
    extract,
    fundamental_from_poses,
    match,
    sampson_distance,
    select_pairs,
)
from classical.pnp import PnPConfig, PnPResult, localize
from classical.sfm import (
    UNKNOWN_PREVIOUS,
    SfmConfig,
    UnknownPoseConfig,
    points_world_error,
    reconstruct_unknown_poses,
    triangulate_known_poses,
)
from classical.sift_baseline import pair_score
from classical.types import SparseMap
from sim.config import ConfigError
from sim.render import CameraConfig, cam_from_world, intrinsics, world_from_cam
from sim.world import registered_images

RES = 224


def _camera(world) -> CameraConfig:
    return world.config.camera


def _room_nodes(world, n: int) -> np.ndarray:
    """The ``n`` valid lattice nodes (ix, iy) nearest the node with the most valid nodes
    in its 5x5 neighborhood (the middle of an open room)."""
    lat = world.lattice
    valid = lat.node_valid
    score = uniform_filter(valid.astype(float), 5, mode="constant") * valid
    iy, ix = np.unravel_index(int(np.argmax(score)), score.shape)
    nodes = np.argwhere(valid)[:, ::-1]
    d = np.hypot(nodes[:, 0] - ix, nodes[:, 1] - iy)
    return nodes[np.argsort(d, kind="stable")[:n]]


def _states(nodes: np.ndarray) -> np.ndarray:
    return np.array([[x, y, t] for x, y in nodes for t in range(4)], np.int64)


@pytest.fixture(scope="module")
def dense_views(world):
    """120 registered 224 px views: 4 orientations at each of 30 lattice nodes of a room."""
    return registered_images(world, _states(_room_nodes(world, 30)), (RES,))


@pytest.fixture(scope="module")
def small_views(world):
    """24 views: 4 orientations at 6 neighboring nodes."""
    return registered_images(world, _states(_room_nodes(world, 6)), (RES,))


def _surface_error(world, points: np.ndarray) -> np.ndarray:
    return points_world_error(points, world.building.vertices, world.building.triangles)


def _check_map_consistent(sm: SparseMap, n: int) -> None:
    p = len(sm.points)
    assert sm.points.shape == (p, 3) and sm.point_error.shape == (p,)
    assert sm.desc.shape == (len(sm.desc_point), 128) and sm.desc.dtype == np.float32
    assert sm.desc_point.min() >= 0 and sm.desc_point.max() < p
    assert np.all(np.bincount(sm.desc_point, minlength=p) >= 2)  # min track length 2
    assert sm.camera_centers.shape == (n, 3)
    assert len(sm.image_points) == n
    assert all(ip.max(initial=-1) < p for ip in sm.image_points)
    np.testing.assert_allclose(np.linalg.norm(sm.desc, axis=1), 1.0, atol=1e-4)  # RootSIFT


# ------------------------------------------------------------------ features and pairs


def test_feature_config_validated():
    with pytest.raises(ConfigError, match="backend"):
        FeatureConfig(backend="orb")
    with pytest.raises(ConfigError, match="peak_threshold"):
        FeatureConfig(peak_threshold=-1.0)
    with pytest.raises(ConfigError, match="max_features"):
        FeatureConfig(max_features=0)
    with pytest.raises(ValueError):
        SfmConfig(epipolar_thresh_px=0.0)


def test_extract_and_epipolar_filter(small_views, world):
    rgb = small_views.rgb[RES]
    feats = extract(rgb[:8])
    assert all(len(f) > 50 for f in feats)
    f0 = feats[0]
    assert f0.keypoints.dtype == np.float64 and f0.descriptors.dtype == np.float32
    assert f0.keypoints.min() >= 0 and f0.keypoints.max() <= RES
    # Two views at the same orientation of neighboring nodes (states 0 and 4).
    cam = _camera(world)
    m = match(feats[0], feats[4])
    assert len(m) > 30
    K = intrinsics(RES, cam.hfov_deg)
    T = cam_from_world(small_views.poses[[0, 4]], cam)
    F = fundamental_from_poses(K, T[0], K, T[1])
    kept = epipolar_filter(feats[0].keypoints, feats[4].keypoints, m, F, 2.0)
    assert 0.7 * len(m) <= len(kept) <= len(m)
    # A wrong relative pose (moved 0.3 m across the baseline, turned 10 degrees) rejects most.
    p0, p4 = small_views.poses[0], small_views.poses[4]
    b = (p4[:2] - p0[:2]) / np.linalg.norm(p4[:2] - p0[:2])
    wrong = np.r_[p4[:2] + 0.3 * np.array([-b[1], b[0]]), p4[2] + math.radians(10.0)]
    F_bad = fundamental_from_poses(K, T[0], K, cam_from_world(wrong, cam))
    assert len(epipolar_filter(feats[0].keypoints, feats[4].keypoints, m, F_bad, 2.0)) < 0.3 * len(kept)


def test_sampson_distance_vectorised():
    rng = np.random.default_rng(0)
    K = intrinsics(RES, 60.0)
    T1 = cam_from_world(np.array([0.0, 0.0, 0.0]))
    T2 = cam_from_world(np.array([0.3, 0.1, 0.2]))
    F = fundamental_from_poses(K, T1, K, T2)
    X = np.c_[rng.uniform(2, 5, 50), rng.uniform(-1, 1, 50), rng.uniform(0.2, 2.0, 50), np.ones(50)]

    def proj(T):
        x = (K @ (T @ X.T)[:3]).T
        return x[:, :2] / x[:, 2:]

    x1, x2 = proj(T1), proj(T2)
    assert np.all(sampson_distance(F, x1, x2) < 1e-6)
    d = sampson_distance(F, x1, x2 + np.array([0.0, 3.0]))
    assert d.shape == (50,) and np.median(d) > 0.5
    # zero baseline: F is undefined and nothing is accepted
    F0 = fundamental_from_poses(K, T1, K, T1)
    assert np.all(np.isinf(sampson_distance(F0, x1, x1)))


def test_select_pairs_sparse_and_adjacent(dense_views, world):
    poses = dense_views.poses
    n = len(poses)
    assert n >= 120
    pairs = select_pairs(poses, _camera(world))
    assert len(pairs) < n * (n - 1) / 2 / 3
    assert all(i < j for i, j in pairs)
    pset = set(pairs)
    adjacent = opposite = 0
    for i in range(n):
        for j in range(i + 1, n):
            d = math.hypot(*(poses[i, :2] - poses[j, :2]))
            dyaw = abs((poses[i, 2] - poses[j, 2] + math.pi) % (2 * math.pi) - math.pi)
            if abs(d - 0.4) < 1e-6 and dyaw < 1e-6:  # same heading, neighboring nodes
                adjacent += 1
                assert (i, j) in pset, f"adjacent views {i}, {j} not paired"
            if d < 1e-6 and abs(dyaw - math.pi) < 1e-6:  # back to back: no overlap
                opposite += 1
                assert (i, j) not in pset
    assert adjacent > 50 and opposite > 0


# ------------------------------------------------------------------ known-pose triangulation


@pytest.mark.slow
def test_triangulate_small_known_poses(small_views, world, tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    sm = triangulate_known_poses(small_views)
    assert sm.ok, sm.reason
    _check_map_consistent(sm, len(small_views))
    assert len(sm.points) > 300
    err = _surface_error(world, sm.points)
    assert np.median(err) < 0.05
    np.testing.assert_allclose(sm.camera_centers[:, :2], small_views.poses[:, :2], atol=1e-6)
    np.testing.assert_allclose(sm.camera_centers[:, 2], _camera(world).height_m, atol=1e-6)
    dg = sm.diagnostics
    for key in ("images", "pairs", "raw_matches", "inlier_matches", "points", "mean_track_length"):
        assert key in dg
    assert dg["images"] == len(small_views) and dg["points"] == len(sm.points)
    assert dg["inlier_matches"] <= dg["raw_matches"] and dg["mean_track_length"] >= 2
    assert {"extract", "match", "triangulate"} <= set(dg["timings_s"])
    assert list(tmp_path.iterdir()) == [], "temporary pycolmap workdir not removed"


@pytest.mark.slow
def test_dense_views_points_on_surface(dense_views, world):
    """(a) 120 views of a room: median distance of the points to the true mesh < 5 cm."""
    sm = triangulate_known_poses(dense_views)
    assert sm.ok, sm.reason
    _check_map_consistent(sm, len(dense_views))
    assert len(sm.points) > 3000
    err = _surface_error(world, sm.points)
    assert np.median(err) < 0.05, f"median surface error {np.median(err):.3f} m"
    assert np.mean(err < 0.10) > 0.8
    assert sum(len(ip) > 0 for ip in sm.image_points) > 0.9 * len(dense_views)

    # the occupancy grid from these points predicts free space better than from 5 views
    from classical.occupancy import free_space_ap, occupancy_from_points, world_grid_to
    from sim.types import RegisteredImages

    dense_grid = occupancy_from_points(sm.points, sm.camera_centers, sm.image_points)
    gt = world_grid_to(dense_grid, world.lattice.traversable)
    ap_dense = free_space_ap(dense_grid, gt)
    pick = np.linspace(0, len(dense_views) - 1, 5).astype(int)
    few = RegisteredImages(poses=dense_views.poses[pick], states=tuple(dense_views.states[i] for i in pick),
                           rgb={RES: dense_views.rgb[RES][pick]}, camera=dense_views.camera)
    sm5 = triangulate_known_poses(few)
    if sm5.ok and len(sm5.points):
        g5 = occupancy_from_points(sm5.points, sm5.camera_centers, sm5.image_points, extent=dense_grid.extent)
        ap5 = free_space_ap(g5, world_grid_to(g5, world.lattice.traversable))
    else:  # no map at all: every cell keeps the 0.5 prior, AP is the base rate
        ap5 = float(gt.mean())
    assert ap_dense > ap5 + 0.02, (ap_dense, ap5)


def test_sparse_views_fail_gracefully(world):
    """(b) 5 views far apart: no raise; ok=False with a reason, or a degraded map."""
    lat = world.lattice
    nodes = np.argwhere(lat.node_valid)[:, ::-1]
    xy = lat.node_xy(nodes[:, 0], nodes[:, 1])
    pick = [0]
    for _ in range(4):  # farthest-point sampling
        d = np.min(np.linalg.norm(xy[:, None] - xy[pick][None], axis=2), axis=1)
        pick.append(int(np.argmax(d)))
    states = np.c_[nodes[pick], np.arange(5) % 4]
    views = registered_images(world, states, (RES,))
    sm = triangulate_known_poses(views)
    assert isinstance(sm, SparseMap)
    assert len(sm.image_points) == 5
    if sm.ok:
        assert len(sm.points) < 200
    else:
        assert sm.reason and len(sm.points) == 0
        assert sm.diagnostics["images"] == 5


def test_featureless_images_fail_gracefully():
    poses = np.array([[1.0, 1.0, 0.0], [1.2, 1.0, 0.0], [1.4, 1.0, 0.0]])
    views = SimpleNamespace(poses=poses, rgb={RES: np.zeros((3, RES, RES, 3), np.uint8)},
                            camera={"hfov_deg": 60.0, "height_m": 1.2, "tilt_deg": 0.0})
    sm = triangulate_known_poses(views)
    assert not sm.ok and sm.reason
    sm2, info = reconstruct_unknown_poses(views)
    assert not sm2.ok and sm2.reason and info["registered_images"] == 0


def test_bad_inputs_raise():
    """(e) no images, poses that do not match the images, no 224 px images."""
    cam = {"hfov_deg": 60.0, "height_m": 1.2, "tilt_deg": 0.0}
    img = np.zeros((2, RES, RES, 3), np.uint8)
    with pytest.raises(ValueError, match="no images"):
        triangulate_known_poses(SimpleNamespace(poses=np.zeros((0, 3)),
                                                rgb={RES: np.zeros((0, RES, RES, 3), np.uint8)}, camera=cam))
    with pytest.raises(ValueError, match="3 poses but .* 2 images"):
        triangulate_known_poses(SimpleNamespace(poses=np.zeros((3, 3)), rgb={RES: img}, camera=cam))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        triangulate_known_poses(SimpleNamespace(poses=np.zeros((2, 2)), rgb={RES: img}, camera=cam))
    with pytest.raises(ValueError, match="no 224 px images"):
        triangulate_known_poses(SimpleNamespace(poses=np.zeros((2, 3)),
                                                rgb={64: np.zeros((2, 64, 64, 3), np.uint8)}, camera=cam))
    empty = SimpleNamespace(poses=np.zeros((0, 3)), rgb={RES: np.zeros((0, RES, RES, 3), np.uint8)},
                            camera=cam)
    with pytest.raises(ValueError, match="no images"):
        reconstruct_unknown_poses(empty)


@pytest.fixture(scope="module")
def two_heading_views(world):
    """12 views: headings 0 and 1 (90 degrees apart, so the two sets share nothing) at 6
    neighboring nodes: two separate models for SfM without poses."""
    return registered_images(world, np.array([[x, y, t] for x, y in _room_nodes(world, 6) for t in (0, 1)]),
                             (RES,))


def test_unknown_poses_priors_register_every_model(two_heading_views, world):
    """Position priors + every model aligned: at least 90% of the views registered, centres within
    5 cm and orientations within 1 degree of the truth; the previous behaviour (pose-free mapping,
    largest model only, Umeyama on centres) keeps one of the two models."""
    views = two_heading_views
    n = len(views)
    cam = _camera(world)
    true = np.c_[views.poses[:, :2], np.full(n, cam.height_m)]
    sm, info = reconstruct_unknown_poses(views)
    assert sm.ok, sm.reason
    _check_map_consistent(sm, n)
    for key in ("registered_images", "registered_fraction", "models", "model_sizes", "models_aligned",
                "alignment_rmse_m", "prior_used", "rotation_error_deg_median", "model_fit"):
        assert key in info
    assert info["prior_used"] is True
    assert info["registered_fraction"] >= 0.9, info
    assert info["models_aligned"] >= 2 and info["registered_images"] > info["model_sizes"][0]
    reg = ~np.isnan(sm.camera_centers[:, 0])
    assert reg.sum() == info["registered_images"]
    err = np.linalg.norm(sm.camera_centers[reg] - true[reg], axis=1)
    assert err.max() < 0.05, err
    assert info["alignment_rmse_m"] < 0.05 and info["rotation_error_deg_median"] < 1.0
    assert np.median(_surface_error(world, sm.points)) < 0.05
    # the points of both models observe the images they came from
    assert sum(len(ip) > 0 for ip in sm.image_points) >= 0.9 * n

    old = UnknownPoseConfig(pose_prior=False, align="largest", align_method="centres", min_model_images=3)
    sm0, info0 = reconstruct_unknown_poses(views, unknown=old)
    assert info0["prior_used"] is False and info0["models_aligned"] <= 1
    assert info0["registered_images"] == (info0["model_sizes"] or [0])[0] <= n // 2 + 1
    assert info["registered_images"] > info0["registered_images"]


def test_align_model_recovers_similarity():
    """``align_model`` on a known similarity: "centres+rotations" from 2 cameras, Umeyama from 4."""
    from scipy.spatial.transform import Rotation

    from classical.sfm import align_model, rotation_errors_deg

    rng = np.random.default_rng(1)
    R = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_matrix()
    s, t = 2.5, np.array([1.0, -2.0, 0.5])
    est = rng.normal(size=(4, 3))
    R_est = Rotation.random(4, random_state=2).as_matrix()  # model camera-from-world
    true = s * est @ R.T + t
    R_true = np.einsum("nij,jk->nik", R_est, R.T)  # world camera-from-world
    for method, k in (("centres+rotations", 2), ("centres", 4)):
        s2, R2, t2 = align_model(est[:k], R_est[:k], true[:k], R_true[:k], method)
        assert abs(s2 - s) < 1e-9 and np.allclose(R2, R, atol=1e-9) and np.allclose(t2, t, atol=1e-9), method
        assert np.all(rotation_errors_deg(R2, R_est[:k], R_true[:k]) < 1e-5)
    # a wrong model orientation shows as a rotation error
    R_bad = np.einsum("ij,njk->nik", Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix(), R_est)
    assert np.all(rotation_errors_deg(R, R_bad, R_true) > 10.0)


def test_unknown_poses_config_validated():
    with pytest.raises(ConfigError, match="UnknownPoseConfig.align"):
        UnknownPoseConfig(align="every")
    with pytest.raises(ConfigError, match="prior_std_m"):
        UnknownPoseConfig(prior_std_m=0.0)
    with pytest.raises(ConfigError, match=r"centres\+rotations"):
        UnknownPoseConfig(min_model_images=2, align_method="centres")
    with pytest.raises(ConfigError, match="pose_prior"):
        UnknownPoseConfig(pose_prior=1)
    assert UNKNOWN_PREVIOUS.align == "largest" and not UNKNOWN_PREVIOUS.pose_prior


def test_unknown_pose_settings_stay_out_of_the_pipeline_config():
    """The unknown-pose reconstruction is not the pipeline's: its settings must not change the
    classical config (the tuned card's schema, the map cache key)."""
    import dataclasses

    from classical.pipeline import ClassicalConfig

    names = {f.name for f in dataclasses.fields(SfmConfig)}
    assert not names & {f.name for f in dataclasses.fields(UnknownPoseConfig)}
    assert not any(isinstance(getattr(ClassicalConfig(), f.name), UnknownPoseConfig)
                   for f in dataclasses.fields(ClassicalConfig))


# ------------------------------------------------------------------ PnP


def _ground_truth_map(world, ref_poses: np.ndarray, cam: CameraConfig) -> SparseMap:
    """Points from true depth back-projected at the SIFT keypoints of reference renders."""
    out = world.renderer.render(ref_poses, RES, depth=True)
    feats = extract(out.rgb)
    Kinv = np.linalg.inv(intrinsics(RES, cam.hfov_deg))
    pts, desc = [], []
    for i, f in enumerate(feats):
        dep = out.depth[i]
        u = np.clip(np.floor(f.keypoints).astype(int), 1, RES - 2)
        z = dep[u[:, 1], u[:, 0]]
        win = np.stack([dep[u[:, 1] + dy, u[:, 0] + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
        ok = np.isfinite(z) & (np.ptp(win, axis=0) < 0.03 * z)  # not on a depth edge
        xc = (Kinv @ np.c_[f.keypoints, np.ones(len(f))].T).T * z[:, None]
        wc = world_from_cam(ref_poses[i], cam)
        pts.append((xc @ wc[:3, :3].T + wc[:3, 3])[ok])
        desc.append(f.descriptors[ok])
    P = np.concatenate(pts)
    n = len(ref_poses)
    return SparseMap(points=P, desc=np.concatenate(desc), desc_point=np.arange(len(P)),
                     point_error=np.zeros(len(P)), camera_centers=np.zeros((n, 3)),
                     image_points=tuple(np.zeros(0, np.int64) for _ in range(n)))


@pytest.mark.parametrize("solver", ["pycolmap", "opencv"])
def test_pnp_against_ground_truth_points(world, solver):
    """(c) PnP isolates: ground-truth 3D points, a query off the lattice, <= 10 cm / 3 deg."""
    cam = _camera(world)
    nodes = _room_nodes(world, 9)
    lat = world.lattice
    theta = 0
    refs = lat.pose(np.c_[nodes[:5], np.full(5, theta)])
    sm = _ground_truth_map(world, refs, cam)
    assert len(sm.points) > 500
    query = refs[0] + np.array([0.13, -0.09, math.radians(7.0)])
    rgb = world.renderer.render(query[None], RES).rgb[0]
    r = localize(sm, rgb, cam, PnPConfig(solver=solver))
    assert isinstance(r, PnPResult)
    assert r.ok, r.reason
    assert r.inliers >= 12 and r.matches >= r.inliers
    assert math.hypot(*(r.pose[:2] - query[:2])) < 0.10
    dyaw = abs((r.pose[2] - query[2] + math.pi) % (2 * math.pi) - math.pi)
    assert math.degrees(dyaw) < 3.0
    wc = r.diagnostics["world_from_cam"]
    assert wc.shape == (4, 4) and abs(wc[2, 3] - cam.height_m) < 0.1
    assert r.position_error is None


def test_pnp_rejects_unrelated_view(world):
    cam = _camera(world)
    nodes = _room_nodes(world, 5)
    refs = world.lattice.pose(np.c_[nodes, np.zeros(5, np.int64)])
    sm = _ground_truth_map(world, refs, cam)
    blank = np.full((RES, RES, 3), 128, np.uint8)
    r = localize(sm, blank, cam)
    assert not r.ok and r.pose is None and r.reason
    empty = SparseMap.empty(3, "nothing")
    r2 = localize(empty, world.renderer.render(refs[:1], RES).rgb[0], cam)
    assert not r2.ok and r2.reason == "empty sparse map"


# ------------------------------------------------------------------ SIFT baseline


def test_sift_baseline_near_beats_far(small_views, world):
    """(d) a true nearby pair scores above a far pair and above a wrong relative pose."""
    cam = _camera(world)
    rgb, poses = small_views.rgb[RES], small_views.poses
    # states 0 and 4: same heading at neighboring nodes; state 2 at node 0 looks the other way
    near = pair_score(rgb[0], poses[0], rgb[4], poses[4], cam)
    far = pair_score(rgb[0], poses[0], rgb[2], poses[2], cam)
    wrong_pose = poses[4] + np.array([0.3, -0.3, math.radians(15.0)])
    wrong = pair_score(rgb[0], poses[0], rgb[4], wrong_pose, cam)
    assert near > 30
    assert near > 3 * max(far, 1)
    assert near > 3 * max(wrong, 1)
