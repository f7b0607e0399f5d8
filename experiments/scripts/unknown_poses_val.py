"""Unknown-pose reconstruction on val buildings: before / after, and how many views could register.

    python experiments/scripts/unknown_poses_val.py [--buildings 6] [--no-ceiling]

For episode 0 of each of the first ``--buildings`` val buildings (path-following, default
textures), the 40 ``40-from-env`` views at 224 px go through
``classical.sfm.reconstruct_unknown_poses`` twice: with the previous behaviour (no pose prior,
the largest model only, Umeyama on the centres, nothing rejected) and with the defaults (position
priors, every model of 2 or more images aligned with the camera orientations, models that do not
fit dropped). Prints one markdown row per building: registered views, alignment RMSE, median
rotation error of the aligned cameras, points and wall time of each, and the ceiling: views that
share at least 10% of their view (depth-tested on a 28 x 28 grid) with another view, and views
with at least 15 correct ratio-test matches (true depth reprojects them within 3 px) with
another view. No method that registers views from image correspondences can exceed the second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def ceiling(world, images) -> tuple[int, int]:
    """(views sharing >= 10% of their view with another, views with >= 15 correct matches)."""
    from classical.features import extract, match
    from sim.render import CameraConfig, cam_from_world, intrinsics, world_from_cam

    poses, rgb, camera = images.poses, images.rgb[224], images.camera
    camera = camera if isinstance(camera, CameraConfig) else CameraConfig(**dict(camera))
    n = len(poses)
    K = intrinsics(224, camera.hfov_deg)
    Kinv, T = np.linalg.inv(K), cam_from_world(poses, camera)
    dep = world.renderer.render(poses, 224, depth=True).depth
    feats = extract(rgb)

    def to_j(i, j, px):
        u = np.clip(np.floor(px).astype(int), 0, 223)
        z = dep[i][u[:, 1], u[:, 0]]
        X = (Kinv @ np.c_[px, np.ones(len(px))].T).T * z[:, None]
        W = world_from_cam(poses[i], camera)
        Xj = (X @ W[:3, :3].T + W[:3, 3]) @ T[j][:3, :3].T + T[j][:3, 3]
        p = (K @ Xj.T).T
        return p[:, :2] / np.maximum(p[:, 2:], 1e-9), Xj[:, 2], np.isfinite(z)

    grid = np.stack(np.meshgrid(np.arange(0, 224, 8) + 0.5, np.arange(0, 224, 8) + 0.5), -1).reshape(-1, 2)
    covis, good = np.zeros((n, n)), np.zeros((n, n), int)
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            p, zj, ok = to_j(i, j, grid)
            inb = ok & (zj > 0.1) & (p[:, 0] >= 0) & (p[:, 0] < 224) & (p[:, 1] >= 0) & (p[:, 1] < 224)
            q = np.floor(p[inb]).astype(int)
            vis = np.zeros(len(grid), bool)
            vis[inb] = np.abs(dep[j][q[:, 1], q[:, 0]] - zj[inb]) < 0.05 * zj[inb]
            covis[i, j] = vis.mean()
            if i < j:
                m = match(feats[i], feats[j])
                if len(m):
                    p, _, _ = to_j(i, j, feats[i].keypoints[m[:, 0]])
                    good[i, j] = good[j, i] = int(np.sum(
                        np.linalg.norm(p - feats[j].keypoints[m[:, 1]], axis=1) < 3.0))
    covis = np.minimum(covis, covis.T)
    return int(((covis >= 0.1).sum(1) > 0).sum()), int(((good >= 15).sum(1) > 0).sum())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--buildings", type=int, default=6)
    ap.add_argument("--no-ceiling", action="store_true")
    args = ap.parse_args(argv)

    from classical.sfm import UNKNOWN_PREVIOUS, UnknownPoseConfig, reconstruct_unknown_poses
    from sim.episodes import EpisodeConfig, make_episode
    from sim.splits import resolve_buildings
    from sim.world import load_world, registered_images

    def fmt(info, wall):
        rmse, rot = info["alignment_rmse_m"], info.get("rotation_error_deg_median")
        return (f"{info['registered_images']} | {'-' if rmse is None else f'{rmse:.3f}'} | "
                f"{'-' if rot is None else f'{rot:.2f}'} | {info.get('points', 0)} | {wall:.1f}")

    print("| building | before: registered / 40 | rmse m | rot deg | points | s | after: registered / 40 "
          "| rmse m | rot deg | points | s | models after (size, rmse m, rot deg) | views sharing >=10% "
          "| views with >=15 true matches |")
    print("|---" * 14 + "|")
    for ref in resolve_buildings("val", args.buildings, for_eval=True):
        world = load_world(ref.seed)
        e = make_episode(world.lattice, ref, "path-following", 0, EpisodeConfig())
        images = registered_images(world, np.array(e.references["40-from-env"]), (224,))
        cells = []
        for unk in (UNKNOWN_PREVIOUS, UnknownPoseConfig()):
            t0 = time.perf_counter()
            sm, info = reconstruct_unknown_poses(images, unknown=unk)
            info = dict(info, points=len(sm.points))
            cells.append(fmt(info, time.perf_counter() - t0))
        fit = " ".join(f"({f[0]}, {f[1]:.2f}, {f[2]:.1f}{', rejected' if len(f) > 3 else ''})"
                       for f in info.get("model_fit", []))
        ceil = ("- | -" if args.no_ceiling else " | ".join(str(c) for c in ceiling(world, images)))
        print(f"| {ref.seed} | {cells[0]} | {cells[1]} | {fit} | {ceil} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
