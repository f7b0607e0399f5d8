"""Reference executors that need no model, and the contract checker every executor passes.

:class:`OpenLoopExecutor` replays the plan's actions and ignores the images
(the paper's open-loop baseline). :func:`check_executor` runs any executor
through one episode twice and checks the :class:`~sim.types.Executor` contract.
"""

from __future__ import annotations

import numpy as np

from .types import STAY, Executor, Plan, RegisteredImages


class OpenLoopExecutor:
    """Replays ``plan.actions`` one per step, then stays."""

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self._actions = list(plan.actions)
        self._t = 0

    def act(self, observation: dict[str, np.ndarray]) -> int:
        a = self._actions[self._t] if self._t < len(self._actions) else STAY
        self._t += 1
        return int(a)


def check_executor(executor: Executor, env, plan: Plan, images: RegisteredImages,
                   *, episode=None, seed: int = 0) -> list[int]:
    """Run ``executor`` through one episode of ``env`` twice with the same seed and check:
    it satisfies the protocol, returns actions in the action space, never receives the
    true state, and acts deterministically. Returns the actions taken."""
    if not isinstance(executor, Executor):
        raise TypeError(f"{type(executor).__name__} does not implement Executor (reset, act)")
    runs = []
    for _ in range(2):
        obs, info = env.reset(seed=seed, options={"episode": episode} if episode is not None else None)
        executor.reset(plan, images, seed=seed)
        acts = []
        done = False
        while not done:
            assert "state" not in obs and "pose" not in obs, "the true state leaked into observations"
            a = executor.act(obs)
            if not env.action_space.contains(int(a)):
                raise AssertionError(f"{type(executor).__name__} returned action {a!r}")
            acts.append(int(a))
            obs, _, term, trunc, info = env.step(a)
            done = term or trunc
        runs.append(acts)
    if runs[0] != runs[1]:
        raise AssertionError(f"{type(executor).__name__} is not deterministic for a fixed seed")
    return runs[0]
