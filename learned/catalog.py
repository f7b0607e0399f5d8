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
import math
import os
import re
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from torch import nn

from sim.episodes import SETTING_FAMILIES, parse_setting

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


def left_out(directory: str | Path | None = None) -> dict[str, dict]:
    """The checkpoints the directory's selection file left out (``compare select
    --leave-out-unserved``: fine-tunes its val selection serves at no setting) and that are not
    in the directory now, ``{name: entry}`` (each entry: the weights' SHA-256, bytes and the
    command that trains it back); {} without a file."""
    gone = (read_selection(directory) or {}).get("left_out") or {}
    return {n: e for n, e in gone.items() if not checkpoint_exists(checkpoint_path(n, directory))}


def _decided_candidates(kind: str, setting: str, choice: dict, directory) -> tuple[tuple[Path, str], ...]:
    """The candidates a choice was decided between, as the directory holds them now: ``(stem,
    key)`` pairs; only the base where the choice's fine-tune was left out."""
    base = (base_candidate(kind, setting, directory), "base")
    if (choice.get("fine_tune") or {}).get("name") in left_out(directory):
        return (base,)
    return base, (fine_tune_candidate(kind, setting, directory), "fine_tune")


def stale_selection(directory: str | Path | None = None) -> list[str]:
    """Names of the checkpoints whose weights differ from those the directory's selection file
    was decided on (retrained since, or gone); [] without a file. A fine-tune the file left out
    (:func:`left_out`) is not stale: the base its setting serves is checked instead."""
    doc = read_selection(directory)
    out = set()
    for kind, per in ((doc or {}).get("choices") or {}).items():
        for setting, choice in per.items():
            pair = _decided_candidates(kind, setting, choice, directory)
            if len(pair) == 2 and pair[0][0] == pair[1][0]:
                continue  # one candidate: it is served whatever the file says
            for stem, key in pair:
                if not checkpoint_exists(stem) or (choice.get(key) or {}).get("sha256") != _weights_sha(stem):
                    out.add(stem.name)
    return sorted(out)


IMAGE_FREE_KINDS: tuple[str, ...] = ("learned-action",)
"""Policy kinds that read no reference images: one checkpoint ``policy-KIND`` serves every setting."""


def _family(setting: str) -> tuple[str, int | None]:
    try:
        return parse_setting(setting)
    except ValueError as e:
        raise CheckpointError(str(e)) from None


def _nearest_env(kind: str, n: int, directory: str | Path | None) -> Path | None:
    """The per-count environment policy ``policy-KIND@M-from-env`` with M nearest ``n`` (in
    ratio; a tie goes to the larger M), or None without any."""
    counts = []
    for p in checkpoint_dir(directory).glob(f"policy-{kind}@*-from-env.json"):
        m = re.fullmatch(rf"policy-{re.escape(kind)}@([0-9]+)-from-env", p.stem)
        if m and checkpoint_exists(p.with_suffix("")):
            counts.append(int(m.group(1)))
    if not counts:
        return None
    best = min(counts, key=lambda m: (abs(math.log(m / n)), -m))
    return checkpoint_path(f"policy-{kind}@{best}-from-env", directory)


def base_candidate(kind: str, setting: str, directory: str | Path | None = None) -> Path:
    """The base a setting's own fine-tune ``policy-KIND@SETTING`` is weighed against, always of
    the setting's family: ``policy-KIND`` (trained on all-from-path) for the path family;
    for the environment family its family model ``policy-KIND@env`` (trained for any count),
    else the per-count ``policy-KIND@M-from-env`` with M nearest N; ``policy-KIND@env``
    (missing) when the directory has no environment policy of the kind at all."""
    family, n = _family(setting)
    if family == "path":
        return checkpoint_path(f"policy-{kind}", directory)
    fam = checkpoint_path(f"policy-{kind}@env", directory)
    if checkpoint_exists(fam):
        return fam
    return _nearest_env(kind, int(n), directory) or fam


