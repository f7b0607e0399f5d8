"""Checkpoints: a ``state_dict`` file plus a JSON card that says what produced it.

Files for a checkpoint with stem ``out/mapper``:

* ``out/mapper.pt``: the model's ``state_dict`` (plain ``torch.save``; load with
  ``weights_only=True``);
* ``out/mapper.json``: the card: model name and class, config (plain data), iterations,
  train/val data seeds, validation metrics, wall time, device, git commit, package
  versions, and the size and SHA-256 of every file it names;
* ``out/mapper.state.pt`` (only when an optimizer is given): the training state for an
  exact resume: optimizer, scheduler, iteration, loss history and RNG states (torch CPU
  and CUDA as tensors; numpy ``Generator`` and python ``random`` states as JSON bytes in a
  uint8 tensor, so that ``weights_only=True`` loading accepts them). A state larger than
  :data:`STATE_PART_BYTES` is cut into parts ``out/mapper.state.pt``, ``out/mapper.state-2.pt``,
  ... (each at most that size, so that it can ship in a repository with a per-file limit);
  the card names every part with its size and SHA-256, and the whole file's.

Every file is written atomically (temporary file + ``os.replace``); the card last, so a
crash mid-save leaves either the old checkpoint or a card whose hashes refuse the new
files. :func:`load_checkpoint` refuses, with a one-line :class:`CheckpointError`, a missing
file, a truncated or corrupt one (size or SHA-256 differ from the card, or unpickling
fails), a card whose model name, class or config differ from the code's (the differing
config keys are named), and state_dict key or shape mismatches.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import random
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sim.cache import atomic_write_bytes
from sim.config import json_safe, to_dict

CARD_FORMAT = "navcompare-checkpoint/1"
STATE_PART_BYTES = 8_000_000
"""The largest training-state file; a larger state is written in parts of this size."""


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, or does not match the code. The message is one line."""


# ----------------------------------------------------------------------------- paths
def _stem(path: str | Path) -> Path:
    """``x``, ``x.pt``, ``x.json`` and ``x.state.pt`` all name checkpoint stem ``x``."""
    p = Path(path)
    name = p.name
    for suf in (".state.pt", ".pt", ".json"):
        if name.endswith(suf):
            return p.with_name(name[: -len(suf)])
    return p


def checkpoint_paths(path: str | Path) -> tuple[Path, Path, Path]:
    """``(weights, card, training_state)`` paths of the checkpoint ``path`` names."""
    s = _stem(path)
    return s.with_name(s.name + ".pt"), s.with_name(s.name + ".json"), s.with_name(s.name + ".state.pt")


def state_part_path(path: str | Path, index: int) -> Path:
    """Part ``index`` (from 1) of the training state of checkpoint ``path``: the first is
    ``STEM.state.pt``, the others ``STEM.state-INDEX.pt``."""
    s = _stem(path)
    return s.with_name(f"{s.name}.state.pt" if index == 1 else f"{s.name}.state-{index}.pt")


def _stale_parts(path: str | Path, keep: int) -> list[Path]:
    s = _stem(path)
    out = []
    for p in s.parent.glob(f"{s.name}.state-*.pt"):
        n = p.name[len(s.name) + len(".state-"):-len(".pt")]
        if n.isdigit() and int(n) > keep:
            out.append(p)
    if keep < 1 and state_part_path(path, 1).exists():
        out.append(state_part_path(path, 1))
    return sorted(out)


def write_training_state(path: str | Path, data: bytes, *,
                         part_bytes: int | None = None) -> dict[str, Any]:
    """Write training-state bytes for checkpoint ``path`` (in parts of at most
    ``part_bytes``, default :data:`STATE_PART_BYTES`, each atomically; stale parts of an
    earlier, larger state removed) and return the card's ``training_state`` entry."""
    part_bytes = STATE_PART_BYTES if part_bytes is None else int(part_bytes)
    if part_bytes < 1:
        raise ValueError(f"part_bytes must be >= 1, got {part_bytes}")
    chunks = [data[i:i + part_bytes] for i in range(0, len(data), part_bytes)] or [b""]
    parts = []
    for i, chunk in enumerate(chunks, start=1):
        p = state_part_path(path, i)
        atomic_write_bytes(p, chunk)
        parts.append(_file_entry(p, chunk))
    for p in _stale_parts(path, len(chunks)):
        p.unlink()
    entry = _file_entry(state_part_path(path, 1), data)
    if len(parts) > 1:
        entry["parts"] = parts
    return entry


