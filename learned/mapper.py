"""The learned mapper M of Gupta et al. 2017 (Sec. 3.1):

    m_ego_i  = phi(g(psi(I_i)))                      egocentric top view per image
    m_allo_i = T(m_ego_i, theta_i)                   spatial transformer, by the image pose
    m        = U(Sigma_m(m_allo_1, ..., m_allo_N))   confidence-weighted average, then up-convs

Frames (see :mod:`learned`):

* **Egocentric map** ``(P, C, E, E)``, cell ``ego_cell_m``. The camera sits at the
  centre of the bottom-centre cell ``(0, E // 2)`` and looks along **+row**. Ego cell
  ``(r, c)`` has its centre at ``forward = r * ego_cell_m`` and
  ``right = (c - E // 2) * ego_cell_m`` in the robot frame (``forward`` along the yaw
  direction, ``right`` 90 deg clockwise of it). So for yaw = pi/2 (facing +y) the ego
  map is an unrotated crop of the allocentric map (rows along +y, columns along +x);
  other yaws are pure rotations (never a reflection). With the robot on a cell centre
  and ``ego_cell_m = cell_m``, every ego cell centre lands on an allocentric cell centre
  for the 4 lattice yaws.
* **Allocentric map** ``(B, C, M, M)``, cell ``cell_m``, centred on the episode-local
  origin: cell ``(row, col)`` centre at ``x = (col + 0.5) * cell_m - M * cell_m / 2``,
  ``y = (row + 0.5) * cell_m - M * cell_m / 2``. The images are fused on a coarser
  grid of ``M / upsample`` cells of ``cell_m * upsample`` (same extent) and ``U``
  upsamples to ``M``; a coarse cell ``i`` covers fine cells ``upsample * i + k``.

Lattice nodes fall on cell centres only if the local origin sits on a cell corner
(for an even ``M``: origin = a node's position - ``cell_m / 2`` in x and y); whoever
defines the episode-local frame chooses that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sim.config import ConfigError, check_choice, check_range
from sim.types import MapOutput, RegisteredImages

from .encoder import Encoder, EncoderConfig, to_tensor


@dataclass(frozen=True)
class MapperConfig:
    """Learned mapper settings (defaults: a 16 m x 16 m map of 40 cells of 0.4 m)."""

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """psi, the image encoder."""
    ego_size: int = 16
    """E: the egocentric map is E x E cells (a multiple of 4: phi upsamples E/4 by 4)."""
    ego_cell_m: float = 0.4
    """Egocentric cell size (metres); the ego map covers E * ego_cell_m ahead and across."""
    ego_hidden: int = 64
    """Channels of g's output (an E/4 x E/4 top view) that phi upsamples."""
    map_size: int = 40
    """M: the output allocentric map is M x M cells."""
    cell_m: float = 0.4
    """Output allocentric cell size (metres); 0.4 = one lattice step."""
    upsample: int = 2
    """U upsamples by this factor: images are fused on an (M / upsample)^2 grid (1, 2 or 4)."""
    channels: int = 32
    """C: feature channels of the egocentric and allocentric maps."""
    free_space_head: bool = True
    """Build the free-space head (free_space_logits) for the mapper-alone experiment."""
    fuse_blocks: int = 0
    """Residual blocks (two 3 x 3 convolutions each, pre-activation) on the fused map before
    ``U`` (not in the paper; 0, the default, is the paper's mapper). They let the map reason
    over neighbouring cells (a block widens the view by 2 fused cells each way), where the
    paper's ``U`` only upsamples. Each block's last convolution starts at zero, so an
    untrained block is the identity."""
    chunk: int = 64
    """Images encoded and placed per chunk (bounds memory for large N)."""

    def __post_init__(self) -> None:
        o = "MapperConfig"
        if not isinstance(self.encoder, EncoderConfig):
            raise ConfigError(f"{o}.encoder must be an EncoderConfig, got {type(self.encoder).__name__}")
        check_range(o, "ego_size", self.ego_size, 4, 128, integer=True)
        if self.ego_size % 4:
            raise ConfigError(f"{o}.ego_size = {self.ego_size} must be a multiple of 4")
        check_range(o, "ego_cell_m", self.ego_cell_m, 0.01, 10.0)
        check_range(o, "ego_hidden", self.ego_hidden, 1, 1024, integer=True)
        check_range(o, "map_size", self.map_size, 4, 512, integer=True)
        check_range(o, "cell_m", self.cell_m, 0.01, 10.0)
        check_choice(o, "upsample", self.upsample, (1, 2, 4))
        if self.map_size % self.upsample:
            raise ConfigError(
                f"{o}.map_size = {self.map_size} must be a multiple of upsample = {self.upsample}"
            )
        check_range(o, "channels", self.channels, 1, 1024, integer=True)
        if not isinstance(self.free_space_head, bool):
            raise ConfigError(f"{o}.free_space_head = {self.free_space_head!r} must be a bool")
        check_range(o, "chunk", self.chunk, 1, 100_000, integer=True)
        check_range(o, "fuse_blocks", self.fuse_blocks, 0, 64, integer=True)

    @property
    def fuse_size(self) -> int:
        """Side of the grid the images are fused on (cells)."""
        return self.map_size // self.upsample

    @property
    def fuse_cell_m(self) -> float:
        return self.cell_m * self.upsample

    @property
    def extent_m(self) -> float:
        """Side of the mapped square (metres), centred on the local origin."""
        return self.map_size * self.cell_m


