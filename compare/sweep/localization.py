"""The localization sweep: average precision of the near/far decision (synthesized feature
against SIFT matches), and the per-node localization maps of one episode."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.cache import Cache
from sim.metrics import average_precision

from .common import SweepConfig, _bar, _episodes, _learned_res, _order, _point, _resolutions, _Worlds


# ----------------------------------------------------------------------------- localization
def _images_tensor(rgb: np.ndarray):
    from learned.encoder import to_tensor

    return to_tensor(rgb)


def _sift_candidates(ref_poses: np.ndarray, theta: np.ndarray, k: int, max_dist: float) -> np.ndarray:
    """Indices of up to ``k`` references nearest ``theta`` (distance + 1 m per radian of turn),
    turned at most 90 deg from it and within ``max_dist``."""
    d = np.hypot(ref_poses[:, 0] - theta[0], ref_poses[:, 1] - theta[1])
    dyaw = np.abs((ref_poses[:, 2] - theta[2] + np.pi) % (2 * np.pi) - np.pi)
    ok = (dyaw <= np.pi / 2 + 1e-9) & (d <= max_dist)
    idx = np.flatnonzero(ok)
    cost = d[idx] + dyaw[idx]
    return idx[np.argsort(cost, kind="stable")[:k]]


def _sweep_localization(cfg: SweepConfig, models, cache: Cache, progress: bool):
    import torch

    from classical.features import extract_one
    from classical.sift_baseline import SiftBaselineConfig, pair_score_features
    from sim.sensing import QUERY_STREAM
    from sim.world import registered_images

    eps = _episodes(cfg, cache, progress)
    worlds = _Worlds(cache)
    res = _resolutions(cfg, models)
    methods = [m for m in cfg.methods if m != "learned" or "learned" in models]
    scfg = SiftBaselineConfig()
    sres = scfg.features.resolution
    nv, ne = len(cfg.values), len(eps)
    scores = {m: np.full((nv, ne), np.nan) for m in methods}
    no_cand = np.zeros((nv, ne))
    inliers = np.zeros((nv, ne))
    nmax = max(cfg.images)
    maps = None
    bar = _bar(ne, "sweep localization", progress)
    for ei in _order(eps):
        e = eps[ei]
        world = worlds(e.building_seed)
        lat = world.lattice
        refs = e.references["area"][:nmax]
        th = np.array([p[0] for p in e.pairs], np.int64)
        ph = np.array([p[1] for p in e.pairs], np.int64)
        near = np.array([p[2] for p in e.pairs], bool)
        ref_im = registered_images(world, refs, res, sensing=cfg.sensing_config, noise_seed=e.noise_seed)
        phi_im = registered_images(world, [tuple(s) for s in ph], res, sensing=cfg.sensing_config,
                                   noise_seed=e.noise_seed, stream=QUERY_STREAM)
        theta_pose = lat.pose(th)
        shift = np.array([(e.area[0] + e.area[2]) / 2, (e.area[1] + e.area[3]) / 2, 0.0])
        f_ref = f_phi = None
        if "sift" in methods:
            f_ref = [extract_one(x, scfg.features) for x in ref_im.rgb[sres]]
            f_phi = [extract_one(x, scfg.features) for x in phi_im.rgb[sres]]
        for vi, v in enumerate(cfg.values):
            n = min(_point(cfg, v)[0], len(refs))
            for m in methods:
                if m == "learned":
                    model = models[m]
                    r = _learned_res(model, "localization")
                    with torch.inference_mode():
                        ref_poses = torch.as_tensor(ref_im.poses[:n] - shift, dtype=torch.float32)[None]
                        logits, _ = model(_images_tensor(ref_im.rgb[r][:n])[None], ref_poses,
                                          torch.as_tensor(theta_pose - shift, dtype=torch.float32)[None],
                                          _images_tensor(phi_im.rgb[r])[None])
                    s = logits[0].double().numpy()
                else:
                    s = np.zeros(len(th))
                    for q in range(len(th)):
                        cand = _sift_candidates(ref_im.poses[:n], theta_pose[q], cfg.sift_candidates,
                                                cfg.sift_max_dist_m)
                        if len(cand) == 0:
                            no_cand[vi, ei] += 1
                            continue
                        s[q] = max(pair_score_features(f_ref[i], ref_im.poses[i], f_phi[q], theta_pose[q],
                                                       ref_im.camera, scfg, resolution=sres) for i in cand)
                    inliers[vi, ei] = float(s.mean()) if len(s) else 0.0
                if near.any():
                    scores[m][vi, ei] = average_precision(s, near)
        if maps is None and "learned" in methods:
            maps = _localization_maps(cfg, models["learned"], world, e, refs, cache)
        bar.update(1)
    bar.close()
    counters = {}
    if "sift" in methods:
        counters["sift"] = {"queries_without_candidate": no_cand.sum(1),
                            "mean_consistent_matches": inliers.mean(1)}
    return eps, scores, counters, {"maps": maps}


def _maps_images(cfg: SweepConfig) -> int:
    if cfg.maps_images:
        return cfg.maps_images
    small = [int(v) for v in cfg.images if v <= 40]
    return max(small) if small else min(cfg.images)


def _localization_maps(cfg: SweepConfig, model, world, e, refs, cache: Cache) -> dict[str, Any]:
    """Per lattice node of ``e``'s area: ``quality`` (4, H, W) the model's near-logit of the real
    image at each state vs the feature synthesized there from the first ``n`` references,
    ``contribution`` (N, H, W) each reference's synthesizer weight (mean over the 4
    orientations); NaN at invalid nodes. Rows along +y, columns along +x."""
    import torch

    from learned.synthesizer import encode_images
    from sim.world import registered_images, state_renders

    lat = world.lattice
    r = _learned_res(model, "localization")
    renders = state_renders(world, r, cache=cache)  # every valid state, cached per building
    valid_idx = lat.index(lat.valid_states())
    n = min(_maps_images(cfg), len(refs))
    ref = registered_images(world, refs[:n], (r,), sensing=cfg.sensing_config, noise_seed=e.noise_seed)
    x0, y0, x1, y1 = e.area
    ny, nx = lat.shape
    node = lat.node_xy(np.arange(nx), np.zeros(nx, np.int64))[:, 0]
    cols = np.flatnonzero((node >= x0) & (node <= x1))
    nodey = lat.node_xy(np.zeros(ny, np.int64), np.arange(ny))[:, 1]
    rows = np.flatnonzero((nodey >= y0) & (nodey <= y1))
    h, w = len(rows), len(cols)
    quality = np.full((4, h, w), np.nan, np.float32)
    contrib = np.full((n, h, w), np.nan, np.float32)
    iy, ix = np.meshgrid(rows, cols, indexing="ij")
    valid = lat.node_valid[iy, ix]
    vr, vc = np.nonzero(valid)
    shift = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    half = lat.config.step_m / 2
    ext = tuple(float(v) for v in e.area)
    if h and w:  # the node cells: node (col, row) is the centre of cell (col, row)
        ext = (float(node[cols[0]] - half), float(nodey[rows[0]] - half), float(node[cols[-1]] + half),
               float(nodey[rows[-1]] + half))
    with torch.inference_mode():
        feats = encode_images(model.encoder, _images_tensor(ref.rgb[r])[None])
        ref_poses = torch.as_tensor(ref.poses - shift, dtype=torch.float32)[None]
        chunk = max(1, 16384 // max(n, 1))
        wsum = np.zeros((n, len(vr)), np.float64)
        for t in range(4):
            states = np.stack([ix[vr, vc], iy[vr, vc], np.full(len(vr), t)], 1)
            for s in range(0, len(states), chunk):
                st = states[s : s + chunk]
                real = renders[np.searchsorted(valid_idx, lat.index(st))]
                f_real = encode_images(model.encoder, _images_tensor(real)[None])
                pose = torch.as_tensor(lat.pose(st) - shift, dtype=torch.float32)[None]
                f_hat, wts = model.synthesizer(feats, ref_poses, pose)
                logit = model.head(f_hat, f_real)[0].numpy()
                quality[t, vr[s : s + chunk], vc[s : s + chunk]] = logit
                wsum[:, s : s + chunk] += wts[0].double().numpy().T
        contrib[:, vr, vc] = (wsum / 4.0).astype(np.float32)
    return {"quality": quality, "extent": np.array(ext, np.float64),
            "ref_poses": ref.poses.astype(np.float64), "contribution": contrib,
            "building_seed": np.int64(e.building_seed),
            "_info": {"episode_id": e.episode_id, "images": n, "building_seed": int(e.building_seed)}}
