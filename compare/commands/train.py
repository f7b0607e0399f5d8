"""``compare train MODEL``: train one learned model (resuming an interrupted run in ``--out``).

Everything train-specific lives here: the flags, their checks and the call into
:data:`learned.loops.LOOPS`."""

from __future__ import annotations

import argparse
from pathlib import Path

from sim.cache import Cache

from .common import UsageError
from .common import positive as _positive

HELP = "train a learned model (resumes an interrupted run in --out)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    t = parser
    t.add_argument("model", help="mapper-free-space, mapper-planner, synthesizer-localization, policy-ours, "
                                 "policy-learned-action, policy-gru, policy-nearest-neighbor, "
                                 "policy-ours@{40-from-env,5-from-path,10-from-path,all-from-path}")
    t.add_argument("--preset", default="cpu", help="smoke, cpu or gpu")
    t.add_argument("--out", type=Path, required=True)
    t.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    t.add_argument("--iterations", type=_positive("--iterations", 1, 10**8), default=None,
                   help="override the preset's iteration count")
    t.add_argument("--attention", choices=["pointer", "uniform"], default=None,
                   help="policies: soft pointer attention (default) or the uniform ablation")
    t.add_argument("--no-aux-loss", action="store_true", help="policies: ablate the auxiliary feature loss")
    t.add_argument("--encoder", choices=["shallow", "resnet"], default="shallow",
                   help="policies: the paper's shallow CNN or the ResNet-style ablation")
    t.add_argument("--pointer-loss", type=float, default=None, metavar="W",
                   help="policy-ours, policy-learned-action: add W x a smooth-L1 loss tying the "
                        "pointer to the signature entry of the true state while on the path "
                        "(not in the paper; default 0)")
    t.add_argument("--pointer-update", choices=["after", "before"], default=None,
                   help="policy-ours, policy-learned-action: move the pointer after each step's "
                        "action is chosen (after, the paper's; default) or at the start of each "
                        "step, having seen its observation, before acting (before; not in the paper)")
    t.add_argument("--attention-sharpness", type=float, default=None, metavar="S",
                   help="policy-ours, policy-learned-action: attention weights exp(-S |eta - j|) "
                        "(not in the paper; default 1, the paper's kernel)")
    t.add_argument("--turn-weight", type=float, default=None, metavar="W",
                   help="policies: weight the imitation loss of steps where forward is not optimal "
                        "(turns) W times (not in the paper; default 1)")
    t.add_argument("--pointer-match", choices=["none", "window"], default=None,
                   help="policy-ours: before each read, set the pointer to the entry near it whose "
                        "synthesized feature best matches the observation (window; not in the paper) "
                        "or not (none, the paper's; default)")
    t.add_argument("--match-loss", type=float, default=None, metavar="W",
                   help="policy-ours: add W x a cross-entropy that makes each on-path observation's "
                        "feature pick its own signature entry's, what --pointer-match reads (not in "
                        "the paper; default 0)")
    t.add_argument("--stay-at-goal", action="store_true",
                   help="policies: at the goal, STAY is the only target (not in the paper, where turning "
                        "at the goal is as optimal as staying)")
    t.add_argument("--encoder-norm", choices=["none", "group"], default=None,
                   help="mappers: the plain encoder (default) or the policies' normalized one "
                        "(GroupNorm after each convolution, LayerNorm on the output)")
    t.add_argument("--free-space-loss", type=float, default=None, metavar="W",
                   help="mapper-planner: add W x a binary cross-entropy of the mapper's free-space "
                        "head against the valid lattice nodes of the planner's cells (not in the "
                        "paper; default: the preset's, 4 on every preset; 0 trains the paper's)")
    t.add_argument("--planner-transition", choices=["fixed", "free-space-gated"], default=None,
                   help="mapper-planner: value iteration's forward always reaches the next cell "
                        "(fixed, the paper's; default) or reaches it with the mapper's free-space "
                        "probability of that cell (free-space-gated; not in the paper)")
    t.add_argument("--planner-reward", choices=["free", "cost"], default=None,
                   help="mapper-planner: value iteration's reward as the network gives it (free, "
                        "the paper's; default) or as a cost, -softplus of it and 0 at the goal, so "
                        "that value iteration computes a cost-to-go (cost; not in the paper)")
    t.add_argument("--vi-iterations", type=_positive("--vi-iterations", 1, 1000), default=None, metavar="K",
                   help="mapper-planner: value-iteration steps K while training (default: the "
                        "preset's, 40 on cpu and gpu)")
    t.add_argument("--image-res", type=_positive("--image-res", 32, 256), default=None, metavar="R",
                   help="mapper-free-space, mapper-planner: the encoder's input images are R x R "
                        "(default: the preset's, 64 on cpu and gpu; a multiple of 32)")
    t.add_argument("--fuse-blocks", type=_positive("--fuse-blocks", 0, 64), default=None, metavar="N",
                   help="mapper-free-space, mapper-planner: N residual blocks on the fused map "
                        "before the up-convolutions (not in the paper; default 0, the paper's mapper)")
    t.add_argument("--ego-projection", choices=["none", "ground"], default=None,
                   help="mapper-free-space, mapper-planner: the egocentric top view from the image "
                        "feature alone (none, the paper's; default) or also from the encoder's feature "
                        "maps sampled where each cell's floor point appears in the image (ground; "
                        "not in the paper)")
    t.add_argument("--train-images", choices=["window", "path"], default=None,
                   help="mapper-planner: training items as the paper's (window: images uniform over "
                        "a random 16 m window; default) or laid out as the full-system episodes "
                        "(path: window centred between start and goal, 20-60 images in the 8 m "
                        "square around the expert path; not in the paper)")
    t.add_argument("--augment", choices=["none", "perturb", "perturb-half"], default="none",
                   help="policies: train on perturbed observations (colour, small affine; the "
                        "signature images stay clean), the family `ours-perturbed` tests; "
                        "perturb-half: each episode perturbed with probability 1/2")
    t.add_argument("--references", default="all-from-path",
                   help="policies: reference images during training (5-from-path, 10-from-path, "
                        "all-from-path, 40-from-env)")
    t.add_argument("--init", type=Path, default=None, metavar="CKPT",
                   help="policies: start from this checkpoint of the same policy (a stem, .pt or "
                        ".json) on the preset's fine-tuning schedule, e.g. a per-setting policy "
                        "from the all-from-path one")
    t.add_argument("--lr", type=float, default=None, metavar="LR",
                   help="policies: initial learning rate over the preset's (or its fine-tuning "
                        "schedule's), in (0, 1]; the schedule's steps still divide it by 10")
    t.add_argument("--ramp", type=_positive("--ramp", 1, 10**8), default=None, metavar="N",
                   help="policies: iterations over which the expert mixing falls to 0 and the "
                        "signatures switch to synthesized features (default: the preset's)")
    t.add_argument("--val-episodes", type=_positive("--val-episodes", 1, 2000), default=None, metavar="N",
                   help="policies: validate and select the best checkpoint on the first N val "
                        "episodes over the val split's default buildings, those of `compare run "
                        "--split val --episodes N` (default: 32 episodes on its first two buildings)")


