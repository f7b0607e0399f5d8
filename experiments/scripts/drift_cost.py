"""What a policy iteration costs under the realistic set's training (``--sensing realistic
--actuation drift``: the rollouts' views rendered live at continuous poses) against the ideal
set's (render banks on the lattice): the two alternated twice in one process, one torch
thread; per iteration the median logged seconds, and the seconds the rollout and its live
rendering took (timers around ``learned.data.dagger_rollout`` and
``WorldData.render_views``). The first iterations of each run (world loading, the realistic
render banks read from the cache) are left out.

``python experiments/scripts/drift_cost.py [MODEL] [ITERATIONS]`` (default policy-ours-paper, 40;
docs/notes/2026-12-21-realistic-sensing.md)."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import learned.data as data
from learned.loops import train
from learned.pretrained import read_curves

WARM = 10
"""Iterations left out at the start of each run."""
MODES = {"ideal": {}, "realistic-drift": {"sensing": "realistic", "actuation": "drift"}}


def main() -> None:
    model = sys.argv[1] if len(sys.argv) > 1 else "policy-ours-paper"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 40
    torch.set_num_threads(1)
    render_s = [0.0]
    calls: list[tuple[float, float]] = []  # per rollout: (seconds, of them live rendering)
    rollout, render = data.dagger_rollout, data.WorldData.render_views

    def timed_render(*a, **k):
        t0 = time.perf_counter()
        try:
            return render(*a, **k)
        finally:
            render_s[0] += time.perf_counter() - t0

    def timed_rollout(*a, **k):  # the batcher looks it up in learned.data's namespace
        t0, r0 = time.perf_counter(), render_s[0]
        try:
            return rollout(*a, **k)
        finally:
            calls.append((time.perf_counter() - t0, render_s[0] - r0))

    data.dagger_rollout, data.WorldData.render_views = timed_rollout, timed_render
    with tempfile.TemporaryDirectory() as tmp:
        for k, mode in enumerate(list(MODES) * 2):
            calls.clear()
            out = Path(tmp) / f"{k}-{mode}"
            train(model, "cpu", out, iterations=n, resume=False, val_episodes=4, **MODES[mode])
            its = [v for s, v in read_curves(out).get("time/iteration_s", []) if s > WARM]
            loop = calls[WARM:n]  # the loop's rollouts after the warm-up (validation's come after)
            print(f"{mode:16s} median {np.median(its):.3f} s/iteration over {len(its)} logs; rollout "
                  f"{np.median([c[0] for c in loop]):.3f} s, of it live rendering "
                  f"{np.median([c[1] for c in loop]):.3f} s (medians, iterations {WARM + 1}-{n})", flush=True)


if __name__ == "__main__":
    main()
