"""The policies' training loop (DAgger) and the per-memory-setting fine-tuning.

``train_policy(config, out_dir, *, resume=True, buildings=None, cache=None, episodes=None)``
trains any ``policy-*`` model from its :class:`~learned.configs.PolicyTrainConfig`; a
per-setting policy (:data:`~learned.configs.PER_SETTING`) is the same loop on its preset,
which starts from the shipped ``policy-KIND``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sim.config import to_dict
from sim.episodes import episode_set
from sim.metrics import success

from .catalog import checkpoint_path, load_model
from .checkpoint import CheckpointError
from .configs import (
    AUX_LOSS_WEIGHT,
    FAMILIES,
    POLICY_KIND_PRESETS,
    SELECT,
    PolicyTrainConfig,
    check_per_setting,
)
from .data import (
    OBS_AUGMENT_P,
    PathFollowBatcher,
    dagger_rollout,
    family_eval_settings,
    perturb_observations,
    sensing_kw,
    sensing_seeds,
)
from .encoder import EncoderConfig
from .loops_common import device_of, seed_model_init, train_seeds, val_seeds
from .models import POLICY_KINDS, PolicyModel, PolicyModelConfig
from .policy import (
    BatchedPolicy,
    PolicyConfig,
    imitation_loss,
    pointer_targets,
    signature_from_batch,
    stay_at_goal_targets,
    turn_step_weights,
)
from .policy import aux_loss as aux_loss_fn
from .policy import match_loss as match_loss_fn
from .policy import pointer_loss as pointer_loss_fn
from .synthesizer import SynthesizerConfig, encode_images, mix_features
from .trainer import Trainer, TrainerConfig

VAL_CHUNK = 32
"""Validation episodes rolled out at once."""


VAL_EPISODE_BUILDINGS = 5
"""The val buildings a ``val_episodes`` validation spreads its episodes over (the val split's
first five: all there were when the shipped recipes were set; every val world stays loaded)."""


def policy_trainer(kind: str, name: str, iterations: int | None = None, *,
                   finetune: bool = False, lr: float | None = None) -> TrainerConfig:
    """The trainer config of policy ``kind`` on preset ``name`` (with the kind's overrides):
    :attr:`PolicyTrainConfig.run_trainer`; ``finetune``: on the fine-tuning schedule;
    ``lr`` / ``iterations``: over the schedule's."""
    presets = POLICY_KIND_PRESETS.get(f"policy-{kind}")
    if presets is None:
        raise ValueError(f"unknown policy {kind!r}; choose one of {', '.join(POLICY_KINDS)}")
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(presets)}")
    cfg = replace(presets[name], lr=lr, iterations=iterations,
                  base=f"policy-{kind}" if finetune else None)
    return cfg.run_trainer


