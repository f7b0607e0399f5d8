"""Project the wall time of `compare checkpoints --jobs N` from the shipped cards' wall times.

    python experiments/scripts/schedule_projection.py [JOBS] [CHECKPOINTS_DIR]

Replays the scheduler of `compare.schedule.run_with_dependencies` on a virtual clock: when a
slot frees, the first model of `compare.schedule.TRAINING_ORDER` whose base has trained
starts, and it takes the `wall_time_s` on its shipped card (measured on one torch
thread with the other core busy, as `--jobs 2` runs them). Prints each model's start
and end and the makespan, against the old scheduler (the per-setting policies only
after every other model). A projection, not a measurement; `compare bench train`
projects from training speeds measured in one run instead."""

from __future__ import annotations

import heapq
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from compare.bench_train import project_schedule  # noqa: E402
from compare.schedule import TRAINING_ORDER as _TRAINING_ORDER  # noqa: E402
from learned.loops import PER_SETTING  # noqa: E402


def simulate(order, after, minutes, jobs, barrier=False):
    t, free, running, done, pending, rows = 0.0, jobs, [], set(), list(order), []
    while pending or running:
        for m in list(pending):
            base = after.get(m)
            blocked = (base is not None and base not in done) or (
                barrier and m in after and any(x not in after for x in pending + [r[1] for r in running]))
            if not blocked and free:
                pending.remove(m)
                free -= 1
                heapq.heappush(running, (t + minutes[m], m))
                rows.append((m, t, t + minutes[m]))
        t, m = heapq.heappop(running)
        done.add(m)
        free += 1
    return rows, max(e for _, _, e in rows)


def main() -> None:
    jobs = int(sys.argv[1]) if len(sys.argv) > 1 else 2
    ck = Path(sys.argv[2]) if len(sys.argv) > 2 else REPO / "checkpoints"
    minutes = {m: json.loads((ck / f"{m}.json").read_text())["wall_time_s"] / 60 for m in _TRAINING_ORDER}
    after = {m: r.base_model for m, r in PER_SETTING.items()}
    end, rows = project_schedule(_TRAINING_ORDER, after, minutes, jobs)
    for m, s, e in rows:
        print(f"{m:28s} {s:6.1f} -> {e:6.1f} min")
    _, old = simulate(_TRAINING_ORDER, after, minutes, jobs, barrier=True)
    total = sum(minutes.values())
    print(f"jobs {jobs}: makespan {end:.1f} min ({end / 60:.2f} h); per-setting policies after all others: "
          f"{old:.1f} min ({old / 60:.2f} h); sum of the runs {total:.1f} min ({total / 60:.2f} h)")


if __name__ == "__main__":
    main()
