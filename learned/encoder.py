"""Image encoders psi: the paper's shallow strided CNN (its best) and a ResNet-style ablation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from sim.config import check_choice, check_range


@dataclass(frozen=True)
class EncoderConfig:
    """Image encoder settings."""

    kind: str = "shallow"
    """"shallow" (5 strided 3x3 convs, the paper's best) or "resnet" (residual blocks: ablation)."""
    resolution: int = 64
    """Input images are ``resolution x resolution`` RGB."""
    channels: tuple[int, ...] = (32, 32, 64, 64, 64)
    """Output channels of the 5 stages (each halves the resolution)."""
    feature_dim: int = 256
    """Length of the feature vector ``psi(I)``."""
    norm: str = "none"
    """Shallow encoder: "none" (plain conv + ReLU) or "group" (images centred to [-1, 1],
    GroupNorm after every convolution and before the output ReLU). Without it the
    freshly initialized encoder gives nearly the same feature for every image (standard
    deviation across images 3.5e-4 of a norm of 0.47 on 64x64 views), and the policy
    loops never made it image-dependent enough for the signature to matter."""

    def __post_init__(self) -> None:
        check_choice("EncoderConfig", "kind", self.kind, ("shallow", "resnet"))
        check_choice("EncoderConfig", "norm", self.norm, ("none", "group"))
        check_range("EncoderConfig", "resolution", self.resolution, 32, 512, integer=True)
        check_range("EncoderConfig", "feature_dim", self.feature_dim, 8, 8192, integer=True)
        if len(self.channels) != 5 or not all(isinstance(c, int) and c > 0 for c in self.channels):
            raise ValueError(f"EncoderConfig.channels = {self.channels!r} must be 5 positive integers")


def to_tensor(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``(…, H, W, 3)`` uint8 -> ``(…, 3, H, W)`` float32 in [0, 1]."""
    t = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if t.dtype != torch.uint8 or t.shape[-1] != 3:
        raise ValueError(f"to_tensor expects (..., H, W, 3) uint8, got {tuple(t.shape)} {t.dtype}")
    return t.movedim(-1, -3).float().div_(255.0)


class _Res(nn.Module):
    def __init__(self, cin: int, cout: int) -> None:
        super().__init__()
        self.a = nn.Conv2d(cin, cout, 3, stride=2, padding=1)
        self.b = nn.Conv2d(cout, cout, 3, padding=1)
        self.skip = nn.Conv2d(cin, cout, 1, stride=2)
        # The skip convolution reads a contiguous (NCHW) copy: with channels-last input
        # (what ``to_tensor`` gives) torch 2.13's oneDNN backward of a 1x1 stride-2
        # convolution from 3 channels never returns, or corrupts the heap, on AVX2-only CPUs
        # (AMD EPYC here; reproduced outside this code with one nn.Conv2d, batch 8-96).
        self.na, self.nb = nn.GroupNorm(8, cout), nn.GroupNorm(8, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.na(self.a(x)))
        return torch.relu(self.nb(self.b(y)) + self.skip(x.contiguous()))


class Encoder(nn.Module):
    """``psi``: ``(B, 3, H, W)`` -> ``(B, feature_dim)``; also ``spatial(x)`` -> ``(B, C, H/32, W/32)``."""

    def __init__(self, cfg: EncoderConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or EncoderConfig()
        layers: list[nn.Module] = []
        cin = 3
        for c in cfg.channels:
            if cfg.kind == "shallow":
                layers.append(nn.Conv2d(cin, c, 3, stride=2, padding=1))
                if cfg.norm == "group":
                    layers.append(nn.GroupNorm(8 if c % 8 == 0 else 1, c))
                layers.append(nn.ReLU(inplace=True))
            else:
                layers.append(_Res(cin, c))
            cin = c
        self.convs = nn.Sequential(*layers)
        side = cfg.resolution // 32
        self.out_channels = cin
        self.out_side = max(side, 1)
        self.fc = nn.Linear(cin * self.out_side * self.out_side, cfg.feature_dim)
        self.out_norm = nn.LayerNorm(cfg.feature_dim) if cfg.norm == "group" else None

    def spatial(self, x: torch.Tensor) -> torch.Tensor:
        r = self.cfg.resolution
        if x.ndim != 4 or x.shape[1:] != (3, r, r):
            raise ValueError(f"Encoder expects (B, 3, {r}, {r}), got {tuple(x.shape)}")
        if self.cfg.norm == "group":
            x = x * 2.0 - 1.0
        return self.convs(x)

    def forward_with_stages(self, x: torch.Tensor, stages: int) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """``forward(x)`` and the feature maps of the first ``stages`` stages (after their
        ReLU; stage ``k`` is ``(B, channels[k], H / 2^(k+1), W / 2^(k+1))``); shallow only."""
        if self.cfg.kind != "shallow":
            raise ValueError(f"forward_with_stages needs the shallow encoder, not {self.cfg.kind!r}")
        r = self.cfg.resolution
        if x.ndim != 4 or x.shape[1:] != (3, r, r):
            raise ValueError(f"Encoder expects (B, 3, {r}, {r}), got {tuple(x.shape)}")
        if self.cfg.norm == "group":
            x = x * 2.0 - 1.0
        maps = []
        for layer in self.convs:
            x = layer(x)
            if isinstance(layer, nn.ReLU) and len(maps) < stages:
                maps.append(x)
        y = self.fc(x.flatten(1))
        if self.out_norm is not None:
            y = self.out_norm(y)
        return torch.relu(y), maps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.fc(self.spatial(x).flatten(1))
        if self.out_norm is not None:
            y = self.out_norm(y)
        return torch.relu(y)