def train_policy(config: PolicyTrainConfig, out_dir: str | Path, *, resume: bool = True, buildings=None,
                 cache=None, episodes=None) -> tuple[list[float], Trainer]:
    """DAgger for a path-following policy (``config.kind``: ours, learned-action, gru,
    nearest-neighbor): roll out the current policy mixed with the expert (``beta`` falls
    linearly from 1 to 0 over the ramp, :attr:`PolicyTrainConfig.run_ramp`) under noisy
    actuation, label every visited TRUE state with the expert's optimal actions, train on the
    rollout. For features+actions signatures, the auxiliary loss ties synthesized features to
    real ones at the path poses, and signatures switch slowly from real to synthesized
    features. Every option is a field of :class:`~learned.configs.PolicyTrainConfig`; the
    loss weights, the pointer's options and the augmentation are recorded in the model config
    on the card.

    ``config.init`` (or, without it, the shipped ``config.base``): a checkpoint of the same
    policy (kind and architecture) to start from, trained on the fine-tuning schedule; its
    SHA-256 goes on the card (``seeds.init_from``). ``config.ramp``: ``seeds.ramp`` on the
    card; ``config.val_episodes``: validate (and select the best checkpoint) on the first N
    episodes of the val split over its default buildings, the episodes ``compare run --split
    val --episodes N`` runs (``seeds.val_episodes`` on the card); default: 32 episodes on the
    val split's first two buildings. With references other than the path's own images
    (``40-from-env``, ...), the auxiliary loss ties the synthesized features to the real views
    at the path states (``PathFollowBatcher(path_images=True)``). ``episodes``: train (and,
    with ``buildings``, validate) on these episodes instead of the split's."""
    check_per_setting(config)
    kind, name, reference_setting = config.kind, config.model_name, config.references
    init = config.init if config.init is not None else (
        None if config.base is None else checkpoint_path(config.base))
    p = config
    tc = p.run_trainer
    seeds = train_seeds(p.buildings, buildings)
    k = POLICY_KINDS[kind]
    encoder_kind = p.encoder
    enc = EncoderConfig(kind=encoder_kind, resolution=p.image_res,
                        norm=p.encoder_norm if encoder_kind == "shallow" else "none")
    # the defaults (contrastive aux loss, normalized encoder and synthesizer input) are not the
    # paper's: with a plain MSE the synthesizer learned one mean feature and the policy ignored
    # the signature's features (docs/notes); PAPER_POLICY keeps the paper's
    pcfg = PolicyConfig(feature_dim=enc.feature_dim, signature=k["signature"],
                        attention=p.attention or k["attention"], aux_loss=p.aux_form,
                        aux_loss_weight=AUX_LOSS_WEIGHT, normalize_attention=p.normalize_attention)
    if not p.aux_loss:
        pcfg = replace(pcfg, aux_loss_weight=0.0)
    if p.pointer_loss:
        pcfg = replace(pcfg, pointer_loss_weight=float(p.pointer_loss))
    if p.pointer_update != "after":
        pcfg = replace(pcfg, pointer_update=p.pointer_update)
    if float(p.attention_sharpness) != 1.0:
        pcfg = replace(pcfg, attention_sharpness=float(p.attention_sharpness))
    if float(p.turn_weight) != 1.0:
        pcfg = replace(pcfg, turn_loss_weight=float(p.turn_weight))
    if p.stay_at_goal:
        pcfg = replace(pcfg, stay_at_goal=True)
    if p.pointer_match != "none":
        pcfg = replace(pcfg, pointer_match=p.pointer_match)  # ConfigError (a ValueError) if it cannot
    if p.match_loss:
        pcfg = replace(pcfg, match_loss_weight=float(p.match_loss))  # ConfigError without features
    cfg = PolicyModelConfig(kind=kind, encoder=enc, policy=pcfg,
                            synthesizer=SynthesizerConfig(feature_dim=enc.feature_dim,
                                                          input_norm=p.synthesizer_input_norm),
                            obs_augment=p.augment)
    seed_model_init(tc)
    model = PolicyModel(cfg)
    init_card = None if init is None else _init_from(model, cfg, init)
    dev = device_of(tc)
    if episodes is None:
        split = "train" if buildings is None else f"seeds:{min(seeds)}-{max(seeds)}"
        episodes = episode_set(split, "path-following", int(p.episodes), num_buildings=len(seeds),
                               cache=cache, progress=tc.progress).episodes
    until = p.run_ramp
    uses = cfg.policy.uses_features
    # the aux loss needs real features at the path poses: the references themselves for
    # all-from-path (the path's own images), else the path states' views rendered as well
    aux_ok = uses and cfg.policy.aux_loss_weight > 0
    path_images = aux_ok and reference_setting != "all-from-path"
    batched = SharedSignaturePolicy(model, uses_features=uses, aux=aux_ok, path_images=path_images,
                                    device=dev)
    family = reference_setting in FAMILIES
    batcher = PathFollowBatcher(episodes, seeds, policy=batched, beta=lambda it: max(0.0, 1.0 - it / until),
                                batch_size=tc.batch_size, reference_setting=reference_setting,
                                image_res=p.image_res, cache=cache, max_worlds=len(seeds),
                                path_images=path_images, counts=p.counts, **sensing_kw(p))

    def batch_fn(rng, it):
        model.eval()  # rollouts run the current policy without dropout/grad
        try:
            b = batcher(rng, it)
        finally:
            model.train()
        b["_p_synth"] = min(1.0, it / until)
        b["_signature"], batched.shared = batched.shared, None
        if cfg.obs_augment != "none":  # drawn from the trainer's generator: exact resume
            b["obs"] = perturb_observations(b["obs"], rng, p=OBS_AUGMENT_P[cfg.obs_augment])
        return b

    def loss_fn(batch):
        shared = batch.get("_signature")  # built by the rollout's reset, with gradients
        sig, f_real = shared if shared is not None else training_signature(
            model, batch, uses_features=uses, aux=aux_ok, path_images=path_images, device=dev)
        parts: dict[str, float] = {}
        loss_aux = None
        if f_real is not None:
            mask = sig.mask if sig.mask is not None else None
            real = f_real if cfg.policy.aux_loss == "contrastive" else f_real.detach()
            loss_aux = aux_loss_fn(cfg.policy, sig.features, real, mask)
            mixed = mix_features(f_real, sig.features, float(batch["_p_synth"]))
            sig = replace(sig, features=mixed)
            parts["aux"] = float(loss_aux.detach())
        obs = torch.as_tensor(batch["obs"]).to(dev).movedim(-1, -3).float().div_(255.0)  # (B, T, 3, R, R)
        if cfg.policy.match_loss_weight > 0:  # the same psi(o_t) the policy reads, computed once
            obs = encode_images(model.encoder, obs)
            tgt, on_path = pointer_targets(batch["states"][:, : obs.shape[1]], batch["plan_states"])
            loss_match = match_loss_fn(obs, sig.features, torch.as_tensor(tgt).to(dev),
                                       torch.as_tensor(on_path).to(dev), sig.mask,
                                       temperature=cfg.policy.match_temperature)
            parts["match"] = float(loss_match.detach())
        logits, etas = model.policy(sig, obs)
        opt = torch.as_tensor(batch["optimal"])
        if cfg.policy.stay_at_goal:
            opt = stay_at_goal_targets(opt, batch["distance"])
        weights = None if cfg.policy.turn_loss_weight == 1.0 else turn_step_weights(
            opt, cfg.policy.turn_loss_weight).to(dev)
        opt = opt.to(dev)
        loss = imitation_loss(logits, opt, weights)
        parts["imitation"] = float(loss.detach())
        if loss_aux is not None:
            loss = loss + cfg.policy.aux_loss_weight * loss_aux
        if cfg.policy.match_loss_weight > 0:
            loss = loss + cfg.policy.match_loss_weight * loss_match
        if cfg.policy.pointer_loss_weight > 0:
            tgt, on_path = pointer_targets(batch["states"][:, : etas.shape[1]], batch["plan_states"])
            loss_ptr = pointer_loss_fn(etas, torch.as_tensor(tgt).to(dev), torch.as_tensor(on_path).to(dev))
            loss = loss + cfg.policy.pointer_loss_weight * loss_ptr
            parts["pointer"] = float(loss_ptr.detach())
            parts["on_path"] = float(on_path.mean())
        parts["expert_share"] = float(np.mean(batch["expert_used"]))
        parts["final_distance"] = float(np.mean(batch["distance"][:, -1]))
        return loss, parts

    vseeds = val_seeds(buildings)
    if buildings is not None:
        val_eps = list(episodes)[:16 if p.val_episodes is None else int(p.val_episodes)]
    else:
        if p.val_episodes is None:
            val_eps = list(episode_set("val", "path-following", 32, num_buildings=len(vseeds), cache=cache,
                                       progress=False).episodes)
        else:  # spread over the val split's first VAL_EPISODE_BUILDINGS buildings
            val_eps = list(episode_set("val", "path-following", int(p.val_episodes),
                                       num_buildings=VAL_EPISODE_BUILDINGS, cache=cache,
                                       progress=False).episodes)
            vseeds = sorted({e.building_seed for e in val_eps})
    # every val world stays loaded: with fewer slots than buildings each episode reloaded its world
    val_batcher = PathFollowBatcher(val_eps, vseeds, batch_size=min(len(val_eps), VAL_CHUNK),
                                    max_worlds=len(vseeds),
                                    reference_setting=reference_setting, image_res=p.image_res, cache=cache,
                                    counts=p.counts, **sensing_kw(p))
    # a family policy is validated on its counts in turn, one per episode (the same every time)
    ev = family_eval_settings(reference_setting, p.counts) if family else (reference_setting,)
    val_settings = [ev[i % len(ev)] for i in range(len(val_eps))]

    def eval_fn(_m):
        val_policy = BatchedPolicy(model.policy, model.synthesizer, model.encoder, device=dev)
        d = []
        for i in range(0, len(val_eps), VAL_CHUNK):  # each episode's own noise: chunks change nothing
            chunk = val_eps[i:i + VAL_CHUNK]
            val_policy.reset(val_batcher.references(chunk, np.random.default_rng(54321),
                                                    val_settings[i:i + VAL_CHUNK]))
            r = dagger_rollout(chunk, val_policy, np.random.default_rng(12345), val_batcher.pool, beta=0.0,
                               fresh_noise=False)
            d.append(r["distance"][:, -1])
        d = np.concatenate(d)
        return {"val_success": float(success(d).mean()), "val_mean_distance": float(d.mean())}

    # a policy trained on other references is named for them (policy-ours@40-from-env), the
    # checkpoint name `learned.pretrained.policy_checkpoint` prefers for that setting
    tname = name or (f"policy-{kind}" if reference_setting == "all-from-path"
                           else f"policy-{kind}@{reference_setting}")
    trainer = Trainer(model, loss_fn, batch_fn, tc, out_dir, eval_fn, name=tname, model_config=cfg,
                      seeds={"train_buildings": seeds, "val_buildings": vseeds,
                             "reference_setting": reference_setting,
                             **({"reference_counts": list(p.counts), "val_settings": list(ev)}
                                if family else {}),
                             **({"init_from": init_card} if init_card else {}),
                             **({"ramp": until} if p.ramp is not None else {}),
                             **({"val_episodes": len(val_eps)} if p.val_episodes is not None else {}),
                             **sensing_seeds(p)},
                      move_batch=False, select=SELECT["policy"], training_config=config,
                      channels_last=encoder_kind == "shallow")  # 1.2x per iteration (docs/notes)
    return trainer.fit(resume=resume), trainer