def fine_tune_candidate(kind: str, setting: str, directory: str | Path | None = None) -> Path:
    """The per-count candidate a setting's :func:`base_candidate` is weighed against: its own
    fine-tune ``policy-KIND@SETTING``; for an environment count without one, the per-count
    ``policy-KIND@M-from-env`` with M nearest N (trained for another count); the setting's own
    name (missing) where neither exists. Never a model of the other setting family."""
    own = checkpoint_path(f"policy-{kind}@{setting}", directory)
    if checkpoint_exists(own):
        return own
    family, n = _family(setting)
    if family == "env":
        return _nearest_env(kind, int(n), directory) or own
    return own


def policy_checkpoint(kind: str, setting: str | None = None, directory: str | Path | None = None,
                      selection: str = "val") -> Path:
    """The policy checkpoint for ``kind`` (ours, gru, ...) in ``setting``, never one of the other
    setting family (:func:`sim.episodes.setting_family`): the setting's own fine-tune
    (:func:`fine_tune_candidate`: ``policy-KIND@SETTING``, or for an environment count without
    one the per-count model of the nearest count) or its :func:`base_candidate`, picked by
    ``selection`` (one of :data:`SELECTIONS`). A path setting without its own fine-tune is
    served by the path family model ``policy-KIND@path`` if there is one, else ``policy-KIND``;
    an environment setting without any per-count model by its base candidate. Under ``val`` the
    directory's selection file decides where it has a choice; where it is silent an environment
    setting serves its family model if there is one (what sweeps over N use), a path setting
    its fine-tune. A choice decided on other weights than the files now in the
    directory raises a one-line CheckpointError (run ``compare select`` again). Where the file
    left the setting's fine-tune out (:func:`left_out`), both ``val`` and ``fine-tune`` serve
    the base the file chose (``compare run`` records it in config.json). An image-free kind
    (:data:`IMAGE_FREE_KINDS`) is always its ``policy-KIND``."""
    if selection not in SELECTIONS:
        raise CheckpointError(f"checkpoint selection {selection!r} is not one of {', '.join(SELECTIONS)}")
    plain = checkpoint_path(f"policy-{kind}", directory)
    if setting is None or kind in IMAGE_FREE_KINDS:
        return plain
    family, _ = _family(setting)
    base = base_candidate(kind, setting, directory)
    if selection == "base":
        return base
    choice = ((read_selection(directory) or {}).get("choices") or {}).get(kind, {}).get(setting)
    gone = left_out(directory)
    rejected = ((choice or {}).get("fine_tune") or {}).get("name")
    if rejected in gone:  # the selection left this setting's fine-tune out: it served the base
        if selection == "fine-tune":  # like any missing fine-tune: the base serves
            return base
        if choice.get("serve") != "base":
            raise CheckpointError(f"{selection_path(directory)} serves {rejected} at {setting} but left it "
                                  f"out; run `compare select` again")
        _check_decided(kind, setting, choice, ((base, "base"),), directory)
        return base
    tuned = fine_tune_candidate(kind, setting, directory)
    if not checkpoint_exists(tuned):
        fam = checkpoint_path(f"policy-{kind}@path", directory)
        return fam if family == "path" and checkpoint_exists(fam) else base
    if selection == "fine-tune" or base == tuned:  # base == tuned: one candidate, nothing chosen
        return tuned
    if choice is None:
        return base if family == "env" and base.name == f"policy-{kind}@env" and checkpoint_exists(base) \
            else tuned
    _check_decided(kind, setting, choice, ((base, "base"), (tuned, "fine_tune")), directory)
    return base if choice["serve"] == "base" else tuned


