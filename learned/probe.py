"""Does a path-following policy use its signature? Probes of a checkpoint on held-out episodes.

``probe_policy(stem)`` builds the batched signatures of ``episodes`` path-following episodes
(all images from the path) and measures, without any rollout:

* ``feature_std``: the encoder's feature standard deviation across the reference views
  (mean over dimensions), and ``feature_norm``: the mean feature norm;
* for policies that synthesize features, ``synth_var`` / ``real_var``: the variance of
  the synthesized and the real features at the path poses, and ``synth_cos`` /
  ``synth_cos_other``: the cosine (each side centred on its own batch mean) of each
  synthesized feature with the real one at its own pose and at a random other pose;
* ``logit_change_refs_reversed``: the largest change of the first step's logits when the
  episodes' reference images are handed to other episodes (the batch reversed): zero
  means the policy ignores the signature's images;
* ``logit_change_obs_shuffled``: the same for the observation;
* ``rollout_p0.0`` / ``rollout_p0.2``: a rollout of every episode without and with the
  actuation noise (the episodes' own failures): ``success``, ``action_optimal`` (share of
  steps before the goal where the policy's action is optimal), ``off_path`` (share of those
  steps where the robot is off the planned path), and for policies with a pointer
  ``pointer_error`` (mean ``|eta_t - j_t|`` on the path, ``j_t`` the signature entry of the
  true state: :func:`learned.policy.pointer_targets`) and ``action_optimal_by_pointer_error``
  (the action-optimal share binned by that error), ``pointer_increment`` (mean, 10th and
  90th percentile of ``eta_{t+1} - eta_t`` before the goal; without noise every step should
  move it by one entry): does the policy fail because it loses
  its place on the path, or because it misreads the entry it is at?

``probe_mapper(stem)`` asks the same of a mapper: its validation metric with real, gray and
shuffled images (:func:`probe_mapper`).

``compare probe CHECKPOINT`` prints them (README: "Training notes").
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


@torch.no_grad()
def probe_policy(stem, *, episodes: int = 32, split: str = "test", cache=None,
                 seed: int = 0) -> dict[str, Any]:
    from sim.episodes import episode_set

    from .data import PathFollowBatcher, WorldPool
    from .encoder import to_tensor
    from .policy import BatchedPolicy, signature_from_batch
    from .pretrained import load_model
    from .synthesizer import encode_images

    model, card = load_model(stem)
    if not str(card.get("name", "")).startswith("policy-"):
        raise ValueError(f"{stem} is {card.get('name')!r}, not a path-following policy")
    res = int(model.encoder.cfg.resolution)
    eps = list(episode_set(split, "path-following", int(episodes), cache=cache, progress=False).episodes)
    pool = WorldPool(sorted({e.building_seed for e in eps}), image_res=res, cache=cache, max_worlds=64)
    batcher = PathFollowBatcher(eps, pool, reference_setting="all-from-path", image_res=res,
                                fresh_noise=False)
    refs = batcher.references(eps)
    out: dict[str, Any] = {"checkpoint": str(stem), "iterations": card.get("iterations"),
                           "episodes": len(eps), "split": split}
    mask = torch.as_tensor(refs["ref_mask"])
    ref = torch.as_tensor(refs["ref_images"]).movedim(-1, -3).float().div_(255.0)
    f_real = encode_images(model.encoder, ref)
    valid = f_real[mask]
    out["feature_norm"] = float(valid.norm(dim=-1).mean())
    out["feature_std"] = float(valid.std(0).mean())
    uses = bool(model.policy.cfg.uses_features)
    if uses and model.synthesizer is not None:
        sig, _ = signature_from_batch(refs, uses_features=True, encoder=model.encoder,
                                      synthesizer=model.synthesizer, device="cpu")
        j = sig.features.shape[1]
        m = sig.mask if sig.mask is not None else torch.ones(sig.features.shape[:2], dtype=torch.bool)
        fh, fr = sig.features[m], f_real[:, :j][m]
        a, b = fh - fh.mean(0), fr - fr.mean(0)  # each centred on its own batch mean
        cos = torch.nn.functional.cosine_similarity(a, b, dim=-1)
        perm = torch.as_tensor(np.random.default_rng(seed).permutation(len(fr)))
        other = torch.nn.functional.cosine_similarity(a, b[perm], dim=-1)
        out.update(synth_var=float(fh.var(0).mean()), real_var=float(fr.var(0).mean()),
                   synth_cos=float(cos.mean()), synth_cos_other=float(other.mean()))
    obs = to_tensor(refs["ref_images"][:, 0])
    f_obs = model.encoder(obs)
    pol = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    pol.reset(refs)
    base, _ = model.policy.step(f_obs, pol._state)
    rev = {k: (v[::-1].copy() if k == "ref_images" else v) for k, v in refs.items()}
    pol2 = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    pol2.reset(rev)
    swapped, _ = model.policy.step(f_obs, pol2._state)
    shuffled, _ = model.policy.step(f_obs.flip(0), pol._state)
    out["logit_change_refs_reversed"] = float((base - swapped).abs().max())
    out["logit_change_obs_shuffled"] = float((base - shuffled).abs().max())
    for p_fail in (0.0, 0.2):
        out[f"rollout_p{p_fail}"] = _rollout_probe(model, eps, refs, batcher.pool, p_fail, seed)
    return out


POINTER_ERROR_BINS = (0.0, 0.25, 0.75, 1.5, float("inf"))


def _rollout_probe(model, eps, refs, pool, p_fail: float, seed: int) -> dict[str, Any]:
    from sim.metrics import success

    from .data import dagger_rollout
    from .policy import BatchedPolicy, PathSignaturePolicy, pointer_targets

    pol = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    pol.reset(refs)
    r = dagger_rollout(eps, pol, np.random.default_rng(seed), pool, beta=0.0, fresh_noise=False,
                       p_fail=p_fail)
    t = r["actions"].shape[1]
    active = r["distance"][:, :-1] > 0  # steps before reaching the goal
    ok = np.take_along_axis(r["optimal"], r["actions"][..., None], -1)[..., 0]
    target, on_path = pointer_targets(r["states"][:, :t], refs["plan_states"])
    doc: dict[str, Any] = {"success": float(success(r["distance"][:, -1]).mean()),
                           "action_optimal": float(ok[active].mean()) if active.any() else None,
                           "off_path": float((~on_path)[active].mean()) if active.any() else None}
    if pol.eta and isinstance(model.policy, PathSignaturePolicy) and model.policy.cfg.attention == "pointer":
        eta = np.stack(pol.eta, 1)[:, :t]
        err = np.abs(eta - target)
        sel = active & on_path
        inc = np.diff(eta, axis=1)[active[:, :-1]]  # the pointer's move at each step before the goal
        if inc.size:
            doc["pointer_increment"] = {"mean": float(inc.mean()), "p10": float(np.percentile(inc, 10)),
                                        "p90": float(np.percentile(inc, 90))}
        doc["pointer_error"] = float(err[sel].mean()) if sel.any() else None
        bins = {}
        for lo, hi in zip(POINTER_ERROR_BINS[:-1], POINTER_ERROR_BINS[1:], strict=True):
            m = sel & (err >= lo) & (err < hi)
            bins[f"[{lo:g}, {hi:g})"] = {"steps": int(m.sum()),
                                         "action_optimal": float(ok[m].mean()) if m.any() else None}
        doc["action_optimal_by_pointer_error"] = bins
    return doc


@torch.no_grad()
def probe_mapper(stem, *, batches: int = 6, batch_size: int = 8, split: str = "test", buildings: int = 2,
                 cache=None, seed: int = 0) -> dict[str, Any]:
    """Does a mapper use its images, or only where they were taken? The metric the mapper
    was validated on (``mapper-planner``: share of states whose greedy action is optimal;
    ``mapper-free-space``: free-space average precision) on ``batches`` held-out batches,
    with the real images, with every image gray (poses kept: what the camera positions
    alone give), and with each item's images handed to another item (``shuffled``).
    ``image_gain`` = real - gray."""
    from sim.metrics import average_precision
    from sim.splits import resolve_buildings

    from .data import FreeSpaceBatcher, MapPlanBatcher
    from .pretrained import load_model

    model, card = load_model(stem)
    name = str(card.get("name", ""))
    if name not in ("mapper-planner", "mapper-free-space"):
        raise ValueError(f"{stem} is {name!r}, not a mapper (mapper-planner, mapper-free-space)")
    seeds = [r.seed for r in resolve_buildings(split, int(buildings), for_eval=True)]
    mcfg = model.cfg.mapper if name == "mapper-planner" else model.cfg
    res, m = int(mcfg.encoder.resolution), int(mcfg.map_size)
    if name == "mapper-planner":
        batcher = MapPlanBatcher(seeds, area_m=16.0, map_cells=m, n_images=(20, 40), image_res=res,
                                 batch_size=batch_size, cache=cache)
    else:
        batcher = FreeSpaceBatcher(seeds, area_m=32.0, map_cells=m, n_images=(10, 20), image_res=res,
                                   batch_size=batch_size, cache=cache)

    def metric(b, images) -> float:
        poses = torch.as_tensor(b["poses"]).float()
        if name == "mapper-free-space":
            return average_precision(model(images, poses).numpy(), b["free"] > 0.5)
        logits = model(images, poses, torch.as_tensor(b["goal"]).float()[:, None])
        opt = torch.as_tensor(b["optimal"]).gather(2, logits.argmax(2)[:, :, None]).squeeze(2)
        return float(opt[torch.as_tensor(b["valid"])].float().mean())

    rows: dict[str, list[float]] = {"real": [], "gray": [], "shuffled": []}
    for k in range(int(batches)):
        b = batcher(np.random.default_rng([seed, k]), 0)
        im = torch.as_tensor(b["images"]).movedim(-1, -3).float().div_(255.0)
        rows["real"].append(metric(b, im))
        rows["gray"].append(metric(b, torch.full_like(im, 0.5)))
        rows["shuffled"].append(metric(b, im.roll(1, dims=0)))
    out: dict[str, Any] = {"checkpoint": str(stem), "model": name, "iterations": card.get("iterations"),
                           "split": split, "buildings": seeds, "batches": int(batches),
                           "batch_size": int(batch_size),
                           "metric": "greedy_optimal" if name == "mapper-planner" else "free_space_ap"}
    out.update({k: float(np.mean(v)) for k, v in rows.items()})
    out["image_gain"] = out["real"] - out["gray"]
    return out
