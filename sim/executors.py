"""Reference executors that need no model, and the contract checker every executor passes.

:class:`OpenLoopExecutor` replays the plan's actions and ignores the images
(the paper's open-loop baseline). :class:`FrameIdentityExecutor` is an audit of the
simulator, not a method: it reads the noise off byte-identical frames.
:func:`check_executor` runs any executor through one episode twice and checks the
:class:`~sim.types.Executor` contract.
"""

from __future__ import annotations

import numpy as np

from .types import FORWARD, STAY, Executor, Plan, RegisteredImages


class OpenLoopExecutor:
    """Replays ``plan.actions`` one per step, then stays."""

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self._actions = list(plan.actions)
        self._t = 0

    def act(self, observation: dict[str, np.ndarray]) -> int:
        a = self._actions[self._t] if self._t < len(self._actions) else STAY
        self._t += 1
        return int(a)


class FrameIdentityExecutor:
    """The leak audit ``frame-identity``: dead reckoning along the plan, corrected by exact
    equality of frames, which only a deterministic simulator allows.

    It keeps its place ``k`` on the plan and plays ``plan.actions[k]``. After a forward, a frame
    byte-identical to the one before means the forward did not happen (a failed or blocked
    forward renders the same bytes under ``ideal`` sensing), so ``k`` does not advance; a frame
    byte-identical to a registered image of a plan state puts ``k`` at that state. Under
    ``realistic`` sensing no two frames are equal and it is the open-loop baseline. It reads
    the ``rgb_R`` observation at the registered images' smallest resolution."""

    def reset(self, plan: Plan, images: RegisteredImages, *, seed: int | None = None) -> None:
        self._actions = list(plan.actions)
        self._res = min(images.rgb) if images.rgb else None
        at = {tuple(s): k for k, s in enumerate(plan.states)}
        self._where: dict[bytes, int] = {}
        if self._res is not None:
            for s, im in zip(images.states, images.rgb[self._res], strict=True):
                if tuple(s) in at:
                    self._where.setdefault(np.ascontiguousarray(im).tobytes(), at[tuple(s)])
        self._k = 0
        self._prev: bytes | None = None
        self._last: int | None = None
        self.identical = 0
        """Frames equal to the previous one after a forward (the leak's count)."""

    def act(self, observation: dict[str, np.ndarray]) -> int:
        key = f"rgb_{self._res}"
        frame = np.ascontiguousarray(observation[key]).tobytes() if key in observation else None
        if frame is not None:
            if self._last == FORWARD and frame == self._prev:
                self._k -= 1  # the forward did not happen
                self.identical += 1
            if frame in self._where:
                self._k = self._where[frame]
        a = self._actions[self._k] if 0 <= self._k < len(self._actions) else STAY
        self._k += int(a != STAY)
        self._prev, self._last = frame, int(a)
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