def start_view_calibration(kind: str, setting: str | None, directory: str | Path | None = None,
                           selection: str = "val", sensing: str = "ideal") -> bool:
    """Whether ``kind``'s row in ``setting`` runs behind its start-view calibration: as the
    directory's selection file decided on val for the candidate it serves (``choices.KIND.
    SETTING.calibration.serve``: ``on`` or ``off``), when the file was decided under the run's
    ``sensing`` mode (its ``sensing`` field; ideal where it has none). On wherever the file is
    silent, was decided under the other mode, or another ``selection`` than ``val`` picks the
    checkpoint. A choice decided on other weights raises as :func:`policy_checkpoint` does."""
    if selection != "val" or setting is None:
        return True
    doc = read_selection(directory) or {}
    if doc.get("sensing", "ideal") != sensing:
        return True
    choice = (doc.get("choices") or {}).get(kind, {}).get(setting) or {}
    cal = choice.get("calibration")
    if cal is None:
        return True
    if cal.get("serve") not in ("on", "off"):
        raise CheckpointError(f"{selection_path(directory)}: {kind} at {setting}: calibration.serve "
                              f"{cal.get('serve')!r} is not on or off")
    policy_checkpoint(kind, setting, directory, selection)  # the weights it was decided on
    return cal["serve"] == "on"


def pointer_window(kind: str, setting: str | None, directory: str | Path | None = None,
                   selection: str = "val", sensing: str = "ideal") -> int | None:
    """How many entries ahead ``kind``'s matched pointer may move in ``setting``, as the
    directory's selection file decided on val for the candidate it serves (``choices.KIND.
    SETTING.window.ahead``) under the run's ``sensing`` mode; None (the card's window) wherever
    the file is silent, was decided under the other mode, or another ``selection`` than ``val``
    picks the checkpoint. A choice decided on other weights raises as :func:`policy_checkpoint`
    does."""
    if selection != "val" or setting is None:
        return None
    doc = read_selection(directory) or {}
    if doc.get("sensing", "ideal") != sensing:
        return None
    win = ((doc.get("choices") or {}).get(kind, {}).get(setting) or {}).get("window")
    if win is None or win.get("ahead") is None:
        return None
    ahead = win["ahead"]
    if not isinstance(ahead, int) or not 1 <= ahead <= 64:
        raise CheckpointError(f"{selection_path(directory)}: {kind} at {setting}: window.ahead {ahead!r} is "
                              f"not a whole number in [1, 64]")
    policy_checkpoint(kind, setting, directory, selection)  # the weights it was decided on
    return ahead


def _check_decided(kind: str, setting: str, choice: dict, pairs, directory) -> None:
    """Raise a one-line CheckpointError where a candidate's weights are not those ``choice`` was
    decided on."""
    for stem, key in pairs:
        decided = (choice.get(key) or {}).get("sha256")
        if checkpoint_exists(stem) and decided != _weights_sha(stem):
            raise CheckpointError(f"{selection_path(directory)} chose between {kind}'s base and fine-tune "
                                  f"at {setting} on other weights of {stem.name}; run `compare select` "
                                  f"again or pass --checkpoint-selection fine-tune")


def trained_references(card: dict) -> tuple[str, tuple[int, int] | None]:
    """``(family, counts)`` a policy card was trained on: ``("path", None)`` for all the path's
    images, ``("env", (40, 40))`` for 40-from-env, ``("env", (5, 160))`` for an env family model."""
    seeds = card.get("seeds") or {}
    ref = str(seeds.get("reference_setting") or "all-from-path")
    if ref in SETTING_FAMILIES:
        lo, hi = seeds.get("reference_counts") or (1, 10**6)
        return ref, (int(lo), int(hi))
    family, n = parse_setting(ref)
    return family, None if n is None else (n, n)


def served_note(kind: str, setting: str, stem: Path) -> str | None:
    """One line when ``stem`` (what ``kind`` runs at ``setting``) was trained for another image
    count or family than ``setting``'s, else None (an image-free kind: None)."""
    if kind in IMAGE_FREE_KINDS:
        return None
    family, n = _family(setting)
    got, counts = trained_references(read_card(stem))
    trained = "all the path's images" if counts is None else (
        f"{counts[0]}-from-{got}" if counts[0] == counts[1] else f"{counts[0]}-{counts[1]} {got} images")
    if got != family:
        return f"{kind} at {setting} runs {stem.name}, trained on {trained} (the other setting family)"
    inside = counts is None and n is None or (counts is not None and n is not None
                                             and counts[0] <= n <= counts[1])
    if inside:
        return None
    return f"{kind} at {setting} runs {stem.name}, trained on {trained}"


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