def read_training_state(path: str | Path, entry: Mapping[str, Any] | None) -> bytes:
    """The training-state bytes of checkpoint ``path`` whose card entry is ``entry``
    (every part and the whole verified against the card)."""
    spath = state_part_path(path, 1)
    if entry is None:
        raise CheckpointError(f"checkpoint card names no training-state file for {spath}")
    parts = entry.get("parts")
    if not parts:
        return _read_verified(spath.parent / entry.get("file", spath.name), entry, "training-state")
    data = b"".join(_read_verified(spath.parent / p["file"], p, "training-state part") for p in parts)
    if len(data) != int(entry["bytes"]) or hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise CheckpointError(f"checkpoint training state {spath} is corrupt: its {len(parts)} parts do "
                              f"not join to the file the card names")
    return data


def copy_training_state(src: str | Path, entry: Mapping[str, Any] | None, dst: str | Path, *,
                        part_bytes: int | None = None) -> dict[str, Any]:
    """Copy the training state of checkpoint ``src`` (card entry ``entry``, verified) to
    checkpoint ``dst``, in parts of at most ``part_bytes``; returns ``dst``'s card entry."""
    return write_training_state(dst, read_training_state(src, entry), part_bytes=part_bytes)


def remove_training_state(path: str | Path) -> None:
    """Delete every training-state file of checkpoint ``path`` (all parts)."""
    for p in _stale_parts(path, 0):
        p.unlink()


def checkpoint_exists(path: str | Path) -> bool:
    w, c, _ = checkpoint_paths(path)
    return w.is_file() and c.is_file()


# ----------------------------------------------------------------------------- config
def plain_config(config: Any) -> Any:
    """A config as plain JSON data: dataclasses via :func:`sim.config.to_dict`, recursively."""
    if config is None:
        return None
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return to_dict(config)
    if isinstance(config, Mapping):
        return {str(k): plain_config(v) for k, v in config.items()}
    if isinstance(config, list | tuple):
        return [plain_config(v) for v in config]
    return json_safe(config)


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        if not d and prefix:
            out[prefix] = {}
        return out
    return {prefix or "<config>": d}


def config_defaults(config: Any) -> Any:
    """The defaults of a config's class as plain data (``type(config)()``), or ``None`` when
    ``config`` is no dataclass or its class has a field without a default."""
    if not (dataclasses.is_dataclass(config) and not isinstance(config, type)):
        return None
    try:
        return plain_config(type(config)())
    except TypeError:
        return None


def config_diff(card: Any, code: Any, *, new_fields_ok: bool = False,
                defaults: Any = None) -> list[str]:
    """Dotted keys where two plain configs differ (missing on either side included).
    ``new_fields_ok``: a key the card lacks is no difference (a field added to the code
    after the checkpoint was written; the caller built ``code`` from the card, so the
    field has its default, the behaviour the checkpoint was trained with).
    ``defaults``: the code config's class defaults (:func:`config_defaults`); a key the card
    lacks is no difference when the code's value is that default (a field added later,
    at the value that keeps the old behaviour), so an old run can be resumed."""
    a, b = _flatten(plain_config(card)), _flatten(plain_config(code))
    d = _flatten(plain_config(defaults)) if defaults is not None else {}
    diffs = []
    for k in sorted(set(a) | set(b)):
        if k not in a and (new_fields_ok or (k in d and k in b and d[k] == b[k])):
            continue
        if k not in a:
            diffs.append(f"{k} (missing in checkpoint, code has {b[k]!r})")
        elif k not in b:
            diffs.append(f"{k} (checkpoint has {a[k]!r}, missing in code)")
        elif a[k] != b[k]:
            diffs.append(f"{k} (checkpoint {a[k]!r} vs code {b[k]!r})")
    return diffs


# ----------------------------------------------------------------------------- RNG states
def capture_rng_state(generators: Mapping[str, np.random.Generator] | None = None) -> dict[str, Any]:
    """The torch (CPU and CUDA), python ``random`` and given numpy generators' states."""
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "python": random.getstate(),
        "numpy": {k: g.bit_generator.state for k, g in (generators or {}).items()},
    }


def restore_rng_state(state: Mapping[str, Any],
                      generators: Mapping[str, np.random.Generator] | None = None) -> None:
    """Inverse of :func:`capture_rng_state` (numpy generators are restored in place)."""
    torch.set_rng_state(state["torch"])
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    for k, g in (generators or {}).items():
        if k not in state["numpy"]:
            raise CheckpointError(f"training state has no RNG state for generator {k!r}")
        g.bit_generator.state = state["numpy"][k]


def _rng_to_tensors(state: Mapping[str, Any]) -> dict[str, Any]:
    blob = json.dumps({"python": state.get("python"), "numpy": state.get("numpy", {})}).encode()
    return {"torch": state["torch"], "cuda": list(state.get("cuda", [])),
            "json": torch.frombuffer(bytearray(blob), dtype=torch.uint8)}


