"""The training loops of the learned models, by model name, with their typed configs.

:data:`LOOPS` is one table: model name -> ``(config class, presets, train function)``.
A train function is ``train_<loop>(config, out_dir, *, resume=True, buildings=None,
cache=None[, episodes=None])``: it builds the model and its on-the-fly simulator data,
trains with :class:`learned.trainer.Trainer` (Adam, step LR drops, TensorBoard, exact
resume) and writes ``out_dir/final.pt`` with its JSON card, which records the resolved
training config (``training_config``). :func:`configure` gives a preset with overrides,
:func:`train` runs a model on one.

The loops live in :mod:`learned.loops_mapper`, :mod:`learned.loops_policy` and
:mod:`learned.loops_localization`, their configs and presets in :mod:`learned.configs`,
the models in :mod:`learned.models`; their public names are importable from here.
"""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from .configs import (
    AUX_LOSS_WEIGHT,
    FREE_SPACE_PRESETS,
    LOCALIZATION_PRESETS,
    LOCALIZATION_SYNTHESIZER,
    MAP_PLAN_PAPER_PRESETS,
    MAP_PLAN_PRESETS,
    MAX_VAL_EPISODES,
    PER_SETTING,
    PER_SETTING_PRESETS,
    POLICY_KIND_PRESETS,
    POLICY_PAPER_PRESETS,
    POLICY_PRESETS,
    SELECT,
    FinetuneConfig,
    FreeSpaceTrainConfig,
    LocalizationTrainConfig,
    MapPlanTrainConfig,
    PerSetting,
    PolicyTrainConfig,
    TrainingConfigError,
)
from .evaluation import localization_val_ap, localization_val_aps, localization_val_counts
from .loops_common import smoke_losses, val_seeds
from .loops_localization import LocalizationBatcher, localization_val_batcher, train_synthesizer_localization
from .loops_mapper import train_mapper_free_space, train_mapper_planner
from .loops_policy import VAL_CHUNK, policy_trainer, train_policy, training_signature
from .models import (
    POLICY_KINDS,
    FreeSpaceModel,
    LocalizationModel,
    LocalizationModelConfig,
    MapPlanConfig,
    MapPlanModel,
    PolicyModel,
    PolicyModelConfig,
)
from .trainer import Trainer

LOOPS: dict[str, tuple[type, dict[str, Any], Any]] = {
    "mapper-free-space": (FreeSpaceTrainConfig, FREE_SPACE_PRESETS, train_mapper_free_space),
    "mapper-planner": (MapPlanTrainConfig, MAP_PLAN_PRESETS, train_mapper_planner),
    "mapper-planner-paper": (MapPlanTrainConfig, MAP_PLAN_PAPER_PRESETS, train_mapper_planner),
    "policy-ours": (PolicyTrainConfig, POLICY_KIND_PRESETS["policy-ours"], train_policy),
    "policy-ours-paper": (PolicyTrainConfig, POLICY_PAPER_PRESETS, train_policy),
    "policy-learned-action": (PolicyTrainConfig, POLICY_KIND_PRESETS["policy-learned-action"], train_policy),
    "policy-gru": (PolicyTrainConfig, POLICY_KIND_PRESETS["policy-gru"], train_policy),
    "policy-nearest-neighbor": (PolicyTrainConfig, POLICY_KIND_PRESETS["policy-nearest-neighbor"],
                                train_policy),
    # the per-setting policies (policy-KIND@SETTING), each on its recipe's presets
    **{m: (PolicyTrainConfig, PER_SETTING_PRESETS[m], train_policy) for m in PER_SETTING},
    "synthesizer-localization": (LocalizationTrainConfig, LOCALIZATION_PRESETS,
                                 train_synthesizer_localization),
}
"""Every model ``compare train`` knows: ``(config class, presets, train function)``."""

MODELS: tuple[str, ...] = tuple(LOOPS)

PRESETS: dict[str, dict[str, Any]] = {m: presets for m, (_, presets, _) in LOOPS.items()}
"""Every model's presets by name."""


def preset(model: str, name: str):
    """The named preset (a training config) of ``model``; ValueError naming the allowed values
    otherwise."""
    if model not in LOOPS:
        raise ValueError(f"unknown model {model!r}; choose one of {', '.join(LOOPS)}")
    presets = LOOPS[model][1]
    if name not in presets:
        raise ValueError(f"unknown preset {name!r} for {model}; choose one of {', '.join(presets)}")
    return presets[name]


def configure(model: str, name: str, **overrides: Any):
    """``model``'s preset ``name`` with ``overrides`` (config fields; ``iterations`` sets
    ``trainer.iterations`` where the config has no ``iterations`` of its own; a ``None``
    override keeps the preset's value). TrainingConfigError for a bad value, ValueError for
    an unknown field."""
    cfg = preset(model, name)
    given = {k: v for k, v in overrides.items() if v is not None}
    names = {f.name for f in fields(cfg)}
    if "iterations" in given and "iterations" not in names:
        given["trainer"] = replace(given.get("trainer", cfg.trainer), iterations=int(given.pop("iterations")))
    unknown = sorted(set(given) - names)
    if unknown:
        raise ValueError(f"{model} has no option(s) {', '.join(unknown)}; its options: "
                         f"{', '.join(sorted(names))}")
    return replace(cfg, **given)


def train(model: str, name: str, out_dir: str | Path, *, resume: bool = True, buildings=None, cache=None,
          episodes=None, **overrides: Any) -> tuple[list[float], Trainer]:
    """Train ``model`` on ``configure(model, name, **overrides)``; ``episodes``: for the
    policies and localization (their training episodes)."""
    cfg = configure(model, name, **overrides)
    fn = LOOPS[model][2]
    kw = {} if episodes is None else {"episodes": episodes}
    return fn(cfg, out_dir, resume=resume, buildings=buildings, cache=cache, **kw)


def trainer_config(model: str, name: str, iterations: int | None = None):
    """The trainer config ``compare train MODEL --preset NAME [--iterations N]`` trains with."""
    return configure(model, name, iterations=iterations).run_trainer


__all__ = [
    "AUX_LOSS_WEIGHT", "FREE_SPACE_PRESETS", "LOCALIZATION_PRESETS", "LOCALIZATION_SYNTHESIZER", "LOOPS",
    "MAP_PLAN_PAPER_PRESETS", "MAP_PLAN_PRESETS", "MAX_VAL_EPISODES", "MODELS", "PER_SETTING",
    "PER_SETTING_PRESETS", "POLICY_KINDS", "POLICY_KIND_PRESETS", "POLICY_PAPER_PRESETS", "POLICY_PRESETS",
    "PRESETS", "SELECT", "VAL_CHUNK", "FinetuneConfig",
    "FreeSpaceModel", "FreeSpaceTrainConfig", "LocalizationBatcher", "LocalizationModel",
    "LocalizationModelConfig", "LocalizationTrainConfig", "MapPlanConfig", "MapPlanModel",
    "MapPlanTrainConfig",
    "PerSetting", "PolicyModel", "PolicyModelConfig", "PolicyTrainConfig", "TrainingConfigError", "configure",
    "localization_val_ap", "localization_val_aps", "localization_val_batcher", "localization_val_counts",
    "policy_trainer", "preset", "smoke_losses", "train", "train_mapper_free_space", "train_mapper_planner",
    "train_policy", "train_synthesizer_localization", "trainer_config", "training_signature", "val_seeds",
]
_val_seeds = val_seeds  # the name experiments/scripts/localization_val.py imports
