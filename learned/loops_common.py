"""What every training loop shares: its device, model seeding and building seeds."""

from __future__ import annotations

import numpy as np
import torch

from sim.splits import resolve_buildings

from .trainer import TrainerConfig


def device_of(tc: TrainerConfig) -> torch.device:
    """The device a run trains on: CUDA for ``cuda``, and for ``auto`` when present."""
    if tc.device == "cuda" or (tc.device == "auto" and torch.cuda.is_available()):
        return torch.device("cuda")
    return torch.device("cpu")


def seed_model_init(tc: TrainerConfig) -> None:
    """Seed torch before a model is built: same preset and seed, same initial weights
    (whatever ran before in the process)."""
    torch.manual_seed(int(tc.seed))


def val_seeds(buildings) -> list[int]:
    """Validation buildings: the val split's first two, or the given buildings (smoke runs)."""
    if buildings is not None:
        return list(buildings)
    return [r.seed for r in resolve_buildings("val", 2)]


def train_seeds(n_buildings: int, buildings) -> list[int]:
    """Train buildings: the train split's first ``n_buildings``, or the given buildings."""
    if buildings is not None:
        return list(buildings)
    return [r.seed for r in resolve_buildings("train", n_buildings)]


def smoke_losses(history: list[float], k: int = 5) -> tuple[float, float]:
    """Mean of the first and last ``k`` losses of a history."""
    h = np.asarray(history, float)
    return float(h[:k].mean()), float(h[-k:].mean())
