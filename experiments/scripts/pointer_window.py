"""The matched pointer's window, swept at evaluation time: how far behind and ahead of its
entry the pointer of ``ours`` may move in one step (no weight changes).

    python experiments/scripts/pointer_window.py --checkpoints DIR --out runs/pointer-window \\
        [--sensing realistic] [--actuation lattice] [--setting all-from-path] [--episodes 100]

One ``compare run`` on val (path following, the fine-tunes served, no start-view calibration):
the paper's sequential pointer on the same weights (``ours-no-match-no-calibration``) and the
matched pointer with each (behind, ahead) window of :data:`WINDOWS`; (0, 1) is the cards'. All
rows meet the same episodes and noise draws. Prints one success line per row. Val only: a
diagnosis, not a decision.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import compare.methods as M  # noqa: E402
from compare.run import RunConfig, run  # noqa: E402
from sim.sensing import ActuationConfig, SensingConfig  # noqa: E402

WINDOWS: dict[str, tuple[int, int]] = {"w0-1": (0, 1), "w1-1": (1, 1), "w0-2": (0, 2), "w1-2": (1, 2),
                                       "w2-2": (2, 2), "w0-3": (0, 3)}
"""Row suffix -> (pointer_match_behind, pointer_match_ahead)."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoints", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sensing", default="realistic", choices=("ideal", "realistic"))
    ap.add_argument("--actuation", default="lattice", choices=("lattice", "drift"))
    ap.add_argument("--setting", default="all-from-path")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--split", default="val")
    a = ap.parse_args(argv)
    for name, (behind, ahead) in WINDOWS.items():  # rows of this process only (workers 1)
        M.EXTRA_PATH_METHODS[f"ours-{name}"] = M.learned_executor(
            "ours", pointer_match="window", pointer_match_behind=behind, pointer_match_ahead=ahead)
    methods = ("ours-no-match-no-calibration", *(f"ours-{n}" for n in WINDOWS))
    cfg = RunConfig(setting=a.setting, task="path-following", methods=methods, episodes=a.episodes,
                    split=a.split, checkpoints=a.checkpoints, sensing=SensingConfig(mode=a.sensing),
                    actuation=ActuationConfig(mode=a.actuation), selection="fine-tune")
    s = run(cfg, a.out, resume=a.out.exists(), progress=False)
    for m in methods:
        r = s["methods"][m]
        lo, hi = r["success_ci95"]
        ci = f"[{100 * lo:.1f}, {100 * hi:.1f}]"
        print(f"{a.sensing} {a.actuation} {m}: {100 * r['success_rate']:.1f}% {ci}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
