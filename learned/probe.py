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
* for the paper's pointer, ``rollout_p0.0_oracle_pointer`` / ``rollout_p0.2_oracle_pointer``:
  the same rollouts with the pointer set to the true state's entry before every step on the
  plan (:class:`OraclePointerPolicy`): the success a pointer that never drifts would give.

``probe_mapper(stem)`` asks the same of a mapper: its validation metric with real, gray and
shuffled images (:func:`probe_mapper`). ``probe_plans(stem)`` executes a mapper + planner's
full-system plans, read off as trained and with blocked forwards from an oracle or a
free-space estimate (:func:`probe_plans`).

``probe_sensitivity(stem)`` asks how smooth a model's image encoder is: the relative change
of its feature under small image changes (blur, sub-pixel shifts, the perturbation family
of :class:`sim.env.PerturbObservation` and its colour and warp parts), against the change
between two views one action apart on a path (:func:`probe_sensitivity`).

``compare probe CHECKPOINT`` prints them (docs/design/learned.md).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .evaluation import execute_plans, plan_success  # noqa: F401 (plan_success: importable from here)


@torch.no_grad()
def probe_policy(stem, *, episodes: int = 32, split: str = "val", cache=None,
                 seed: int = 0) -> dict[str, Any]:
    from sim.episodes import episode_set

    from .catalog import load_model
    from .data import PathFollowBatcher, WorldPool
    from .encoder import to_tensor
    from .policy import BatchedPolicy, signature_from_batch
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
    if _has_paper_pointer(model.policy):
        for p_fail in (0.0, 0.2):
            out[f"rollout_p{p_fail}_oracle_pointer"] = _rollout_probe(model, eps, refs, batcher.pool, p_fail,
                                                                      seed, oracle_pointer=True)
    return out


def _has_paper_pointer(policy) -> bool:
    from .policy import PathSignaturePolicy

    return (isinstance(policy, PathSignaturePolicy) and policy.cfg.attention == "pointer"
            and not policy.pointer_after_step and policy.cfg.pointer_match == "none")


class OraclePointerPolicy:
    """A diagnostic, not a method: the pointer-policy callable of :class:`BatchedPolicy` whose
    pointer is set, before every step the robot is on the plan, to the signature entry of its
    TRUE state (:func:`learned.policy.pointer_targets`); off the plan it moves as the policy
    moves it. Its success is what the policy's read-out of the signature could reach with a
    pointer that never drifts. The paper's pointer only (``pointer_update="after"``, no
    ``pointer_match``, which would override it)."""

    def __init__(self, policy, plan_states: np.ndarray) -> None:
        if not _has_paper_pointer(policy.model):
            raise ValueError("an oracle pointer needs a path-signature policy with the paper's pointer "
                             "(attention 'pointer', pointer_update 'after', pointer_match 'none')")
        self.policy, self.plan_states = policy, np.asarray(plan_states)
        self.overridden = 0
        """Steps whose pointer was set to the true entry."""

    @property
    def eta(self) -> list[np.ndarray]:
        return self.policy.eta

    def reset(self, refs: dict) -> None:
        self.policy.reset(refs)
        self.plan_states = np.asarray(refs["plan_states"])
        self.overridden = 0

    def observe_states(self, states: np.ndarray) -> None:
        from .policy import pointer_targets

        st = self.policy._state
        target, on = pointer_targets(np.asarray(states)[:, None], self.plan_states)
        on_t = torch.as_tensor(on[:, 0])
        eta = torch.where(on_t, torch.as_tensor(target[:, 0]).to(st.eta), st.eta)
        self.policy._state = st._replace(eta=eta)
        self.overridden += int(on[:, 0].sum())

    def __call__(self, obs: np.ndarray, t: int) -> np.ndarray:
        return self.policy(obs, t)


POINTER_ERROR_BINS = (0.0, 0.25, 0.75, 1.5, float("inf"))