def training_signature(model: PolicyModel, batch: dict, *, uses_features: bool, aux: bool,
                       path_images: bool, device: str | torch.device = "cpu"):
    """A DAgger batch's training signature (with gradients) and the real features ``(B, J, D)``
    the auxiliary loss ties its synthesized ones to (None without the aux loss): psi of the
    path states' views (``path_images``) or, when the path's own images are the references,
    of the references themselves. Those are what the synthesizer reads, so psi runs on them
    once and both uses share it (the same values and, up to rounding, the same gradients as
    encoding them twice)."""
    f_real = None
    if uses_features and aux:
        ref = torch.as_tensor(batch["path_images" if path_images else "ref_images"]).to(device)
        f_real = encode_images(model.encoder, ref.movedim(-1, -3).float().div_(255.0))
    sig, _ = signature_from_batch(batch, uses_features=uses_features, encoder=model.encoder,
                                  synthesizer=model.synthesizer, device=device,
                                  ref_feats=None if path_images else f_real)
    if f_real is not None:
        f_real = f_real[:, : sig.features.shape[1]]
    return sig, f_real


class SharedSignaturePolicy(BatchedPolicy):
    """The DAgger rollout's policy in training: its ``reset`` builds the batch's training
    signature with gradients (:func:`training_signature`), starts the rollout from it
    (detached) and keeps it in ``shared`` for the loss. psi and the synthesizer then run once
    on an iteration's references instead of twice (once without gradients for the rollout,
    once for the loss): 7-27% less per iteration, measured (docs/notes/2026-12-21-fair-retrain.md).
    The same bytes: psi, the synthesizer and the policy have no dropout or batch statistics
    (train and eval mode compute alike), and their outputs with gradients equal those without
    (``tests/learned/test_loops.py``)."""

    def __init__(self, model: PolicyModel, *, uses_features: bool, aux: bool, path_images: bool,
                 device: str | torch.device = "cpu") -> None:
        super().__init__(model.policy, model.synthesizer, model.encoder, device=device)
        self._whole = model
        self._kw = {"uses_features": uses_features, "aux": aux, "path_images": path_images}
        self.shared: tuple[Any, torch.Tensor | None] | None = None
        """``(signature, real features)`` of the last ``reset``, with gradients."""

    def reset(self, refs: dict) -> None:
        with torch.enable_grad():
            self.shared = training_signature(self._whole, refs, device=self.device, **self._kw)
        self.reset_with(self.shared[0])


