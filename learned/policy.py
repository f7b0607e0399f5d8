"""Path signatures and the sequential-pointer policy (paper Sec. "Plan Execution").

A path signature is the sequence ``Xi_j = (a_j, rho_j, f_hat_j)``, ``j = 1..J``: the
planned action at pose ``rho_j`` (the goal pose gets ``STAY``), the pose (expressed in
the plan's start frame) and the synthesized feature there (:mod:`learned.synthesizer`).
:class:`Signature` holds it batched; :func:`signature_from_plan` builds it from a
:class:`~sim.types.Plan` and :class:`~sim.types.RegisteredImages`.

:class:`PathSignaturePolicy` reads the signature with soft attention centred at a pointer::

    xi_t = sum_j varphi(Xi_j) w_j(eta_t),   w_j = exp(-|eta_t - j|) / sum_k exp(-|eta_t - k|)
    zeta_{t+1} = GRUCell([xi_t; psi(o_t)], zeta_t)
    tau_t, eta_inc = head([zeta_{t+1}; xi_t])
    eta_{t+1} = eta_t + sigmoid(eta_inc),   eta_1 = 1,  zeta_1 = 0

With ``PolicyConfig.pointer_update="before"`` (not in the paper) the pointer moves at the
start of each step, after ``o_t`` is seen, and the action reads the moved pointer::

    zeta_{t+1} = GRUCell([xi(eta_{t-1}); psi(o_t)], zeta_t),   eta_0 = 0
    eta_t = eta_{t-1} + sigmoid(eta_inc([zeta_{t+1}; xi(eta_{t-1})]))
    tau_t = head([zeta_{t+1}; xi(eta_t)])

so the move can depend on whether the last action succeeded (a failed forward leaves the
view unchanged); in the paper's order ``eta_{t+1}`` is fixed before action ``t`` is
executed. The same head gives both, so the weights are the paper's.

``j`` is 1-based as in the paper; the weights are normalized to sum 1 over the valid
signature entries (``PolicyConfig.normalize_attention``; False gives the paper's literal
unnormalized sum). ``PolicyConfig.attention_sharpness`` ``s`` (not in the paper; 1 = the
paper's) sharpens the kernel to ``exp(-s |eta_t - j|)``: with ``s = 1`` an entry's own weight
is under half of the read-out, its two neighbors' about a third. ``attention="uniform"`` is
the ablation without sequential pointer (every entry weighted ``1 / J``, independent of
``eta``). ``signature="actions"`` is the
learned action execution baseline: ``varphi`` sees only ``(a_j, rho_j)``; the poses are a
function of the actions, so it carries no image information.

:class:`LearnedExecutor` adapts any policy here or in :mod:`learned.baselines` to the
:class:`~sim.types.Executor` protocol.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from sim.config import ConfigError, check_choice, check_range
from sim.types import FORWARD, NUM_ACTIONS, STAY, Plan, RegisteredImages

from .encoder import to_tensor
from .synthesizer import FeatureSynthesizer, encode_images, to_frame

SIGNATURE_POSE_FEATURES = 4
"""Pose part of ``varphi``'s input: ``x / s, y / s, cos yaw, sin yaw`` (start frame)."""