def _rollout_probe(model, eps, refs, pool, p_fail: float, seed: int, *,
                   oracle_pointer: bool = False) -> dict[str, Any]:
    from sim.metrics import success

    from .data import dagger_rollout
    from .policy import BatchedPolicy, PathSignaturePolicy, pointer_targets

    pol = BatchedPolicy(model.policy, model.synthesizer, model.encoder)
    if oracle_pointer:
        pol = OraclePointerPolicy(pol, refs["plan_states"])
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
def probe_mapper(stem, *, batches: int = 6, batch_size: int = 8, split: str = "val", buildings: int = 2,
                 cache=None, seed: int = 0) -> dict[str, Any]:
    """Does a mapper use its images, or only where they were taken? The metric the mapper
    was validated on (``mapper-planner``: share of states whose greedy action is optimal;
    ``mapper-free-space``: free-space average precision) on ``batches`` held-out batches,
    with the real images, with every image gray (poses kept: what the camera positions
    alone give), and with each item's images handed to another item (``shuffled``).
    ``image_gain`` = real - gray."""
    from sim.metrics import average_precision
    from sim.splits import resolve_buildings

    from .catalog import load_model
    from .mapper_data import FreeSpaceBatcher, MapPlanBatcher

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


@torch.no_grad()
def probe_plans(stem, *, episodes: int = 100, split: str = "val", free_space=None,
                thresholds: tuple[float, ...] = (0.5,), vi_iterations: int | None = None,
                cache=None) -> dict[str, Any]:
    """Why do the learned plans fail? A ``mapper-planner`` checkpoint plans every
    full-system episode from its 40 environment images (the run's images and window), and
    each plan is executed without noise on the true lattice. The plan is read off:

    * ``as_trained``: value iteration on the learned reward alone (the paper's planner);
    * ``walls_known``: the same reward, with the lattice's true blocked forwards in value
      iteration and the read-off (an oracle: how far the reward alone is from a plan);
    * ``nodes_known``: the true valid nodes only (walls between two valid nodes unknown);
    * ``free_space_mapper@T`` (``free_space``: a ``mapper-free-space`` checkpoint, same
      images) and ``own_head@T`` (the planner's mapper's free-space head, when it was
      trained: :attr:`learned.loops.MapPlanConfig.free_space_loss_weight`): cells whose
      free-space probability is at most T are blocked (:func:`learned.planner.node_mask_blocked`).

    Per variant: ``success`` (final distance <= 3 actions after the episode's steps),
    ``collisions`` per episode and ``reached_goal_imagined`` (the read-off ends on the goal
    cell). ``node_ap``: each free-space source's average precision for the valid nodes of
    the window. ``vi_iterations``: value iteration's K at planning time over the card's
    (:attr:`learned.planner.PlannerConfig.iterations`; the weights stay as trained)."""
    from sim.episodes import episode_set

    from .catalog import load_model

    model, card = load_model(stem)
    if card.get("name") != "mapper-planner":
        raise ValueError(f"{stem} is {card.get('name')!r}, not a mapper-planner checkpoint")
    model.planner = model.planner.with_iterations(vi_iterations)
    fsm = None
    if free_space is not None:
        fsm, fcard = load_model(free_space)
        if fcard.get("name") != "mapper-free-space":
            raise ValueError(f"--free-space {free_space} is {fcard.get('name')!r}, not mapper-free-space")
    eps = list(episode_set(split, "full-system", int(episodes), cache=cache, progress=False).episodes)
    rows, node_ap = execute_plans(model, eps, fsm=fsm, thresholds=thresholds, cache=cache)
    out: dict[str, Any] = {"checkpoint": str(stem), "iterations": card.get("iterations"), "split": split,
                           "episodes": len(eps),
                           "free_space": None if free_space is None else str(free_space),
                           "free_space_loss_weight": float(getattr(model.cfg, "free_space_loss_weight", 0.0)),
                           "vi_iterations": int(model.planner.cfg.iterations),
                           "planner_reward": model.planner.cfg.reward}
    out["variants"] = {n: {"success": float(np.mean([r[0] for r in v])),
                           "collisions": float(np.mean([r[1] for r in v])),
                           "reached_goal_imagined": float(np.mean([r[2] for r in v]))}
                       for n, v in rows.items()}
    out["node_ap"] = {n: float(np.mean(v)) for n, v in node_ap.items()}
    return out


def _encoder_of(model: torch.nn.Module) -> torch.nn.Module:
    enc = getattr(model, "encoder", None)
    if enc is None and getattr(model, "mapper", None) is not None:
        enc = model.mapper.psi
    if enc is None:
        raise ValueError(f"{type(model).__name__} has no image encoder to probe")
    return enc


SENSITIVITY_ROWS = ("identity", "blur_0.3", "blur_0.5", "blur_0.8", "shift_0.25px", "shift_0.5px",
                    "shift_1px", "rotate_1deg", "zoom_1.02", "perturb_colour", "perturb_warp", "perturb",
                    "next_path_view", "other_view")
