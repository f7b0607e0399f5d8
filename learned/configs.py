"""Typed training configs: one frozen dataclass per training loop, and its named presets.

Each config holds every option its loop takes, with a one-line docstring per field giving
its range; ``__post_init__`` checks them all and raises :class:`TrainingConfigError` (a
``ValueError``) with one line naming the value and what is allowed. Presets are named
instances in plain dicts (``smoke``: tests, tiny images, a few iterations; ``cpu``: the
shipped models; ``gpu``: the paper's schedule). ``compare train MODEL`` derives its flags
from these fields (:mod:`compare.train_args`); the card of every run records its config
(``training_config``).

* :class:`FreeSpaceTrainConfig`: ``mapper-free-space``, the mapper alone predicting free
  space over a 32 m area;
* :class:`MapPlanTrainConfig`: ``mapper-planner``, mapper + value iteration trained jointly
  on the optimal actions at every cell and orientation of a 16 m area, and the paper's
  ``mapper-planner-paper`` (:data:`MAP_PLAN_PAPER_PRESETS`);
* :class:`LocalizationTrainConfig`: ``synthesizer-localization``, the feature synthesizer
  trained on near/far pairs;
* :class:`PolicyTrainConfig`: every ``policy-*`` model (DAgger), with its
  :class:`FinetuneConfig` for a run that starts from trained weights; the shipped
  per-memory-setting policies are presets too (:data:`PER_SETTING`), and so is the paper's
  policy ``policy-ours-paper`` (:data:`POLICY_PAPER_PRESETS`).

Equal budget: within a memory setting every policy trains as many iterations in total as
``ours`` (its base plus its fine-tune for that setting), on the same schedule and data
(:data:`POLICY_PRESET_OVERRIDES`, :func:`total_iterations`).
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

from sim.config import ConfigError, check_choice, check_pair, check_range

from .trainer import TrainerConfig


class TrainingConfigError(ConfigError):
    """A training config value is outside what is allowed (one line naming it)."""


def _checked(check, *args, **kw) -> None:
    try:
        check(*args, **kw)
    except ConfigError as e:
        raise TrainingConfigError(str(e)) from None


def _check_fields(cfg: Any, ranges: dict[str, tuple]) -> None:
    """Every ``Literal`` field against its choices, and the numeric fields in ``ranges``
    (``name: (lo, hi, integer)``; a ``None`` value passes where the field is optional)."""
    owner = type(cfg).__name__
    hints = typing.get_type_hints(type(cfg))
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        choices = literal_choices(hints[f.name])
        if choices and not (v is None and _optional(hints[f.name])):
            _checked(check_choice, owner, f.name, v, choices)
    for name, (lo, hi, integer) in ranges.items():
        v = getattr(cfg, name)
        if v is None and _optional(hints[name]):
            continue
        _checked(check_range, owner, name, v, lo, hi, integer=integer)


def _optional(tp: Any) -> bool:
    return type(None) in typing.get_args(tp)


def literal_choices(tp: Any) -> tuple:
    """The values of a ``Literal[...]`` annotation (also inside ``Optional``); () otherwise."""
    if typing.get_origin(tp) is Literal:
        return typing.get_args(tp)
    for a in typing.get_args(tp):
        if typing.get_origin(a) is Literal:
            return typing.get_args(a)
    return ()


def _check_image_res(owner: str, res: int) -> None:
    _checked(check_range, owner, "image_res", res, 32, 256, integer=True)
    if res % 32:
        raise TrainingConfigError(f"{owner}.image_res = {res!r} must be a multiple of 32 (the encoder halves "
                                  f"it 5 times)")


def _check_lr(owner: str, lr: float | None) -> None:
    """A learning rate in (0, 1] (None passes: the schedule's)."""
    if lr is None:
        return
    if isinstance(lr, bool) or not isinstance(lr, int | float) or not 0.0 < lr <= 1.0:
        raise TrainingConfigError(f"{owner}.lr = {lr!r} is out of range (0, 1]")


def _tc(**kw) -> TrainerConfig:
    return TrainerConfig(**kw)


_SMOKE_TRAINER = {"iterations": 30, "lr": 2e-3, "lr_step": 1000, "batch_size": 2, "checkpoint_every": 10,
                  "log_every": 5, "progress": False}
_CPU_TRAINER = {"iterations": 6000, "lr": 1e-3, "lr_step": 2500, "batch_size": 8, "checkpoint_every": 250,
                "eval_every": 500}
_GPU_TRAINER = {"iterations": 60000, "lr": 1e-3, "lr_step": 20000, "batch_size": 32, "checkpoint_every": 1000,
                "eval_every": 2000}

SELECT: dict[str, tuple[str, str]] = {
    "mapper-free-space": ("val_free_space_ap", "max"),
    # plan success rather than the greedy-optimal share: what `compare run` measures of the plans
    # (the two rank checkpoints differently; docs/design/learned.md)
    "mapper-planner": ("val_plan_success", "max"),
    "mapper-planner-paper": ("val_plan_success", "max"),
    "synthesizer-localization": ("val_localization_ap", "max"),
    "policy": ("val_success", "max"),
}
"""The validation metric each model keeps its ``best`` checkpoint by (every policy:
``policy``); :func:`learned.pretrained.ship` ships ``final`` unless told ``best``."""


# ----------------------------------------------------------------------------- mappers
@dataclass(frozen=True)
class FreeSpaceTrainConfig:
    """The ``mapper-free-space`` loop: free space over a 32 m x 32 m area from N images."""

    trainer: TrainerConfig = field(default_factory=lambda: _tc(**_CPU_TRAINER))
    """Iterations, learning rate and its drops, batch size, intervals, seed, device."""
    buildings: int = 8
    """Train buildings, the first of the train split, in [1, 1000]; every one stays loaded."""
    n_images: tuple[int, int] = (10, 20)
    """Registered images per item, an inclusive range (a, b) with 1 <= a <= b <= 1000."""
    image_res: int = 64
    """The encoder's input images are R x R, R in [32, 256] and a multiple of 32."""
    map_cells: int = 64
    """Output map side in cells, in [8, 512]."""
    encoder_norm: Literal["none", "group"] = "none"
    """The plain encoder (none) or the policies' normalized one (GroupNorm after each convolution)."""
    fuse_blocks: int = 0
    """Residual blocks on the fused map before the up-convolutions, in [0, 64] (0: the paper's)."""
    ego_projection: Literal["none", "ground"] = "none"
    """Egocentric top view from the image feature (none, the paper's) or also the floor projection."""

    sensing: Literal["ideal", "realistic"] = "ideal"
    """Training views: ideal renders (the paper's) or realistic (jittered render banks, photometric noise)."""
    sensing_variants: int = 2
    """Realistic sensing: jittered renders of each state drawn from, in [1, 16]."""

    def __post_init__(self) -> None:
        _check_fields(self, {"sensing_variants": (1, 16, True),
                             "buildings": (1, 1000, True), "map_cells": (8, 512, True),
                             "fuse_blocks": (0, 64, True)})
        _checked(check_pair, "FreeSpaceTrainConfig", "n_images", self.n_images, 1, 1000)
        _check_image_res("FreeSpaceTrainConfig", self.image_res)

    @property
    def run_trainer(self) -> TrainerConfig:
        """The trainer config this run trains with."""
        return self.trainer


FREE_SPACE_PRESETS: dict[str, FreeSpaceTrainConfig] = {
    "smoke": FreeSpaceTrainConfig(_tc(**_SMOKE_TRAINER), 1, (4, 6), image_res=32, map_cells=32),
    "cpu": FreeSpaceTrainConfig(_tc(**_CPU_TRAINER), 8, (10, 20)),
    "gpu": FreeSpaceTrainConfig(_tc(**_GPU_TRAINER), 24, (10, 20)),
}


@dataclass(frozen=True)
class MapPlanTrainConfig:
    """The ``mapper-planner`` loop: mapper + planner over a 16 m x 16 m area, goals up to 20
    actions away, trained on the multi-hot NLL of the optimal actions at every cell and
    orientation. The presets add the free-space loss and the floor projection (neither in
    the paper); ``free_space_loss=0, ego_projection="none"`` trains the paper's."""

    trainer: TrainerConfig = field(default_factory=lambda: _tc(**_CPU_TRAINER))
    """Iterations, learning rate and its drops, batch size, intervals, seed, device."""
    buildings: int = 8
    """Train buildings, the first of the train split, in [1, 1000]; every one stays loaded."""
    n_images: tuple[int, int] = (20, 40)
    """Registered images per window item, an inclusive range (a, b) with 1 <= a <= b <= 1000."""
    image_res: int = 64
    """The encoder's input images are R x R, R in [32, 256] and a multiple of 32."""
    map_cells: int = 40
    """Map and planner side in cells, in [8, 512]."""
    vi_iterations: int = 40
    """Value-iteration steps K while training, in [1, 1000]."""
    free_space_loss: float = 4.0
    """Weight W in [0, 1000] of the free-space head's loss against the valid nodes (0: the paper's)."""
    val_plans: int = 64
    """Validation full-system episodes whose plans are executed (val_plan_success), in [1, 10000]."""
    ego_projection: Literal["none", "ground"] = "ground"
    """Egocentric top view from the image feature (none, the paper's) or also the floor projection."""
    path_images: tuple[int, int] = (20, 60)
    """Images per item with train_images=path, an inclusive range (a, b), 1 <= a <= b <= 1000."""
    encoder_norm: Literal["none", "group"] = "none"
    """The plain encoder (none) or the policies' normalized one (GroupNorm after each convolution)."""
    planner_transition: Literal["fixed", "free-space-gated"] = "fixed"
    """Forward always reaches the next cell (fixed, the paper's) or with its free-space probability."""
    planner_reward: Literal["free", "cost"] = "free"
    """Value iteration's reward as the network gives it (free, the paper's) or as a cost-to-go."""
    fuse_blocks: int = 0
    """Residual blocks on the fused map before the up-convolutions, in [0, 64] (0: the paper's)."""
    train_images: Literal["window", "path"] = "window"
    """Items uniform over a random 16 m window (window, the paper's) or laid out as full-system episodes."""
    model_name: str | None = None
    """The name on the card (None: mapper-planner; the paper's preset: mapper-planner-paper)."""

    sensing: Literal["ideal", "realistic"] = "ideal"
    """Training views: ideal renders (the paper's) or realistic (jittered render banks, photometric noise)."""
    sensing_variants: int = 2
    """Realistic sensing: jittered renders of each state drawn from, in [1, 16]."""

    def __post_init__(self) -> None:
        _check_fields(self, {"sensing_variants": (1, 16, True),
                             "buildings": (1, 1000, True), "map_cells": (8, 512, True),
                             "vi_iterations": (1, 1000, True), "free_space_loss": (0, 1000, False),
                             "val_plans": (1, 10000, True), "fuse_blocks": (0, 64, True)})
        for name in ("n_images", "path_images"):
            _checked(check_pair, "MapPlanTrainConfig", name, getattr(self, name), 1, 1000)
        _check_image_res("MapPlanTrainConfig", self.image_res)

    @property
    def run_trainer(self) -> TrainerConfig:
        """The trainer config this run trains with."""
        return self.trainer


MAP_PLAN_PRESETS: dict[str, MapPlanTrainConfig] = {
    "smoke": MapPlanTrainConfig(_tc(**_SMOKE_TRAINER), 1, (6, 8), image_res=32, map_cells=40,
                                vi_iterations=20, val_plans=2),
    "cpu": MapPlanTrainConfig(_tc(**_CPU_TRAINER), 8, (20, 40), val_plans=64),
    "gpu": MapPlanTrainConfig(_tc(**_GPU_TRAINER), 24, (20, 40), val_plans=200),
}

PAPER_MAP_PLAN: dict[str, Any] = {"free_space_loss": 0.0, "ego_projection": "none", "fuse_blocks": 0,
                                  "encoder_norm": "none", "planner_transition": "fixed",
                                  "planner_reward": "free", "train_images": "window"}
"""The :class:`MapPlanTrainConfig` fields of the paper's mapper + planner: no free-space loss,
no floor projection, no residual blocks on the fused map, the plain encoder, value iteration
as the network gives it, items over random windows."""

MAP_PLAN_PAPER_PRESETS: dict[str, MapPlanTrainConfig] = {
    n: replace(p, **PAPER_MAP_PLAN, model_name="mapper-planner-paper") for n, p in MAP_PLAN_PRESETS.items()
}
"""``mapper-planner-paper`` (the ``learned-paper`` planner of ``compare run``): each preset of
``mapper-planner`` (the same trainer: iterations, schedule, batch, buildings, images) with
:data:`PAPER_MAP_PLAN`."""


# ----------------------------------------------------------------------------- localization
AUX_LOSS_WEIGHT = 0.5
"""Weight of the contrastive auxiliary feature loss in the policy and localization loops."""

LOCALIZATION_SYNTHESIZER: dict[str, Any] = {"input_norm": True, "weight_prior": 3.0, "residual": True}
"""The localization loop's :class:`~learned.synthesizer.SynthesizerConfig` fields (besides
``feature_dim``): with the weight prior and the residual the near/far loss leaves chance
within the first hundred iterations; without them it can sit at chance (ln 2) for
thousands (``experiments/scripts/localization_probe.py``)."""


@dataclass(frozen=True)
class LocalizationTrainConfig:
    """The ``synthesizer-localization`` loop: an MLP on ``[f_hat_theta; f_phi]`` predicts
    whether theta and phi are near (same orientation, within ``EpisodeConfig.near_m``), from
    5-80 reference images of a 32 m area."""

    trainer: TrainerConfig = field(default_factory=lambda: _tc(**_CPU_TRAINER))
    """Iterations, learning rate and its drops, batch size, intervals, seed, device."""
    buildings: int = 8
    """Train buildings, the first of the train split, in [1, 1000]; every one stays loaded."""
    n_images: tuple[int, int] = (5, 80)
    """Reference images per item, an inclusive range (a, b) with 1 <= a <= b <= 1000."""
    image_res: int = 64
    """The encoder's input images are R x R, R in [32, 256] and a multiple of 32."""
    episodes: int = 2000
    """Training localization episodes (of the train split), in [1, 10**6]."""
    pairs: int = 32
    """(theta, phi) query pairs per item, in [1, 4096]."""
    synthesizer_input_norm: bool = LOCALIZATION_SYNTHESIZER["input_norm"]
    """SynthesizerConfig.input_norm: normalize the synthesizer's input features."""
    weight_prior: float = LOCALIZATION_SYNTHESIZER["weight_prior"]
    """SynthesizerConfig.weight_prior, in [0, 100]: the prior of the synthesizer's weights."""
    residual: bool = LOCALIZATION_SYNTHESIZER["residual"]
    """SynthesizerConfig.residual: synthesize a residual over the weighted mean feature."""
    head_inputs: Literal["concat", "interaction"] = "interaction"
    """The near/far head's inputs (LocalizationHead): a plain concatenation or with their interaction."""
    aux_loss_weight: float = AUX_LOSS_WEIGHT
    """Weight in [0, 1000] of the contrastive loss tying near pairs' synthesized features to real ones."""

    sensing: Literal["ideal", "realistic"] = "ideal"
    """Training views: ideal renders (the paper's) or realistic (jittered render banks, photometric noise)."""
    sensing_variants: int = 2
    """Realistic sensing: jittered renders of each state drawn from, in [1, 16]."""

    def __post_init__(self) -> None:
        _check_fields(self, {"sensing_variants": (1, 16, True),
                             "buildings": (1, 1000, True), "episodes": (1, 10**6, True),
                             "pairs": (1, 4096, True), "weight_prior": (0, 100, False),
                             "aux_loss_weight": (0, 1000, False)})
        _checked(check_pair, "LocalizationTrainConfig", "n_images", self.n_images, 1, 1000)
        _check_image_res("LocalizationTrainConfig", self.image_res)

    @property
    def run_trainer(self) -> TrainerConfig:
        """The trainer config this run trains with."""
        return self.trainer

    @property
    def synthesizer(self) -> dict[str, Any]:
        """The :class:`~learned.synthesizer.SynthesizerConfig` fields besides ``feature_dim``."""
        return {"input_norm": self.synthesizer_input_norm, "weight_prior": self.weight_prior,
                "residual": self.residual}


LOCALIZATION_PRESETS: dict[str, LocalizationTrainConfig] = {
    "smoke": LocalizationTrainConfig(_tc(**{**_SMOKE_TRAINER, "lr": 5e-4}), 1, (5, 10), image_res=32,
                                     episodes=8, pairs=64),
    "cpu": LocalizationTrainConfig(_tc(**_CPU_TRAINER), 8, (5, 80), episodes=2000, pairs=32),
    "gpu": LocalizationTrainConfig(_tc(**_GPU_TRAINER), 24, (5, 80), episodes=10000, pairs=64),
}


# ----------------------------------------------------------------------------- policies
MAX_VAL_EPISODES = 2000
"""The most validation episodes a policy run evaluates (``PolicyTrainConfig.val_episodes``)."""

REFERENCE_SETTINGS = ("5-from-path", "10-from-path", "all-from-path", "40-from-env")
"""The memory settings a policy trains on (``sim.episodes.PATH_SETTINGS`` and 40-from-env)."""
FAMILIES = ("env", "path")
"""The setting families a policy can train on at once (``sim.episodes.SETTING_FAMILIES``): the
count of environment (``env``) or path (``path``) images drawn per batch from ``counts``."""
MAX_FAMILY_IMAGES = 400
"""The most images a family policy's ``counts`` may reach (``compare run``'s N-from-env bound)."""


@dataclass(frozen=True)
class FinetuneConfig:
    """The schedule of a policy run that starts from trained weights (``init``): trainer
    fields over the preset's and a shorter expert-mixing ramp."""

    iterations: int = 1500
    """Iterations of the fine-tuning run, in [1, 10**8]."""
    lr: float = 3e-4
    """Initial learning rate, in (0, 1]."""
    lr_step: int | None = 1000
    """Learning-rate drop interval, in [0, 10**8] (None: the preset trainer's)."""
    eval_every: int | None = 250
    """Validation interval, in [0, 10**8] (None: the preset trainer's)."""
    beta_until: int = 250
    """Iterations over which the expert mixing falls to 0, in [1, 10**8]."""

    def __post_init__(self) -> None:
        _check_lr("FinetuneConfig", self.lr)
        _check_fields(self, {"iterations": (1, 10**8, True),
                             "lr_step": (0, 10**8, True), "eval_every": (0, 10**8, True),
                             "beta_until": (1, 10**8, True)})

    def over(self, tc: TrainerConfig) -> TrainerConfig:
        """``tc`` on this schedule."""
        kw = {"iterations": self.iterations, "lr": self.lr}
        kw.update({k: getattr(self, k) for k in ("lr_step", "eval_every") if getattr(self, k) is not None})
        return replace(tc, **kw)


PolicyKind = Literal["ours", "learned-action", "gru", "nearest-neighbor"]


@dataclass(frozen=True)
class PolicyTrainConfig:
    """The DAgger loop of a path-following policy (``policy-KIND``): roll out the policy
    mixed with the expert under noisy actuation, label every visited true state with the
    expert's optimal actions, train on the rollout. Options marked "not in the paper" are
    additions; all of them are recorded in the model config on the card."""

    kind: PolicyKind = "ours"
    """The policy: ours, learned-action, gru or nearest-neighbor (set by the model name)."""
    trainer: TrainerConfig = field(default_factory=lambda: _tc(**{**_CPU_TRAINER, "lr_step": 2000,
                                                                  "batch_size": 16}))
    """The from-scratch schedule: iterations, learning rate and its drops, batch size, intervals, seed."""
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    """The schedule used instead when the run starts from trained weights (init or base)."""
    buildings: int = 8
    """Train buildings, the first of the train split, in [1, 1000]; every one stays loaded."""
    image_res: int = 64
    """The encoder's input images are R x R, R in [32, 256] and a multiple of 32."""
    episodes: int = 20000
    """Training path-following episodes (of the train split), in [1, 10**7]."""
    beta_until: int = 2000
    """Iterations over which the expert mixing falls from 1 to 0 (from scratch), in [1, 10**8]."""
    references: Literal["5-from-path", "10-from-path", "all-from-path", "40-from-env", "env", "path"] = \
        "all-from-path"
    """Reference images during training: 5-from-path, 10-from-path, all-from-path, 40-from-env, or a
    family (not in the paper): env (N-from-env) or path (k-from-path) with the count drawn per batch."""
    counts: tuple[int, int] = (5, 160)
    """A family's image counts (lo, hi), 1 <= lo <= hi <= 400, drawn log-uniformly per batch (path: a
    count at least the path's states is all of them); unused for a single setting."""
    augment: Literal["none", "perturb", "perturb-half"] = "none"
    """Train on perturbed observations (perturb; perturb-half: each episode with probability 1/2)."""
    attention: Literal["pointer", "uniform"] | None = None
    """Soft pointer attention or the uniform ablation (None: the kind's, pointer)."""
    aux_loss: bool = True
    """The auxiliary feature loss (False: the ablation without it)."""
    aux_form: Literal["contrastive", "mse"] = "contrastive"
    """The auxiliary loss: contrastive (InfoNCE; not in the paper) or mse (the paper's squared error)."""
    encoder_norm: Literal["group", "none"] = "group"
    """GroupNorm after each shallow-encoder convolution (group; not in the paper) or none (the paper's)."""
    synthesizer_input_norm: bool = True
    """Normalize the synthesizer's input features (not in the paper; False: the paper's)."""
    normalize_attention: bool = True
    """Attention weights sum to 1 (not in the paper; False: the paper's sum of exp(-|eta - j|) as written)."""
    encoder: Literal["shallow", "resnet"] = "shallow"
    """The paper's shallow CNN or the ResNet-style ablation."""
    pointer_loss: float = 0.0
    """Weight W in [0, 1000] of a smooth-L1 loss tying the pointer to the true entry (not in the paper)."""
    pointer_update: Literal["after", "before"] = "after"
    """Move the pointer after each step's action (after, the paper's) or before acting (not in the paper)."""
    attention_sharpness: float = 1.0
    """S in [0.05, 100]: attention weights exp(-S |eta - j|) (1: the paper's kernel)."""
    turn_weight: float = 1.0
    """W in [0.001, 1000]: weight of the imitation loss where forward is not optimal (not in the paper)."""
    stay_at_goal: bool = False
    """At the goal STAY is the only target (not in the paper)."""
    pointer_match: Literal["none", "window"] = "none"
    """Set the pointer to the best-matching entry near it before each read (window; not in the paper)."""
    match_loss: float = 0.0
    """Weight W in [0, 1000] of the loss that makes each observation pick its own entry (not in the paper)."""
    init: str | None = None
    """Checkpoint of the same policy to start from, on the fine-tuning schedule (None: from scratch)."""
    base: str | None = None
    """Shipped checkpoint name started from when init is None (per-setting policies: policy-KIND)."""
    lr: float | None = None
    """Initial learning rate in (0, 1] over the schedule's (None: the schedule's)."""
    ramp: int | None = None
    """Iterations in [1, 10**8] of expert mixing and real-to-synthesized features (None: the schedule's)."""
    iterations: int | None = None
    """Iterations in [1, 10**8] over the schedule's (None: the schedule's)."""
    val_episodes: int | None = None
    """Validate on the first N in [1, 2000] val episodes (None: 32 on the val split's first two buildings)."""
    model_name: str | None = None
    """The name on the card (None: policy-KIND, or policy-KIND@SETTING for other references)."""

    sensing: Literal["ideal", "realistic"] = "ideal"
    """Training views: ideal renders (the paper's) or realistic (jittered render banks, photometric noise)."""
    sensing_variants: int = 2
    """Realistic sensing: jittered renders of each state drawn from, in [1, 16]."""
    actuation: Literal["lattice", "drift"] = "lattice"
    """Rollouts move on the lattice (the paper's) or drift (continuous poses, views rendered live)."""

    def __post_init__(self) -> None:
        if self.init is not None and not isinstance(self.init, str):  # a Path: plain data on the card
            object.__setattr__(self, "init", str(self.init))
        _check_fields(self, {"sensing_variants": (1, 16, True),
                             "buildings": (1, 1000, True), "episodes": (1, 10**7, True),
                             "beta_until": (1, 10**8, True), "pointer_loss": (0, 1000, False),
                             "attention_sharpness": (0.05, 100, False),
                             "turn_weight": (0.001, 1000, False), "match_loss": (0, 1000, False),
                             "ramp": (1, 10**8, True), "iterations": (1, 10**8, True),
                             "val_episodes": (1, MAX_VAL_EPISODES, True)})
        _check_lr("PolicyTrainConfig", self.lr)
        _check_image_res("PolicyTrainConfig", self.image_res)
        if not isinstance(self.counts, tuple):  # a list from a card's JSON
            object.__setattr__(self, "counts", tuple(self.counts))
        lo, hi = (self.counts + (0, 0))[:2]
        ints = all(isinstance(v, int) and not isinstance(v, bool) for v in self.counts)
        if len(self.counts) != 2 or not ints or not 1 <= lo <= hi <= MAX_FAMILY_IMAGES:
            raise TrainingConfigError(f"PolicyTrainConfig.counts = {self.counts!r} must be two integers "
                                      f"1 <= lo <= hi <= {MAX_FAMILY_IMAGES}")
        pointer = self.kind in ("ours", "learned-action") and self.attention != "uniform"
        for name, on in (("pointer_loss", bool(self.pointer_loss)),
                         ("pointer_update", self.pointer_update != "after"),
                         ("attention_sharpness", float(self.attention_sharpness) != 1.0),
                         ("pointer_match", self.pointer_match != "none")):
            if on and not pointer:
                raise TrainingConfigError(
                    f"PolicyTrainConfig.{name} = {getattr(self, name)!r} needs a policy with a pointer (ours "
                    f"or learned-action with pointer attention), not {self.kind} with "
                    f"{self.attention or 'pointer'} attention")
        if self.pointer_match != "none" and (self.kind != "ours" or self.pointer_update != "after"):
            raise TrainingConfigError(f"PolicyTrainConfig.pointer_match = {self.pointer_match!r} needs ours "
                                      f"with the paper's pointer (pointer_update after), not {self.kind} "
                                      f"with "
                                      f"pointer_update {self.pointer_update}")
        if self.match_loss and self.kind != "ours":
            raise TrainingConfigError(f"PolicyTrainConfig.match_loss = {self.match_loss!r} needs ours (a "
                                      f"features+actions signature with a pointer), not {self.kind}")

    @property
    def finetunes(self) -> bool:
        """Whether the run starts from trained weights (``init`` or ``base``)."""
        return self.init is not None or self.base is not None

    @property
    def run_trainer(self) -> TrainerConfig:
        """The trainer config this run trains with: the preset's, on the fine-tuning schedule
        when it starts from trained weights, then ``lr`` and ``iterations`` when given."""
        tc = self.finetune.over(self.trainer) if self.finetunes else self.trainer
        if self.lr is not None:
            tc = replace(tc, lr=float(self.lr))
        return tc if self.iterations is None else replace(tc, iterations=int(self.iterations))

    @property
    def run_ramp(self) -> int:
        """Iterations of expert mixing: ``ramp``, else the schedule's ``beta_until``."""
        if self.ramp is not None:
            return max(int(self.ramp), 1)
        return max(int(self.finetune.beta_until if self.finetunes else self.beta_until), 1)


_POLICY_TRAINER = {"smoke": _tc(iterations=20, lr=2e-3, lr_step=1000, batch_size=4, checkpoint_every=10,
                                log_every=5, progress=False),
                   "cpu": _tc(**{**_CPU_TRAINER, "lr_step": 2000, "batch_size": 16}),
                   "gpu": _tc(**{**_GPU_TRAINER})}

POLICY_PRESETS: dict[str, PolicyTrainConfig] = {
    "smoke": PolicyTrainConfig(trainer=_POLICY_TRAINER["smoke"], buildings=1, image_res=32, episodes=16,
                               beta_until=10,
                               finetune=FinetuneConfig(iterations=10, lr=1e-3, lr_step=None, eval_every=None,
                                                       beta_until=5)),
    "cpu": PolicyTrainConfig(trainer=_POLICY_TRAINER["cpu"], buildings=8, episodes=20000, beta_until=2000,
                             finetune=FinetuneConfig(iterations=1500, lr=3e-4, lr_step=1000, eval_every=250,
                                                     beta_until=250)),
    "gpu": PolicyTrainConfig(trainer=_POLICY_TRAINER["gpu"], buildings=24, episodes=80000, beta_until=20000,
                             finetune=FinetuneConfig(iterations=15000, lr=3e-4, lr_step=10000,
                                                     eval_every=1000, beta_until=2500)),
}
"""The policy presets of ``policy-ours`` (the other kinds: :data:`POLICY_KIND_PRESETS`)."""

POLICY_TRAINER_OVERRIDES: dict[str, dict[str, Any]] = {
    # without clipping a cpu run's encoder collapsed (its contrastive term jumped to chance)
    "nearest-neighbor": {"grad_clip": 1.0},
}
"""Trainer fields a policy kind sets over every preset's."""

PAPER_POLICY: dict[str, Any] = {"attention": None, "pointer_update": "after", "attention_sharpness": 1.0,
                                "normalize_attention": False, "pointer_match": "none", "match_loss": 0.0,
                                "pointer_loss": 0.0, "turn_weight": 1.0, "stay_at_goal": False,
                                "augment": "none", "aux_form": "mse", "encoder_norm": "none",
                                "synthesizer_input_norm": False}
"""The :class:`PolicyTrainConfig` fields of the paper's policy (``policy-ours-paper``): soft
attention ``exp(-|eta - j|)`` summed as written (not renormalized) with the pointer moved
after each step's action, no matched pointer, no match loss, no pointer loss, no turn
weighting, no stay-at-goal target, clean observations, the auxiliary loss as a plain squared
error between real and synthesized features, the shallow encoder without normalization layers
and the synthesizer on raw features."""

OURS_ONLY: tuple[str, ...] = ("pointer_match", "match_loss", "attention_sharpness", "pointer_loss",
                              "pointer_update")
"""Options of ``ours``' per-setting recipes that act on its pointer (or its pointer's
loss): architecture-specific, so a baseline's fine-tune of the same recipe leaves them out."""


def _kind_preset(kind: str, name: str, overrides: dict[str, Any] | None = None) -> PolicyTrainConfig:
    p = POLICY_PRESETS[name]
    tc = replace(p.trainer, **{**POLICY_TRAINER_OVERRIDES.get(kind, {}), **(overrides or {})})
    return replace(p, kind=kind, trainer=tc)


@dataclass(frozen=True)
class PerSetting:
    """A shipped per-memory-setting policy: fine-tuned from the shipped all-from-path
    ``base`` (default ``policy-KIND``) on ``setting``'s references (and ``obs_augment``), on
    the preset's fine-tuning schedule."""

    kind: str
    """The policy kind: ours, gru or nearest-neighbor."""
    setting: str
    """The memory setting whose references it trains on (:data:`REFERENCE_SETTINGS`)."""
    obs_augment: str = "none"
    """PolicyTrainConfig.augment: none, perturb or perturb-half."""
    lr: float | None = None
    """The initial learning rate over the fine-tuning schedule's (None: the schedule's)."""
    ramp: int | None = None
    """Iterations of expert mixing and real-to-synthesized features (None: the schedule's
    ``beta_until``); see :class:`PolicyTrainConfig`."""
    iterations: tuple[tuple[str, int], ...] = ()
    """``(preset, iterations)`` pairs over the fine-tuning schedule's iterations."""
    options: tuple[tuple[str, Any], ...] = ()
    """``(field, value)`` pairs of further :class:`PolicyTrainConfig` fields (``pointer_match``,
    ``attention_sharpness``, ...)."""
    base: str | None = None
    """The checkpoint it is fine-tuned from, a key of :data:`BASE_PRESETS` (None: ``policy-KIND``)."""

    @property
    def base_model(self) -> str:
        """The name of the shipped model it starts from."""
        return self.base or f"policy-{self.kind}"

    def preset_iterations(self, preset: str) -> int | None:
        return dict(self.iterations).get(preset)

    def finetune_iterations(self, preset: str) -> int:
        """Its fine-tuning iterations on ``preset`` (the recipe's, else the schedule's)."""
        n = self.preset_iterations(preset)
        return int(POLICY_PRESETS[preset].finetune.iterations if n is None else n)

    def config(self, name: str, preset: str) -> PolicyTrainConfig:
        """Its training config on ``preset``: ``base``'s, started from ``base``."""
        base = BASE_PRESETS[self.base_model][preset]
        return replace(base, references=self.setting, augment=self.obs_augment, lr=self.lr, ramp=self.ramp,
                       iterations=self.preset_iterations(preset), base=self.base_model, model_name=name,
                       **dict(self.options))


_OURS: dict[str, PerSetting] = {
    "policy-ours@40-from-env": PerSetting("ours", "40-from-env"),
    "policy-ours@5-from-path": PerSetting("ours", "5-from-path"),
    "policy-ours@10-from-path": PerSetting("ours", "10-from-path"),
    # not in the paper: the content-matched pointer, a sharper kernel, and the match loss on
    # perturbed observations, so that the match holds under them
    "policy-ours@all-from-path": PerSetting("ours", "all-from-path", "perturb", lr=1e-4, ramp=1,
                                            iterations=(("cpu", 1000), ("gpu", 10000)),
                                            options=(("pointer_match", "window"),
                                                     ("attention_sharpness", 2.0), ("match_loss", 1.0),
                                                     ("val_episodes", 200))),
    # not in the paper: one policy per setting family, trained for any count (issue 45): the
    # environment images' count drawn per batch from 5-160, the path's from 5 to all of them
    # (its paths have 17-19 states, so about a third of the batches read all of them)
    "policy-ours@env": PerSetting("ours", "env", options=(("counts", (5, 160)),)),
    "policy-ours@path": PerSetting("ours", "path", options=(("counts", (5, 32)),)),
}


def ours_total_iterations(preset: str) -> dict[str, int]:
    """``{setting: iterations}`` of ``ours`` on ``preset``: its base's (``policy-ours``) plus
    its per-setting fine-tune's, the budget every other policy gets in that setting."""
    base = POLICY_PRESETS[preset].trainer.iterations
    return {r.setting: base + r.finetune_iterations(preset) for r in _OURS.values()}


POLICY_PRESET_OVERRIDES: dict[tuple[str, str], dict[str, Any]] = {
    (k, n): {"iterations": max(ours_total_iterations(n).values())}
    for k in ("learned-action",) for n in POLICY_PRESETS
}
"""Trainer fields a policy kind sets over one preset's, after :data:`POLICY_TRAINER_OVERRIDES`.

The equal-budget rule: within a memory setting every policy trains as many iterations in
total (base + fine-tune) as ``ours``. The baselines that read images (gru,
nearest-neighbor) get ``ours``' base schedule and its per-setting fine-tunes
(:data:`PER_SETTING`), so no override; the nearest neighbor's base therefore trains 6,000
cpu iterations like ``ours``' (it stopped at 2,000 before, when its validation success was
flat from iteration 500, which left it with less training than ``ours`` in every setting).
Learned action execution reads no images, so one model serves every setting: it trains as
long as ``ours`` does in total in the setting where ``ours`` trains longest (base + the
longest fine-tune: 7,500 cpu, 75,000 gpu iterations), never less than ``ours`` anywhere."""

POLICY_KIND_PRESETS: dict[str, dict[str, PolicyTrainConfig]] = {
    f"policy-{k}": {n: _kind_preset(k, n, POLICY_PRESET_OVERRIDES.get((k, n))) for n in POLICY_PRESETS}
    for k in ("ours", "learned-action", "gru", "nearest-neighbor")
}
"""``policy-KIND``'s presets: :data:`POLICY_PRESETS` with the kind's trainer overrides."""

POLICY_PAPER_PRESETS: dict[str, PolicyTrainConfig] = {
    n: replace(POLICY_KIND_PRESETS["policy-ours"][n], **PAPER_POLICY, model_name="policy-ours-paper")
    for n in POLICY_PRESETS
}
"""``policy-ours-paper`` (the base of the ``ours-paper`` row): ``policy-ours``' presets (the
same schedule and data) with :data:`PAPER_POLICY` pinned, so that it stays the paper's
policy whatever options ``policy-ours`` takes on."""

BASE_PRESETS: dict[str, dict[str, PolicyTrainConfig]] = {**POLICY_KIND_PRESETS,
                                                         "policy-ours-paper": POLICY_PAPER_PRESETS}
"""Every all-from-path policy a per-setting policy can start from, by checkpoint name."""


def _baseline(kind: str, r: PerSetting) -> PerSetting:
    """``ours``' recipe ``r`` for the baseline ``kind``: the same references, augmentation,
    learning rate, ramp, iterations and validation episodes, without :data:`OURS_ONLY`."""
    return replace(r, kind=kind, options=tuple((k, v) for k, v in r.options if k not in OURS_ONLY))


def _paper(r: PerSetting) -> PerSetting:
    """``ours``' recipe ``r`` for the paper's policy: the same references, learning rate, ramp,
    iterations and validation episodes from ``policy-ours-paper``, with :data:`PAPER_POLICY`
    (clean observations, none of :data:`OURS_ONLY`)."""
    keep = tuple((k, v) for k, v in r.options if k not in OURS_ONLY and k not in PAPER_POLICY)
    return replace(r, obs_augment="none", base="policy-ours-paper", options=keep)


PER_SETTING: dict[str, PerSetting] = {
    **_OURS,
    **{m.replace("policy-ours@", f"policy-{k}@"): _baseline(k, r) for k in ("gru", "nearest-neighbor")
       for m, r in _OURS.items()},
    **{m.replace("policy-ours@", "policy-ours-paper@"): _paper(r) for m, r in _OURS.items()},
}
"""Shipped per-memory-setting policies by checkpoint name (``policy-KIND@SETTING``, which
``learned.catalog.policy_checkpoint`` prefers for that setting). Each starts from ``init``
(default: its ``base_model`` in the default checkpoint directory). ``ours``' recipes come
first; ``policy-gru@SETTING`` and ``policy-nearest-neighbor@SETTING`` fine-tune the same
recipe from their own base (equal treatment: the same iterations, schedule and data, without
``ours``' pointer options); ``policy-ours-paper@SETTING`` does from ``policy-ours-paper``."""

PER_SETTING_PRESETS: dict[str, dict[str, PolicyTrainConfig]] = {
    m: {n: r.config(m, n) for n in POLICY_PRESETS} for m, r in PER_SETTING.items()
}
"""Each per-setting policy's presets (:meth:`PerSetting.config`)."""


def total_iterations(model: str, preset: str) -> int:
    """Iterations a policy checkpoint has trained on ``preset`` in all: its own run, plus its
    base's for a per-setting policy (what :func:`ours_total_iterations` compares)."""
    r = PER_SETTING.get(model)
    if r is None:
        return BASE_PRESETS[model][preset].run_trainer.iterations
    return BASE_PRESETS[r.base_model][preset].run_trainer.iterations + \
        PER_SETTING_PRESETS[model][preset].run_trainer.iterations


def check_per_setting(cfg: PolicyTrainConfig) -> None:
    """A per-setting policy (``cfg.model_name`` in :data:`PER_SETTING`) trains on its recipe's
    references and augmentation only; TrainingConfigError otherwise."""
    r = PER_SETTING.get(cfg.model_name or "")
    if r is not None and (cfg.references, cfg.augment) != (r.setting, r.obs_augment):
        raise TrainingConfigError(f"{cfg.model_name} trains on {r.setting} references with augment "
                                  f"{r.obs_augment}, not references {cfg.references} augment {cfg.augment}")
