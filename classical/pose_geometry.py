"""Planar pose geometry for tracking against a sparse map: projection, the upright two-point
RANSAC, planar (and attitude) Gauss-Newton refinement with its covariance, the innovation and
Mahalanobis distance of a fix, and the rotation-compensated parallax of two views.

Planar poses are world ``(x, y, yaw)``; a pose's covariance is in its body frame ``(x forward,
y left, yaw)`` (GTSAM's ``Pose2`` tangent space); keypoints use the half-pixel convention of
:mod:`classical.features`. :mod:`classical.tracking` builds the tracker on these.
"""

from __future__ import annotations

import math

import numpy as np

from sim.render import CameraConfig, world_from_cam


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def body_cov_from_world(cov_world: np.ndarray, yaw: float) -> np.ndarray:
    """A (3, 3) planar covariance in world (x, y, yaw) axes expressed in the body frame at ``yaw``."""
    c, s = math.cos(yaw), math.sin(yaw)
    a = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    return a @ cov_world @ a.T


def innovation(pred: np.ndarray, fix: np.ndarray) -> np.ndarray:
    """``fix`` relative to ``pred`` in ``pred``'s body frame: (forward, left, yaw) (3,)."""
    d = np.asarray(fix, np.float64) - np.asarray(pred, np.float64)
    c, s = math.cos(pred[2]), math.sin(pred[2])
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], float(_wrap(d[2]))])


