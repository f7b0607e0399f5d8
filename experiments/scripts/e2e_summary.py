"""Summarize a `compare checkpoints` run against the shipped cards.

    python experiments/scripts/e2e_summary.py WORKDIR [--shipped checkpoints]

For each model with a run in WORKDIR (its ``final`` card, else its ``last``): iterations,
the card's wall time (training and evaluations, resumed segments added, the work lost to
an interruption not), the validation metric it is selected on, and the shipped card's.
Prints a Markdown table and the sum of the wall times.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

# the metric each model is compared on (the first of these its card has)
METRICS = ("val_success", "val_greedy_optimal", "val_free_space_ap", "val_localization_ap")


def _metric(card: dict) -> tuple[str, float] | None:
    m = card.get("metrics") or {}
    for k in METRICS:
        if k in m:
            return k, float(m[k])
    return None


def _fmt(m: tuple[str, float] | None) -> str:
    return "-" if m is None else f"{m[0]} {m[1]:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("workdir", type=Path)
    ap.add_argument("--shipped", type=Path, default=Path("checkpoints"))
    args = ap.parse_args(argv)
    runs = sorted(p for p in args.workdir.iterdir() if p.is_dir())
    if not runs:
        raise SystemExit(f"{args.workdir}: no training runs there")
    total = 0.0
    print("| model | iterations | finished | wall time (min) | validation | shipped |")
    print("|---|---|---|---|---|---|")
    for run in runs:
        stem = next((run / s for s in ("final", "last") if (run / f"{s}.json").is_file()), None)
        if stem is None:
            continue
        card = json.loads(stem.with_suffix(".json").read_text())
        shipped = args.shipped / f"{run.name}.json"
        ref = json.loads(shipped.read_text()) if shipped.is_file() else {}
        minutes = float(card.get("wall_time_s", 0.0)) / 60.0
        total += minutes
        m, r = _metric(card), _metric(ref)
        print(f"| {run.name} | {card['iterations']} | {stem.name == 'final'} | {minutes:.1f} | {_fmt(m)} | "
              f"{_fmt(r)} |")
    print(f"\nsum of wall times: {total:.1f} min ({total / 60:.2f} h)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
