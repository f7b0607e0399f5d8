"""Small tensor helpers shared by the training loops and the evaluation metrics."""

from __future__ import annotations

from typing import Any

import torch


def to_device(x: Any, dev: torch.device | str) -> torch.Tensor:
    """``x`` (numpy or tensor) as a tensor on ``dev`` (its dtype kept)."""
    return torch.as_tensor(x).to(dev)


def float_images(x: Any, dev: torch.device | str) -> torch.Tensor:
    """``(..., R, R, 3)`` uint8 -> ``(..., 3, R, R)`` float in [0, 1] on ``dev``."""
    return to_device(x, dev).movedim(-1, -3).float().div_(255.0)


def batch_images(batch, dev) -> torch.Tensor:
    """A batch's ``images`` ``(B, N, R, R, 3)`` uint8 -> ``(B, N, 3, R, R)`` float on ``dev``."""
    return float_images(batch["images"], dev)