@dataclass(frozen=True)
class PolicyConfig:
    """Path-signature policy settings (also used by the GRU and nearest-neighbor baselines)."""

    feature_dim: int = 256
    """Length of ``psi(o_t)`` and of the signature features ``f_hat_j``."""
    hidden: int = 256
    """Size of the recurrent state ``zeta``."""
    value_dim: int = 128
    """Length of ``varphi(Xi_j)`` (the attended read-out ``xi``)."""
    attention: str = "pointer"
    """"pointer" (sequential soft attention, ours) or "uniform" (ablation)."""
    signature: str = "features+actions"
    """"features+actions" (ours) or "actions" (learned action execution baseline)."""
    aux_loss_weight: float = 0.1
    """Weight of the auxiliary loss between ``f_hat_j`` and the real ``f_j`` at ``rho_j``."""
    aux_loss: str = "mse"
    """"mse" (plain squared error), "standardized" (the error divided by the real features'
    variance over the batch: see :func:`learned.synthesizer.feature_aux_loss`) or
    "contrastive" (InfoNCE, :func:`learned.synthesizer.contrastive_aux_loss`; the real
    features are not detached, so the encoder learns to tell the path's places apart)."""
    pose_scale_m: float = 4.0
    """Signature positions are divided by this many metres."""
    normalize_attention: bool = True
    """Attention weights sum to 1 over valid entries (False: the paper's raw ``exp(-|eta - j|)``)."""
    pointer_update: str = "after"
    """"after" (the paper: ``eta_{t+1}`` from step ``t``'s output, before its action runs) or
    "before" (not in the paper: each step first moves the pointer, having seen ``o_t``, then
    reads the signature at the moved pointer for its action). No weights depend on it."""
    pointer_loss_weight: float = 0.0
    """Training only, not in the paper (0 = the paper): weight of :func:`pointer_loss`, which
    ties the pointer ``eta_t`` to the signature entry of the robot's true state while the
    robot is on the planned path."""
    attention_sharpness: float = 1.0
    """Not in the paper (1 = the paper's kernel): attention weights ``exp(-s |eta - j|)``. No
    weights depend on it, so a policy can be fine-tuned to another sharpness."""
    turn_loss_weight: float = 1.0
    """Training only, not in the paper (1 = the paper): the imitation loss of steps where
    forward is not an optimal action (turns, mostly) is weighted this many times
    (:func:`turn_step_weights`)."""
    pointer_match: str = "none"
    """Not in the paper ("none" = the paper's pointer): "window" sets the pointer, before each
    step reads the signature, to the entry whose synthesized feature ``f_hat_j`` is the most
    similar (cosine) to the observation's ``psi(o_t)`` among the entries ``floor(eta_t) -
    pointer_match_behind .. floor(eta_t) + pointer_match_ahead`` (:func:`match_pointer`).
    The network's own move then only centres the window. No weights depend on it.
    Features+actions signatures and the paper's pointer order only."""
    pointer_match_behind: int = 0
    """Entries behind ``floor(eta_t)`` that the matching pointer may go back to."""
    pointer_match_ahead: int = 1
    """Entries ahead of ``floor(eta_t)`` that the matching pointer may go to (with 0 behind and
    1 ahead, the default: it stays or moves on by one entry, as a forward that fails or not)."""
    match_loss_weight: float = 0.0
    """Training only, not in the paper (0 = the paper): weight of :func:`match_loss`, a
    cross-entropy that makes each on-path observation's ``psi(o_t)`` pick its own signature
    entry's feature (cosine over ``match_temperature``) out of the episode's entries: what
    the content-matched pointer needs, trained into the encoder and synthesizer."""
    match_temperature: float = 0.1
    """Temperature of :func:`match_loss`'s cosine logits."""
    stay_at_goal: bool = False
    """Training only, not in the paper (False = the paper): at the goal the only target is
    ``STAY`` (:func:`stay_at_goal_targets`). The goal is a position, so turning there is as
    optimal as staying, and a policy that learned to turn at the goal went on to drive away."""

    def __post_init__(self) -> None:
        for f in ("feature_dim", "hidden", "value_dim"):
            check_range("PolicyConfig", f, getattr(self, f), 1, 8192, integer=True)
        check_choice("PolicyConfig", "attention", self.attention, ("pointer", "uniform"))
        check_choice("PolicyConfig", "signature", self.signature, ("features+actions", "actions"))
        check_choice("PolicyConfig", "pointer_update", self.pointer_update, ("after", "before"))
        check_range("PolicyConfig", "aux_loss_weight", self.aux_loss_weight, 0.0, 1e3)
        check_choice("PolicyConfig", "aux_loss", self.aux_loss, AUX_LOSSES)
        check_range("PolicyConfig", "pose_scale_m", self.pose_scale_m, 1e-3, 1e3)
        check_range("PolicyConfig", "pointer_loss_weight", self.pointer_loss_weight, 0.0, 1e3)
        check_range("PolicyConfig", "attention_sharpness", self.attention_sharpness, 0.05, 100.0)
        check_range("PolicyConfig", "turn_loss_weight", self.turn_loss_weight, 1e-3, 1e3)
        check_choice("PolicyConfig", "pointer_match", self.pointer_match, ("none", "window"))
        check_range("PolicyConfig", "pointer_match_behind", self.pointer_match_behind, 0, 64, integer=True)
        check_range("PolicyConfig", "pointer_match_ahead", self.pointer_match_ahead, 0, 64, integer=True)
        check_range("PolicyConfig", "match_loss_weight", self.match_loss_weight, 0.0, 1e3)
        check_range("PolicyConfig", "match_temperature", self.match_temperature, 1e-3, 10.0)
        if self.match_loss_weight > 0 and self.signature != "features+actions":
            raise ConfigError(f"PolicyConfig.match_loss_weight = {self.match_loss_weight} needs a "
                              f"features+actions signature, not {self.signature!r}")
        plain = (self.signature, self.attention, self.pointer_update) == ("features+actions", "pointer",
                                                                         "after")
        if self.pointer_match != "none" and not plain:
            raise ConfigError(f"PolicyConfig.pointer_match = {self.pointer_match!r} needs a features+actions "
                              f"signature, pointer attention and pointer_update 'after', not "
                              f"{self.signature!r}, {self.attention!r}, {self.pointer_update!r}")
        if not isinstance(self.stay_at_goal, bool):
            raise ConfigError(f"PolicyConfig.stay_at_goal = {self.stay_at_goal!r} must be True or False")
        if not isinstance(self.normalize_attention, bool):
            raise ConfigError(f"PolicyConfig.normalize_attention = {self.normalize_attention!r} "
                              "must be True or False")

    @property
    def uses_features(self) -> bool:
        return self.signature == "features+actions"


