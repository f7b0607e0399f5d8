"""The checkpoint catalog: where the shipped checkpoints live and how a model is rebuilt from
its card.

Checkpoints live in ``checkpoints/`` at the repository root (``NAVCOMPARE_CHECKPOINTS``
or an explicit ``directory`` overrides it) as ``NAME.pt`` + ``NAME.json`` (see
:mod:`learned.checkpoint`). Names: the ``compare train`` model names
(``mapper-planner``, ``mapper-planner-paper``, ``mapper-free-space``,
``synthesizer-localization``, ``policy-ours``, ``policy-ours-paper``,
``policy-learned-action``, ``policy-gru``, ``policy-nearest-neighbor``), and per-memory-setting
policies ``policy-KIND@SETTING`` (``policy-gru@10-from-path``, ...) fine-tuned from the
generic one; :func:`policy_checkpoint` serves one of the two in each setting, as the
directory's :data:`SELECTION_FILE` (decided on val by ``compare select``) says.

A model is rebuilt from the config on its card (so ablations a researcher trained load
too); :func:`learned.checkpoint.load_checkpoint` then verifies the files' sizes and
hashes, the model class and the state-dict keys and shapes, and refuses anything else
with a one-line :class:`~learned.checkpoint.CheckpointError`.
"""

from __future__ import annotations

import json
import os
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from torch import nn

from .checkpoint import CheckpointError, checkpoint_exists, checkpoint_paths, load_checkpoint, read_card
from .encoder import EncoderConfig
from .mapper import MapperConfig
from .models import (
    FreeSpaceModel,
    LocalizationModel,
    LocalizationModelConfig,
    MapPlanConfig,
    MapPlanModel,
    PolicyModel,
    PolicyModelConfig,
)
from .planner import PlannerConfig
from .policy import PolicyConfig
from .synthesizer import SynthesizerConfig

#: Every model the comparison uses, by checkpoint name.
SHIPPED: tuple[str, ...] = (
    "mapper-planner", "mapper-planner-paper", "mapper-free-space", "synthesizer-localization",
    "policy-ours", "policy-ours-paper", "policy-learned-action", "policy-gru", "policy-nearest-neighbor",
    *(f"policy-{k}@{s}" for k in ("ours", "gru", "nearest-neighbor", "ours-paper")
      for s in ("40-from-env", "5-from-path", "10-from-path", "all-from-path")),
    *(f"policy-{k}@env" for k in ("ours", "gru", "nearest-neighbor")),
)
"""A per-setting policy (:data:`learned.configs.PER_SETTING`) comes after the one it is
fine-tuned from (its ``base_model``)."""
REPO_ROOT = Path(__file__).resolve().parent.parent


def checkpoint_dir(directory: str | Path | None = None) -> Path:
    """The checkpoint directory: ``directory``, else ``$NAVCOMPARE_CHECKPOINTS``, else
    ``checkpoints/`` in the repository."""
    if directory is not None:
        return Path(directory)
    env = os.environ.get("NAVCOMPARE_CHECKPOINTS")
    return Path(env) if env else REPO_ROOT / "checkpoints"


def checkpoint_path(name: str, directory: str | Path | None = None) -> Path:
    """The stem of checkpoint ``name`` (no check that it exists)."""
    return checkpoint_dir(directory) / name


def available(directory: str | Path | None = None) -> dict[str, Path]:
    """``{name: stem}`` of the checkpoints present in the directory."""
    d = checkpoint_dir(directory)
    if not d.is_dir():
        return {}
    return {p.stem: d / p.stem for p in sorted(d.glob("*.json")) if checkpoint_exists(d / p.stem)}


SELECTION_FILE = "selection.json"
"""The file in a checkpoint directory that says, per policy kind and memory setting, whether
the base (``policy-KIND``) or the per-setting fine-tune (``policy-KIND@SETTING``) is served;
written by ``compare select`` from validation runs (:mod:`compare.selection`)."""
SELECTIONS: tuple[str, ...] = ("val", "fine-tune", "base")
"""How :func:`policy_checkpoint` picks between a base and its per-setting fine-tune: ``val``
(what the directory's :data:`SELECTION_FILE` decided on val; the fine-tune where it is silent),
``fine-tune`` (the fine-tune whenever it exists) or ``base`` (always the base)."""


def selection_path(directory: str | Path | None = None) -> Path:
    """The selection file of the checkpoint directory (no check that it exists)."""
    return checkpoint_dir(directory) / SELECTION_FILE


def read_selection(directory: str | Path | None = None) -> dict | None:
    """The directory's selection document, or None where it has none; a file that is not a
    selection document raises a one-line CheckpointError."""
    p = selection_path(directory)
    if not p.is_file():
        return None
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise CheckpointError(f"{p}: not a selection file ({e})") from None
    choices = doc.get("choices") if isinstance(doc, dict) else None
    if not isinstance(choices, dict) or not all(
            isinstance(v, dict) and all(isinstance(c, dict) and c.get("serve") in ("base", "fine-tune")
                                        for c in v.values()) for v in choices.values()):
        raise CheckpointError(f"{p}: not a selection file (needs choices.KIND.SETTING.serve = base or "
                              f"fine-tune)")
    return doc


def _weights_sha(stem: Path) -> str | None:
    return (read_card(stem).get("weights") or {}).get("sha256")


