"""The learned planner of Gupta et al. 2017 (Sec. 3.2): value iteration as a conv net
with max over channels (Value Iteration Networks), on the lattice's state space.

Grid and state conventions (see :mod:`learned`):

* The planning grid is the allocentric map, ``M x M`` cells of ``cell_m`` = 0.4 m =
  one lattice step; a planner state is ``(theta, row, col)`` with ``theta`` in
  {0: +x, 1: +y, 2: -x, 3: -y}. Rows run along +y, so ``theta`` moves ``(row, col)`` by
  :data:`DIRS_RC` = (0, +1), (+1, 0), (0, -1), (-1, 0).
* Actions 0 stay, 1 left (theta + 1), 2 right (theta - 1), 3 forward (one cell along theta;
  a forward that would leave the grid, or is marked blocked, stays in place: the
  lattice's dynamics).
* Tensors: rewards, Q values and logits ``(B, 4 theta, 4 actions, M, M)``; values
  ``(B, 4 theta, M, M)``; ``forward_blocked`` ``(B, 4, M, M)`` bool.

A lattice window maps lattice node ``(ix, iy)`` to cell ``(row, col) = (iy - iy0, ix - ix0)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from sim.config import ConfigError, check_range
from sim.lattice import UNREACHABLE, Lattice, LatticeConfig
from sim.types import FORWARD, LEFT, RIGHT, STAY, MapOutput, Plan

#: (drow, dcol) of a forward move for theta = 0..3
DIRS_RC = ((0, 1), (1, 0), (0, -1), (-1, 0))
#: a value below -BIG / 2 means "cannot reach the goal" in the hand-set recursion
BIG = 1.0e6


@dataclass(frozen=True)
class PlannerConfig:
    """Value-iteration planner settings."""

    map_size: int = 40
    """M: the planning grid is M x M cells (keep it near 32-40 on a 2-core CPU)."""
    cell_m: float = 0.4
    """Planning cell size (metres): one lattice step."""
    in_channels: int = 32
    """Channels of the input map (the mapper's ``channels``)."""
    hidden: int = 64
    """Hidden channels of the reward network."""
    iterations: int = 40
    """K: value-iteration steps (a plan can be read off up to about K actions from the goal)."""
    reward_kernel: int = 3
    """Kernel of the reward network's first conv (odd; 1 makes it cell-local)."""
    transition: str = "fixed"
    """``"fixed"`` (the paper's): a forward always reaches the next cell in value iteration.
    ``"free-space-gated"`` (not in the paper): a forward reaches it with the probability
    that the next cell is free and stays otherwise (:func:`successor_values`' ``forward_gate``),
    the probability coming from the mapper's free-space head, so that the planner knows where
    walls are (docs/notes/2026-12-17-learned-plans-run-into-walls.md)."""
    reward: str = "free"
    """``"free"`` (the paper's): the reward network's output, of any sign. ``"cost"`` (not in
    the paper): ``-softplus`` of it, so every action costs, and 0 for every action at the goal
    cell, as in :func:`handset_reward`: value iteration then computes a cost-to-go, whose
    greedy read-off cannot circle around a cell of positive reward and ends on the goal
    whenever the goal is reachable within K backups."""

    def __post_init__(self) -> None:
        o = "PlannerConfig"
        check_range(o, "map_size", self.map_size, 4, 256, integer=True)
        check_range(o, "cell_m", self.cell_m, 0.01, 10.0)
        check_range(o, "in_channels", self.in_channels, 1, 1024, integer=True)
        check_range(o, "hidden", self.hidden, 1, 1024, integer=True)
        check_range(o, "iterations", self.iterations, 1, 1000, integer=True)
        check_range(o, "reward_kernel", self.reward_kernel, 1, 9, integer=True)
        if self.reward_kernel % 2 == 0:
            raise ConfigError(f"{o}.reward_kernel = {self.reward_kernel} must be odd")
        if self.transition not in TRANSITIONS:
            raise ConfigError(f"{o}.transition = {self.transition!r}; choose one of {', '.join(TRANSITIONS)}")
        if self.reward not in REWARDS:
            raise ConfigError(f"{o}.reward = {self.reward!r}; choose one of {', '.join(REWARDS)}")

    @property
    def gated(self) -> bool:
        return self.transition == "free-space-gated"


#: value-iteration transition models (:attr:`PlannerConfig.transition`)
TRANSITIONS = ("fixed", "free-space-gated")
#: reward parametrizations (:attr:`PlannerConfig.reward`)
REWARDS = ("free", "cost")


# --------------------------------------------------------------------------- VI core


def forward_shift(x: torch.Tensor) -> torch.Tensor:
    """``(B, 4, M, M)`` -> ``(B, 4, M, M)``: ``out[:, t, r, c] = x[:, t, (r, c) + DIRS_RC[t]]``,
    the value at the cell a forward along ``t`` leads to; at the far border the replicated
    edge is the cell itself (the forward stays)."""
    f0 = torch.cat([x[:, 0, :, 1:], x[:, 0, :, -1:]], dim=-1)
    f1 = torch.cat([x[:, 1, 1:, :], x[:, 1, -1:, :]], dim=-2)
    f2 = torch.cat([x[:, 2, :, :1], x[:, 2, :, :-1]], dim=-1)
    f3 = torch.cat([x[:, 3, :1, :], x[:, 3, :-1, :]], dim=-2)
    return torch.stack([f0, f1, f2, f3], dim=1)


def forward_gate_from_free(free_prob: torch.Tensor) -> torch.Tensor:
    """``(B, M, M)`` free-space probability per cell -> ``(B, 4, M, M)``: the probability
    that a forward along each ``theta`` succeeds (that its destination cell is free)."""
    if free_prob.ndim != 3 or free_prob.shape[-1] != free_prob.shape[-2]:
        raise ValueError(f"free-space probability must be (B, M, M), got {tuple(free_prob.shape)}")
    return forward_shift(free_prob[:, None].expand(-1, 4, -1, -1))


def successor_values(v: torch.Tensor, forward_blocked: torch.Tensor | None = None,
                     forward_gate: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, 4, M, M)`` values -> ``(B, 4, 4, M, M)``: the value of the state each action leads to.

    ``forward_gate`` ``(B, 4, M, M)`` in [0, 1]: the forward's value is ``g * V(next) +
    (1 - g) * V(here)`` (an expected value under a forward that succeeds with probability g)."""
    left = v.roll(-1, dims=1)  # left[:, t] = v[:, t + 1]
    right = v.roll(1, dims=1)  # right[:, t] = v[:, t - 1]
    fwd = forward_shift(v)
    if forward_gate is not None:
        fwd = v + forward_gate * (fwd - v)
    if forward_blocked is not None:
        fwd = torch.where(forward_blocked, v, fwd)
    return torch.stack([v, left, right, fwd], dim=2)


def vi_core(
    reward: torch.Tensor,
    iterations: int,
    forward_blocked: torch.Tensor | None = None,
    v0: torch.Tensor | None = None,
    forward_gate: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``iterations`` Bellman backups ``Q_a(s) = R_a(s) + V(next(s, a))``, ``V = max_a Q_a``.

    ``reward`` ``(B, 4, 4, M, M)``; ``forward_blocked`` ``(B, 4, M, M)`` bool or None (only
    the grid border blocks); ``v0`` ``(B, 4, M, M)`` (default zeros); ``forward_gate``
    ``(B, 4, M, M)``: see :func:`successor_values`. Returns the last
    ``(Q (B, 4, 4, M, M), V (B, 4, M, M))``. Differentiable in ``reward`` and ``v0``
    (max is piecewise linear).
    """
    if reward.ndim != 5 or reward.shape[1:3] != (4, 4) or reward.shape[-1] != reward.shape[-2]:
        raise ValueError(f"reward must be (B, 4, 4, M, M), got {tuple(reward.shape)}")
    b, _, _, m, _ = reward.shape
    if forward_blocked is not None and forward_blocked.shape != (b, 4, m, m):
        raise ValueError(f"forward_blocked must be ({b}, 4, {m}, {m}), got {tuple(forward_blocked.shape)}")
    if forward_gate is not None and forward_gate.shape != (b, 4, m, m):
        raise ValueError(f"forward_gate must be ({b}, 4, {m}, {m}), got {tuple(forward_gate.shape)}")
    if iterations < 1:
        raise ValueError(f"iterations must be >= 1, got {iterations}")
    v = reward.new_zeros(b, 4, m, m) if v0 is None else v0
    q = reward
    for _ in range(iterations):
        q = reward + successor_values(v, forward_blocked, forward_gate)
        v = q.amax(dim=2)
    return q, v


def handset_reward(node_valid: torch.Tensor, goal_rc: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Reward ``(1, 4, 4, M, M)``: -1 per action, 0 for every action at the goal cell; and
    ``v0`` ``(1, 4, M, M)``: 0 at the goal, ``-BIG`` elsewhere. With these, V after K
    backups is minus the distance in actions (turns count) for every state within K."""
    m = node_valid.shape[-1]
    r = torch.full((1, 4, 4, m, m), -1.0, dtype=torch.float64)
    r[..., goal_rc[0], goal_rc[1]] = 0.0
    v0 = torch.full((1, 4, m, m), -BIG, dtype=torch.float64)
    v0[..., goal_rc[0], goal_rc[1]] = 0.0
    return r, v0


def blocked_from_grid(forward_ok: np.ndarray, node_valid: np.ndarray) -> torch.Tensor:
    """``forward_ok`` ``(4, M, M)`` and ``node_valid`` ``(M, M)`` -> ``forward_blocked`` ``(1, 4, M, M)``:
    a forward is blocked unless allowed, from a valid node, into a valid node in the grid."""
    ok = np.asarray(forward_ok, bool) & np.asarray(node_valid, bool)[None]
    m = node_valid.shape[-1]
    for t, (dr, dc) in enumerate(DIRS_RC):
        dest = np.zeros((m, m), bool)
        rs, cs = slice(max(dr, 0), m + min(dr, 0)), slice(max(dc, 0), m + min(dc, 0))
        rd, cd = slice(max(-dr, 0), m + min(-dr, 0)), slice(max(-dc, 0), m + min(-dc, 0))
        dest[rd, cd] = node_valid[rs, cs]
        ok[t] &= dest
    return torch.as_tensor(~ok).unsqueeze(0)


def node_mask_blocked(free_prob, threshold: float, keep=()) -> torch.Tensor:
    """A free-space probability ``(M, M)`` on the planning cells -> ``forward_blocked``
    ``(1, 4, M, M)``: cells with probability at most ``threshold`` are invalid (the cells in
    ``keep``, ``(row, col)`` such as the start and the goal, stay valid), and a forward from or
    into an invalid cell is blocked (:func:`blocked_from_grid`)."""
    free = np.asarray(free_prob, np.float64)
    if free.ndim != 2 or free.shape[0] != free.shape[1]:
        raise ValueError(f"free-space probability must be (M, M), got {free.shape}")
    if not 0.0 <= float(threshold) <= 1.0:
        raise ValueError(f"threshold {threshold} is out of range [0, 1]")
    valid = free > float(threshold)
    for r, c in keep:
        valid[int(r), int(c)] = True
    return blocked_from_grid(np.ones((4, *valid.shape), bool), valid)


def lattice_plan_window(
    lattice: Lattice, start, goal, map_size: int
) -> tuple[tuple[int, int], tuple[float, float]]:
    """The planning window of an episode, aligned with the lattice (one cell per node, as
    in training) and centred between ``start`` and ``goal`` (lattice states): ``((ix0, iy0),
    origin)``, cell ``(row, col)`` is node ``(ix0 + col, iy0 + row)`` and ``origin`` the
    window's centre (metres), the ``origin`` :meth:`learned.mapper.Mapper.build_map` takes."""
    m = int(map_size)
    step = lattice.config.step_m
    ix0 = (int(start[0]) + int(goal[0])) // 2 - m // 2
    iy0 = (int(start[1]) + int(goal[1])) // 2 - m // 2
    x0, y0 = (float(v) - step / 2 for v in lattice.node_xy(ix0, iy0))
    return (ix0, iy0), (x0 + m * step / 2, y0 + m * step / 2)


def value_iteration_bfs_check(
    forward_ok: np.ndarray, node_valid: np.ndarray, goal_rc: tuple[int, int], iterations: int
) -> tuple[np.ndarray, torch.Tensor]:
    """Hand-set value iteration on a grid (no learning, float64): ``(dist, q)``.

    ``dist`` ``(4, M, M)`` float: actions to reach the goal cell in any orientation
    (turns count), ``inf`` where unreachable within ``iterations`` or invalid; it equals
    BFS distances on the ``(theta, row, col)`` graph. ``q`` ``(1, 4, 4, M, M)``: the last Q
    (its argmax set is the optimal-action set; :func:`read_plan` can follow it).
    """
    node_valid = np.asarray(node_valid, bool)
    if not node_valid[goal_rc]:
        raise ValueError(f"goal {goal_rc} is not a valid cell")
    blocked = blocked_from_grid(forward_ok, node_valid)
    r, v0 = handset_reward(torch.as_tensor(node_valid), goal_rc)
    q, v = vi_core(r, iterations, blocked, v0)
    d = -v[0].numpy()
    d[(d > BIG / 2) | ~node_valid[None]] = np.inf
    return d, q


# --------------------------------------------------------------------------- module


def goal_map(goal: torch.Tensor, m: int) -> torch.Tensor:
    """``(B, 2)`` long (row, col) -> ``(B, 1, M, M)`` one-hot; a ``(B, 1, M, M)`` map passes through."""
    if goal.ndim == 4:
        if goal.shape[1:] != (1, m, m):
            raise ValueError(f"goal map must be (B, 1, {m}, {m}), got {tuple(goal.shape)}")
        return goal
    if goal.ndim != 2 or goal.shape[1] != 2:
        raise ValueError(f"goal must be (B, 2) (row, col) or (B, 1, M, M), got {tuple(goal.shape)}")
    g = goal.long()
    if (g < 0).any() or (g >= m).any():
        raise ValueError(f"goal cells {g.tolist()} outside the {m} x {m} grid")
    out = torch.zeros(goal.shape[0], 1, m * m, device=goal.device)
    out[torch.arange(goal.shape[0]), 0, g[:, 0] * m + g[:, 1]] = 1.0
    return out.view(-1, 1, m, m)


class ValueIterationPlanner(nn.Module):
    """``forward(world_map (B, C, M, M), goal (B, 2) | (B, 1, M, M)) -> logits (B, 4, 4, M, M)``.

    Reward = conv net over ``[map, goal one-hot]`` (16 channels: 4 theta x 4 actions),
    then :func:`vi_core` for K iterations; the logits are the final Q values.
    """

    def __init__(self, cfg: PlannerConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or PlannerConfig()
        k = cfg.reward_kernel
        self.reward_net = nn.Sequential(
            nn.Conv2d(cfg.in_channels + 1, cfg.hidden, k, padding=k // 2), nn.ReLU(inplace=True),
            nn.Conv2d(cfg.hidden, cfg.hidden, 3, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(cfg.hidden, 16, 1),
        )

    def with_iterations(self, iterations: int | None) -> ValueIterationPlanner:
        """This planner with K = ``iterations`` value-iteration steps (None or the same K: itself);
        the copy shares the weights, so that a model trained with one K plans with another."""
        if iterations is None or int(iterations) == self.cfg.iterations:
            return self
        import copy
        from dataclasses import replace

        other = copy.copy(self)
        other.cfg = replace(self.cfg, iterations=int(iterations))  # checks the range
        return other

    def reward(self, world_map: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        m, c = self.cfg.map_size, self.cfg.in_channels
        if world_map.ndim != 4 or world_map.shape[1:] != (c, m, m):
            raise ValueError(f"map must be (B, {c}, {m}, {m}), got {tuple(world_map.shape)}")
        g = goal_map(goal, m).to(world_map.dtype)
        if g.shape[0] != world_map.shape[0]:
            raise ValueError(f"goal batch {g.shape[0]} != map batch {world_map.shape[0]}")
        r = self.reward_net(torch.cat([world_map, g], 1)).view(-1, 4, 4, m, m)
        if self.cfg.reward == "cost":  # every action costs, none at the goal cell
            r = -nn.functional.softplus(r) * (1.0 - g)[:, None]
        return r

    def value(
        self, world_map: torch.Tensor, goal: torch.Tensor, forward_blocked: torch.Tensor | None = None,
        free_prob: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(logits (B, 4, 4, M, M), V (B, 4, M, M))``. ``free_prob`` ``(B, M, M)``: the
        free-space probability per cell, which a ``"free-space-gated"`` planner needs (and
        a ``"fixed"`` one does not take)."""
        gate = None
        if self.cfg.gated:
            if free_prob is None:
                raise ValueError("a free-space-gated planner needs free_prob (B, M, M)")
            gate = forward_gate_from_free(free_prob.to(world_map.dtype))
        elif free_prob is not None:
            raise ValueError("free_prob is for a free-space-gated planner; this one is 'fixed'")
        return vi_core(self.reward(world_map, goal), self.cfg.iterations, forward_blocked,
                       forward_gate=gate)

    def forward(
        self, world_map: torch.Tensor, goal: torch.Tensor, forward_blocked: torch.Tensor | None = None,
        free_prob: torch.Tensor | None = None,
    ) -> torch.Tensor:
        return self.value(world_map, goal, forward_blocked, free_prob)[0]

    @torch.no_grad()
    def plan(
        self,
        world_map: MapOutput,
        start: np.ndarray,
        goal: np.ndarray,
        *,
        lattice: LatticeConfig | None = None,
        max_steps: int | None = None,
        forward_blocked: torch.Tensor | None = None,
    ) -> Plan:
        """:class:`sim.types.Planner` on a :meth:`learned.mapper.Mapper.build_map` output.

        World poses -> local (minus ``data["origin"]``) -> cells; greedy read-off; the
        visited cells' centres -> world poses; ``states`` are the nearest lattice states
        under ``lattice`` (default :class:`LatticeConfig`). ``info["stopped"]`` says why
        the read-off ended, ``info["reached_goal"]`` whether it ended on the goal cell.
        ``forward_blocked`` ``(1, 4, M, M)``: forwards value iteration and the read-off
        treat as blocked (e.g. :func:`node_mask_blocked`; the paper's planner has none).
        A ``"free-space-gated"`` planner reads the map's ``free_space`` (the mapper's head,
        on the planner's cells).
        """
        if not world_map.ok or not isinstance(world_map.data, dict) or "map" not in world_map.data:
            return Plan.failure("no learned map")
        d = world_map.data
        m, cell = self.cfg.map_size, self.cfg.cell_m
        ox, oy = d["origin"]

        def cell_of(p) -> tuple[int, int, int]:
            x, y, yaw = (float(v) for v in p)
            col = math.floor((x - ox) / cell + m / 2)
            row = math.floor((y - oy) / cell + m / 2)
            return int(round(yaw / (math.pi / 2))) % 4, row, col

        s, g = cell_of(start), cell_of(goal)
        for name, (_, r, c) in (("start", s), ("goal", g)):
            if not (0 <= r < m and 0 <= c < m):
                return Plan.failure(f"{name} outside the planning grid")
        dev = next(self.parameters()).device
        fmap = d["map"].to(dev)[None] if d["map"].ndim == 3 else d["map"].to(dev)
        blk = None if forward_blocked is None else torch.as_tensor(forward_blocked, dtype=torch.bool).to(dev)
        free = None
        if self.cfg.gated:
            if world_map.free_space is None or world_map.free_space.shape != (m, m):
                return Plan.failure("a free-space-gated planner needs the map's free-space grid (M x M)")
            free = torch.as_tensor(world_map.free_space, dtype=torch.float32, device=dev)[None]
        logits = self.forward(fmap, torch.tensor([[g[1], g[2]]], device=dev), blk, free)
        rp = read_plan(logits[0], s, max_steps or 4 * self.cfg.iterations, None if blk is None else blk[0])
        st = np.asarray(rp.states, np.float64)
        poses = np.stack(
            [(st[:, 2] + 0.5) * cell - m * cell / 2 + ox, (st[:, 1] + 0.5) * cell - m * cell / 2 + oy,
             st[:, 0] * (math.pi / 2)], axis=1)
        lc = lattice or LatticeConfig()
        states = tuple(lc.nearest_state(p) for p in poses)
        reached = rp.states[-1][1:] == g[1:]
        return Plan(rp.actions, states, poses, info={"stopped": rp.stopped, "reached_goal": bool(reached)})


# --------------------------------------------------------------------------- loss and read-off


def multi_hot_nll(
    logits: torch.Tensor, optimal_mask: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """``-log sum_{a optimal} softmax(logits)_a``, averaged over valid ``(b, theta, row, col)``.

    ``logits`` ``(B, 4, 4, M, M)``; ``optimal_mask`` same shape, bool; a state is valid when
    its mask has an optimal action (and ``valid`` ``(B, 4, M, M)``, if given, is True).
    Returns 0 (with a graph) when no state is valid.
    """
    if optimal_mask.shape != logits.shape or logits.ndim != 5 or logits.shape[2] != 4:
        raise ValueError(f"logits {tuple(logits.shape)} and mask {tuple(optimal_mask.shape)} "
                         "must both be (B, 4, 4, M, M)")
    mask = optimal_mask.bool()
    ok = mask.any(dim=2)
    if valid is not None:
        ok = ok & valid.bool()
    lse_all = torch.logsumexp(logits, dim=2)
    lse_opt = torch.logsumexp(logits.masked_fill(~mask, float("-inf")), dim=2)
    per = torch.where(ok, lse_all - lse_opt.masked_fill(~ok, 0.0), torch.zeros_like(lse_all))
    n = ok.sum()
    return per.sum() / n.clamp_min(1)


class ReadPlan(NamedTuple):
    """A plan read off the logits: ``actions[k]`` takes ``states[k]`` to ``states[k + 1]``
    (``(theta, row, col)``); ``stopped`` is "stay", "max_steps" or "loop" (a state repeated)."""

    actions: tuple[int, ...]
    states: tuple[tuple[int, int, int], ...]
    stopped: str


def read_plan(
    logits: torch.Tensor,
    start: tuple[int, int, int],
    max_steps: int,
    forward_blocked: torch.Tensor | np.ndarray | None = None,
) -> ReadPlan:
    """Greedy read-off from ``start`` = ``(theta, row, col)``: take the argmax action at the
    current state (ties: the lowest action index, so "stay" wins at the goal), apply the
    grid dynamics (forward one cell; off the grid or ``forward_blocked`` ``(4, M, M)``:
    stay); stop on "stay" (not included), after ``max_steps`` actions, or on a loop."""
    lg = logits[0] if logits.ndim == 5 else logits
    if lg.ndim != 4 or lg.shape[:2] != (4, 4) or lg.shape[-1] != lg.shape[-2]:
        raise ValueError(f"logits must be (4, 4, M, M) or (1, 4, 4, M, M), got {tuple(logits.shape)}")
    m = lg.shape[-1]
    th, r, c = (int(v) for v in start)
    if not (0 <= th < 4 and 0 <= r < m and 0 <= c < m):
        raise ValueError(f"start {start} outside the (4, {m}, {m}) state grid")
    greedy = lg.detach().argmax(dim=1).cpu().numpy()  # (4, M, M)
    blk = None
    if forward_blocked is not None:
        blk = np.asarray(forward_blocked.cpu() if torch.is_tensor(forward_blocked) else forward_blocked, bool)
        blk = blk.reshape(4, m, m)
    actions: list[int] = []
    states = [(th, r, c)]
    seen = {states[0]}
    stopped = "max_steps"
    for _ in range(int(max_steps)):
        a = int(greedy[th, r, c])
        if a == STAY:
            stopped = "stay"
            break
        if a == LEFT:
            th = (th + 1) % 4
        elif a == RIGHT:
            th = (th - 1) % 4
        elif a == FORWARD:
            dr, dc = DIRS_RC[th]
            if 0 <= r + dr < m and 0 <= c + dc < m and not (blk is not None and blk[th, r, c]):
                r, c = r + dr, c + dc
        actions.append(a)
        states.append((th, r, c))
        if states[-1] in seen:
            stopped = "loop"
            break
        seen.add(states[-1])
    return ReadPlan(tuple(actions), tuple(states), stopped)


# --------------------------------------------------------------------------- lattice targets


def lattice_window(lattice: Lattice, origin_ixy: tuple[int, int], m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(forward_ok (4, M, M), node_valid (M, M))`` of the lattice nodes
    ``ix0 <= ix < ix0 + M``, ``iy0 <= iy < iy0 + M`` (False outside the lattice)."""
    ix0, iy0 = origin_ixy
    ny, nx = lattice.shape
    fo = np.zeros((4, m, m), bool)
    nv = np.zeros((m, m), bool)
    ys, xs = slice(max(iy0, 0), min(iy0 + m, ny)), slice(max(ix0, 0), min(ix0 + m, nx))
    if ys.start < ys.stop and xs.start < xs.stop:
        rs, cs = slice(ys.start - iy0, ys.stop - iy0), slice(xs.start - ix0, xs.stop - ix0)
        nv[rs, cs] = lattice.node_valid[ys, xs]
        fo[:, rs, cs] = lattice.forward_ok[ys, xs].transpose(2, 0, 1)
    return fo, nv


def optimal_action_mask(
    lattice: Lattice, goal_ixy: tuple[int, int], origin_ixy: tuple[int, int], m: int
) -> tuple[np.ndarray, np.ndarray]:
    """Training targets on an ``M x M`` window: ``(mask (4, 4, M, M) bool, dist (4, M, M) int32)``.

    ``mask[theta, a, row, col]``: action ``a`` is optimal at lattice state
    ``(ix0 + col, iy0 + row, theta)`` (:meth:`Lattice.optimal_actions`, distances on the whole
    lattice); all False where the node is invalid, outside the lattice or cannot reach the goal.
    """
    ix0, iy0 = origin_ixy
    ny, nx = lattice.shape
    dist = lattice.distances(goal_ixy)
    opt = lattice.optimal_actions(dist).reshape(ny, nx, 4, 4)
    dd = dist.reshape(ny, nx, 4)
    mask = np.zeros((4, 4, m, m), bool)
    dwin = np.full((4, m, m), UNREACHABLE, np.int32)
    ys, xs = slice(max(iy0, 0), min(iy0 + m, ny)), slice(max(ix0, 0), min(ix0 + m, nx))
    if ys.start < ys.stop and xs.start < xs.stop:
        rs, cs = slice(ys.start - iy0, ys.stop - iy0), slice(xs.start - ix0, xs.stop - ix0)
        d = dd[ys, xs]  # (h, w, 4)
        o = opt[ys, xs] & (d < UNREACHABLE)[..., None]
        mask[:, :, rs, cs] = o.transpose(2, 3, 0, 1)
        dwin[:, rs, cs] = d.transpose(2, 0, 1)
    return mask, dwin
