"""What each side costs (issue 43): the learned models' training and the classical pipeline's
tuning as val success against CPU hours, and the per-episode compute of each method at
evaluation.

The learned curves come from the shipped cards: each validation point of a run (the training
loop's own validation: ``seeds.val_episodes`` episodes, 32 unless recorded, on the card's val
buildings, at the setting it was trained for), placed at the CPU hours spent up to that
iteration (the card's wall time prorated over its iterations; a fine-tune's hours start where
its base's ended). The classical curve is the tuning search of its card
(``compare tune classical``): the best val success so far against the search's cumulative
wall time (its trials run on their own val episodes, ``tune.episodes`` per building). The two
sides are measured on different val episodes; the figure says so. Wall times are the cards'
(one torch thread with the other core busy for the models, as ``compare checkpoints --jobs 2``
trains them; the tune on its own), not a quiet benchmark."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

COST_KINDS: tuple[str, ...] = ("ours", "ours-paper", "gru", "nearest-neighbor")
"""The policies whose 40-from-env training chain (base, then fine-tune) the curve shows."""


def _card(directory: Path, name: str) -> dict | None:
    p = directory / f"{name}.json"
    return json.loads(p.read_text()) if p.is_file() else None


def _points(card: dict, start_h: float) -> list[list[float]]:
    hours = float(card.get("wall_time_s") or 0.0) / 3600.0
    its = max(1, int(card.get("iterations") or 1))
    return [[start_h + hours * float(it) / its, float(v)] for it, v in (card.get("curves") or {}).get(
        "val/val_success", [])]


def training_cost(checkpoints: str | Path | None = None, setting: str = "40-from-env") -> dict[str, Any]:
    """The learned chains (``policy-KIND`` then ``policy-KIND@SETTING``) and the classical tuning
    of a checkpoint directory as ``{"learned": {kind: {...}}, "classical": {...}}``: CPU hours,
    iterations and the validation curve of each, plus what the validation measured."""
    from learned.catalog import checkpoint_dir

    d = checkpoint_dir(checkpoints)
    learned: dict[str, Any] = {}
    for kind in COST_KINDS:
        base, tuned = _card(d, f"policy-{kind}"), _card(d, f"policy-{kind}@{setting}")
        if base is None:
            continue
        b_h = float(base.get("wall_time_s") or 0.0) / 3600.0
        chain = {"models": [f"policy-{kind}"], "hours": b_h, "iterations": int(base.get("iterations") or 0),
                 "curve": _points(base, 0.0),
                 "val": {"episodes": int((base.get("seeds") or {}).get("val_episodes") or 32),
                         "buildings": (base.get("seeds") or {}).get("val_buildings"),
                         "settings": [(base.get("seeds") or {}).get("reference_setting", "all-from-path")]}}
        if tuned is not None:
            chain["models"].append(f"policy-{kind}@{setting}")
            chain["hours"] += float(tuned.get("wall_time_s") or 0.0) / 3600.0
            chain["iterations"] += int(tuned.get("iterations") or 0)
            chain["curve"] += _points(tuned, b_h)
            chain["val"]["settings"].append(setting)
        learned[kind] = chain
    classical = None
    card = _card(d, "classical")
    if card is not None:
        trials = (card.get("search") or {}).get("trials") or []
        t, best, curve = 0.0, -1.0, []
        for tr in trials:
            t += float(tr.get("wall_s") or 0.0) / 3600.0
            best = max(best, float((tr.get("metrics") or {}).get("success_rate", -1.0)))
            curve.append([t, best])
        tune = card.get("tune") or {}
        chosen = float((card.get("val_metrics") or {}).get("success_rate", 0.0))
        classical = {"hours": float(card.get("wall_s") or t * 3600.0) / 3600.0, "trials": len(trials),
                     "curve": curve, "val_success": chosen,
                     "val": {"episodes": int(tune.get("episodes") or 0) * int(tune.get("buildings") or 0),
                             "setting": card.get("setting"), "p_fail": tune.get("p_fail")}}
    return {"setting": setting, "learned": learned, "classical": classical}


def eval_compute(run_files: dict[str, Path]) -> dict[str, dict[str, float]]:
    """Per method the mean seconds an episode took at evaluation (``wall_s``; the classical
    rows' map building apart, ``map_s``), from ``{label: episodes.parquet}`` (e.g. one per image
    count of a path-following sweep): ``{label: {method: seconds}}``."""
    import pandas as pd

    out: dict[str, dict[str, float]] = {}
    for label, f in run_files.items():
        if not Path(f).is_file():
            continue
        df = pd.read_parquet(f, columns=["method", "wall_s", "map_s"])
        row = {}
        for m, g in df.groupby("method", sort=False):
            row[m] = float(g["wall_s"].mean())
            ms = g["map_s"].dropna()
            if len(ms) and float(ms.mean()) > 0:
                row[f"{m} (map)"] = float(ms.mean())
        out[label] = row
    return out


def cost_figure(doc: dict, figdir: Path, save, name: str = "cost-training") -> str:
    """Val success against CPU hours for each learned chain and the classical tuning (flat from
    the end of its search); ``save(fig, figdir, name)`` stores it and returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    right = max([c["hours"] for c in doc["learned"].values()] + [1e-3]) * 1.05
    for kind, c in doc["learned"].items():
        pts = np.asarray(c["curve"], float).reshape(-1, 2)
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], marker=".", label=kind)
    cl = doc.get("classical")
    if cl and cl["curve"]:
        pts = np.asarray(cl["curve"], float)
        ax.step(pts[:, 0], pts[:, 1], where="post", color="k", label="classical (tuning, best so far)")
        ax.hlines(cl["val_success"], cl["hours"], max(right, cl["hours"]), colors="k", linestyles="--")
    ax.set_xlabel("CPU hours (training; tuning for classical)")
    ax.set_ylabel("val success")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, figdir, name)
