"""Whether two `compare run` output directories hold the same results, timings apart.

    python experiments/scripts/same_run.py RUN_A RUN_B

For every task directory (``path-following/``, ``full-system/``): the ``episodes.parquet``
rows with the wall-time columns (``wall_s``, ``plan_s``) left out and the planner's own
timings (``*_ms`` keys of ``plan_info``) removed, and the ``summary.json`` metrics with the
provenance (``git_commit``, ``versions``) and timing keys (``*_s``, ``wall_s_per_episode``)
removed. Prints one line per task and ``SAME`` or ``DIFFERENT``; exits 0 when every task is
the same.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

TIMING_COLUMNS = ("wall_s", "plan_s")


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items()
                if not (k in ("git_commit", "versions") or k.endswith("_s") or k.startswith("wall_s"))}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _untimed(info: str) -> str:
    return json.dumps({k: v for k, v in json.loads(info).items() if not k.endswith("_ms")}, sort_keys=True)


def _rows(path: Path) -> pd.DataFrame:
    d = pd.read_parquet(path)
    d = d.drop(columns=[c for c in TIMING_COLUMNS if c in d.columns])
    if "plan_info" in d.columns:
        d["plan_info"] = [_untimed(x) if isinstance(x, str) and x else x for x in d["plan_info"]]
    return d


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    a, b = map(Path, args)
    tasks = sorted(p.name for p in a.iterdir() if (p / "episodes.parquet").is_file())
    if not tasks or tasks != sorted(p.name for p in b.iterdir() if (p / "episodes.parquet").is_file()):
        print(f"{a} and {b} do not hold the same tasks", file=sys.stderr)
        return 1
    ok = True
    for task in tasks:
        ra, rb = _rows(a / task / "episodes.parquet"), _rows(b / task / "episodes.parquet")
        rows = list(ra.columns) == list(rb.columns) and ra.equals(rb)
        sa, sb = (_strip(json.loads((d / task / "summary.json").read_text())) for d in (a, b))
        print(f"{task}: {len(ra)} rows x {len(ra.columns)} columns identical: {rows}; "
              f"summary metrics identical: {sa == sb}")
        ok &= rows and sa == sb
    print("SAME" if ok else "DIFFERENT")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