@dataclass
class Signature:
    """A batch of path signatures: ``actions (B, J)`` int64, ``poses (B, J, 3)`` (start
    frame), ``features (B, J, D)`` or None (actions-only), ``mask (B, J)`` bool or None
    (True = valid entry; valid entries must come first in each row)."""

    actions: torch.Tensor
    poses: torch.Tensor
    features: torch.Tensor | None = None
    mask: torch.Tensor | None = None

    def __post_init__(self) -> None:
        a, p = self.actions, self.poses
        if a.ndim != 2 or a.dtype != torch.int64:
            raise ValueError(f"Signature.actions must be (B, J) int64, got {tuple(a.shape)} {a.dtype}")
        if p.shape != (*a.shape, 3):
            raise ValueError(f"Signature.poses must be {(*a.shape, 3)}, got {tuple(p.shape)}")
        if a.shape[1] < 1:
            raise ValueError("Signature needs at least one entry (J >= 1)")
        if ((a < 0) | (a >= NUM_ACTIONS)).any():
            raise ValueError("Signature.actions must be in {0, 1, 2, 3}")
        if self.features is not None and (self.features.ndim != 3 or self.features.shape[:2] != a.shape):
            raise ValueError(f"Signature.features must be {(*a.shape, 'D')}, "
                             f"got {tuple(self.features.shape)}")
        if self.mask is not None and self.mask.shape != a.shape:
            raise ValueError(f"Signature.mask must be {tuple(a.shape)}, got {tuple(self.mask.shape)}")

    @property
    def batch(self) -> int:
        return int(self.actions.shape[0])

    @property
    def length(self) -> int:
        return int(self.actions.shape[1])

    def to(self, device) -> Signature:
        def mv(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.to(device)

        return Signature(self.actions.to(device), self.poses.to(device), mv(self.features), mv(self.mask))


class PolicyState(NamedTuple):
    """Recurrent state: ``zeta (B, H)`` (the nearest-neighbor baseline keeps its feature
    centre here), pointer ``eta (B,)`` (1-based), the signature memory
    ``values`` (model-specific: ``varphi(Xi) (B, J, V)`` here), ``mask (B, J)`` or None,
    ``attention (B, J)`` the weights of the last read-out (None before the first step), and
    ``actions (B, J)`` the signature actions (used by the nearest-neighbor baseline)."""

    zeta: torch.Tensor
    eta: torch.Tensor
    values: torch.Tensor
    mask: torch.Tensor | None = None
    attention: torch.Tensor | None = None
    actions: torch.Tensor | None = None
    match_features: torch.Tensor | None = None
    """``(B, J, D)`` unit-length signature features for ``PolicyConfig.pointer_match``."""
    read: torch.Tensor | None = None
    """``(B,)`` the pointer the last step's action read (None: ``eta`` before the step, or
    after it with ``pointer_update="before"``)."""


# ----------------------------------------------------------------------------- attention

def match_pointer(eta: torch.Tensor, obs_feat: torch.Tensor, features: torch.Tensor,
                  mask: torch.Tensor | None = None, *, behind: int = 0, ahead: int = 1) -> torch.Tensor:
    """The content-matched pointer (not in the paper): for each episode, the 1-based entry
    ``j`` in ``floor(eta) - behind .. floor(eta) + ahead`` (valid entries only) whose feature
    ``features (B, J, D)`` (unit length) has the largest cosine with ``obs_feat (B, D)``;
    ``eta`` itself where no entry of the window is valid. No gradient flows through it."""
    if eta.ndim != 1 or obs_feat.ndim != 2 or features.ndim != 3:
        raise ValueError(f"eta (B,), obs_feat (B, D) and features (B, J, D) expected, got "
                         f"{tuple(eta.shape)}, {tuple(obs_feat.shape)}, {tuple(features.shape)}")
    with torch.no_grad():
        sim = torch.einsum("bd,bjd->bj", nn.functional.normalize(obs_feat.to(features.dtype), dim=-1),
                           features)
        j = torch.arange(1, features.shape[1] + 1, device=eta.device, dtype=eta.dtype)[None]
        c = eta.detach().floor()[:, None]
        ok = (j >= c - behind) & (j <= c + ahead)
        if mask is not None:
            ok = ok & mask.bool()
        best = sim.masked_fill(~ok, float("-inf")).argmax(-1).to(eta.dtype) + 1
        return torch.where(ok.any(-1), best, eta.detach())


def attention_weights(eta: torch.Tensor, length: int, mask: torch.Tensor | None = None, *,
                      uniform: bool = False, normalize: bool = True, sharpness: float = 1.0) -> torch.Tensor:
    """``eta (B,)`` -> ``(B, J)`` weights ``exp(-sharpness |eta - j|)``, ``j = 1..J`` (or all
    equal when ``uniform``), zero at masked-out entries, normalized to sum 1 over valid
    entries when ``normalize``."""
    if eta.ndim != 1:
        raise ValueError(f"eta must be (B,), got {tuple(eta.shape)}")
    j = torch.arange(1, length + 1, dtype=eta.dtype, device=eta.device)
    if uniform:
        w = torch.ones(eta.shape[0], length, dtype=eta.dtype, device=eta.device)
    else:
        w = torch.exp(-float(sharpness) * (eta[:, None] - j[None, :]).abs())
    if mask is not None:
        w = w * mask.to(w.dtype)
    if normalize:
        w = w / w.sum(-1, keepdim=True).clamp_min(torch.finfo(w.dtype).tiny)
    return w


def attention_readout(values: torch.Tensor, eta: torch.Tensor, mask: torch.Tensor | None = None, *,
                      uniform: bool = False, normalize: bool = True) -> torch.Tensor:
    """``xi = sum_j values_j w_j(eta)``: ``values (B, J, D)``, ``eta (B,)`` -> ``(B, D)``
    (weights from :func:`attention_weights`)."""
    if values.ndim != 3 or values.shape[0] != eta.shape[0]:
        raise ValueError(f"values must be (B, J, D) with B = len(eta), got {tuple(values.shape)}")
    w = attention_weights(eta, values.shape[1], mask, uniform=uniform, normalize=normalize)
    return torch.einsum("bj,bjd->bd", w, values)


# ----------------------------------------------------------------------------- modules

class SignatureEmbedding(nn.Module):
    """``varphi``: signature entries -> ``(B, J, value_dim)``; features ignored for
    ``signature="actions"``."""

    def __init__(self, cfg: PolicyConfig) -> None:
        super().__init__()
        self.cfg = cfg
        cin = NUM_ACTIONS + SIGNATURE_POSE_FEATURES + (cfg.feature_dim if cfg.uses_features else 0)
        self.mlp = nn.Sequential(nn.Linear(cin, cfg.value_dim), nn.ReLU(),
                                 nn.Linear(cfg.value_dim, cfg.value_dim))

    def forward(self, sig: Signature) -> torch.Tensor:
        dtype = self.mlp[0].weight.dtype
        p = sig.poses.to(dtype)
        parts = [nn.functional.one_hot(sig.actions, NUM_ACTIONS).to(dtype),
                 p[..., :2] / self.cfg.pose_scale_m, torch.cos(p[..., 2:]), torch.sin(p[..., 2:])]
        if self.cfg.uses_features:
            if sig.features is None:
                raise ValueError('PolicyConfig.signature = "features+actions" needs Signature.features')
            if sig.features.shape[-1] != self.cfg.feature_dim:
                raise ValueError(f"Signature.features has D = {sig.features.shape[-1]}, "
                                 f"expected {self.cfg.feature_dim}")
            parts.append(sig.features.to(dtype))
        return self.mlp(torch.cat(parts, -1))


class _SequencePolicy(nn.Module):
    """Shared teacher-forced unroll: subclasses define ``init_state`` and ``step``."""

    cfg: PolicyConfig
    encoder: nn.Module | None

    def _obs_features(self, obs: torch.Tensor) -> torch.Tensor:
        if obs.ndim == 5:
            if self.encoder is None:
                raise ValueError("image observations need the policy to be built with an encoder "
                                 "(or pass (B, T, D) features)")
            return encode_images(self.encoder, obs)
        if obs.ndim != 3 or obs.shape[-1] != self.cfg.feature_dim:
            raise ValueError(f"obs must be (B, T, 3, H, W) images or (B, T, {self.cfg.feature_dim}) "
                             f"features, got {tuple(obs.shape)}")
        return obs

    @property
    def pointer_after_step(self) -> bool:
        """True when ``step`` moves the pointer before it acts: the pointer an action read is
        then the state's ``eta`` after the step, not before it."""
        return getattr(getattr(self, "cfg", None), "pointer_update", "after") == "before"

    def init_state(self, signature: Signature) -> PolicyState:  # pragma: no cover - abstract
        raise NotImplementedError

    def step(self, obs_feat: torch.Tensor, state: PolicyState) -> tuple[torch.Tensor, PolicyState]:
        raise NotImplementedError  # pragma: no cover - abstract

    def forward(self, signature: Signature, obs: torch.Tensor, *, return_attention: bool = False):
        """Teacher-forced unroll over ``obs`` (``(B, T, 3, H, W)`` images or ``(B, T, D)``
        features). Returns ``logits (B, T, 4)``, ``etas (B, T)`` (the pointer each step's action
        read; ``etas[:, 0] = 1`` in the paper's order) and, if asked, ``attention (B, T, J)``."""
        feats = self._obs_features(obs)
        if feats.shape[0] != signature.batch:
            raise ValueError(f"obs batch {feats.shape[0]} != signature batch {signature.batch}")
        state = self.init_state(signature)
        logits, etas, att = [], [], []
        for t in range(feats.shape[1]):
            pre = state.eta
            lg, state = self.step(feats[:, t], state)
            etas.append(read_pointer(self, state, pre))
            logits.append(lg)
            att.append(state.attention)
        b = signature.batch
        lg = torch.stack(logits, 1) if logits else feats.new_zeros(b, 0, NUM_ACTIONS)
        et = torch.stack(etas, 1) if etas else feats.new_zeros(b, 0)
        if return_attention:
            a = torch.stack(att, 1) if att else feats.new_zeros(b, 0, signature.length)
            return lg, et, a
        return lg, et


def read_pointer(model: nn.Module, state: PolicyState, before: torch.Tensor | None) -> torch.Tensor | None:
    """The pointer the step that produced ``state`` read (``before``: ``state.eta`` before it)."""
    if getattr(state, "read", None) is not None:
        return state.read
    return state.eta if getattr(model, "pointer_after_step", False) else before


class PathSignaturePolicy(_SequencePolicy):
    """The paper's policy ``pi``: GRU state ``zeta``, sequential soft-attention pointer ``eta``.

    ``encoder`` (optional, may be shared with the synthesizer) lets ``forward`` take images.
    """

    def __init__(self, cfg: PolicyConfig | None = None, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or PolicyConfig()
        self.encoder = encoder
        self.embed = SignatureEmbedding(cfg)
        self.obs_in = nn.Linear(cfg.feature_dim, cfg.hidden)
        self.cell = nn.GRUCell(cfg.value_dim + cfg.hidden, cfg.hidden)
        self.head = nn.Sequential(nn.Linear(cfg.hidden + cfg.value_dim, cfg.hidden), nn.ReLU(),
                                  nn.Linear(cfg.hidden, NUM_ACTIONS + 1))

    def init_state(self, signature: Signature) -> PolicyState:
        values = self.embed(signature)
        b = signature.batch
        zeta = values.new_zeros(b, self.cfg.hidden)
        # "before": the first step's move takes the pointer from 0 to about entry 1, the start
        eta = values.new_zeros(b) if self.pointer_after_step else values.new_ones(b)
        mask = None if signature.mask is None else signature.mask.bool()
        match = None
        if getattr(self.cfg, "pointer_match", "none") != "none":
            if signature.features is None:
                raise ValueError("PolicyConfig.pointer_match needs Signature.features")
            match = nn.functional.normalize(signature.features.detach().to(values.dtype), dim=-1)
        return PolicyState(zeta, eta, values, mask, None, signature.actions, match)

    def step(self, obs_feat: torch.Tensor, state: PolicyState) -> tuple[torch.Tensor, PolicyState]:
        """One step: ``obs_feat (B, D)`` = ``psi(o_t)`` -> ``logits (B, 4)`` and the next state."""
        if obs_feat.ndim != 2 or obs_feat.shape[-1] != self.cfg.feature_dim:
            raise ValueError(f"obs_feat must be (B, {self.cfg.feature_dim}), got {tuple(obs_feat.shape)}")
        if state.match_features is not None:  # the content-matched pointer reads this step
            state = state._replace(eta=match_pointer(state.eta, obs_feat, state.match_features, state.mask,
                                                     behind=self.cfg.pointer_match_behind,
                                                     ahead=self.cfg.pointer_match_ahead))
        w = self._weights(state.eta, state)
        xi = torch.einsum("bj,bjd->bd", w, state.values)
        o = torch.relu(self.obs_in(obs_feat.to(xi.dtype)))
        zeta = self.cell(torch.cat([xi, o], -1), state.zeta)
        out = self.head(torch.cat([zeta, xi], -1))
        logits, inc = out[:, :NUM_ACTIONS], out[:, NUM_ACTIONS]
        eta = state.eta + torch.sigmoid(inc)
        if self.pointer_after_step:  # act on the signature read at the moved pointer
            w = self._weights(eta, state)
            xi = torch.einsum("bj,bjd->bd", w, state.values)
            logits = self.head(torch.cat([zeta, xi], -1))[:, :NUM_ACTIONS]
        read = eta if self.pointer_after_step else state.eta
        return logits, state._replace(zeta=zeta, eta=eta, attention=w, read=read)

    def _weights(self, eta: torch.Tensor, state: PolicyState) -> torch.Tensor:
        uniform = self.cfg.attention == "uniform"
        return attention_weights(eta, state.values.shape[1], state.mask, uniform=uniform,
                                 normalize=self.cfg.normalize_attention,
                                 sharpness=getattr(self.cfg, "attention_sharpness", 1.0))


# ----------------------------------------------------------------------------- losses

def pointer_targets(states: np.ndarray, plan_states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the pointer should be: ``states (B, T, 3)`` true states before each step,
    ``plan_states (B, J, 3)`` the plan's states (signature entry ``j`` at ``plan_states[:, j - 1]``;
    padding rows -1). Returns ``target (B, T)`` float32, the 1-based entry ``j`` whose state is
    the robot's, and ``mask (B, T)`` bool, False where the robot is off the plan."""
    states, plan_states = np.asarray(states), np.asarray(plan_states)
    if states.ndim != 3 or plan_states.ndim != 3 or states.shape[0] != plan_states.shape[0]:
        raise ValueError(f"states (B, T, 3) and plan_states (B, J, 3) expected, got {states.shape} and "
                         f"{plan_states.shape}")
    eq = (states[:, :, None, :] == plan_states[:, None, :, :]).all(-1)  # (B, T, J)
    mask = eq.any(-1)
    target = (eq.argmax(-1) + 1).astype(np.float32)
    return np.where(mask, target, 0.0).astype(np.float32), mask


def pointer_loss(etas: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Smooth-L1 between the pointer ``etas (B, T)`` and :func:`pointer_targets`' ``target``,
    averaged over the steps where ``mask`` holds (0 when none does)."""
    m = mask.to(etas.dtype)
    err = nn.functional.smooth_l1_loss(etas, target.to(etas.dtype), reduction="none")
    return (err * m).sum() / m.sum().clamp_min(1.0)


def match_loss(obs_feat: torch.Tensor, features: torch.Tensor, target: torch.Tensor, on_path: torch.Tensor,
               mask: torch.Tensor | None = None, *, temperature: float = 0.1) -> torch.Tensor:
    """Cross-entropy of the content match (not in the paper): ``obs_feat (B, T, D)`` the
    observations' ``psi(o_t)``, ``features (B, J, D)`` the signature's entries, ``target (B, T)``
    the 1-based entry of each step's true state (:func:`pointer_targets`), ``on_path (B, T)``
    the steps that have one, ``mask (B, J)`` the valid entries. The logits of step ``t`` are
    the cosines of ``psi(o_t)`` with every valid entry over ``temperature``; the loss is the
    mean over on-path steps (0 when there is none). Gradients reach both sides."""
    if obs_feat.ndim != 3 or features.ndim != 3 or obs_feat.shape[0] != features.shape[0]:
        raise ValueError(f"obs_feat (B, T, D) and features (B, J, D) expected, got {tuple(obs_feat.shape)} "
                         f"and {tuple(features.shape)}")
    if target.shape != obs_feat.shape[:2] or on_path.shape != obs_feat.shape[:2]:
        raise ValueError(f"target and on_path must be (B, T) = {tuple(obs_feat.shape[:2])}, got "
                         f"{tuple(target.shape)} and {tuple(on_path.shape)}")
    o = nn.functional.normalize(obs_feat, dim=-1)
    f = nn.functional.normalize(features.to(o.dtype), dim=-1)
    logits = torch.einsum("btd,bjd->btj", o, f) / float(temperature)
    if mask is not None:
        logits = logits.masked_fill(~mask.bool()[:, None, :], float("-inf"))
    idx = (target.long() - 1).clamp(0, features.shape[1] - 1)
    on = on_path.bool()
    if mask is not None:  # a target on a padded entry cannot be scored
        on = on & torch.gather(mask.bool(), 1, idx)
    if not bool(on.any()):
        return (o.sum() + f.sum()) * 0.0  # keeps the graph, no NaN from the masked logits
    ce = nn.functional.cross_entropy(logits[on], idx[on], reduction="mean")
    return ce


def turn_step_weights(optimal: np.ndarray | torch.Tensor, weight: float) -> torch.Tensor:
    """``optimal (B, T, 4)`` multi-hot optimal actions -> ``(B, T)`` float32 step weights:
    ``weight`` where forward is not optimal but some action is (a turn is needed), 1
    elsewhere (:attr:`PolicyConfig.turn_loss_weight`)."""
    opt = torch.as_tensor(optimal).bool()
    if opt.ndim != 3 or opt.shape[-1] != NUM_ACTIONS:
        raise ValueError(f"optimal must be (B, T, {NUM_ACTIONS}), got {tuple(opt.shape)}")
    turn = ~opt[..., FORWARD] & opt.any(-1)
    return torch.where(turn, torch.tensor(float(weight)), torch.tensor(1.0))


def stay_at_goal_targets(optimal: np.ndarray | torch.Tensor,
                         distance: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``optimal (B, T, 4)`` multi-hot optimal actions and ``distance (B, T')`` (``T' >= T``,
    the distance to the goal before each step) -> the same targets with ``STAY`` the only
    optimal action at the goal (distance 0) (:attr:`PolicyConfig.stay_at_goal`)."""
    opt = torch.as_tensor(optimal).bool()
    d = torch.as_tensor(np.asarray(distance))
    if opt.ndim != 3 or opt.shape[-1] != NUM_ACTIONS or d.ndim != 2 or d.shape[1] < opt.shape[1]:
        raise ValueError(f"optimal (B, T, {NUM_ACTIONS}) and distance (B, >= T) expected, got "
                         f"{tuple(opt.shape)} and {tuple(d.shape)}")
    at_goal = (d[:, : opt.shape[1]] == 0).to(opt.device)
    stay = torch.zeros_like(opt)
    stay[..., STAY] = True
    return torch.where(at_goal[..., None], stay, opt)


def imitation_loss(logits: torch.Tensor, target: torch.Tensor,
                   step_mask: torch.Tensor | None = None) -> torch.Tensor:
    """DAgger supervision. ``logits (B, T, 4)``; ``target (B, T)`` int64 actions, or
    ``(B, T, 4)`` multi-hot optimal actions (loss ``-log sum_{a optimal} p(a)``).
    Weighted mean over the steps by ``step_mask (B, T)`` (a 0/1 mask or step weights)."""
    logp = torch.log_softmax(logits, -1)
    if target.ndim == logits.ndim:
        opt = target.bool()
        nll = -torch.logsumexp(logp.masked_fill(~opt, float("-inf")), -1)
    else:
        nll = -logp.gather(-1, target.long()[..., None]).squeeze(-1)
    if step_mask is None:
        return nll.mean()
    m = step_mask.to(nll.dtype)
    nll = torch.where(m > 0, nll, torch.zeros_like(nll))
    return (nll * m).sum() / m.sum().clamp_min(1.0)


AUX_LOSSES: tuple[str, ...] = ("mse", "standardized", "contrastive")


def aux_loss(cfg: PolicyConfig, f_hat: torch.Tensor, f_real: torch.Tensor,
             mask: torch.Tensor | None = None) -> torch.Tensor:
    """The auxiliary feature loss ``cfg.aux_loss`` between synthesized and real features."""
    from .synthesizer import contrastive_aux_loss, feature_aux_loss

    if cfg.aux_loss == "contrastive":
        return contrastive_aux_loss(f_hat, f_real, mask)
    return feature_aux_loss(f_hat, f_real, mask, standardized=cfg.aux_loss == "standardized")


def policy_loss(cfg: PolicyConfig, logits: torch.Tensor, target: torch.Tensor, *,
                step_mask: torch.Tensor | None = None, f_hat: torch.Tensor | None = None,
                f_real: torch.Tensor | None = None,
                signature_mask: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """``imitation + cfg.aux_loss_weight * |f_hat - f_real|^2`` (the aux term only when both
    feature tensors are given). Returns the total and its parts as floats."""
    il = imitation_loss(logits, target, step_mask)
    total, parts = il, {"imitation": float(il.detach())}
    if f_hat is not None and f_real is not None:
        aux = aux_loss(cfg, f_hat, f_real, signature_mask)
        total = total + cfg.aux_loss_weight * aux
        parts["aux"] = float(aux.detach())
    parts["total"] = float(total.detach())
    return total, parts


# ----------------------------------------------------------------------------- executor

def plan_signature_inputs(plan: Plan, images: RegisteredImages | None,
                          resolution: int = 64) -> dict[str, np.ndarray]:
    """Plan and images as arrays in the plan's start frame: ``actions (J,)`` (``STAY``
    appended for the goal pose), ``poses (J, 3)``, ``image_poses (N, 3)``, ``images
    (N, res, res, 3)`` uint8 (when ``images`` is given)."""
    poses = np.asarray(plan.poses, dtype=np.float64).reshape(-1, 3)
    if not plan.ok or poses.shape[0] != len(plan.actions) + 1:
        raise ValueError(f"plan has {len(plan.actions)} actions and {poses.shape[0]} poses "
                         f"(ok = {plan.ok}); a signature needs K actions and K + 1 poses")
    origin = torch.as_tensor(poses[0])
    out = {"actions": np.array(list(plan.actions) + [STAY], dtype=np.int64),
           "poses": to_frame(torch.as_tensor(poses), origin).numpy()}
    if images is not None:
        if resolution not in images.rgb:
            raise ValueError(f"registered images have resolutions {sorted(images.rgb)}, need {resolution}")
        out["image_poses"] = to_frame(torch.as_tensor(np.asarray(images.poses, np.float64)), origin).numpy()
        out["images"] = images.rgb[resolution]
    return out


@torch.no_grad()
def signature_from_plan(plan: Plan, images: RegisteredImages | None, *, uses_features: bool,
                        encoder: nn.Module | None = None,
                        synthesizer: FeatureSynthesizer | None = None,
                        device: str | torch.device = "cpu") -> tuple[Signature, torch.Tensor | None]:
    """A batch-1 :class:`Signature` for ``plan`` (poses relative to its start pose), with
    features synthesized from ``images`` when ``uses_features``. Returns it and the
    synthesizer's weights ``(1, J, N)`` (None for actions-only)."""
    res = encoder.cfg.resolution if encoder is not None else 64
    d = plan_signature_inputs(plan, images if uses_features else None, res)
    actions = torch.as_tensor(d["actions"], device=device)[None]
    poses = torch.as_tensor(d["poses"], dtype=torch.float32, device=device)[None]
    if not uses_features:
        return Signature(actions, poses), None
    if encoder is None or synthesizer is None or images is None:
        raise ValueError("a features+actions signature needs images, an encoder and a synthesizer")
    ims = to_tensor(d["images"]).to(device)[None]
    feats = encode_images(encoder, ims)
    ipose = torch.as_tensor(d["image_poses"], dtype=torch.float32, device=device)[None]
    f_hat, w = synthesizer(feats, ipose, poses)
    return Signature(actions, poses, f_hat), w


EVAL_OPTIONS: tuple[str, ...] = ("pointer_match", "pointer_match_behind", "pointer_match_ahead")
"""The :class:`PolicyConfig` fields :func:`with_options` may set on a trained policy: they act
at evaluation time only and change no weight."""


def with_options(policy: nn.Module, **options) -> nn.Module:
    """``policy`` evaluated with :data:`EVAL_OPTIONS` over its config (``pointer_match="none"``:
    the paper's sequential pointer on the same weights): a shallow copy sharing every
    parameter, ``policy`` itself unchanged; ``policy`` itself when nothing changes. ValueError
    for another field or a policy without that field."""
    bad = sorted(set(options) - set(EVAL_OPTIONS))
    if bad:
        raise ValueError(f"with_options: {', '.join(bad)} is not an evaluation-time option; "
                         f"choose from {', '.join(EVAL_OPTIONS)}")
    cfg = getattr(policy, "cfg", None)
    missing = [k for k in options if not hasattr(cfg, k)]
    if missing:
        raise ValueError(f"with_options: {type(policy).__name__} has no option {', '.join(missing)}")
    if all(getattr(cfg, k) == v for k, v in options.items()):
        return policy
    import copy
    from dataclasses import replace

    out = copy.copy(policy)  # a new __dict__: setting cfg here leaves `policy` as it is
    object.__setattr__(out, "cfg", replace(cfg, **options))
    return out


class LearnedExecutor:
    """:class:`~sim.types.Executor` for a trained policy (:class:`PathSignaturePolicy` or a
    baseline from :mod:`learned.baselines`): ``reset`` builds the signature from the plan
    and the registered images (through ``encoder`` and ``synthesizer``), ``act`` encodes
    ``observation[f"rgb_{res}"]``, steps the policy and returns the argmax action.

    Deterministic (no sampling); runs under ``torch.no_grad()`` and never changes the
    modules' train/eval mode. A failed or empty plan gives ``STAY`` every step.
    ``trace`` keeps, per step, the pointer ``eta`` and the attention weights; ``weights``
    the synthesizer's contribution weights ``(J, N)`` of the last reset.
    """

    def __init__(self, model: nn.Module, synthesizer: FeatureSynthesizer | None = None,
                 encoder: nn.Module | None = None, device: str | torch.device = "cpu") -> None:
        self.model = model
        self.synthesizer = synthesizer
        self.encoder = encoder if encoder is not None else getattr(model, "encoder", None)
        if self.encoder is None:
            raise ConfigError("LearnedExecutor needs an encoder (psi) for the observations")
        self.device = torch.device(device)
        self.uses_features = bool(model.cfg.uses_features)
        if self.uses_features and synthesizer is None:
            raise ConfigError('LearnedExecutor: a "features+actions" policy needs a synthesizer')
        self.resolution = int(self.encoder.cfg.resolution)
        self._state: PolicyState | None = None
        self.weights: np.ndarray | None = None
        self.trace: list[dict[str, np.ndarray | float]] = []

    @torch.no_grad()
    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self.trace = []
        self.weights = None
        if not plan.ok or len(plan.actions) == 0:
            self._state = None
            return
        sig, w = signature_from_plan(plan, images, uses_features=self.uses_features,
                                     encoder=self.encoder, synthesizer=self.synthesizer,
                                     device=self.device)
        self.weights = None if w is None else w[0].cpu().numpy()
        self._state = self.model.init_state(sig)

    @torch.no_grad()
    def act(self, observation: dict[str, np.ndarray]) -> int:
        if self._state is None:
            return STAY
        key = f"rgb_{self.resolution}"
        if key not in observation:
            raise KeyError(f"observation has {sorted(observation)}, the encoder needs {key!r}")
        x = to_tensor(observation[key]).to(self.device)[None]
        eta = float(self._state.eta[0])
        logits, self._state = self.model.step(self.encoder(x), self._state)
        att = self._state.attention
        self.trace.append({"eta": eta, "attention": None if att is None else att[0].cpu().numpy(),
                           "logits": logits[0].cpu().numpy()})
        return int(logits[0].argmax())


# ----------------------------------------------------------------------------- batched (training)

def rollout_poses(start_pose: torch.Tensor, actions: torch.Tensor, step_m: float = 0.40) -> torch.Tensor:
    """Dead-reckoned plan poses: ``start_pose (B, 3)``, ``actions (B, L)`` (negative =
    padding, treated as ``STAY``) -> ``(B, L + 1, 3)``; forward moves ``step_m`` along the
    heading, left / right turn by +/- 90 degrees (the lattice's noise-free kinematics)."""
    if start_pose.ndim != 2 or start_pose.shape[-1] != 3 or actions.shape[:1] != start_pose.shape[:1]:
        raise ValueError(f"rollout_poses: start_pose (B, 3), actions (B, L); got "
                         f"{tuple(start_pose.shape)} and {tuple(actions.shape)}")
    x, y, yaw = start_pose.unbind(-1)
    out = [start_pose]
    half = torch.pi / 2
    for k in range(actions.shape[1]):
        a = actions[:, k]
        yaw = yaw + half * (a == 1).to(yaw.dtype) - half * (a == 2).to(yaw.dtype)
        fwd = (a == 3).to(x.dtype) * step_m
        x, y = x + fwd * torch.cos(yaw), y + fwd * torch.sin(yaw)
        out.append(torch.stack([x, y, yaw], -1))
    return torch.stack(out, 1)


def signature_from_batch(batch: dict, *, uses_features: bool, encoder: nn.Module | None = None,
                         synthesizer: FeatureSynthesizer | None = None,
                         device: str | torch.device = "cpu", step_m: float = 0.40,
                         ref_feats: torch.Tensor | None = None) -> tuple[Signature, torch.Tensor | None]:
    """A batched :class:`Signature` from :class:`learned.data.PathFollowBatcher`'s
    reference arrays (``plan_actions`` padded with -1, ``plan_len``, ``start_pose``,
    ``ref_images``, ``ref_poses``, ``ref_mask``): ``J = L + 1`` entries (``STAY`` at the
    goal, mask ``j <= plan_len``), poses dead-reckoned (:func:`rollout_poses`) and, like the
    reference poses, expressed in the start frame. ``ref_feats (B, K, D)`` skips encoding.
    Returns it and the synthesizer weights ``(B, J, K)`` (None for actions-only). Runs with
    gradients (for end-to-end training); wrap in ``torch.no_grad()`` for rollouts."""
    pa = torch.as_tensor(np.asarray(batch["plan_actions"]), device=device).long()
    plen = torch.as_tensor(np.asarray(batch["plan_len"]), device=device).long()
    start = torch.as_tensor(np.asarray(batch["start_pose"]), device=device).float()
    b, lmax = pa.shape
    j = torch.arange(lmax + 1, device=device)
    mask = j[None, :] <= plen[:, None]
    actions = torch.cat([pa.clamp_min(0), pa.new_zeros(b, 1)], 1)
    actions = torch.where(j[None, :] < plen[:, None], actions, torch.full_like(actions, STAY))
    poses = to_frame(rollout_poses(start, actions[:, :-1], step_m), start[:, None])
    if not uses_features:
        return Signature(actions, poses, None, mask), None
    if synthesizer is None or (encoder is None and ref_feats is None):
        raise ValueError("a features+actions signature needs a synthesizer and an encoder (or ref_feats)")
    if ref_feats is None:
        ref_feats = encode_images(encoder, to_tensor(np.asarray(batch["ref_images"])).to(device))
    ipose = to_frame(torch.as_tensor(np.asarray(batch["ref_poses"]), device=device).float(), start[:, None])
    imask = torch.as_tensor(np.asarray(batch["ref_mask"]), device=device).bool()
    f_hat, w = synthesizer(ref_feats, ipose, poses, image_mask=imask)
    return Signature(actions, poses, f_hat, mask), w


class BatchedPolicy:
    """The ``policy(obs, t) -> actions`` callable (with ``reset(refs)``) that
    :func:`learned.data.dagger_rollout` / :class:`learned.data.PathFollowBatcher` drive:
    ``reset`` builds the batched signature, ``__call__`` encodes ``obs (B, R, R, 3)`` uint8,
    steps the policy and returns the ``(B,)`` argmax actions. No gradients."""

    def __init__(self, model: nn.Module, synthesizer: FeatureSynthesizer | None = None,
                 encoder: nn.Module | None = None, device: str | torch.device = "cpu",
                 step_m: float = 0.40) -> None:
        self.model, self.synthesizer = model, synthesizer
        self.encoder = encoder if encoder is not None else getattr(model, "encoder", None)
        if self.encoder is None:
            raise ConfigError("BatchedPolicy needs an encoder (psi) for the observations")
        self.device, self.step_m = torch.device(device), float(step_m)
        self._state: PolicyState | None = None
        self.eta: list[np.ndarray] = []
        """Per step since the last reset: the pointer ``eta`` (B,) the step's action read."""

    @torch.no_grad()
    def reset(self, refs: dict) -> None:
        sig, _ = signature_from_batch(refs, uses_features=bool(self.model.cfg.uses_features),
                                      encoder=self.encoder, synthesizer=self.synthesizer,
                                      device=self.device, step_m=self.step_m)
        self.reset_with(sig)

    @torch.no_grad()
    def reset_with(self, signature: Signature) -> None:
        """``reset`` from a signature built elsewhere (its features are detached here): a
        training loop that builds the batch's signature once, with gradients, for both its
        rollout and its loss (:class:`learned.loops_policy.SharedSignaturePolicy`)."""
        if signature.features is not None:
            signature = Signature(signature.actions, signature.poses, signature.features.detach(),
                                  signature.mask)
        self._state = self.model.init_state(signature)
        self.eta = []

    @torch.no_grad()
    def __call__(self, obs: np.ndarray, t: int) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("BatchedPolicy.reset(refs) must be called before stepping")
        x = to_tensor(np.asarray(obs)).to(self.device)
        pre = getattr(self._state, "eta", None)
        logits, self._state = self.model.step(self.encoder(x), self._state)
        eta = read_pointer(self.model, self._state, pre)
        if eta is not None:
            self.eta.append(eta.detach().cpu().numpy().reshape(-1).copy())
        return logits.argmax(-1).cpu().numpy().astype(np.int64)