def allo_from_ego_theta(
    poses: torch.Tensor, map_size: int, cell_m: float, ego_size: int, ego_cell_m: float
) -> torch.Tensor:
    """``(P, 2, 3)`` affine matrices for :func:`F.affine_grid` (align_corners=False):
    normalized allocentric output coordinates -> normalized egocentric input coordinates.

    Derivation: output pixel normalized ``(xn, yn)`` is at local ``(X, Y) = (xn, yn) * M * cell / 2``;
    relative to the pose ``d = (X - px, Y - py)``: ``forward = cos*dx + sin*dy``,
    ``right = sin*dx - cos*dy``; ego column ``c = right / e + E // 2`` and row ``r = forward / e``
    have normalized ``x = (2c + 1) / E - 1``, ``y = (2r + 1) / E - 1``.
    """
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ValueError(f"poses must be (P, 3), got {tuple(poses.shape)}")
    px, py, yaw = poses[:, 0], poses[:, 1], poses[:, 2]
    c, s = torch.cos(yaw), torch.sin(yaw)
    k = 2.0 / (ego_size * ego_cell_m)
    half = map_size * cell_m / 2.0
    bx = (2 * (ego_size // 2) + 1) / ego_size - 1.0
    by = 1.0 / ego_size - 1.0
    row0 = torch.stack([k * s * half, -k * c * half, k * (-s * px + c * py) + bx], dim=-1)
    row1 = torch.stack([k * c * half, k * s * half, -k * (c * px + s * py) + by], dim=-1)
    return torch.stack([row0, row1], dim=1)


def place(
    ego: torch.Tensor,
    poses: torch.Tensor,
    map_size: int,
    cell_m: float,
    ego_cell_m: float | None = None,
) -> torch.Tensor:
    """Spatial transformer T: warp egocentric maps into the allocentric map by their poses.

    ``ego``: ``(P, C, E, E)`` (frame in the module docstring); ``poses``: ``(P, 3)``
    local ``(x, y, yaw)`` of each camera; returns ``(P, C, M, M)`` with ``M = map_size``
    of ``cell_m`` cells (bilinear, zeros outside the ego map). Differentiable in
    ``ego`` and ``poses``. ``ego_cell_m`` defaults to ``cell_m``.
    """
    if ego.ndim != 4 or ego.shape[-1] != ego.shape[-2]:
        raise ValueError(f"ego must be (P, C, E, E), got {tuple(ego.shape)}")
    if poses.shape != (ego.shape[0], 3):
        raise ValueError(f"poses must be ({ego.shape[0]}, 3), got {tuple(poses.shape)}")
    e = cell_m if ego_cell_m is None else ego_cell_m
    theta = allo_from_ego_theta(poses.to(ego.dtype), map_size, cell_m, ego.shape[-1], e)
    grid = F.affine_grid(theta, [ego.shape[0], ego.shape[1], map_size, map_size], align_corners=False)
    return F.grid_sample(ego, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


class ResidualBlock(nn.Module):
    """``x + conv(relu(conv(relu(x))))``, 3 x 3 convolutions, channels kept; the second
    convolution starts at zero (the block starts as the identity)."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, padding=1)
        self.conv2 = nn.Conv2d(channels, channels, 3, padding=1)
        nn.init.zeros_(self.conv2.weight)
        nn.init.zeros_(self.conv2.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv2(F.relu(self.conv1(F.relu(x))))


class Mapper(nn.Module):
    """``forward(images (B, N, 3, H, W), poses (B, N, 3), valid (B, N) | None) -> (B, C, M, M)``.

    Any N >= 1; the output is invariant to the order of the images (a weighted
    average, up to float rounding). ``valid`` masks padded images out.
    """

    def __init__(self, cfg: MapperConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or MapperConfig()
        self.psi = Encoder(cfg.encoder)
        e4 = cfg.ego_size // 4
        self.g = nn.Sequential(
            nn.Linear(cfg.encoder.feature_dim, cfg.ego_hidden * e4 * e4), nn.ReLU(inplace=True)
        )
        h, c = cfg.ego_hidden, cfg.channels
        # phi: E/4 -> E/2 -> E; last layer outputs C features + 1 confidence logit
        self.phi = nn.Sequential(
            nn.ConvTranspose2d(h, max(c, h // 2), 4, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(max(c, h // 2), c + 1, 4, stride=2, padding=1),
        )
        cin = c + 1  # fused features + log(1 + coverage count)
        # on the fused grid, before U (empty for the paper's mapper: no parameters, no state keys)
        self.refine = nn.Sequential(*[ResidualBlock(cin) for _ in range(cfg.fuse_blocks)])
        if cfg.upsample == 1:
            self.U = nn.Sequential(
                nn.Conv2d(cin, c, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1)
            )
        else:
            layers: list[nn.Module] = []
            for _ in range(int(round(math.log2(cfg.upsample)))):
                layers += [nn.ConvTranspose2d(cin, c, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
                cin = c
            layers.append(nn.Conv2d(c, c, 3, padding=1))
            self.U = nn.Sequential(*layers)
        self.free_head = (
            nn.Sequential(nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, 1, 1))
            if cfg.free_space_head else None
        )

    # --------------------------------------------------------------- pieces
    def egocentric(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P, 3, H, W)`` -> features ``(P, C, E, E)`` and confidence ``(P, 1, E, E)`` (> 0)."""
        e4 = self.cfg.ego_size // 4
        z = self.g(self.psi(images)).view(images.shape[0], self.cfg.ego_hidden, e4, e4)
        out = self.phi(z)
        return out[:, :-1], F.softplus(out[:, -1:]) + 1e-4

    def fuse(
        self, images: torch.Tensor, poses: torch.Tensor, valid: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sigma_m: ``(B, C, Mf, Mf)`` confidence-weighted mean of the placed ego maps
        (0 where nothing projects) and ``(B, 1, Mf, Mf)`` soft count of images covering each cell."""
        cfg = self.cfg
        r = cfg.encoder.resolution
        if images.ndim != 5 or images.shape[2:] != (3, r, r):
            raise ValueError(f"images must be (B, N, 3, {r}, {r}), got {tuple(images.shape)}")
        b, n = images.shape[:2]
        if n < 1:
            raise ValueError("need at least one image")
        if poses.shape != (b, n, 3):
            raise ValueError(f"poses must be ({b}, {n}, 3), got {tuple(poses.shape)}")
        if valid is not None and valid.shape != (b, n):
            raise ValueError(f"valid must be ({b}, {n}), got {tuple(valid.shape)}")
        mf, c = cfg.fuse_size, cfg.channels
        flat_im = images.reshape(b * n, 3, r, r)
        flat_pose = poses.reshape(b * n, 3).to(images.dtype)
        flat_valid = None if valid is None else valid.reshape(b * n).to(images.dtype)
        batch_of = torch.arange(b, device=images.device).repeat_interleave(n)
        num = images.new_zeros(b, c, mf, mf)
        den = images.new_zeros(b, 1, mf, mf)
        cnt = images.new_zeros(b, 1, mf, mf)
        for s in range(0, b * n, cfg.chunk):
            sl = slice(s, min(b * n, s + cfg.chunk))
            feat, conf = self.egocentric(flat_im[sl])
            ones = torch.ones_like(conf)
            stack = torch.cat([feat * conf, conf, ones], 1)
            placed = place(stack, flat_pose[sl], mf, cfg.fuse_cell_m, cfg.ego_cell_m)
            if flat_valid is not None:
                placed = placed * flat_valid[sl].view(-1, 1, 1, 1)
            idx = batch_of[sl]
            num = num.index_add(0, idx, placed[:, :c])
            den = den.index_add(0, idx, placed[:, c : c + 1])
            cnt = cnt.index_add(0, idx, placed[:, c + 1 :])
        # sampling conf*feat and conf bilinearly keeps the ratio a convex combination of features
        return num / (den + 1e-6), cnt

    def forward(
        self, images: torch.Tensor, poses: torch.Tensor, valid: torch.Tensor | None = None
    ) -> torch.Tensor:
        fused, cnt = self.fuse(images, poses, valid)
        return self.U(self.refine(torch.cat([fused, torch.log1p(cnt)], 1)))

    def free_space_logits(self, world_map: torch.Tensor) -> torch.Tensor:
        """``(B, C, M, M)`` map -> ``(B, 1, M, M)`` free-space logits (same cells)."""
        if self.free_head is None:
            raise RuntimeError("MapperConfig.free_space_head is False: no free-space head")
        if world_map.ndim != 4 or world_map.shape[1] != self.cfg.channels:
            raise ValueError(f"map must be (B, {self.cfg.channels}, M, M), got {tuple(world_map.shape)}")
        return self.free_head(world_map)

    # ------------------------------------------------------------ protocol
    @torch.no_grad()
    def build_map(
        self, images: RegisteredImages, origin: tuple[float, float] | None = None
    ) -> MapOutput:
        """:class:`sim.types.Mapper`: registered images (world poses) -> map.

        The episode-local frame is world minus ``origin`` (x, y) (default: the mean image
        position). ``data`` = ``{"map": (C, M, M) tensor, "origin": (x0, y0), "cell_m", "map_size"}``;
        ``free_space`` the free-space probability when the head exists.
        """
        cfg = self.cfg
        r = cfg.encoder.resolution
        if r not in images.rgb:
            return MapOutput(None, ok=False, reason=f"no {r}px images")
        p = np.asarray(images.poses, np.float64)
        o = (p[:, 0].mean(), p[:, 1].mean()) if origin is None else origin[:2]
        o = (float(o[0]), float(o[1]))
        dev = next(self.parameters()).device
        local = p.copy()
        local[:, 0] -= o[0]
        local[:, 1] -= o[1]
        im = to_tensor(images.rgb[r]).unsqueeze(0).to(dev)
        po = torch.as_tensor(local, dtype=torch.float32, device=dev).unsqueeze(0)
        m = self.forward(im, po)
        half = cfg.extent_m / 2
        fs = ext = None
        if self.free_head is not None:
            fs = torch.sigmoid(self.free_space_logits(m))[0, 0].cpu().numpy().astype(np.float32)
            ext = (o[0] - half, o[1] - half, o[0] + half, o[1] + half)
        return MapOutput(
            {"map": m[0], "origin": o, "cell_m": cfg.cell_m, "map_size": cfg.map_size},
            free_space=fs, free_space_extent=ext,
        )
