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

#: :attr:`MapperConfig.ego_projection` choices.
EGO_PROJECTIONS = ("none", "ground")

#: Floor samples per ego cell side for the "ground" projection.
GROUND_SUPERSAMPLE = 4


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
    over neighboring cells (a block widens the view by 2 fused cells each way), where the
    paper's ``U`` only upsamples. Each block's last convolution starts at zero, so an
    untrained block is the identity."""
    ego_projection: str = "none"
    """How the egocentric top view is made. "none" (the paper's): ``phi(g(psi(I)))`` only,
    a fully connected map from the image feature. "ground" (not in the paper): the
    encoder's first two feature maps are also sampled where each ego cell's floor point
    projects into the image (the floor plane ``camera_height_m`` below a horizontal pinhole
    camera of ``hfov_deg``, :mod:`sim.render`'s camera), 4 x 4 samples per cell averaged,
    with a mask of the samples that fall in the image; two 3 x 3 convolutions turn them into
    features and confidence that are added to ``phi``'s. A floor point that the image shows
    is free; one hidden behind a wall is not, so the geometry says where free space ends.
    The last convolution starts at zero, so an untrained "ground" mapper is the paper's."""
    camera_height_m: float = 1.2
    """"ground" projection: height of the optical centre above the floor (metres)."""
    hfov_deg: float = 60.0
    """"ground" projection: field of view of the square images (degrees)."""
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
        check_choice(o, "ego_projection", self.ego_projection, EGO_PROJECTIONS)
        check_range(o, "camera_height_m", self.camera_height_m, 0.1, 3.0)
        check_range(o, "hfov_deg", self.hfov_deg, 10.0, 170.0)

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


def ground_grid(resolution: int, ego_size: int, ego_cell_m: float, height_m: float, hfov_deg: float,
                supersample: int = GROUND_SUPERSAMPLE) -> tuple[torch.Tensor, torch.Tensor]:
    """Where the floor under each egocentric cell appears in a ``resolution`` image.

    Returns ``grid`` ``(1, S, S, 2)`` for :func:`F.grid_sample` (align_corners=False,
    ``S = ego_size * supersample``: ``supersample`` x ``supersample`` points spread evenly
    over each cell) and ``inside`` ``(1, 1, S, S)``, 1 where the point is ahead of the camera
    and projects into the image, else 0. Ego point ``(forward, right)`` (module docstring)
    on the floor is camera point ``(x, y, z) = (right, height_m, forward)`` (OpenCV frame,
    tilt 0), pixel ``u = f x / z + W / 2``, ``v = f y / z + W / 2`` with
    ``f = (W / 2) / tan(hfov / 2)`` (:func:`sim.render.intrinsics`)."""
    s = ego_size * supersample
    k = (torch.arange(s, dtype=torch.float64) + 0.5) / supersample - 0.5  # in cells, cell centres at ints
    forward = k.view(s, 1).expand(s, s) * ego_cell_m
    right = (k.view(1, s).expand(s, s) - ego_size // 2) * ego_cell_m
    w = float(resolution)
    f = (w / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    ahead = forward > 1e-6
    z = torch.where(ahead, forward, torch.ones_like(forward))
    u = f * right / z + w / 2.0
    v = f * height_m / z + w / 2.0
    inside = ahead & (u >= 0) & (u <= w) & (v >= 0) & (v <= w)
    grid = torch.stack([2.0 * u / w - 1.0, 2.0 * v / w - 1.0], dim=-1)
    grid = torch.where(inside.unsqueeze(-1), grid, torch.full_like(grid, -2.0))  # outside: zeros
    return grid.float().unsqueeze(0), inside.float().view(1, 1, s, s)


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
        if cfg.ego_projection == "ground":
            grid, inside = ground_grid(cfg.encoder.resolution, cfg.ego_size, cfg.ego_cell_m,
                                       cfg.camera_height_m, cfg.hfov_deg)
            # Sampling a fixed grid and averaging is a fixed linear map from a stage's pixels to
            # the ego cells: kept as the matrix over the pixels it reads (a matmul is ~10x
            # faster than grid_sample's backward on the CPU). Buffers, not state: rebuilt from
            # the config, so cards and weights hold none of it.
            for k in range(2):
                side = cfg.encoder.resolution // 2 ** (k + 1)
                basis = torch.eye(side * side).view(side * side, 1, side, side)
                a = F.avg_pool2d(F.grid_sample(basis, grid.expand(side * side, -1, -1, -1), mode="bilinear",
                                               padding_mode="zeros", align_corners=False), GROUND_SUPERSAMPLE)
                a = a.view(side * side, -1)  # (pixels, E * E)
                used = torch.nonzero(a.abs().sum(1) > 0).flatten()
                self.register_buffer(f"ground_pixels{k}", used, persistent=False)
                self.register_buffer(f"ground_weights{k}", a[used].contiguous(), persistent=False)
            self.register_buffer("ground_inside", F.avg_pool2d(inside, GROUND_SUPERSAMPLE), persistent=False)
            cg = sum(self.psi.cfg.channels[:2]) + 1
            self.ground = nn.Sequential(
                nn.Conv2d(cg, 2 * c, 3, padding=1), nn.ReLU(inplace=True),
                nn.Conv2d(2 * c, c + 1, 3, padding=1),
            )
            nn.init.zeros_(self.ground[-1].weight)
            nn.init.zeros_(self.ground[-1].bias)
        else:
            self.ground = None

    # --------------------------------------------------------------- pieces
    def egocentric(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(P, 3, H, W)`` -> features ``(P, C, E, E)`` and confidence ``(P, 1, E, E)`` (> 0)."""
        e4 = self.cfg.ego_size // 4
        if self.ground is None:
            feat = self.psi(images)
        else:
            feat, maps = self.psi.forward_with_stages(images, 2)
        z = self.g(feat).view(images.shape[0], self.cfg.ego_hidden, e4, e4)
        out = self.phi(z)
        if self.ground is not None:
            out = out + self.ground(self.ground_features(maps))
        return out[:, :-1], F.softplus(out[:, -1:]) + 1e-4

    def ground_features(self, maps: list[torch.Tensor]) -> torch.Tensor:
        """"ground" projection: the encoder's feature maps sampled at each ego cell's floor
        points, averaged per cell, with the fraction of them inside the image:
        ``(P, C1 + C2 + 1, E, E)``."""
        e, n = self.cfg.ego_size, maps[0].shape[0]
        parts = []
        for k, m in enumerate(maps):
            px, w = getattr(self, f"ground_pixels{k}"), getattr(self, f"ground_weights{k}")
            parts.append((m.flatten(2)[:, :, px] @ w.to(m.dtype)).view(n, m.shape[1], e, e))
        inside = self.ground_inside.expand(n, -1, -1, -1).to(maps[0].dtype)
        return torch.cat([*parts, inside], 1)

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
