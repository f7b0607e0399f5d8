"""Issue 45's check (:mod:`compare.families`): the environment family models against the
per-count model at 5-160 environment images, paired on the same episodes.

    python experiments/scripts/family_check.py --split val --episodes 200 --out runs/families/val \
        [--bench bench/families-2026-12-25/val.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from compare.families import check, table  # noqa: E402
from sim.cache import atomic_write_bytes  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", default="val")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--bench", type=Path, default=None)
    args = ap.parse_args(argv)
    doc = check(args.split, args.episodes, args.out, seed=args.seed)
    print(table(doc))
    if args.bench is not None:
        args.bench.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(args.bench, (json.dumps(doc, indent=2) + "\n").encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
