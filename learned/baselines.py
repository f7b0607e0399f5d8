"""The paper's plan-execution baselines (besides learned action execution, which is
:class:`~learned.policy.PathSignaturePolicy` with ``PolicyConfig(signature="actions")``).

* :class:`VanillaGRUPolicy`: a GRU encodes the whole signature into one fixed vector;
  a policy GRU cell uses it with the current observation's features (no pointer).
* :class:`NearestNeighborPolicy`: a learned, differentiable nearest neighbor. The
  observation's features and the signature views' features go through a learned linear
  map; a softmax over their cosine similarities (learned temperature) picks the
  signature step, and the action distribution is the same soft mixture of the steps'
  action one-hots ``a_j``. Needs signature features; stateless.
* :class:`OpenLoopExecutor`: replays the plan (re-exported from :mod:`sim.executors`).

All share the :class:`~learned.policy.PathSignaturePolicy` interface (``init_state``,
``step``, ``forward``) so :class:`~learned.policy.LearnedExecutor` runs them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from sim.config import ConfigError
from sim.executors import OpenLoopExecutor
from sim.types import NUM_ACTIONS

from .policy import PolicyConfig, PolicyState, Signature, SignatureEmbedding, _SequencePolicy
from .synthesizer import normalized_weights

__all__ = ["VanillaGRUPolicy", "NearestNeighborPolicy", "OpenLoopExecutor"]


class VanillaGRUPolicy(_SequencePolicy):
    """Plan GRU over ``varphi(Xi_j)`` -> context ``c`` (its state after the last valid
    entry); ``zeta_{t+1} = GRUCell([c; psi(o_t)], zeta_t)``; action from ``[zeta_{t+1}; c]``.
    ``cfg.attention`` is ignored; ``eta`` stays 1 (kept for the shared interface)."""

    def __init__(self, cfg: PolicyConfig | None = None, encoder: nn.Module | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or PolicyConfig()
        self.encoder = encoder
        self.embed = SignatureEmbedding(cfg)
        self.plan_gru = nn.GRU(cfg.value_dim, cfg.hidden, batch_first=True)
        self.obs_in = nn.Linear(cfg.feature_dim, cfg.hidden)
        self.cell = nn.GRUCell(2 * cfg.hidden, cfg.hidden)
        self.head = nn.Sequential(nn.Linear(2 * cfg.hidden, cfg.hidden), nn.ReLU(),
                                  nn.Linear(cfg.hidden, NUM_ACTIONS))

    def init_state(self, signature: Signature) -> PolicyState:
        tokens = self.embed(signature)
        out, _ = self.plan_gru(tokens)  # (B, J, H); causal, so padding after the end is harmless
        b = signature.batch
        if signature.mask is None:
            last = torch.full((b,), signature.length - 1, dtype=torch.long, device=out.device)
        else:
            last = (signature.mask.long().sum(1) - 1).clamp_min(0)
        context = out[torch.arange(b, device=out.device), last]
        zeta = out.new_zeros(b, self.cfg.hidden)
        return PolicyState(zeta, out.new_ones(b), context, None, None, signature.actions)

    def step(self, obs_feat: torch.Tensor, state: PolicyState) -> tuple[torch.Tensor, PolicyState]:
        if obs_feat.ndim != 2 or obs_feat.shape[-1] != self.cfg.feature_dim:
            raise ValueError(f"obs_feat must be (B, {self.cfg.feature_dim}), got {tuple(obs_feat.shape)}")
        c = state.values
        o = torch.relu(self.obs_in(obs_feat.to(c.dtype)))
        zeta = self.cell(torch.cat([c, o], -1), state.zeta)
        return self.head(torch.cat([zeta, c], -1)), state._replace(zeta=zeta)


class NearestNeighborPolicy(_SequencePolicy):
    """``p_j = softmax_j(s * cos(g(psi(o_t)), g(f_j)))``; action probabilities
    ``sum_j p_j onehot(a_j)``; logits are their logs. ``g`` is a learned linear map
    (``feature_dim -> value_dim``), ``s = exp(log_scale)`` a learned inverse temperature.
    Both sides are centred on the mean projected signature feature before the cosine
    (features share a large common component, e.g. an untrained encoder's biases); the
    state's ``zeta`` holds that centre. ``eta`` reports the expected (1-based) matched
    step ``sum_j p_j j``."""

    def __init__(self, cfg: PolicyConfig | None = None, encoder: nn.Module | None = None,
                 init_scale: float = 20.0) -> None:
        super().__init__()
        self.cfg = cfg = cfg or PolicyConfig()
        if not cfg.uses_features:
            raise ConfigError('NearestNeighborPolicy needs PolicyConfig.signature = "features+actions"')
        self.encoder = encoder
        self.proj = nn.Linear(cfg.feature_dim, cfg.value_dim)
        self.log_scale = nn.Parameter(torch.tensor(math.log(init_scale)))

    def _key(self, f: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
        return nn.functional.normalize(self.proj(f.to(self.proj.weight.dtype)) - centre, dim=-1, eps=1e-8)

    def init_state(self, signature: Signature) -> PolicyState:
        if signature.features is None:
            raise ValueError("NearestNeighborPolicy needs Signature.features")
        z = self.proj(signature.features.to(self.proj.weight.dtype))  # (B, J, V)
        mask = None if signature.mask is None else signature.mask.bool()
        m = torch.ones_like(z[..., 0]) if mask is None else mask.to(z.dtype)
        centre = (z * m[..., None]).sum(1) / m.sum(1, keepdim=True).clamp_min(1.0)  # (B, V)
        keys = nn.functional.normalize(z - centre[:, None], dim=-1, eps=1e-8)
        b = signature.batch
        return PolicyState(centre, keys.new_ones(b), keys, mask, None, signature.actions)

    def step(self, obs_feat: torch.Tensor, state: PolicyState) -> tuple[torch.Tensor, PolicyState]:
        if obs_feat.ndim != 2 or obs_feat.shape[-1] != self.cfg.feature_dim:
            raise ValueError(f"obs_feat must be (B, {self.cfg.feature_dim}), got {tuple(obs_feat.shape)}")
        q = self._key(obs_feat, state.zeta)
        sim = torch.einsum("bjv,bv->bj", state.values, q) * self.log_scale.exp()
        p = normalized_weights(sim, state.mask, "softmax")  # (B, J)
        onehot = nn.functional.one_hot(state.actions, NUM_ACTIONS).to(p.dtype)
        probs = torch.einsum("bj,bja->ba", p, onehot)
        j = torch.arange(1, p.shape[1] + 1, dtype=p.dtype, device=p.device)
        eta = (p * j).sum(-1)
        return torch.log(probs + 1e-6), state._replace(eta=eta, attention=p)