def mahalanobis(pred: np.ndarray, pred_cov: np.ndarray, fix: np.ndarray, fix_cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of ``fix`` from ``pred`` under ``pred_cov + fix_cov`` (both
    body-frame (3, 3); the fix's frame is taken as the prediction's, exact to first order)."""
    e = innovation(pred, fix)
    s = np.asarray(pred_cov, np.float64) + np.asarray(fix_cov, np.float64)
    try:
        return float(e @ np.linalg.solve(s, e))
    except np.linalg.LinAlgError:
        return math.inf


def project(points: np.ndarray, pose: np.ndarray, camera: CameraConfig, K: np.ndarray):
    """``(uv (P, 2) half-pixel convention, depth (P,))`` of world ``points`` seen from planar ``pose``."""
    u, v, z = project_many(np.asarray(pose, np.float64)[None], np.asarray(points, np.float64), camera, K)
    return np.stack([u[0], v[0]], axis=1), z[0]


def project_many(poses: np.ndarray, points: np.ndarray, camera: CameraConfig, K: np.ndarray):
    """``(u, v, z)``, each (H, P): world ``points`` (P, 3) seen from planar ``poses`` (H, 3),
    or from ``(x, y, yaw, dpitch, droll)`` (H, 5): the mount's tilt plus ``dpitch`` (down
    positive), then a roll ``droll`` about the optical axis (as
    :func:`sim.sensing.camera_world_from_cam` places a jittered camera).

    The camera frame of :mod:`sim.camera` written out (x right, y down, z forward, pitched
    down by the tilt), elementwise, so thousands of hypotheses cost a few array operations."""
    poses = np.asarray(poses, np.float64)
    poses = poses.reshape(-1, poses.shape[-1] if poses.ndim and poses.shape[-1] in (3, 5) else 3)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    t = math.radians(camera.tilt_deg)
    if poses.shape[1] == 5:
        ct, st = np.cos(t + poses[:, 3:4]), np.sin(t + poses[:, 3:4])
    else:
        ct, st = math.cos(t), math.sin(t)
    dx = points[None, :, 0] - poses[:, 0:1]
    dy = points[None, :, 1] - poses[:, 1:2]
    dz = points[None, :, 2] - camera.height_m
    ahead = c * dx + s * dy
    x = s * dx - c * dy
    y = -st * ahead - ct * dz
    z = ct * ahead - st * dz
    if poses.shape[1] == 5:
        cr, sr = np.cos(poses[:, 4:5]), np.sin(poses[:, 4:5])
        x, y = cr * x + sr * y, -sr * x + cr * y
    zs = np.where(np.abs(z) < 1e-9, 1e-9, z)
    return K[0, 0] * x / zs + K[0, 2], K[1, 1] * y / zs + K[1, 2], z


def refine_planar(pose: np.ndarray, pts3: np.ndarray, uv: np.ndarray, camera: CameraConfig,
                  K: np.ndarray, iterations: int, residual_floor_px: float):
    """Gauss-Newton on (x, y, yaw) with the camera's known height and tilt.

    Returns ``(pose (3,), cov_world (3, 3), rms_px)``; ``cov_world`` is
    ``max(rms, floor)^2 (J^T J)^-1`` in world (x, y, yaw) axes (inf when degenerate).
    """
    p = np.asarray(pose, np.float64).copy()
    eps = np.array([1e-4, 1e-4, 1e-5])
    steps = np.concatenate([np.zeros((1, 3)), np.diag(eps), -np.diag(eps)])

    def residual_and_jac(q):
        u, v, _ = project_many(q + steps, pts3, camera, K)  # the pose and its 6 perturbations
        r = np.stack([u - uv[None, :, 0], v - uv[None, :, 1]], axis=-1).reshape(7, -1)
        return r[0], ((r[1:4] - r[4:7]) / (2 * eps[:, None])).T

    for _ in range(iterations):
        r, J = residual_and_jac(p)
        try:
            step = np.linalg.solve(J.T @ J + 1e-9 * np.eye(3), -J.T @ r)
        except np.linalg.LinAlgError:
            break
        p = p + step
        p[2] = float(_wrap(p[2]))
        if np.abs(step[:2]).max() < 1e-5 and abs(step[2]) < 1e-6:
            break
    r, J = residual_and_jac(p)
    dof = max(len(r) - 3, 1)
    rms = math.sqrt(float(r @ r) / dof)
    s2 = max(rms, residual_floor_px) ** 2
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return p, cov, rms


def refine_attitude(pose: np.ndarray, pts3: np.ndarray, uv: np.ndarray, camera: CameraConfig,
                    K: np.ndarray, iterations: int, residual_floor_px: float, sigma_rad: float):
    """Gauss-Newton on ``(x, y, yaw, dpitch, droll)`` (:func:`project_many`'s five-parameter
    pose) with a zero-mean Gaussian prior of ``sigma_rad`` on the pitch and roll offsets.

    ``pose``: (3,) or (5,). Returns ``(pose (5,), cov_world (3, 3), rms_px)``: the (x, y, yaw)
    block of ``max(rms, floor)^2 (J^T J)^-1``, the prior's rows in ``J`` weighted so that one
    sigma of attitude costs as much as ``residual_floor_px`` of reprojection error (inf when
    degenerate)."""
    p = np.zeros(5)
    q0 = np.asarray(pose, np.float64).reshape(-1)
    p[: len(q0)] = q0
    eps = np.array([1e-4, 1e-4, 1e-5, 1e-5, 1e-5])
    steps = np.concatenate([np.zeros((1, 5)), np.diag(eps), -np.diag(eps)])
    w = residual_floor_px / max(float(sigma_rad), 1e-9)

    def residual_and_jac(q):
        u, v, _ = project_many(q + steps, pts3, camera, K)
        r = np.stack([u - uv[None, :, 0], v - uv[None, :, 1]], axis=-1).reshape(11, -1)
        J = ((r[1:6] - r[6:11]) / (2 * eps[:, None])).T
        prior_r = w * q[3:5]
        prior_J = np.zeros((2, 5))
        prior_J[0, 3] = prior_J[1, 4] = w
        return r[0], np.concatenate([r[0], prior_r]), np.concatenate([J, prior_J])

    for _ in range(iterations):
        _, r, J = residual_and_jac(p)
        try:
            step = np.linalg.solve(J.T @ J + 1e-9 * np.eye(5), -J.T @ r)
        except np.linalg.LinAlgError:
            break
        p = p + step
        p[2] = float(_wrap(p[2]))
        if np.abs(step[:2]).max() < 1e-5 and np.abs(step[2:]).max() < 1e-6:
            break
    rp, _, J = residual_and_jac(p)
    dof = max(len(rp) - 5, 1)
    rms = math.sqrt(float(rp @ rp) / dof)
    s2 = max(rms, residual_floor_px) ** 2
    try:
        cov = s2 * np.linalg.inv(J.T @ J)[:3, :3]
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.inf)
    return p, cov, rms


def rotation_parallax_px(uv_a: np.ndarray, uv_b: np.ndarray, K: np.ndarray) -> float:
    """Median displacement (pixels) between matched pixels ``uv_a`` -> ``uv_b`` (N, 2) left once
    the camera rotation that best maps the one's bearings onto the other's is removed
    (orthogonal Procrustes, refitted without the worst 30%): what a translation of the camera
    leaves (parallax), not what a turn of it does."""
    kinv = np.linalg.inv(K)

    def bearings(uv):
        h = np.concatenate([uv, np.ones((len(uv), 1))], axis=1) @ kinv.T
        return h / np.linalg.norm(h, axis=1, keepdims=True)

    a, b = bearings(np.asarray(uv_a, np.float64)), bearings(np.asarray(uv_b, np.float64))
    keep = np.ones(len(a), bool)
    res = np.zeros(len(a))
    for _ in range(2):
        u, _, vt = np.linalg.svd(a[keep].T @ b[keep])
        d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
        r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T  # b ~ r @ a
        pa = (a @ r.T) @ K.T
        pa = pa[:, :2] / pa[:, 2:3]
        res = np.linalg.norm(pa - uv_b, axis=1)
        if keep.sum() < 8:
            break
        keep = res <= np.quantile(res, 0.7)
    return float(np.median(res))


def _level_directions(uv: np.ndarray, camera: CameraConfig, K: np.ndarray) -> np.ndarray:
    """(N, 3) world directions of pixels ``uv`` for a camera at yaw 0 (known tilt)."""
    b = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], 1)
    return b @ world_from_cam(np.zeros(3), camera)[:3, :3].T


def upright_ransac(uv: np.ndarray, pts3: np.ndarray, camera: CameraConfig, K: np.ndarray, *,
                   max_error_px: float, max_trials: int, init: np.ndarray | None = None,
                   min_height_offset_m: float = 0.15, seed: int = 0, confidence: float = 1.0):
    """RANSAC over planar poses with the upright two-point solver; ``(pose | None, inliers)``.

    The camera's height and tilt are known, so a pixel's ray meets the horizontal plane of its
    3D point at a known depth: each correspondence gives the point's floor offset from the
    camera in the camera's yaw-0 frame, and two of them fix (x, y, yaw) in closed form (a 2-D
    rigid transform). Points within ``min_height_offset_m`` of the camera's height give no depth
    and are not sampled (they still vote). Hypotheses are drawn with a fixed seed and scored
    together by reprojection; ``init`` (a predicted pose) is scored as one more hypothesis.
    ``confidence`` < 1 stops early, in batches of 64 (the prediction first), once the draws
    made reach ``log(1 - confidence) / log(1 - w^2)`` for the best inlier ratio ``w`` so far;
    1 scores every hypothesis.
    """
    d = _level_directions(uv, camera, K)
    dz = d[:, 2]
    has = np.abs(dz) > 1e-6
    lam = np.where(has, (pts3[:, 2] - camera.height_m) / np.where(has, dz, 1.0), -1.0)
    ok = (lam > 0.05) & (np.abs(pts3[:, 2] - camera.height_m) >= min_height_offset_m)
    good = np.flatnonzero(ok)
    hyps = [] if init is None else [np.asarray(init, np.float64).reshape(3)]
    if len(good) >= 2:
        q = lam[:, None] * d[:, :2]  # floor offsets in the yaw-0 frame
        rng = np.random.default_rng(seed)
        m = len(good)
        if m * (m - 1) // 2 <= max_trials:
            ii, jj = np.triu_indices(m, 1)
            if confidence < 1.0:  # an early stop needs the pairs in random order
                o = rng.permutation(len(ii))
                ii, jj = ii[o], jj[o]
        else:
            ii = rng.integers(0, m, max_trials)
            jj = (ii + rng.integers(1, m, max_trials)) % m
        i, j = good[ii], good[jj]
        dp = pts3[i, :2] - pts3[j, :2]
        dq = q[i] - q[j]
        sep = np.linalg.norm(dq, axis=1) > 0.05
        i, j, dp, dq = i[sep], j[sep], dp[sep], dq[sep]
        yaw = np.arctan2(dp[:, 1], dp[:, 0]) - np.arctan2(dq[:, 1], dq[:, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        cx = 0.5 * (pts3[i, 0] + pts3[j, 0] - (c * (q[i, 0] + q[j, 0]) - s * (q[i, 1] + q[j, 1])))
        cy = 0.5 * (pts3[i, 1] + pts3[j, 1] - (s * (q[i, 0] + q[j, 0]) + c * (q[i, 1] + q[j, 1])))
        hyps.extend(np.stack([cx, cy, _wrap(yaw)], 1))
    if not hyps:
        return None, 0
    H = np.asarray(hyps, np.float64).reshape(-1, 3)
    counts = np.zeros(len(H), np.int64)
    chunk = 2048 if confidence >= 1.0 else 64
    n_done = 0
    for k0 in range(0, len(H), chunk):  # (chunk, N) reprojections at a time
        counts[k0:k0 + chunk] = _inlier_counts(H[k0:k0 + chunk], uv, pts3, camera, K, max_error_px)
        n_done = min(k0 + chunk, len(H))
        if confidence < 1.0:  # adaptive stop: enough draws to have seen an all-inlier pair
            w = min(float(counts[:n_done].max()) / max(len(uv), 1), 1.0)
            if w * w > 1e-9 and (w >= 1.0 or n_done >= math.log(1.0 - confidence)
                                 / math.log(max(1.0 - w * w, 1e-12))):
                break
    counts, H = counts[:n_done], H[:n_done]
    best = int(np.argmax(counts))
    if counts[best] < 3:
        return None, int(counts[best])
    return H[best].copy(), int(counts[best])


def _inlier_counts(H: np.ndarray, uv: np.ndarray, pts3: np.ndarray, camera: CameraConfig, K: np.ndarray,
                   max_error_px: float) -> np.ndarray:
    u, v, z = project_many(H, pts3, camera, K)
    err2 = (u - uv[None, :, 0]) ** 2 + (v - uv[None, :, 1]) ** 2
    return ((z > 0.05) & (err2 <= max_error_px**2)).sum(axis=1)


def _inliers(pose: np.ndarray, uv: np.ndarray, pts3: np.ndarray, camera: CameraConfig, K: np.ndarray,
             max_error_px: float) -> np.ndarray:
    """Correspondences within ``max_error_px`` of their projection from ``pose`` ((3,) planar or
    (5,) with pitch and roll offsets)."""
    u, v, z = project_many(np.asarray(pose, np.float64)[None], np.asarray(pts3, np.float64), camera, K)
    proj = np.stack([u[0], v[0]], axis=1)
    return (z[0] > 0.05) & (np.linalg.norm(proj - uv, axis=1) <= max_error_px)


__all__ = ["body_cov_from_world", "innovation", "mahalanobis", "project", "project_many", "refine_attitude",
           "refine_planar", "rotation_parallax_px", "upright_ransac"]
