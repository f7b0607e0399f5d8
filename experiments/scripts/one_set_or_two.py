"""One set of models or two (issue 42): is the set trained on realistic views as good in the
ideal setting as the ideal set, within ``--margin`` (2 points) on every row?

    compare targets --split val --episodes 200 --parts path-following,full-system --out A
    compare targets --split val --episodes 200 --parts path-following,full-system \\
        --checkpoints checkpoints/realistic --out B
    python experiments/scripts/one_set_or_two.py A B [--margin 0.02]

Both directories evaluated under the same sensing (``ideal`` here), on the same split. Prints
each row both ran (success of A and of B, the paired difference A - B with its interval
clustered by building) and the verdict: one set when no row's difference exceeds the margin,
else two. Decided on val; never on test."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from compare.paper_tables import compare_sets  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", type=Path, help="the targets directory of the reference set (the ideal set)")
    ap.add_argument("b", type=Path, help="the targets directory of the candidate set (the realistic set)")
    ap.add_argument("--margin", type=float, default=0.02)
    a = ap.parse_args(argv)
    rows = compare_sets(a.a, a.b)
    if not rows:
        print(f"no row ran in both {a.a} and {a.b}", file=sys.stderr)
        return 2
    print("| run | episodes | success A | success B | A - B, pts [95% CI] |\n|---|---|---|---|---|")
    for r in rows:
        lo, hi = r["ci95"]
        mark = " *" if r["significant"] else ""
        print(f"| {r['run']} | {r['episodes']} | {100 * r['success_a']:.1f}% | {100 * r['success_b']:.1f}% | "
              f"{100 * r['difference']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]{mark} |")
    worst = max(rows, key=lambda r: r["difference"])
    verdict = "one set" if worst["difference"] <= a.margin else "two sets"
    print(f"\nlargest loss of B: {100 * worst['difference']:.1f} points ({worst['run']}); margin "
          f"{100 * a.margin:.1f}: {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