def run(args) -> int:
    from learned.loops import LOCALIZATION_PRESETS, LOOPS, POLICY_PRESETS, PRESETS

    if args.model not in LOOPS:
        raise UsageError(f"unknown model {args.model!r}; choose one of {', '.join(LOOPS)}")
    presets = (POLICY_PRESETS if args.model.startswith("policy-") else LOCALIZATION_PRESETS
               if args.model == "synthesizer-localization" else PRESETS[args.model])
    if args.preset not in presets:
        raise UsageError(f"unknown preset {args.preset!r}; choose one of {', '.join(presets)}")
    if args.out.exists() and any(args.out.iterdir()) and not args.resume:
        raise UsageError(f"--out {args.out} is not empty; pass --resume to continue that run")
    kw = {}
    if args.encoder_norm is not None:
        if args.model not in ("mapper-free-space", "mapper-planner"):
            raise UsageError(f"--encoder-norm applies to mapper-free-space and mapper-planner only, "
                             f"not {args.model}")
        kw["encoder_norm"] = args.encoder_norm
    if args.free_space_loss is not None:
        if args.model != "mapper-planner":
            raise UsageError(f"--free-space-loss applies to mapper-planner only, not {args.model}")
        if not 0.0 <= args.free_space_loss <= 1000.0:
            raise UsageError(f"--free-space-loss {args.free_space_loss} is out of range [0, 1000]")
        kw["free_space_loss"] = args.free_space_loss
    if args.planner_transition is not None:
        if args.model != "mapper-planner":
            raise UsageError(f"--planner-transition applies to mapper-planner only, not {args.model}")
        kw["transition"] = args.planner_transition
    if args.planner_reward is not None:
        if args.model != "mapper-planner":
            raise UsageError(f"--planner-reward applies to mapper-planner only, not {args.model}")
        kw["reward"] = args.planner_reward
    if args.vi_iterations is not None:
        if args.model != "mapper-planner":
            raise UsageError(f"--vi-iterations applies to mapper-planner only, not {args.model}")
        kw["vi_iterations"] = args.vi_iterations
    if args.image_res is not None:
        if args.model not in ("mapper-free-space", "mapper-planner"):
            raise UsageError(f"--image-res applies to mapper-free-space and mapper-planner only, "
                             f"not {args.model}")
        if args.image_res % 32:
            raise UsageError(f"--image-res {args.image_res} must be a multiple of 32 (the encoder "
                             f"halves it 5 times)")
        kw["image_res"] = args.image_res
    if args.fuse_blocks is not None:
        if args.model not in ("mapper-free-space", "mapper-planner"):
            raise UsageError(f"--fuse-blocks applies to mapper-free-space and mapper-planner only, "
                             f"not {args.model}")
        kw["fuse_blocks"] = args.fuse_blocks
    if args.ego_projection is not None:
        if args.model not in ("mapper-free-space", "mapper-planner"):
            raise UsageError(f"--ego-projection applies to mapper-free-space and mapper-planner only, "
                             f"not {args.model}")
        kw["ego_projection"] = args.ego_projection
    if args.train_images is not None:
        if args.model != "mapper-planner":
            raise UsageError(f"--train-images applies to mapper-planner only, not {args.model}")
        kw["train_images"] = args.train_images
    if args.model.startswith("policy-"):
        from sim.episodes import PATH_SETTINGS

        allowed = (*PATH_SETTINGS, "40-from-env")
        if args.references not in allowed:
            raise UsageError(f"--references {args.references!r} is not one of {', '.join(allowed)}")
        from learned.loops import PER_SETTING

        refs, augment = args.references, args.augment
        if args.model in PER_SETTING:  # its recipe fixes the references and the augmentation
            r = PER_SETTING[args.model]
            refs = r.setting if refs == "all-from-path" else refs
            augment = r.obs_augment if augment == "none" else augment
            if (refs, augment) != (r.setting, r.obs_augment):
                raise UsageError(f"{args.model} trains on {r.setting} references with --augment "
                                 f"{r.obs_augment}, not --references {refs} --augment {augment}")
        kw = dict(attention=args.attention, aux_loss=not args.no_aux_loss, encoder_kind=args.encoder,
                  reference_setting=refs, obs_augment=augment)
        if args.init is not None:
            from learned.checkpoint import checkpoint_paths

            w, c, _ = checkpoint_paths(args.init)
            if not (w.is_file() and c.is_file()):
                raise UsageError(f"--init {args.init}: no checkpoint there ({w.name} and {c.name} are "
                                 f"both needed)")
            kw["init"] = args.init
        def need_pointer(flag: str) -> None:
            if args.model not in ("policy-ours", "policy-learned-action") or args.attention == "uniform":
                raise UsageError(f"{flag} needs a policy with a pointer (policy-ours or "
                                 f"policy-learned-action, pointer attention), not {args.model}"
                                 f"{' with uniform attention' if args.attention == 'uniform' else ''}")

        if args.pointer_loss is not None:
            if not 0.0 <= args.pointer_loss <= 1000.0:
                raise UsageError(f"--pointer-loss {args.pointer_loss} is out of range [0, 1000]")
            need_pointer("--pointer-loss")
            kw["pointer_loss"] = args.pointer_loss
        if args.pointer_update is not None:
            need_pointer("--pointer-update")
            kw["pointer_update"] = args.pointer_update
        if args.attention_sharpness is not None:
            if not 0.05 <= args.attention_sharpness <= 100.0:
                raise UsageError(f"--attention-sharpness {args.attention_sharpness} is out of range "
                                 f"[0.05, 100]")
            need_pointer("--attention-sharpness")
            kw["attention_sharpness"] = args.attention_sharpness
        if args.turn_weight is not None:
            if not 0.001 <= args.turn_weight <= 1000.0:
                raise UsageError(f"--turn-weight {args.turn_weight} is out of range [0.001, 1000]")
            kw["turn_weight"] = args.turn_weight
        if args.stay_at_goal:
            kw["stay_at_goal"] = True
        if args.pointer_match is not None:
            if not args.model.startswith("policy-ours") or args.attention == "uniform" \
                    or args.pointer_update == "before":
                how = (" with uniform attention" if args.attention == "uniform" else
                       " with --pointer-update before" if args.pointer_update == "before" else "")
                raise UsageError(f"--pointer-match needs policy-ours with the paper's pointer (pointer "
                                 f"attention, --pointer-update after), not {args.model}{how}")
            kw["pointer_match"] = args.pointer_match
        if args.match_loss is not None:
            if not 0.0 <= args.match_loss <= 1000.0:
                raise UsageError(f"--match-loss {args.match_loss} is out of range [0, 1000]")
            if not args.model.startswith("policy-ours"):
                raise UsageError(f"--match-loss needs policy-ours (a features+actions signature), not "
                                 f"{args.model}")
            kw["match_loss"] = args.match_loss
        if args.lr is not None:
            if not 0.0 < args.lr <= 1.0:
                raise UsageError(f"--lr {args.lr} is out of range (0, 1]")
            kw["lr"] = args.lr
        if args.ramp is not None:
            kw["ramp"] = args.ramp
        if args.val_episodes is not None:
            kw["val_episodes"] = args.val_episodes
    elif (args.attention or args.no_aux_loss or args.encoder != "shallow" or args.pointer_loss is not None
          or args.pointer_update is not None or args.references != "all-from-path" or args.augment != "none"
          or args.attention_sharpness is not None or args.turn_weight is not None
          or args.stay_at_goal or args.pointer_match is not None or args.match_loss is not None
          or args.init is not None or args.lr is not None or args.ramp is not None
          or args.val_episodes is not None):
        raise UsageError("--attention, --no-aux-loss, --encoder, --augment, --pointer-loss, "
                         "--pointer-update, --attention-sharpness, --turn-weight, --stay-at-goal, "
                         "--pointer-match, --match-loss, "
                         "--references, --init, --lr, --ramp and --val-episodes apply to policy-* models "
                         "only")
    from learned.checkpoint import CheckpointError

    try:
        history, trainer = LOOPS[args.model](args.preset, args.out, resume=args.resume,
                                             iterations=args.iterations, cache=Cache(args.cache_dir), **kw)
    except CheckpointError as e:
        raise UsageError(str(e)) from None
    if not trainer.is_main:  # under torchrun only rank 0 reports
        return 0
    k = min(10, len(history))
    print(f"{args.model} ({args.preset}): {len(history)} iterations, loss {sum(history[:k]) / k:.4f} "
          f"(first {k}) -> {sum(history[-k:]) / k:.4f} (last {k}); checkpoint in {args.out}")
    from learned.checkpoint import checkpoint_exists, read_card

    if trainer.select is not None and checkpoint_exists(trainer.best_path):
        best = read_card(trainer.best_path)
        print(f"best on validation {best['selected']['metric']} = {best['selected']['value']:.4g} at "
              f"iteration {best['iterations']}: {trainer.best_path} (`compare checkpoints --select best` "
              f"ships it)")
    return 0
