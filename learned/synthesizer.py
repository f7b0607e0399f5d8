"""Feature synthesis (paper Sec. "Path Signatures"): hallucinate image features at path poses.

For every reference image ``I_i`` (pose ``theta_i``) and target pose ``rho_j``::

    omega_ij = Omega(psi(I_i), delta(theta_i, rho_j))      # contribution of image i to pose j
    f_hat_j  = Sigma_f(omega_1j, ..., omega_Nj)             # weighted addition

``delta`` (:func:`relative_pose_features`) is the pose of ``rho_j`` expressed in the
frame of ``theta_i`` (``dx, dy`` along / left of the image's heading, ``cos, sin`` of
``yaw_j - yaw_i``), plus the image's position in the target's frame and the distance,
all lengths divided by ``SynthesizerConfig.pose_scale_m``. ``Sigma_f`` weights the
``omega_ij`` with weights predicted by ``Omega`` and normalized over the images
(``softmax`` of logits, or softplus weights divided by their sum), so the weights for
each target pose sum to 1 over the valid images; they are returned for the
"contribution" figure. ``psi(I_i)`` is computed once per image (:func:`encode_images`);
the synthesizer itself takes the ``(B, N, D)`` features, so any N and J work (and a
``(B, N)`` image mask allows padded batches).

:class:`LocalizationHead` is the paper's localization probe: an MLP on
``[f_hat_theta; f_phi]`` giving the logit that ``theta`` and ``phi`` are near.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from sim.config import check_choice, check_range

POSE_FEATURES = 7
"""Length of ``delta(theta_i, rho_j)``: dx, dy, cos, sin, dx', dy', distance."""


@dataclass(frozen=True)
class SynthesizerConfig:
    """Feature synthesizer settings."""

    feature_dim: int = 256
    """Length of ``psi(I)`` (the encoder's ``feature_dim``) and of ``f_hat``: they share a
    space so the auxiliary loss ``|f_hat_j - psi(I at rho_j)|`` makes sense."""
    hidden: int = 256
    """Width of ``Omega``'s hidden layers."""
    layers: int = 2
    """Hidden layers of ``Omega`` after the fusion of image feature and relative pose."""
    weighting: str = "softmax"
    """How ``Sigma_f`` normalizes the predicted weights over images: "softmax" (of
    logits) or "positive" (softplus weights divided by their sum)."""
    pose_scale_m: float = 4.0
    """Relative positions are divided by this many metres before entering ``Omega``."""
    input_norm: bool = False
    """Layer-normalize ``psi(I_i)`` before ``Omega`` fuses it with the relative pose. The
    shallow encoder's features are small (about 0.06 per entry, varying by about 0.02
    across images) next to the pose features (about 1), and without it ``Omega`` learned
    to ignore the image and output one mean feature for every pose."""
    weight_prior: float = 0.0
    """Initial gain ``g`` of a geometric prior added to the weight logits,
    ``g * (cos dyaw - dist / pose_scale_m)``: at initialization each target pose then draws
    on the reference images near it that look the same way, instead of an even mix of all
    of them (which gives every pose the same feature). ``g`` is learned; 0: no prior."""
    residual: bool = False
    """``omega_ij = psi(I_i) + Omega(...)`` with ``Omega``'s output layer starting at zero: an
    untrained synthesizer then returns the weighted mean of the reference features (with
    ``weight_prior``, about the feature of the image taken nearest the pose, same heading)
    and learns the change from there, instead of starting from a random map of them."""

    def __post_init__(self) -> None:
        check_range("SynthesizerConfig", "feature_dim", self.feature_dim, 1, 8192, integer=True)
        check_range("SynthesizerConfig", "hidden", self.hidden, 1, 8192, integer=True)
        check_range("SynthesizerConfig", "layers", self.layers, 0, 8, integer=True)
        check_choice("SynthesizerConfig", "weighting", self.weighting, ("softmax", "positive"))
        check_range("SynthesizerConfig", "pose_scale_m", self.pose_scale_m, 1e-3, 1e3)
        check_choice("SynthesizerConfig", "input_norm", self.input_norm, (False, True))
        check_range("SynthesizerConfig", "weight_prior", self.weight_prior, 0.0, 100.0)
        check_choice("SynthesizerConfig", "residual", self.residual, (False, True))


def _check_poses(name: str, poses: torch.Tensor) -> None:
    if poses.ndim != 3 or poses.shape[-1] != 3:
        raise ValueError(f"{name} must be (B, K, 3) (x, y, yaw), got {tuple(poses.shape)}")


def to_frame(poses: torch.Tensor, origin: torch.Tensor) -> torch.Tensor:
    """Express ``poses (..., 3)`` in the frame of ``origin (..., 3)`` (broadcasting):
    position rotated by ``-yaw_origin`` after subtracting the origin, yaw difference
    wrapped to ``(-pi, pi]``."""
    d = poses[..., :2] - origin[..., :2]
    c, s = torch.cos(origin[..., 2]), torch.sin(origin[..., 2])
    x = c * d[..., 0] + s * d[..., 1]
    y = -s * d[..., 0] + c * d[..., 1]
    yaw = torch.atan2(torch.sin(poses[..., 2] - origin[..., 2]), torch.cos(poses[..., 2] - origin[..., 2]))
    return torch.stack([x, y, yaw], -1)


def relative_pose_features(image_poses: torch.Tensor, path_poses: torch.Tensor,
                           scale_m: float = 1.0) -> torch.Tensor:
    """``delta(theta_i, rho_j)``: ``image_poses (B, N, 3)``, ``path_poses (B, J, 3)`` ->
    ``(B, J, N, 7)`` = ``[dx, dy, cos dyaw, sin dyaw, dx', dy', dist]`` where ``(dx, dy)``
    is ``rho_j`` in ``theta_i``'s frame, ``dyaw = yaw_j - yaw_i``, ``(dx', dy')`` is
    ``theta_i`` in ``rho_j``'s frame; lengths divided by ``scale_m``."""
    _check_poses("image_poses", image_poses)
    _check_poses("path_poses", path_poses)
    th = image_poses[:, None, :, :]  # (B, 1, N, 3)
    rho = path_poses[:, :, None, :]  # (B, J, 1, 3)
    a = to_frame(rho, th)  # rho_j in theta_i's frame
    b = to_frame(th, rho)  # theta_i in rho_j's frame
    dist = torch.linalg.vector_norm(a[..., :2], dim=-1, keepdim=True)
    return torch.cat([a[..., :2] / scale_m, torch.cos(a[..., 2:]), torch.sin(a[..., 2:]),
                      b[..., :2] / scale_m, dist / scale_m], -1)


def encode_images(encoder: nn.Module, images: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """``psi`` once per image: ``(B, N, 3, H, W)`` -> ``(B, N, D)`` (in chunks of ``chunk``)."""
    if images.ndim != 5:
        raise ValueError(f"encode_images expects (B, N, 3, H, W), got {tuple(images.shape)}")
    b, n = images.shape[:2]
    flat = images.reshape(b * n, *images.shape[2:])
    if b * n == 0:
        d = encoder.cfg.feature_dim
        return images.new_zeros(b, n, d)
    out = torch.cat([encoder(flat[k:k + chunk]) for k in range(0, b * n, chunk)])
    return out.reshape(b, n, -1)


def normalized_weights(scores: torch.Tensor, mask: torch.Tensor | None, kind: str) -> torch.Tensor:
    """Normalize ``scores (..., N)`` over the last axis ("softmax" or "positive"), giving
    zero weight to masked-out entries; a row with no valid entry gets all-zero weights."""
    if scores.shape[-1] == 0:
        return scores
    if kind == "softmax":
        if mask is not None:
            scores = scores.masked_fill(~mask, float("-inf"))
        m = scores.amax(-1, keepdim=True).detach()
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
        w = torch.exp(scores - m)
    else:
        w = nn.functional.softplus(scores) + 1e-6
        if mask is not None:
            w = w * mask.to(w.dtype)
    tot = w.sum(-1, keepdim=True)
    return w / tot.clamp_min(torch.finfo(w.dtype).tiny)


class FeatureSynthesizer(nn.Module):
    """``(feats (B, N, D), image_poses (B, N, 3), path_poses (B, J, 3)[, image_mask (B, N)])``
    -> ``f_hat (B, J, D)``, ``weights (B, J, N)`` (sum 1 over valid images)."""

    def __init__(self, cfg: SynthesizerConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or SynthesizerConfig()
        h = cfg.hidden
        self.feat_in = (nn.Sequential(nn.LayerNorm(cfg.feature_dim), nn.Linear(cfg.feature_dim, h))
                        if cfg.input_norm else nn.Linear(cfg.feature_dim, h))
        self.pose_in = nn.Sequential(nn.Linear(POSE_FEATURES, h), nn.ReLU(), nn.Linear(h, h))
        body: list[nn.Module] = []
        for _ in range(cfg.layers):
            body += [nn.Linear(h, h), nn.ReLU()]
        self.body = nn.Sequential(*body)
        self.omega = nn.Linear(h, cfg.feature_dim)
        if cfg.residual:
            nn.init.zeros_(self.omega.weight)
            nn.init.zeros_(self.omega.bias)
        self.weight = nn.Linear(h, 1)
        if cfg.weight_prior > 0:
            self.prior_gain = nn.Parameter(torch.tensor(float(cfg.weight_prior)))

    def contributions(self, feats: torch.Tensor, image_poses: torch.Tensor,
                      path_poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``omega (B, J, N, D)`` and unnormalized weight scores ``(B, J, N)``."""
        if feats.ndim != 3 or feats.shape[-1] != self.cfg.feature_dim:
            raise ValueError(f"feats must be (B, N, {self.cfg.feature_dim}), got {tuple(feats.shape)}")
        if image_poses.shape[:2] != feats.shape[:2]:
            raise ValueError(f"image_poses {tuple(image_poses.shape)} do not match feats "
                             f"{tuple(feats.shape)}")
        if path_poses.shape[0] != feats.shape[0]:
            raise ValueError(f"path_poses batch {path_poses.shape[0]} != feats batch {feats.shape[0]}")
        delta = relative_pose_features(image_poses.to(feats.dtype), path_poses.to(feats.dtype),
                                       self.cfg.pose_scale_m)
        hid = torch.relu(self.feat_in(feats)[:, None] + self.pose_in(delta))  # (B, J, N, H)
        hid = self.body(hid)
        scores = self.weight(hid).squeeze(-1)
        if self.cfg.weight_prior > 0:  # cos dyaw - dist / pose_scale_m
            scores = scores + self.prior_gain * (delta[..., 2] - delta[..., 6])
        omega = self.omega(hid)
        if self.cfg.residual:
            omega = omega + feats[:, None]
        return omega, scores

    def forward(self, feats: torch.Tensor, image_poses: torch.Tensor, path_poses: torch.Tensor,
                image_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        omega, scores = self.contributions(feats, image_poses, path_poses)
        mask = None
        if image_mask is not None:
            if image_mask.shape != feats.shape[:2]:
                raise ValueError(f"image_mask must be {tuple(feats.shape[:2])}, "
                                 f"got {tuple(image_mask.shape)}")
            mask = image_mask.bool()[:, None, :].expand_as(scores)
        w = normalized_weights(scores, mask, self.cfg.weighting)  # (B, J, N)
        f_hat = torch.einsum("bjn,bjnd->bjd", w, omega)
        return f_hat, w


def mix_features(real: torch.Tensor, synth: torch.Tensor, p_synth: float,
                 generator: torch.Generator | None = None) -> torch.Tensor:
    """The paper's slow switch from real ``f_j`` to synthesized ``f_hat_j`` when building
    training signatures: each ``(b, j)`` entry takes ``synth`` with probability ``p_synth``."""
    if real.shape != synth.shape:
        raise ValueError(f"real {tuple(real.shape)} and synth {tuple(synth.shape)} differ")
    check_range("mix_features", "p_synth", p_synth, 0.0, 1.0)
    pick = torch.rand(real.shape[:-1], generator=generator, device=real.device) < p_synth
    return torch.where(pick[..., None], synth, real)


def contrastive_aux_loss(f_hat: torch.Tensor, f_real: torch.Tensor, mask: torch.Tensor | None = None,
                         temperature: float = 0.1) -> torch.Tensor:
    """InfoNCE between synthesized and real features: every valid ``f_hat[b, j]`` must pick
    its own ``f_real[b, j]`` out of all the batch's valid real features (cosine
    similarity / ``temperature``), and every real feature its synthesized one. Unlike a
    squared error it cannot be lowered by making features alike, so the encoder (which
    receives its gradient through both sides) keeps the path's places apart."""
    if f_hat.shape != f_real.shape:
        raise ValueError(f"f_hat {tuple(f_hat.shape)} and f_real {tuple(f_real.shape)} differ")
    a, b = f_hat.reshape(-1, f_hat.shape[-1]), f_real.reshape(-1, f_real.shape[-1])
    if mask is not None:
        keep = mask.reshape(-1).bool()
        a, b = a[keep], b[keep]
    if len(a) < 2:
        return f_hat.sum() * 0.0
    logits = nn.functional.normalize(a, dim=-1) @ nn.functional.normalize(b, dim=-1).T / temperature
    target = torch.arange(len(a), device=a.device)
    return 0.5 * (nn.functional.cross_entropy(logits, target) + nn.functional.cross_entropy(logits.T, target))


def feature_aux_loss(f_hat: torch.Tensor, f_real: torch.Tensor,
                     mask: torch.Tensor | None = None, *, standardized: bool = False) -> torch.Tensor:
    """The auxiliary loss between synthesized ``f_hat (B, J, D)`` and real features at the
    same poses: mean squared error over valid ``(b, j)`` entries (``mask (B, J)``).

    ``standardized``: the squared error is divided by the real features' variance over the
    batch's valid entries, averaged over the feature dimensions (no gradient through it),
    so that predicting the batch mean scores 1 and the loss neither vanishes with the
    features' scale nor explodes on a feature that is constant over the batch (a per-dimension
    division did: 43 -> 200 over the first 235 iterations)."""
    if f_hat.shape != f_real.shape:
        raise ValueError(f"f_hat {tuple(f_hat.shape)} and f_real {tuple(f_real.shape)} differ")
    sq = (f_hat - f_real).pow(2)
    if standardized:
        valid = f_real.reshape(-1, f_real.shape[-1])
        if mask is not None:
            valid = valid[mask.reshape(-1).bool()]
        var = valid.detach().var(0, unbiased=False).mean() if len(valid) > 1 else sq.new_ones(())
        sq = sq / (var + 1e-12)
    err = sq.mean(-1)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype)
    return (err * m).sum() / m.sum().clamp_min(1.0)


class LocalizationHead(nn.Module):
    """MLP on ``[f_hat_theta; f_phi]`` -> logit that ``theta`` and ``phi`` are nearby
    (the paper's localization experiment). Inputs ``(..., D)`` each, output ``(...)``.

    ``inputs="interaction"``: each feature is layer-normalized (no affine) and the MLP sees
    ``[a; b; a * b; |a - b|]``, so the comparison it must learn is one layer away instead of
    two (with the plain concatenation its ReLUs can die: docs/notes/2026-12-16-localization-head.md)."""

    def __init__(self, feature_dim: int = 256, hidden: int = 256, layers: int = 2,
                 inputs: str = "concat") -> None:
        super().__init__()
        check_range("LocalizationHead", "feature_dim", feature_dim, 1, 8192, integer=True)
        check_range("LocalizationHead", "hidden", hidden, 1, 8192, integer=True)
        check_range("LocalizationHead", "layers", layers, 1, 8, integer=True)
        check_choice("LocalizationHead", "inputs", inputs, ("concat", "interaction"))
        self.inputs = inputs
        self.norm = nn.LayerNorm(feature_dim, elementwise_affine=False) if inputs == "interaction" else None
        mods: list[nn.Module] = []
        cin = (2 if inputs == "concat" else 4) * feature_dim
        for _ in range(layers):
            mods += [nn.Linear(cin, hidden), nn.ReLU()]
            cin = hidden
        mods.append(nn.Linear(cin, 1))
        self.mlp = nn.Sequential(*mods)
        self.feature_dim = feature_dim

    def forward(self, f_hat_theta: torch.Tensor, f_phi: torch.Tensor) -> torch.Tensor:
        if f_hat_theta.shape != f_phi.shape or f_phi.shape[-1] != self.feature_dim:
            raise ValueError(f"LocalizationHead expects two (..., {self.feature_dim}) tensors, got "
                             f"{tuple(f_hat_theta.shape)} and {tuple(f_phi.shape)}")
        if self.norm is not None:
            a, b = self.norm(f_hat_theta), self.norm(f_phi)
            return self.mlp(torch.cat([a, b, a * b, (a - b).abs()], -1)).squeeze(-1)
        return self.mlp(torch.cat([f_hat_theta, f_phi], -1)).squeeze(-1)
