"""Compare a retrained set of checkpoints with the shipped one, card by card.

    python experiments/scripts/retrain_report.py NEW_DIR [SHIPPED_DIR]

NEW_DIR is either a checkpoints directory (`MODEL.json` cards, as `compare checkpoints
--out` writes) or a `--workdir` (`MODEL/final.json`, or `MODEL/last.json` for a run still
going). For every model of `compare.schedule.TRAINING_ORDER` it prints the iterations, the
wall time on the card (minutes) and the final validation metrics of both sets, then the
sum of the wall times and the makespan `compare.bench_train.project_schedule` replays on
the new cards' minutes (a replay, not the measured time from start to end, which the
caller adds up from the run's own segments)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from compare.bench_train import project_schedule  # noqa: E402
from compare.schedule import TRAINING_ORDER as _TRAINING_ORDER  # noqa: E402
from learned.loops import PER_SETTING  # noqa: E402


def card(root: Path, model: str) -> tuple[dict | None, str]:
    """The card of ``model`` under ``root``, and whether it is final."""
    for path, state in ((root / f"{model}.json", "shipped"), (root / model / "final.json", "final"),
                        (root / model / "last.json", "running")):
        if path.is_file():
            c = json.loads(path.read_text())
            if state == "shipped" and c.get("finished") is False:
                state = "unfinished"
            return c, state
    return None, "missing"


def metrics(c: dict | None) -> str:
    if c is None:
        return "-"
    items = sorted(c.get("metrics", {}).items())
    return ", ".join(f"{k} {v:.4g}" for k, v in items if isinstance(v, (int, float)))


def main() -> None:
    if len(sys.argv) not in (2, 3):
        raise SystemExit(__doc__.splitlines()[2].strip())
    new, old = Path(sys.argv[1]), Path(sys.argv[2]) if len(sys.argv) == 3 else REPO / "checkpoints"
    minutes, shipped_sum = {}, 0.0
    for m in _TRAINING_ORDER:
        c, state = card(new, m)
        s, _ = card(old, m)
        wall = c["wall_time_s"] / 60 if c and "wall_time_s" in c else float("nan")
        s_wall = s["wall_time_s"] / 60 if s and "wall_time_s" in s else float("nan")
        if state in ("shipped", "final"):
            minutes[m] = wall
        shipped_sum += 0.0 if s_wall != s_wall else s_wall
        its = c.get("iterations", "-") if c else "-"
        print(f"{m:26s} {state:10s} it {its!s:>5s}  {wall:6.1f} min (shipped {s_wall:6.1f})  "
              f"new: {metrics(c)}  |  shipped: {metrics(s)}")
    total = sum(minutes.values())
    print(f"finished {len(minutes)} of {len(_TRAINING_ORDER)}: "
          f"cards sum {total:.1f} min ({total / 60:.2f} h); "
          f"shipped cards sum {shipped_sum:.1f} min ({shipped_sum / 60:.2f} h)")
    if len(minutes) == len(_TRAINING_ORDER):
        after = {m: r.base_model for m, r in PER_SETTING.items()}
        end, _ = project_schedule(_TRAINING_ORDER, after, minutes, 2)
        print(f"replayed makespan with two jobs on the new cards: {end:.1f} min ({end / 60:.2f} h)")


if __name__ == "__main__":
    main()