"""The rows of :func:`probe_sensitivity`: image changes, then two references (the view one
action further on the path, the start view of another episode)."""


@torch.no_grad()
def probe_sensitivity(stem, *, episodes: int = 32, split: str = "val", cache=None,
                      seed: int = 0) -> dict[str, Any]:
    """The relative squared change ``|f(T x) - f(x)|^2 / |f(x)|^2`` of the checkpoint's
    encoder feature ``f`` (a policy's, or a mapper's) over the start views ``x`` of
    ``episodes`` path-following episodes, for every row of :data:`SENSITIVITY_ROWS`
    (median, mean, 90th percentile). The perturbations are drawn per view from
    ``seed`` with :data:`sim.env.PERTURBATION_AMOUNTS` (``perturb_colour``: its gain and
    brightness only; ``perturb_warp``: its rotation, zoom and shift only). A change near
    ``next_path_view``'s means the encoder tells that image change apart from a move."""
    import cv2

    from sim.env import PERTURBATION_AMOUNTS, apply_perturbation, draw_perturbation
    from sim.episodes import episode_set

    from .catalog import load_model
    from .data import PathFollowBatcher, WorldPool
    from .encoder import to_tensor

    model, card = load_model(stem)
    enc = _encoder_of(model).eval()
    res = int(enc.cfg.resolution)
    eps = list(episode_set(split, "path-following", int(episodes), cache=cache, progress=False).episodes)
    pool = WorldPool(sorted({e.building_seed for e in eps}), image_res=res, cache=cache, max_worlds=64)
    refs = PathFollowBatcher(eps, pool, reference_setting="all-from-path", image_res=res,
                             fresh_noise=False).references(eps)
    views, ok = refs["ref_images"], refs["ref_mask"]
    x = views[:, 0]
    rng = np.random.default_rng(seed)
    colour_only = {**PERTURBATION_AMOUNTS, "rotate_deg": 0.0, "scale": 0.0, "translate": 0.0}
    warp_only = {**PERTURBATION_AMOUNTS, "color": 0.0, "brightness": 0.0}

    def warp(im, angle=0.0, zoom=1.0, dx=0.0):
        m = cv2.getRotationMatrix2D((res / 2, res / 2), angle, zoom)
        m[0, 2] += dx
        return cv2.warpAffine(im, m, (res, res), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)

    changed: dict[str, np.ndarray] = {
        "identity": x.copy(),
        **{f"blur_{s}": np.stack([cv2.GaussianBlur(im, (0, 0), s) for im in x]) for s in (0.3, 0.5, 0.8)},
        **{f"shift_{d}px": np.stack([warp(im, dx=d) for im in x]) for d in (0.25, 0.5, 1)},
        "rotate_1deg": np.stack([warp(im, angle=1.0) for im in x]),
        "zoom_1.02": np.stack([warp(im, zoom=1.02) for im in x]),
    }
    for name, amounts in (("perturb_colour", colour_only), ("perturb_warp", warp_only),
                          ("perturb", PERTURBATION_AMOUNTS)):
        changed[name] = np.stack([apply_perturbation(im, draw_perturbation(rng, **amounts)) for im in x])
    has_next = ok[:, 1] if ok.shape[1] > 1 else np.zeros(len(x), bool)
    nxt = views[:, min(1, views.shape[1] - 1)]
    changed["next_path_view"] = np.where(has_next[:, None, None, None], nxt, x)
    changed["other_view"] = np.roll(x, 1, axis=0)
    f0 = enc(to_tensor(x))
    norm = f0.pow(2).sum(-1).clamp_min(1e-12)
    rows: dict[str, dict[str, float]] = {}
    for name in SENSITIVITY_ROWS:
        rel = ((enc(to_tensor(changed[name])) - f0).pow(2).sum(-1) / norm).numpy()
        if name == "next_path_view":
            rel = rel[has_next]
        if name == "other_view" and len(eps) < 2:
            rel = rel[:0]
        rows[name] = ({"median": float(np.median(rel)), "mean": float(rel.mean()),
                       "p90": float(np.quantile(rel, 0.9)), "views": int(len(rel))} if len(rel)
                      else {"median": float("nan"), "mean": float("nan"), "p90": float("nan"), "views": 0})
    return {"checkpoint": str(stem), "model": card.get("name"), "iterations": card.get("iterations"),
            "episodes": len(eps), "split": split, "seed": int(seed), "resolution": res,
            "relative_change": rows}