def _init_from(model: PolicyModel, cfg: PolicyModelConfig, init: str | Path) -> dict[str, Any]:
    """Load ``init``'s weights into ``model`` (same kind and architecture: the configs may
    differ only in loss weights, augmentation, the pointer's update order, its kernel's
    sharpness and its matching, none of which changes a weight; any policy checkpoint of the
    kind, e.g. ``policy-ours-paper`` for ``policy-ours-paper@5-from-path``); ``{"name",
    "sha256", "iterations"}`` for the card (``name``: the base's model name). One-line
    CheckpointError otherwise."""
    src, card = load_model(init)
    if not str(card.get("name", "")).startswith("policy-"):
        raise CheckpointError(f"init checkpoint {init} is model {card.get('name')!r}, not a policy")
    loss_only = ("aux_loss_weight", "pointer_loss_weight", "pointer_update", "attention_sharpness",
                 "turn_loss_weight", "stay_at_goal", "pointer_match", "pointer_match_behind",
                 "pointer_match_ahead", "match_loss_weight", "match_temperature")
    a, b = to_dict(src.cfg), to_dict(cfg)
    for d in (a, b):
        d.pop("obs_augment", None)
        for f in loss_only:
            d["policy"].pop(f, None)
    if a != b:
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        raise CheckpointError(f"init checkpoint {init} (model {card.get('name')!r}): its model differs from "
                              f"the one trained here in {', '.join(diff)}")
    model.load_state_dict(src.state_dict())
    # by content, not path: a resumed run may find the same weights elsewhere (make checkpoints)
    return {"name": card.get("name"), "sha256": (card.get("weights") or {}).get("sha256"),
            "iterations": card.get("iterations")}
