"""Seconds per policy iteration with the rollout and the loss sharing one signature (the
training loop's default) against encoding the references again for the loss, the two
alternated twice in one process, one torch thread; and whether both end on the same bytes.
``python experiments/scripts/shared_signature.py [MODEL] [ITERATIONS]`` (default
policy-ours-paper, 40; docs/notes/2026-12-21-fair-retrain.md)."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from learned.checkpoint import read_card
from learned.loops import train
from learned.loops_policy import SharedSignaturePolicy
from learned.policy import BatchedPolicy
from learned.pretrained import read_curves


def main() -> None:
    model = sys.argv[1] if len(sys.argv) > 1 else "policy-ours-paper"
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 40
    torch.set_num_threads(1)
    shared_reset = SharedSignaturePolicy.reset
    with tempfile.TemporaryDirectory() as tmp:
        for k, mode in enumerate(("shared", "twice", "shared", "twice")):
            SharedSignaturePolicy.reset = shared_reset if mode == "shared" else BatchedPolicy.reset
            out = Path(tmp) / f"{k}-{mode}"
            train(model, "cpu", out, iterations=n, resume=False)
            its = [v for s, v in read_curves(out).get("time/iteration_s", []) if s > 10]  # after warm-up
            sha = read_card(out / "final")["weights"]["sha256"][:16]
            print(f"{mode:6s} median {np.median(its):.3f} s/iteration over {len(its)} logs  weights {sha}",
                  flush=True)


if __name__ == "__main__":
    main()