def stale_selection(directory: str | Path | None = None) -> list[str]:
    """Names of the checkpoints whose weights differ from those the directory's selection file
    was decided on (retrained since, or gone); [] without a file."""
    doc = read_selection(directory)
    out = set()
    for kind, per in ((doc or {}).get("choices") or {}).items():
        for setting, choice in per.items():
            for name, key in ((f"policy-{kind}", "base"), (f"policy-{kind}@{setting}", "fine_tune")):
                stem = checkpoint_path(name, directory)
                if not checkpoint_exists(stem) or (choice.get(key) or {}).get("sha256") != _weights_sha(stem):
                    out.add(name)
    return sorted(out)


def policy_checkpoint(kind: str, setting: str | None = None, directory: str | Path | None = None,
                      selection: str = "val") -> Path:
    """The policy checkpoint for ``kind`` (ours, gru, ...) in ``setting``: the base
    ``policy-KIND`` or its fine-tune ``policy-KIND@SETTING``, picked by ``selection`` (one of
    :data:`SELECTIONS`). Under ``val`` a choice decided on other weights than the files now in
    the directory raises a one-line CheckpointError (run ``compare select`` again)."""
    if selection not in SELECTIONS:
        raise CheckpointError(f"checkpoint selection {selection!r} is not one of {', '.join(SELECTIONS)}")
    base = checkpoint_path(f"policy-{kind}", directory)
    if setting is None or selection == "base":
        return base
    tuned = checkpoint_path(f"policy-{kind}@{setting}", directory)
    if not checkpoint_exists(tuned):
        return base
    if selection == "fine-tune":
        return tuned
    choice = ((read_selection(directory) or {}).get("choices") or {}).get(kind, {}).get(setting)
    if choice is None:
        return tuned
    for stem, key in ((base, "base"), (tuned, "fine_tune")):
        decided = (choice.get(key) or {}).get("sha256")
        if checkpoint_exists(stem) and decided != _weights_sha(stem):
            raise CheckpointError(f"{selection_path(directory)} chose between {kind}'s base and fine-tune "
                                  f"at {setting} on other weights of {stem.name}; run `compare select` "
                                  f"again or pass --checkpoint-selection fine-tune")
    return base if choice["serve"] == "base" else tuned


# ----------------------------------------------------------------------------- configs from cards
def _tuples(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_tuples(x) for x in v)
    if isinstance(v, dict):
        return {k: _tuples(x) for k, x in v.items()}
    return v


def _build(cls, d: dict, nested: dict[str, Any] | None = None):
    """``cls(**d)`` with nested dataclass fields built by ``nested[name]`` (a class or a
    callable on the dict) and lists as tuples; unknown or missing keys -> ValueError."""
    if not isinstance(d, dict):
        raise ValueError(f"{cls.__name__}: expected an object, got {type(d).__name__}")
    names = {f.name for f in fields(cls)}
    extra = set(d) - names
    if extra:
        raise ValueError(f"{cls.__name__} has no field(s) {', '.join(sorted(extra))}")
    kw = {}
    for k, v in d.items():
        sub = (nested or {}).get(k)
        if sub is not None and v is not None:
            kw[k] = sub(v) if not (isinstance(sub, type) and is_dataclass(sub)) else _build(sub, v)
        else:
            kw[k] = _tuples(v)
    return cls(**kw)


def config_from_card(name: str, config: dict) -> tuple[Any, Any]:
    """``(model_config, model_factory)`` of model ``name`` from its card's ``config``."""
    def mapper(d):
        return _build(MapperConfig, d, {"encoder": EncoderConfig})

    if name == "mapper-free-space":
        cfg = mapper(config)
        return cfg, lambda: FreeSpaceModel(cfg)
    if name in ("mapper-planner", "mapper-planner-paper"):
        cfg = _build(MapPlanConfig, config, {"mapper": mapper, "planner": PlannerConfig})
        return cfg, lambda: MapPlanModel(cfg)
    if name == "synthesizer-localization":
        cfg = _build(LocalizationModelConfig, config, {"encoder": EncoderConfig,
                                                        "synthesizer": SynthesizerConfig})
        return cfg, lambda: LocalizationModel(cfg)
    if name.startswith("policy-"):
        cfg = _build(PolicyModelConfig, config, {"encoder": EncoderConfig, "policy": PolicyConfig,
                                                  "synthesizer": SynthesizerConfig})
        return cfg, lambda: PolicyModel(cfg)
    raise CheckpointError(f"unknown model {name!r} on the card; known: {', '.join(SHIPPED)}")


def load_model(path: str | Path, *, name: str | None = None, device: str = "cpu") -> tuple[nn.Module, dict]:
    """Load the checkpoint at ``path`` (a stem, ``.pt`` or ``.json``) into the model its card
    describes, in eval mode; ``name``: the expected model name (a policy name matches
    ``policy-KIND``). Returns ``(model, card)``; one-line CheckpointError otherwise."""
    wpath, cpath, _ = checkpoint_paths(path)
    if not cpath.is_file() or not wpath.is_file():
        raise CheckpointError(f"checkpoint {wpath} is missing (its card {cpath.name} and weights "
                              f"{wpath.name} are both needed); train it with `make checkpoints`")
    card = read_card(path)
    cname = str(card.get("name"))
    if name is not None and cname != name and not cname.startswith(f"{name}@"):
        raise CheckpointError(f"checkpoint {wpath} is model {cname!r}, expected {name!r}")
    try:
        cfg, factory = config_from_card(cname, card.get("config") or {})
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {wpath}: its config does not fit the code ({e})") from None
    model, card = load_checkpoint(path, factory, cfg, name=cname, new_fields_ok=True)
    return model.to(device).eval(), card
