"""Stage attribution (issue 43): how much of each pipeline's distance to the upper bound each
stage accounts for, by substituting oracles stage by stage in the full-system grid.

A chain starts at a pipeline's full system (``learned+ours``, ``classical+classical``) and
replaces one stage at a time by its oracle, in a fixed order: the map and the plan first (the
``gt-map`` planner: the true map's optimal plan), then the pose (``classical-oracle-loc``: the
classical executor with the true pose), then the rest of execution (``oracle``: the expert's
action from the true state, the upper bound). A stage's *gain* is the success it adds when its
oracle comes in; the gains add up to the chain's gap (upper bound minus full system). The order
matters when stages interact; it is stated with every table. Every success and gain has a 95%
interval from the two-stage bootstrap over buildings, then episodes, with the same draws for
every row of the chain (:func:`compare.metrics.bootstrap_counts`), so the gains are paired.

The oracle rows read the true state by design (they are the substitutions, not methods); they
are opt-in full-system rows (:data:`compare.methods.EXTRA_FULL_METHODS`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from sim.metrics import SUCCESS_ACTIONS

from .metrics import BOOTSTRAP_RESAMPLES, bootstrap_counts

CHAINS: dict[str, tuple[str, tuple[tuple[str, str], ...]]] = {
    "learned": ("learned+ours", (("map and plan", "gt-map+ours"),
                                 ("execution: pose and control", "gt-map+oracle"))),
    "classical": ("classical+classical", (("map and plan", "gt-map+classical"),
                                          ("pose", "gt-map+classical-oracle-loc"),
                                          ("rest of execution", "gt-map+oracle"))),
}
"""Each pipeline's full system and its oracle substitutions, in order: ``(stage, row)``."""


def chain_methods(chains=None) -> tuple[str, ...]:
    """Every full-system row the chains need (``compare run --task full-system --methods``)."""
    out: list[str] = []
    for start, steps in (chains or CHAINS).values():
        for m in (start, *(r for _, r in steps)):
            if m not in out:
                out.append(m)
    return tuple(out)


def attribution(episodes, *, chains=None, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0,
                level: float = 0.95) -> dict[str, Any]:
    """The chains of :data:`CHAINS` (or ``chains``) on a full-system run's episodes (a frame with
    ``method``, ``episode_id``, ``building_seed``, ``final_distance``): per pipeline its rows
    (success with its interval; for a substitution the gain over the row before, its interval
    and its share of the gap) and the gap; a pipeline whose rows did not all run on the same
    episodes is listed under ``missing`` with the rows it lacks."""
    df = episodes
    chains = chains or CHAINS
    q = (1 - level) / 2
    out: dict[str, Any] = {"order": "map and plan, then pose, then the rest of execution", "level": level,
                           "resamples": int(resamples), "pipelines": {}, "missing": {}}
    ids = None
    for name, (start, steps) in chains.items():
        rows = [start, *(r for _, r in steps)]
        lacking = [m for m in rows if m not in set(df["method"])]
        if lacking:
            out["missing"][name] = lacking
            continue
        wide = (df[df["method"].isin(rows)].pivot_table(index="episode_id", columns="method",
                                                        values="final_distance", aggfunc="first"))
        wide = wide.dropna()
        if wide.empty:
            out["missing"][name] = rows
            continue
        ids = wide.index
        groups = df.drop_duplicates("episode_id").set_index("episode_id").loc[ids, "building_seed"].to_numpy()
        succ = (wide[rows].to_numpy(float) <= SUCCESS_ACTIONS).astype(float)  # (E, rows)
        counts = bootstrap_counts(groups, n=resamples, seed=seed)
        boot = counts @ succ / counts.sum(axis=1, keepdims=True)  # (R, rows)
        mean = succ.mean(axis=0)

        def ci(x: np.ndarray) -> list[float]:
            lo, hi = np.quantile(x, [q, 1 - q], method="inverted_cdf")
            return [float(lo), float(hi)]

        gap, gap_boot = float(mean[-1] - mean[0]), boot[:, -1] - boot[:, 0]
        table = [{"stage": "full system", "method": start, "success": float(mean[0]),
                  "success_ci95": ci(boot[:, 0])}]
        for k, (stage, m) in enumerate(steps, start=1):
            gain = float(mean[k] - mean[k - 1])
            table.append({"stage": stage, "method": m, "success": float(mean[k]),
                          "success_ci95": ci(boot[:, k]), "gain": gain,
                          "gain_ci95": ci(boot[:, k] - boot[:, k - 1]),
                          "share_of_gap": gain / gap if gap != 0 else None})
        out["pipelines"][name] = {"episodes": int(len(ids)), "buildings": int(np.unique(groups).size),
                                  "rows": table, "gap": gap, "gap_ci95": ci(gap_boot)}
    return out


def sentences(doc: dict) -> list[str]:
    """One sentence per pipeline: its gap to the upper bound and the stage that accounts for most."""
    out = []
    for name, p in doc["pipelines"].items():
        steps = p["rows"][1:]
        top = max(steps, key=lambda r: r["gain"])
        lo, hi = p["gap_ci95"]
        out.append(f"The {name} pipeline ({p['rows'][0]['method']}, {100 * p['rows'][0]['success']:.1f}%) is "
                   f"{100 * p['gap']:.1f} points [{100 * lo:.1f}, {100 * hi:.1f}] below the upper bound "
                   f"({steps[-1]['method']}); replacing its {top['stage']} by the oracle's recovers the "
                   f"most: "
                   f"{100 * top['gain']:.1f} points [{100 * top['gain_ci95'][0]:.1f}, "
                   f"{100 * top['gain_ci95'][1]:.1f}].")
    return out
