"""Validation helpers shared by every component config.

Every config in the suite is a frozen dataclass whose ``__post_init__`` calls
:func:`check_range` / :func:`check_choice`, so a bad value fails at
construction with a one-line message that names the field and what is allowed.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any


class ConfigError(ValueError):
    """A config value is outside what is allowed. The message is one line."""


def check_range(
    owner: str, field: str, value: float, lo: float, hi: float, *, integer: bool = False
) -> None:
    """Raise :class:`ConfigError` unless ``lo <= value <= hi`` (and integral if asked)."""
    ok_type = isinstance(value, int) if integer else isinstance(value, int | float)
    if isinstance(value, bool) or not ok_type:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{owner}.{field} = {value!r} must be {kind} in [{lo}, {hi}]")
    if not (lo <= value <= hi):
        raise ConfigError(f"{owner}.{field} = {value!r} is out of range [{lo}, {hi}]")


def check_pair(owner: str, field: str, value: tuple, lo: float, hi: float) -> None:
    """Raise unless ``value`` is ``(a, b)`` with ``lo <= a <= b <= hi``."""
    if (
        not isinstance(value, tuple | list)
        or len(value) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not (lo <= value[0] <= value[1] <= hi)
    ):
        raise ConfigError(
            f"{owner}.{field} = {value!r} must be a pair (a, b) with {lo} <= a <= b <= {hi}"
        )


def check_choice(owner: str, field: str, value: Any, allowed: Iterable[Any]) -> None:
    """Raise :class:`ConfigError` unless ``value`` is one of ``allowed``."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise ConfigError(
            f"{owner}.{field} = {value!r} is not allowed; choose one of {', '.join(map(str, allowed))}"
        )


def to_dict(cfg: Any) -> dict:
    """A config dataclass as plain JSON-safe data (tuples become lists)."""
    return json_safe(dataclasses.asdict(cfg))


def json_safe(obj: Any) -> Any:
    """Recursively convert tuples, numpy scalars and arrays to JSON-safe Python types."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
