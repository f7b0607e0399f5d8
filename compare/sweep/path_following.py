"""The path-following sweep: ``compare run`` per axis value, its success rates and the
classical rows' stage diagnostics."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sim.cache import Cache

from .common import SweepConfig, _fmt, _usage


# ----------------------------------------------------------------------------- path following
def _run_dir(cfg: SweepConfig, v) -> str:
    return f"{cfg.axis}={_fmt(v)}"


def _sweep_path_following(cfg: SweepConfig, run_cfgs, out: Path, cache: Cache, progress: bool):
    """One ``compare run`` per axis value (resumed): episode ids, buildings, success rates and
    their intervals, the classical rows' stage counters and, per method and value, SPL and the
    mean final distance (``{"spl": ..., "mean_distance": ...}``)."""
    import pandas as pd

    from ..run import RunError, run

    nv = len(cfg.values)
    rates: dict[str, list] = {m: [None] * nv for m in cfg.methods}
    cis: dict[str, list] = {m: [None] * nv for m in cfg.methods}
    more: dict[str, dict[str, list]] = {k: {m: [None] * nv for m in cfg.methods}
                                        for k in ("spl", "mean_distance")}
    keys = ("points", "keypoints_per_view", "map_failures", "fix_failures", "replan_failures")
    diag: dict[str, dict[str, list]] = {}
    episodes_used: set[str] = set()
    buildings: set[int] = set()
    for vi, (v, rc) in enumerate(zip(cfg.values, run_cfgs, strict=True)):
        sub = out / "runs" / _run_dir(cfg, v)
        try:
            summary = run(rc, sub, resume=True, cache=cache, progress=progress)
        except RunError as e:
            raise _usage(f"path-following at {cfg.axis} = {_fmt(v)}: {e}") from None
        for m, s in summary["methods"].items():
            if m in rates:
                rates[m][vi] = float(s["success_rate"])
                cis[m][vi] = [float(x) for x in s["success_ci95"]]
                for k in more:
                    more[k][m][vi] = float(s[k])
        df = pd.read_parquet(sub / "episodes.parquet")
        episodes_used |= {str(x) for x in df["episode_id"]}
        buildings |= {int(x) for x in df["building_seed"]}
        if "diagnostics" in df:
            for m, d in df.groupby("method", sort=True):
                rows = [json.loads(x) for x in d["diagnostics"] if isinstance(x, str)]
                if not rows or not any("map_ok" in r or "fixes" in r for r in rows):
                    continue
                c = diag.setdefault(m, {k: [None] * nv for k in keys})
                pts = [r["points"] for r in rows if r.get("points") is not None]
                c["points"][vi] = float(np.mean(pts)) if pts else 0.0
                kps = [r["keypoints_per_view"] for r in rows if r.get("keypoints_per_view") is not None]
                c["keypoints_per_view"][vi] = float(np.mean(kps)) if kps else None
                c["map_failures"][vi] = float(sum(r.get("map_ok") is False for r in rows))
                c["fix_failures"][vi] = float(sum(r.get("fix_failures") or 0 for r in rows))
                c["replan_failures"][vi] = float(sum(r.get("replan_failures") or 0 for r in rows))
    return sorted(episodes_used), sorted(buildings), rates, cis, diag, more
