"""Do weights stored in half precision act as the float32 ones? A copy of a checkpoints
directory is stored as float16 (``learned.pretrained.store_weights``, what ``compare
checkpoints --weights-dtype float16`` does), and the path-following policies run on the same
val episodes from both; the script counts the episodes whose actions differ.

    python experiments/scripts/half_weights.py --checkpoints checkpoints --episodes 32 --out /tmp/half

The full-system rows (``FULL``) check the mapper-planner's plans the same way. Writes
``OUT/half_weights.json`` (per task, setting and method: episodes, episodes with other
actions, success both ways; the bytes of both directories). docs/notes/2026-12-21-realistic-sensing.md.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

SETTINGS = ("40-from-env", "all-from-path")
METHODS = ("ours", "ours-paper", "gru", "learned-action", "nearest-neighbor")
FULL = ("learned+open-loop", "learned+ours")
"""Full-system rows (40 env images): the mapper-planner's plans, replayed and followed."""


def _actions(run_dir: Path):
    import pandas as pd

    cols = ["method", "episode_id", "trajectory", "success"]
    df = pd.read_parquet(run_dir / "episodes.parquet", columns=cols)
    df["actions"] = [json.dumps(json.loads(t).get("actions")) for t in df["trajectory"]]
    return df.set_index(["method", "episode_id"])


def main() -> None:
    from compare.methods import missing_checkpoints
    from compare.run import RunConfig, run
    from learned.pretrained import SHIPPED, store_weights

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoints", type=Path, default=Path("checkpoints"))
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    half = a.out / "half"
    if not half.exists():
        shutil.copytree(a.checkpoints, half, ignore=shutil.ignore_patterns("realistic"))
        store_weights(half, SHIPPED)
    doc: dict = {"checkpoints": str(a.checkpoints), "episodes": a.episodes, "rows": [],
                 "bytes": {"float32": sum(p.stat().st_size for p in a.checkpoints.glob("*.pt")),
                           "float16": sum(p.stat().st_size for p in half.glob("*.pt"))}}
    for task, s, names in [("path-following", s, METHODS) for s in SETTINGS] + [
            ("full-system", "40-from-env", FULL)]:
        methods = tuple(m for m in names if not missing_checkpoints([m], task, s, a.checkpoints))
        runs = {}
        for tag, ck in (("float32", a.checkpoints), ("float16", half)):
            d = a.out / f"{tag}-{task}-{s}"
            cfg = RunConfig(setting=s, task=task, methods=methods, episodes=a.episodes,
                            split="val", checkpoints=str(ck))
            run(cfg, d, resume=True, progress=False, workers=1)
            runs[tag] = _actions(d)
        f, h = runs["float32"], runs["float16"].loc[runs["float32"].index]
        for m in methods:
            fm, hm = f.loc[m], h.loc[m]
            doc["rows"].append({"task": task, "setting": s, "method": m, "episodes": len(fm),
                                "other_actions": int((fm["actions"] != hm["actions"]).sum()),
                                "success_float32": float(fm["success"].mean()),
                                "success_float16": float(hm["success"].mean())})
            print(doc["rows"][-1], flush=True)
    (a.out / "half_weights.json").write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {a.out / 'half_weights.json'}; bytes {doc['bytes']}")


if __name__ == "__main__":
    main()