def _rng_from_tensors(t: Mapping[str, Any]) -> dict[str, Any]:
    extra = json.loads(bytes(t["json"].numpy().tobytes()).decode())
    return {"torch": t["torch"], "cuda": list(t["cuda"]), **extra}


# ----------------------------------------------------------------------------- save
def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _file_entry(path: Path, data: bytes) -> dict[str, Any]:
    return {"file": path.name, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def save_checkpoint(
    path_stem: str | Path,
    model: nn.Module,
    *,
    name: str,
    config: Any,
    iterations: int,
    seeds: Mapping[str, Any] | None,
    metrics: Mapping[str, Any] | None,
    wall_time_s: float,
    device: str | torch.device,
    optimizer: torch.optim.Optimizer | None = None,
    scheduler: Any = None,
    rng_state: Mapping[str, Any] | None = None,
    history: list[float] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``<stem>.pt`` (state_dict), ``<stem>.json`` (card) and, with ``optimizer``,
    ``<stem>.state.pt`` (training state); returns ``(weights_path, card_path)``.

    ``config``: the model's config (a dataclass or plain data); ``seeds``: e.g.
    ``{"train": [...], "val": [...], "trainer": 0}``; ``rng_state``: from
    :func:`capture_rng_state`; ``history``: per-iteration losses so far; ``extra``: more
    card fields (e.g. the trainer config).
    """
    from sim.provenance import git_commit, versions

    wpath, cpath, _ = checkpoint_paths(path_stem)
    sd = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    wbytes = _torch_bytes(sd)
    atomic_write_bytes(wpath, wbytes)
    state_entry = None
    if optimizer is not None:
        st: dict[str, Any] = {
            "iteration": int(iterations),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict() if scheduler is not None else None,
            "history": torch.tensor(list(history or []), dtype=torch.float64),
            "rng": _rng_to_tensors(rng_state) if rng_state is not None else None,
        }
        state_entry = write_training_state(path_stem, _torch_bytes(st))
    else:
        remove_training_state(path_stem)  # a stale training state would not match these weights
    card = {
        "format": CARD_FORMAT,
        "name": str(name),
        "model_class": f"{type(model).__module__}.{type(model).__qualname__}",
        "config": plain_config(config),
        "iterations": int(iterations),
        "seeds": json_safe(dict(seeds or {})),
        "metrics": json_safe(dict(metrics or {})),
        "wall_time_s": float(wall_time_s),
        "device": str(device),
        "git_commit": git_commit(),
        "versions": versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "weights": _file_entry(wpath, wbytes),
        "training_state": state_entry,
        **json_safe(dict(extra or {})),
    }
    atomic_write_bytes(cpath, (json.dumps(card, indent=2, sort_keys=False) + "\n").encode())
    return wpath, cpath


# ----------------------------------------------------------------------------- load
def read_card(path: str | Path) -> dict[str, Any]:
    """The JSON card of a checkpoint (refused with :class:`CheckpointError` if missing/corrupt)."""
    _, cpath, _ = checkpoint_paths(path)
    if not cpath.is_file():
        raise CheckpointError(f"checkpoint card {cpath} is missing")
    try:
        card = json.loads(cpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint card {cpath} is corrupt (not valid JSON: {e})") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise CheckpointError(f"checkpoint card {cpath} is not a {CARD_FORMAT} card")
    return card


def _read_verified(path: Path, entry: Mapping[str, Any] | None, what: str) -> bytes:
    if entry is None:
        raise CheckpointError(f"checkpoint card names no {what} file for {path}")
    if not path.is_file():
        raise CheckpointError(f"checkpoint {what} file {path} is missing")
    data = path.read_bytes()
    if len(data) != int(entry["bytes"]):
        raise CheckpointError(f"checkpoint {what} file {path} is truncated or corrupt: {len(data)} bytes, "
                              f"the card says {entry['bytes']}")
    sha = hashlib.sha256(data).hexdigest()
    if sha != entry["sha256"]:
        raise CheckpointError(f"checkpoint {what} file {path} is corrupt: sha256 {sha[:12]}... does not "
                              f"match the card's {str(entry['sha256'])[:12]}...")
    return data


def _torch_load(data: bytes, path: Path, what: str) -> Any:
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - unpickling errors come in many types
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise CheckpointError(f"checkpoint {what} file {path} cannot be unpickled "
                              f"({type(e).__name__}: {msg})") from None


def _check_state_dict(sd: Any, model: nn.Module, path: Path) -> None:
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"checkpoint weights file {path} does not hold a state_dict of tensors")
    want = model.state_dict()
    missing = [k for k in want if k not in sd]
    unexpected = [k for k in sd if k not in want]
    shapes = [f"{k} {tuple(sd[k].shape)} vs {tuple(want[k].shape)}"
              for k in want if k in sd and tuple(sd[k].shape) != tuple(want[k].shape)]
    parts = []
    for label, items in (("missing keys", missing), ("unexpected keys", unexpected),
                         ("shape mismatches (checkpoint vs model)", shapes)):
        if items:
            more = f" and {len(items) - 5} more" if len(items) > 5 else ""
            parts.append(f"{label}: {', '.join(items[:5])}{more}")
    if parts:
        raise CheckpointError(f"checkpoint {path} does not fit the model: {'; '.join(parts)}")


def load_checkpoint(
    path: str | Path,
    model_factory_or_model: nn.Module | Callable[[], nn.Module],
    expected_config: Any,
    *,
    name: str | None = None,
    check_class: bool = True,
    new_fields_ok: bool = False,
) -> tuple[nn.Module, dict[str, Any]]:
    """Load a checkpoint into a model; returns ``(model, card)``.
    ``new_fields_ok``: see :func:`config_diff` (for a config rebuilt from the card).

    ``model_factory_or_model``: the model to fill, or a zero-argument callable making it.
    ``expected_config``: the config the code would use (dataclass or plain data); any
    difference from the card's refuses the checkpoint. ``name``: the expected model
    name (checked when given); ``check_class``: also check the model's class.
    """
    wpath, _, _ = checkpoint_paths(path)
    card = read_card(path)
    if name is not None and card.get("name") != name:
        raise CheckpointError(f"checkpoint {wpath} is model {card.get('name')!r}, expected {name!r}")
    model = model_factory_or_model if isinstance(model_factory_or_model, nn.Module) \
        else model_factory_or_model()
    if not isinstance(model, nn.Module):
        raise TypeError(f"model factory returned {type(model).__name__}, not an nn.Module")
    cls = f"{type(model).__module__}.{type(model).__qualname__}"
    if check_class and card.get("model_class") != cls:
        raise CheckpointError(f"checkpoint {wpath} holds a {card.get('model_class')}, "
                              f"the code builds a {cls}")
    diffs = config_diff(card.get("config"), expected_config, new_fields_ok=new_fields_ok,
                        defaults=config_defaults(expected_config))
    if diffs:
        more = f" and {len(diffs) - 6} more" if len(diffs) > 6 else ""
        raise CheckpointError(f"checkpoint {wpath} config differs from the code's at "
                              f"{'; '.join(diffs[:6])}{more}")
    data = _read_verified(wpath, card.get("weights"), "weights")
    sd = _torch_load(data, wpath, "weights")
    _check_state_dict(sd, model, wpath)
    model.load_state_dict(sd)
    return model, card


def load_training_state(
    path: str | Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    expected_config: Any,
    *,
    name: str | None = None,
    generators: Mapping[str, np.random.Generator] | None = None,
    restore_rng: bool = True,
) -> tuple[int, list[float], dict[str, Any]]:
    """Restore model, optimizer, scheduler and (with ``restore_rng``) the torch, python and
    ``generators``' RNG states from a training checkpoint; returns
    ``(iteration, loss history, card)``."""
    model, card = load_checkpoint(path, model, expected_config, name=name)
    _, _, spath = checkpoint_paths(path)
    data = read_training_state(path, card.get("training_state"))
    st = _torch_load(data, spath, "training-state")
    try:
        optimizer.load_state_dict(st["optimizer"])
        if scheduler is not None:
            if st["scheduler"] is None:
                raise CheckpointError(f"training state {spath} has no scheduler state")
            scheduler.load_state_dict(st["scheduler"])
    except (KeyError, ValueError, RuntimeError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"training state {spath} does not fit the optimizer/scheduler: "
                              f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    if restore_rng:
        if st.get("rng") is None:
            raise CheckpointError(f"training state {spath} holds no RNG state")
        restore_rng_state(_rng_from_tensors(st["rng"]), generators)
    return int(st["iteration"]), [float(v) for v in st["history"].tolist()], card


__all__ = [
    "CARD_FORMAT", "CheckpointError", "capture_rng_state", "checkpoint_exists", "checkpoint_paths",
    "config_defaults", "config_diff", "load_checkpoint", "load_training_state", "plain_config", "read_card",
    "STATE_PART_BYTES", "copy_training_state", "read_training_state", "remove_training_state",
    "restore_rng_state", "save_checkpoint", "state_part_path", "write_training_state",
]
