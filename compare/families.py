"""Issue 45's check: the environment family models against the per-count model, at every count.

Two path-following sweeps over 5, 10, 20, 40, 80 and 160 environment images on the same
episodes, each on a directory of links to the checkpoints: one without the per-count
environment models (each kind runs its family model ``policy-KIND@env`` at every count) and one
without the family models (each kind runs ``policy-KIND@40-from-env`` at every count, the
fallback before them); neither has the selection file. Then, per count and kind (ours, gru,
nearest-neighbor), the paired success difference family minus per-count and family minus open
loop with the building-then-episode bootstrap interval of :func:`compare.metrics.
paired_difference`, and the targets: the family model at least as good as the per-count one
everywhere, above open loop with its interval, within 2 points of the per-setting model at 40.
``experiments/scripts/family_check.py`` runs it; ``docs/results.md`` renders its JSON.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from sim.config import json_safe
from sim.metrics import SUCCESS_ACTIONS
from sim.provenance import provenance

from .errors import RunError
from .metrics import bootstrap_ci, bootstrap_info, paired_difference


class FamilyCheckError(RunError):
    """Sweeps that cannot be paired: one line."""


COUNTS = (5, 10, 20, 40, 80, 160)
KINDS = ("ours", "gru", "nearest-neighbor")
AT_40_POINTS = 0.02
TARGET_KIND = "ours"
"""The kind issue 45's bars are about; the baselines' rows are shown beside."""


def model_dir(out: Path, source: Path, which: str) -> Path:
    """``out/ck-WHICH``: links to the files of ``source`` without its selection file and without
    the per-count environment models (``family``: each kind serves ``policy-KIND@env`` at every
    N) or without the family models (``per-count``: ``policy-KIND@40-from-env`` at every N)."""
    d = out / f"ck-{which}"
    d.mkdir(parents=True, exist_ok=True)
    for p in sorted(source.iterdir()):
        drop = "-from-env." in p.name if which == "family" else "@env." in p.name
        if p.is_file() and p.name != "selection.json" and not drop and not (d / p.name).exists():
            (d / p.name).symlink_to(p.resolve())
    return d


def _success(df: pd.DataFrame, method: str) -> pd.DataFrame:
    d = df[df["method"] == method].set_index("episode_id").sort_index()
    return pd.DataFrame({"s": (d["final_distance"] <= SUCCESS_ACTIONS).astype(float),
                         "b": d["building_seed"]})


def compare(out: Path, seed: int = 0) -> dict:
    """The paired numbers and targets from the two sweeps under ``out`` (see :func:`check`)."""
    rows = []
    docs = {k: json.loads((out / k / "sweep.json").read_text()) for k in ("family", "per-count")}
    buildings = set()
    for n in COUNTS:
        fam = pd.read_parquet(out / "family" / "runs" / f"images={n}" / "episodes.parquet")
        per = pd.read_parquet(out / "per-count" / "runs" / f"images={n}" / "episodes.parquet")
        ol = _success(fam, "open-loop")
        for kind in KINDS:
            if any(kind not in d["checkpoint_per_value"] for d in docs.values()):
                continue  # skipped by a sweep (its checkpoint missing): nothing to pair
            a, b = _success(fam, kind), _success(per, kind)
            if list(a.index) != list(b.index) or list(a.index) != list(ol.index):
                raise FamilyCheckError(f"{kind} at {n}: the two sweeps hold other episodes")
            buildings |= set(int(x) for x in a["b"])
            vi = docs["family"]["values"].index(n)
            rows.append({
                "images": n, "kind": kind, "episodes": int(len(a)),
                "family": {"checkpoint": docs["family"]["checkpoint_per_value"][kind][vi],
                           "success": float(a["s"].mean()),
                           "ci95": list(bootstrap_ci(a["s"].to_numpy(), a["b"].to_numpy(), seed=seed))},
                "per_count": {"checkpoint": docs["per-count"]["checkpoint_per_value"][kind][vi],
                              "success": float(b["s"].mean()),
                              "ci95": list(bootstrap_ci(b["s"].to_numpy(), b["b"].to_numpy(), seed=seed))},
                "open_loop": float(ol["s"].mean()),
                "family_minus_per_count": paired_difference(a["s"], b["s"], groups=a["b"], seed=seed),
                "family_minus_open_loop": paired_difference(a["s"], ol["s"], groups=a["b"], seed=seed),
            })
    for r in rows:
        d, o = r["family_minus_per_count"], r["family_minus_open_loop"]
        if r["kind"] != TARGET_KIND:  # the baselines are shown beside, under no bar of their own
            r["targets"] = {}
            continue
        r["targets"] = {"at_least_per_count": d["difference"] >= 0.0, "above_open_loop": o["ci95"][0] > 0.0}
        if r["images"] == 40:
            r["targets"]["within_2_points_at_40"] = d["difference"] >= -AT_40_POINTS
    return {"rows": rows, "bootstrap": bootstrap_info(sorted(buildings))}


def table(doc: dict) -> str:
    """The check as a markdown table, one row per count and kind."""
    lines = ["| images | kind | family | per-count (40) | family - per-count [95% CI] | open loop "
             "| family - open loop [95% CI] | targets |", "|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        d, o = r["family_minus_per_count"], r["family_minus_open_loop"]
        ok = ", ".join(k for k, v in r["targets"].items() if not v)
        verdict = "shown" if not r["targets"] else "all met" if not ok else "missed: " + ok
        lines.append(f"| {r['images']} | {r['kind']} | {100 * r['family']['success']:.1f} "
                     f"| {100 * r['per_count']['success']:.1f} "
                     f"| {100 * d['difference']:+.1f} [{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] "
                     f"| {100 * r['open_loop']:.1f} "
                     f"| {100 * o['difference']:+.1f} [{100 * o['ci95'][0]:+.1f}, {100 * o['ci95'][1]:+.1f}] "
                     f"| {verdict} |")
    return "\n".join(lines)


def check(split: str, episodes: int, out: Path, *, seed: int = 0, checkpoints: Path | None = None,
          progress: bool = True) -> dict:
    """Run (or resume) both sweeps into ``out/family`` and ``out/per-count`` and return the
    check's document (its rows, the bootstrap, the command, versions and commit)."""
    from learned.catalog import checkpoint_dir

    from .sweep import sweep

    source = checkpoint_dir(checkpoints)
    for name in ("family", "per-count"):
        ck = model_dir(out, source, name)
        if not (out / name / "sweep.json").exists():
            sweep("path-following", images=",".join(map(str, COUNTS)),
                  methods=",".join((*KINDS, "open-loop")), split=split, episodes=episodes, seed=seed,
                  out=out / name, checkpoints=ck, progress=progress)
    doc = compare(out, seed)
    prov = provenance()
    return json_safe({"split": split, "episodes": episodes, "seed": seed, **doc,
                      "produced_by": f"python experiments/scripts/family_check.py --split {split} "
                                     f"--episodes {episodes} --out {out}",
                      "versions": prov["versions"], "git_commit": prov["git_commit"], "host": prov["host"],
                      "cpus": prov["cpus"],
                      "sweep_commits": {k: json.loads((out / k / "sweep.json").read_text())["git_commit"]
                                        for k in ("family", "per-count")}})
