"""``compare targets``: the shipped models against the paper's bars.

    compare targets [--split test|seeds:A-B] [--episodes 1000] [--parts ...] --out DIR [--resume]

Runs what the bars need on one split, every row on the same episodes, and checks each bar:

* **path following** (optimal plan given, the paper's Table 1): ``open-loop`` and ``oracle``
  once (they read no reference images), and
  ``ours``, ``ours-paper``, ``gru``, ``learned-action``, ``nearest-neighbor`` for every memory
  setting (5/10/all from path, 40 from env), plus ``ours-perturbed`` on all from path (and
  ``ours-uncalibrated-perturbed``, the network without its start-view calibration, shown
  beside the bar; and both again with a change drawn anew every step, ``--perturbation
  step``, in ``...-perturbed-step``, shown as well), the ablation rows :data:`ABLATION`, and the
  leak audit ``frame-identity`` on all from path (issue 42: within 3 points of open loop is a
  bar under ``--sensing realistic``, shown under ideal, as is the network alone's drop with a
  change drawn anew every step); under realistic sensing with lattice actuation also the oracle
  again under ideal sensing (``path-following/ideal-sensing/oracle``), which must come out the
  same on every episode;
* **full system** (the paper's Table 2): ``learned+open-loop``, ``learned+ours`` and
  ``learned+open-loop-no-noise``, and the paper's planner ``learned-paper+open-loop``,
  ``learned-paper+ours``, ``learned-paper+ours-paper`` (shown, no bar), plans from 40 env images;
* **localization** and **mapping** sweeps (:func:`compare.sweep.sweep`) over 5-80 images.

Each row is its own :func:`compare.run.run` directory (``DIR/path-following/SETTING/METHOD``,
``DIR/full-system/METHOD``), so rows whose checkpoint arrives later are added by a rerun
with ``--resume`` and finished rows are not run again. A row whose checkpoint is missing is
skipped and its bars say ``missing``. Paired differences are computed here from the rows'
``episodes.parquet``, over the episodes both rows ran.

Every interval is a two-stage bootstrap (:func:`compare.metrics.bootstrap_ci`): buildings
are resampled, then episodes within each drawn building; a paired difference resamples
both rows' episodes together and is *significant* only when its interval excludes 0.

Output: ``DIR/targets.json`` (each bar: measured value, its 95% interval, the threshold,
``pass``/``fail``/``missing``, the run directories behind it and, for a paired difference,
``significant``; ``bootstrap``: ``{"unit": "building", "resamples": N, "buildings": B}``;
``tables``: the paper's Tables 1 and 2 from the rows, :mod:`compare.paper_tables`; the checkpoint
cards and versions) and ``DIR/targets.md`` (the same as tables). Same
seed, same bytes.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.cache import Cache, atomic_write_bytes
from sim.config import json_safe, to_dict
from sim.metrics import SUCCESS_ACTIONS
from sim.provenance import provenance

from . import methods as M
from .errors import TargetsError
from .metrics import bootstrap_info, paired_difference
from .paper_tables import SHARED
from .paper_tables import bar_value as _fmt
from .paper_tables import markdown as tables_markdown
from .paper_tables import tables as paper_tables

SETTINGS: tuple[str, ...] = ("5-from-path", "10-from-path", "all-from-path", "40-from-env")
POLICIES: tuple[str, ...] = ("ours", "ours-paper", "gru", "learned-action", "nearest-neighbor")
"""The policies run in every memory setting (``ours-paper``: the paper's policy, shown beside ``ours``)."""
ABLATION: tuple[str, ...] = ("ours-no-match", "ours-paper-perturbed", "ours-no-match-perturbed")
"""Rows shown (no bar) on all from path, where every evaluation-time addition of ``ours`` acts:
with the matched pointer switched off, and perturbed (the paper's policy, without the match;
``ours-uncalibrated-perturbed`` is without the calibration), for the ablation from
``ours-paper`` to ``ours``."""
FULL: tuple[str, ...] = ("learned+open-loop", "learned+ours", M.NO_NOISE, "learned-paper+open-loop",
                         "learned-paper+ours", M.PAPER_FULL)
"""The full-system rows: the shipped planner and the paper's (``learned-paper``), each with
open-loop replay and ``ours``, and the paper's whole system (``learned-paper+ours-paper``)."""
PARTS: tuple[str, ...] = ("path-following", "full-system", "localization", "mapping", "classical")
CLASSICAL: tuple[str, ...] = ("classical", "classical-oracle-loc")
"""The classical part's rows (path following, 40 from env): the tracking executor and the same
executor with the true pose, at default textures and at ``texture_richness`` 0."""
TEXTURE0_EPISODES = 200
"""Episodes of the ``texture_richness`` 0 rows (at most ``--episodes``): their bar is that no
episode crashes and every step's outcome is recorded, which needs no 1,000."""
CLASSICAL_MAX_GAP = 0.05
CLASSICAL_MAX_ERROR_M = 0.10
CLASSICAL_MAX_WRONG_FIX = 0.01
CLASSICAL_MIN_REPLAN = 0.90
SWEEP_IMAGES = "5,10,20,40,80"
#: the paper's success bars for Ours (path following), per memory setting
OURS_BARS: dict[str, float] = {"all-from-path": 0.80, "10-from-path": 0.52, "5-from-path": 0.44,
                               "40-from-env": 0.37}
PERTURBED_MAX_DROP = 0.10
AUDIT = "frame-identity"
"""The leak audit (:class:`sim.executors.FrameIdentityExecutor`), run on all from path where
every path state has a registered image; an audit line, not a method of the tables."""
AUDIT_MAX_GAP = 0.03
IDEAL_ORACLE = "path-following/ideal-sensing/oracle"
"""Under a sensing mode other than ideal (lattice actuation): the oracle again under ideal
sensing on the same episodes; every episode must come out the same (the jitter must not change
the true state)."""
NO_NOISE_BAR = 0.70
FULL_OURS_BAR = 0.27


def _selection_doc(checkpoints) -> dict | None:
    """The selection file the rows were served by (its path, SHA-256 and choices), or None."""
    import hashlib

    from learned.catalog import read_selection, selection_path

    doc = read_selection(checkpoints)
    if doc is None:
        return None
    p = selection_path(checkpoints)
    return {"path": str(p), "sha256": hashlib.sha256(p.read_bytes()).hexdigest(), "rule": doc.get("rule"),
            "serve": {k: {s: c["serve"] for s, c in per.items()} for k, per in doc["choices"].items()}}


def _rows(cfg_kw: dict, split: str, episodes: int, seed: int, checkpoints, sensing=None,
          actuation=None) -> list[tuple[str, Any]]:
    """``[(relative run dir, RunConfig)]`` of every row whose checkpoints exist, and the
    skipped ones as ``(dir, reason)``."""
    from .run import RunConfig

    ck = None if checkpoints is None else str(checkpoints)
    out = []
    common = dict(split=split, episodes=episodes, seed=seed, checkpoints=ck,
                  **_sensing_kw(sensing, actuation), **cfg_kw)
    if cfg_kw.get("task") == "path-following":
        for m, s in SHARED:  # one run serves every setting: they read no reference images
            out.append((f"path-following/{s}/{m}", (s, m)))
        for s in SETTINGS:
            for m in POLICIES:
                out.append((f"path-following/{s}/{m}", (s, m)))
        out.append(("path-following/all-from-path/ours-perturbed", ("all-from-path", "ours-perturbed")))
        out.append(("path-following/all-from-path/ours-uncalibrated-perturbed",
                    ("all-from-path", "ours-uncalibrated-perturbed")))
        for m in ("ours-perturbed", "ours-uncalibrated-perturbed"):
            out.append((f"path-following/all-from-path/{m}-step", ("all-from-path", m, "step")))
        for m in ABLATION:
            out.append((f"path-following/all-from-path/{m}", ("all-from-path", m)))
        out.append((f"path-following/all-from-path/{AUDIT}", ("all-from-path", AUDIT)))
        if _is_realistic_lattice(sensing, actuation):
            out.append((IDEAL_ORACLE, ("all-from-path", "oracle", None, "ideal")))
    else:
        for m in FULL:
            out.append((f"full-system/{m}", ("40-from-env", m)))
    rows = []
    task = cfg_kw["task"]
    for d, (s, m, *extra) in out:
        per, mode = (extra + [None, None])[:2]
        miss = M.missing_checkpoints([m], task, s, checkpoints)
        if miss:
            rows.append((d, f"no checkpoint {miss[m]}"))
            continue
        kw = dict(common, **({"perturbation": per} if per else {}))
        if mode is not None:  # the same episodes under another sensing mode (the oracle's check)
            from sim.sensing import SENSING_PRESETS

            kw["sensing"] = SENSING_PRESETS[mode]
        rows.append((d, RunConfig(setting=s, methods=(m,), **kw)))
    return rows


def _is_realistic_lattice(sensing, actuation) -> bool:
    """Whether ``sensing`` (a config or None: ideal) is other than ideal while ``actuation``
    keeps the robot on the lattice: where the oracle must equal the ideal oracle."""
    lattice = actuation is None or actuation.mode == "lattice"
    return sensing is not None and sensing.mode != "ideal" and lattice


def _sensing_kw(sensing, actuation) -> dict:
    """RunConfig keywords of ``sensing`` / ``actuation`` (configs; None: the paper's)."""
    return {k: v for k, v in (("sensing", sensing), ("actuation", actuation)) if v is not None}


def _classical_rows(split: str, episodes: int, seed: int, checkpoints, sensing=None,
                    actuation=None) -> list[tuple[str, Any]]:
    """``[(relative run dir, RunConfig)]`` of the classical part: :data:`CLASSICAL` at default
    textures (``episodes``) and at ``texture_richness`` 0 (:data:`TEXTURE0_EPISODES`)."""
    import dataclasses

    from sim.world import WorldConfig

    from .run import RunConfig

    ck = None if checkpoints is None else str(checkpoints)
    w0 = WorldConfig()
    bare = dataclasses.replace(w0, building=dataclasses.replace(w0.building, texture_richness=0.0))
    rows = []
    n0 = min(episodes, TEXTURE0_EPISODES)
    for sub, world, n in (("40-from-env", w0, episodes), ("texture-0", bare, n0)):
        for m in CLASSICAL:
            rows.append((f"classical/{sub}/{m}", RunConfig(setting="40-from-env", methods=(m,), split=split,
                                                           episodes=int(n), seed=seed, checkpoints=ck,
                                                           world=world, **_sensing_kw(sensing, actuation))))
    return rows


def _trajectories(run_dir: Path) -> pd.DataFrame | None:
    """A row's episodes with ``status`` and the parsed ``trajectory`` dicts."""
    f = run_dir / "episodes.parquet"
    if not f.exists():
        return None
    df = pd.read_parquet(f, columns=["episode_id", "building_seed", "status", "trajectory"])
    df["trajectory"] = [json.loads(t) if isinstance(t, str) else {} for t in df["trajectory"]]
    return df


def _classical_bars(out: Path, paired) -> list[dict]:
    """The classical part's bars (issue 41): classical within 5 points of oracle localization,
    the per-step position error, the wrong-fix rate and the replans' success on the default
    textures; at ``texture_richness`` 0 no crash and every step recorded (its success shown)."""
    bars: list[dict] = []
    base, oracle = "classical/40-from-env/classical", "classical/40-from-env/classical-oracle-loc"
    p = paired(oracle, base)
    name = f"Classical within {CLASSICAL_MAX_GAP:.0%} of classical-oracle-loc (40-from-env)"
    kind = "success gap (oracle-loc - classical)"
    if p is None:
        bars.append(_bar(name, kind, CLASSICAL_MAX_GAP, [oracle, base], why="a row is missing"))
    else:
        bars.append(_bar(name, kind, CLASSICAL_MAX_GAP, [oracle, base], p["difference"], p["ci95"],
                         bool(p["difference"] <= CLASSICAL_MAX_GAP), episodes=p["episodes"],
                         significant=p["significant"]))
    df = _trajectories(out / base)
    names = (f"Classical: median per-step position error <= {100 * CLASSICAL_MAX_ERROR_M:.0f} cm",
             f"Classical: accepted fixes more than 0.5 m off <= {CLASSICAL_MAX_WRONG_FIX:.0%}",
             f"Classical: replans succeed >= {CLASSICAL_MIN_REPLAN:.0%} where the true lattice reaches "
             f"the goal")
    kinds = ("median per-step position error (m)", "wrong-fix rate", "replan success rate")
    if df is None:
        thrs = (CLASSICAL_MAX_ERROR_M, CLASSICAL_MAX_WRONG_FIX, CLASSICAL_MIN_REPLAN)
        for n, k, thr in zip(names, kinds, thrs, strict=True):
            bars.append(_bar(n, k, thr, [base], why="row missing", pct=k != kinds[0]))
    else:
        err = [v for t in df["trajectory"] for v in t.get("loc_error_m", [])]
        fixes = [v for t in df["trajectory"] for v in t.get("fix_error_m", []) if v is not None]
        rep = [v for t in df["trajectory"] for v in t.get("replan", []) if v in ("ok", "failed")]
        med = float(np.median(err)) if err else None
        bars.append(_bar(names[0], kinds[0], CLASSICAL_MAX_ERROR_M, [base], med, None,
                         None if med is None else bool(med <= CLASSICAL_MAX_ERROR_M), pct=False,
                         steps=len(err), p90=float(np.percentile(err, 90)) if err else None))
        wrong = sum(v > 0.5 for v in fixes) / len(fixes) if fixes else None
        bars.append(_bar(names[1], kinds[1], CLASSICAL_MAX_WRONG_FIX, [base], wrong, None,
                         None if wrong is None else bool(wrong <= CLASSICAL_MAX_WRONG_FIX), fixes=len(fixes)))
        ok = sum(v == "ok" for v in rep) / len(rep) if rep else None
        bars.append(_bar(names[2], kinds[2], CLASSICAL_MIN_REPLAN, [base], ok, None,
                         None if ok is None else bool(ok >= CLASSICAL_MIN_REPLAN), replans=len(rep)))
    bare = "classical/texture-0/classical"
    df = _trajectories(out / bare)
    name = "Classical at texture richness 0: no crash, every step's outcome recorded"
    if df is None:
        bars.append(_bar(name, "episodes complete", 1.0, [bare], why="row missing"))
    else:
        full = [s == "ok" and len(t.get("loc", [])) == len(t.get("actions", [])) > 0
                for s, t in zip(df["status"], df["trajectory"], strict=True)]
        v = sum(full) / len(full) if full else None
        bars.append(_bar(name, "episodes complete", 1.0, [bare], v, None,
                         None if v is None else bool(v >= 1.0), episodes=len(full)))
    for d in (base, oracle, bare, "classical/texture-0/classical-oracle-loc"):
        s = _summary(out / d)
        bars.append(_bar(f"(shown) {d.split('/', 1)[1]} success", "success rate", None, [d],
                         None if s is None else s["success_rate"], None if s is None else s["success_ci95"],
                         None if s is None else True, why=None if s is not None else "row missing"))
    return bars


def _drop_if_stale(run_dir: Path, cfg, log) -> None:
    """A row run with other weights than the checkpoints now shipped is run again."""
    import shutil

    from .run import _checkpoint_cards, stale_checkpoints

    conf = run_dir / "config.json"
    if not conf.exists():
        return
    changed = stale_checkpoints(json.loads(conf.read_text()), _checkpoint_cards(cfg))
    if changed:
        log(f"targets: {run_dir} was run with other weights of {', '.join(changed)}; running it again")
        shutil.rmtree(run_dir)


def _success(run_dir: Path) -> pd.DataFrame | None:
    """A row's episodes: ``success`` (0/1) and ``building_seed``, indexed and sorted by episode id."""
    f = run_dir / "episodes.parquet"
    if not f.exists():
        return None
    df = pd.read_parquet(f, columns=["episode_id", "building_seed", "final_distance"])
    df["success"] = (df["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    return df.set_index("episode_id")[["success", "building_seed"]].sort_index()


def _buildings(out: Path, dirs) -> list[int]:
    """The buildings of the episodes of the rows under ``out`` that ran (``dirs``: relative)."""
    seen: set[int] = set()
    for d in dirs:
        f = out / d / "episodes.parquet"
        if f.exists():
            seen |= {int(x) for x in pd.read_parquet(f, columns=["building_seed"])["building_seed"]}
    return sorted(seen)


def _summary(run_dir: Path) -> dict | None:
    f = run_dir / "summary.json"
    if not f.exists():
        return None
    s = json.loads(f.read_text())
    return next(iter(s["methods"].values()))


def _bar(name: str, kind: str, threshold: float | None, dirs: list[str], value=None, ci=None,
         ok: bool | None = None, why: str | None = None, **extra) -> dict:
    status = "missing" if ok is None else ("pass" if ok else "fail")
    return {"target": name, "kind": kind, "value": value, "ci95": ci, "threshold": threshold,
            "status": status, "runs": dirs, **({"why": why} if why else {}), **extra}


def _same_outcomes(a: Path, b: Path) -> dict | None:
    """Episodes two rows both ran and how many of them came out the same (final distance,
    actions, collisions, failed forwards and the trajectory's states and actions), or None."""
    cols = ["episode_id", "final_distance", "actions_taken", "collisions", "forward_failures", "trajectory"]
    fa, fb = a / "episodes.parquet", b / "episodes.parquet"
    if not fa.exists() or not fb.exists():
        return None
    da, db = (pd.read_parquet(f, columns=cols).set_index("episode_id") for f in (fa, fb))
    common = da.index.intersection(db.index)
    if len(common) == 0:
        return None

    def key(row) -> tuple:
        t = json.loads(row["trajectory"]) if isinstance(row["trajectory"], str) else {}
        return (float(row["final_distance"]), int(row["actions_taken"]), int(row["collisions"]),
                int(row["forward_failures"]), json.dumps(t.get("states")), json.dumps(t.get("actions")))

    same = sum(key(da.loc[i]) == key(db.loc[i]) for i in common)
    return {"episodes": int(len(common)), "same": int(same)}


def evaluate(out: Path, seed: int = 0, *, sensing: str = "ideal", actuation: str = "lattice") -> list[dict]:
    """Every bar from the run and sweep directories under ``out`` (missing ones say so).
    ``sensing`` / ``actuation``: the modes the rows ran in (preset names), which decide the
    bars of realistic sensing (issue 42): the leak audit is a bar there and shown under ideal,
    the oracle must equal the ideal oracle under realistic sensing with lattice actuation, and
    the network alone's drop with a change drawn anew every step is a bar there."""
    out = Path(out)
    bars: list[dict] = []

    def rate(d: str) -> tuple[float | None, list | None]:
        s = _summary(out / d)
        return (None, None) if s is None else (s["success_rate"], s["success_ci95"])

    def paired(a: str, b: str) -> dict | None:
        sa, sb = _success(out / a), _success(out / b)
        if sa is None or sb is None:
            return None
        common = sa.index.intersection(sb.index)
        if len(common) == 0:
            return None
        return paired_difference(sa.loc[common, "success"].to_numpy(), sb.loc[common, "success"].to_numpy(),
                                 groups=sa.loc[common, "building_seed"].to_numpy(), seed=seed) | {
            "episodes": int(len(common))}

    def beats(name: str, a: str, b: str) -> None:
        p = paired(a, b)
        if p is None:
            bars.append(_bar(name, "paired difference > 0 (95% CI excludes 0)", 0.0, [a, b],
                             why="a row is missing"))
            return
        bars.append(_bar(name, "paired difference > 0 (95% CI excludes 0)", 0.0, [a, b], p["difference"],
                         p["ci95"], bool(p["ci95"][0] > 0), episodes=p["episodes"],
                         significant=p["significant"]))

    pf = "path-following"
    for s, thr in OURS_BARS.items():
        d = f"{pf}/{s}/ours"
        v, ci = rate(d)
        bars.append(_bar(f"Ours ({s}) success >= {thr:.0%}", "success rate", thr, [d], v, ci,
                         None if v is None else bool(v >= thr)))
    for s in SETTINGS:
        beats(f"Ours beats GRU ({s})", f"{pf}/{s}/ours", f"{pf}/{s}/gru")
    beats("Learned action execution beats open-loop replay", f"{pf}/all-from-path/learned-action",
          f"{pf}/all-from-path/open-loop")
    def drop(name: str, a: str, b: str) -> None:
        p = paired(a, b)
        bars.append(_bar(name, "success drop (clean - perturbed)", PERTURBED_MAX_DROP, [a, b],
                         None if p is None else p["difference"], None if p is None else p["ci95"],
                         None if p is None else bool(p["difference"] <= PERTURBED_MAX_DROP),
                         **({} if p is None else {"episodes": p["episodes"],
                                                  "significant": p["significant"]})))

    clean = f"{pf}/all-from-path/ours"
    drop(f"Ours (all-from-path) loses at most {PERTURBED_MAX_DROP:.0%} under perturbed observations", clean,
         f"{pf}/all-from-path/ours-perturbed")
    drop(f"(shown, not a bar of the issue) the network alone, without start-view calibration, loses at most "
         f"{PERTURBED_MAX_DROP:.0%}", clean, f"{pf}/all-from-path/ours-uncalibrated-perturbed")
    drop(f"(shown, not a bar of the issue) a change drawn anew every step: Ours loses at most "
         f"{PERTURBED_MAX_DROP:.0%}", clean, f"{pf}/all-from-path/ours-perturbed-step")
    realistic = sensing != "ideal"
    shown = "" if realistic else "(shown, not a bar of the issue) "
    drop(f"{shown}a change drawn anew every step: the network alone (no fit to the perturbation family) "
         f"loses at most {PERTURBED_MAX_DROP:.0%}", clean,
         f"{pf}/all-from-path/ours-uncalibrated-perturbed-step")
    fi, ol = f"{pf}/all-from-path/{AUDIT}", f"{pf}/all-from-path/open-loop"
    p = paired(fi, ol)
    bars.append(_bar(f"{shown}Leak audit: {AUDIT} within {AUDIT_MAX_GAP:.0%} of open-loop (all-from-path, "
                     f"{sensing} sensing)", "paired difference, |.| <= bar (frame-identity - open-loop)",
                     AUDIT_MAX_GAP, [fi, ol], None if p is None else p["difference"],
                     None if p is None else p["ci95"],
                     None if p is None else bool(abs(p["difference"]) <= AUDIT_MAX_GAP),
                     **({} if p is None else {"episodes": p["episodes"], "significant": p["significant"]})))
    if realistic and actuation == "lattice":
        a = f"{pf}/all-from-path/oracle"
        same = _same_outcomes(out / a, out / IDEAL_ORACLE)
        bars.append(_bar(f"The oracle under {sensing} sensing equals the ideal oracle (every episode)",
                         "episodes the same", 1.0, [a, IDEAL_ORACLE],
                         None if same is None else same["same"] / same["episodes"], None,
                         None if same is None else same["same"] == same["episodes"],
                         **({} if same is None else {"episodes": same["episodes"]})))
    d = f"full-system/{M.NO_NOISE}"
    v, ci = rate(d)
    bars.append(_bar(f"mapper+planner open-loop plans without noise succeed >= {NO_NOISE_BAR:.0%}",
                     "success rate", NO_NOISE_BAR, [d], v, ci,
                     None if v is None else bool(v >= NO_NOISE_BAR)))
    d = "full-system/learned+ours"
    v, ci = rate(d)
    bars.append(_bar(f"Full system: Ours >= {FULL_OURS_BAR:.0%} with noise", "success rate", FULL_OURS_BAR,
                     [d], v, ci, None if v is None else bool(v >= FULL_OURS_BAR)))
    beats("Full system: Ours ahead of open-loop plan execution", d, "full-system/learned+open-loop")
    bars += _sweep_bars(out)
    bars += _classical_bars(out, paired)
    return bars


def _sweep_doc(out: Path, kind: str) -> dict | None:
    f = out / f"sweep-{kind}" / "sweep.json"
    return json.loads(f.read_text()) if f.exists() else None


def _sweep_bars(out: Path) -> list[dict]:
    bars = []
    doc = _sweep_doc(out, "localization")
    d = ["sweep-localization"]
    name = "Synthesizer localization AP above SIFT at every image count"
    if doc is None or any(v is None for v in doc["methods"].get("learned", [None])):
        bars.append(_bar(name, "AP(learned) - AP(sift) > 0 at each count", 0.0, d,
                         why="sweep or synthesizer-localization checkpoint missing"))
    else:
        ln, sf = np.array(doc["methods"]["learned"], float), np.array(doc["methods"]["sift"], float)
        bars.append(_bar(name, "AP(learned) - AP(sift) > 0 at each count", 0.0, d,
                         [round(float(x), 6) for x in ln - sf], None, bool(np.all(ln > sf)),
                         images=doc["values"], learned=doc["methods"]["learned"],
                         sift=doc["methods"]["sift"]))
    doc = _sweep_doc(out, "mapping")
    d = ["sweep-mapping"]
    name = "Mapper free-space AP increases with the number of images"
    if doc is None or any(v is None for v in doc["methods"].get("learned", [None])):
        bars.append(_bar(name, "AP non-decreasing over counts, last > first", None, d,
                         why="sweep or mapper-free-space checkpoint missing"))
    else:
        ln = np.array(doc["methods"]["learned"], float)
        ok = bool(np.all(np.diff(ln) >= 0) and ln[-1] > ln[0])
        bars.append(_bar(name, "AP non-decreasing over counts, last > first", None, d,
                         doc["methods"]["learned"], None, ok, images=doc["values"],
                         **{m: doc["methods"][m] for m in doc["methods"] if m != "learned"}))
    return bars


def caption(bootstrap: dict | None) -> str:
    """The table's caption: how its intervals were computed and what ``significant`` means."""
    how = ("two-stage bootstrap: buildings resampled, then episodes within each drawn building"
           if bootstrap is None else
           f"two-stage bootstrap over {bootstrap['buildings']} building(s), {bootstrap['resamples']} "
           f"resamples: buildings resampled, then episodes within each drawn building")
    return (f"95% CI: {how}. significant: a paired difference (or drop) whose interval excludes 0 "
            f"(yes/no); - where the bar is no paired difference.")


def markdown(bars: list[dict], header: str, bootstrap: dict | None = None) -> str:
    """``targets.md``: ``header``, the caption (:func:`caption`) and one table row per bar."""
    lines = [header, "", caption(bootstrap), "",
             "| target | measured | 95% CI | significant | bar | status |", "|---|---|---|---|---|---|"]
    for b in bars:
        pct = b.get("pct", b["kind"] != "AP non-decreasing over counts, last > first"
                    and not b["kind"].startswith("AP("))
        ci = "-" if b["ci95"] is None else f"[{_fmt(b['ci95'][0], pct)}, {_fmt(b['ci95'][1], pct)}]"
        thr = "-" if b["threshold"] is None else _fmt(b["threshold"], pct)
        status = b["status"] + (f" ({b['why']})" if b.get("why") else "")
        sig = "-" if "significant" not in b else ("yes" if b["significant"] else "no")
        lines.append(f"| {b['target']} | {_fmt(b['value'], pct)} | {ci} | {sig} | {thr} | {status} |")
    return "\n".join(lines) + "\n"


def targets(*, split: str = "test", episodes: int = 1000, out: Path, parts=PARTS, checkpoints=None,
            seed: int = 0, workers: int = 1, executor: str = "local", resume: bool = False,
            sweep_episodes: int | None = None, cache: Cache | None = None, progress: bool = True,
            log: Callable[[str], None] = print, sensing: str = "ideal", actuation: str = "lattice") -> dict:
    """Run every row and sweep of ``parts`` into ``out`` and write ``targets.json`` /
    ``targets.md``; returns the targets document. ``sensing`` / ``actuation``: presets of
    :mod:`sim.sensing` by name, for every row and sweep."""
    from learned.checkpoint import checkpoint_exists
    from learned.pretrained import SHIPPED, checkpoint_path

    from .run import RunError, run
    from .sweep import sweep

    out = Path(out)
    bad = [p for p in parts if p not in PARTS]
    if bad:
        raise TargetsError(f"unknown part {bad[0]!r}; choose from {', '.join(PARTS)}")
    if not 1 <= int(episodes) <= 100_000:
        raise TargetsError(f"--episodes {episodes} is out of range [1, 100000]")
    if out.exists() and any(out.iterdir()) and not resume:
        raise TargetsError(f"--out {out} already holds files; pass --resume to add to it or choose an "
                           f"empty directory")
    from sim.sensing import ACTUATION_PRESETS, SENSING_PRESETS

    if sensing not in SENSING_PRESETS or actuation not in ACTUATION_PRESETS:
        raise TargetsError(f"--sensing {sensing!r} / --actuation {actuation!r}: choose from "
                           f"{', '.join(SENSING_PRESETS)} / {', '.join(ACTUATION_PRESETS)}")
    sens, act = SENSING_PRESETS[sensing], ACTUATION_PRESETS[actuation]
    cache = cache or Cache()
    try:  # validate every config before anything runs
        plans = []
        for task in ("path-following", "full-system"):
            if task in parts:
                plans += _rows({"task": task}, split, int(episodes), seed, checkpoints, sens, act)
        if "classical" in parts:
            plans += _classical_rows(split, int(episodes), seed, checkpoints, sens, act)
    except RunError as e:
        raise TargetsError(str(e)) from None
    out.mkdir(parents=True, exist_ok=True)
    skipped = {}
    for d, cfg in plans:
        if isinstance(cfg, str):
            skipped[d] = cfg
            log(f"targets: skipping {d} ({cfg})")
            continue
        _drop_if_stale(out / d, cfg, log)
        run(cfg, out / d, resume=True, cache=cache, progress=progress, workers=workers, executor=executor)
    for kind in ("localization", "mapping"):
        if kind not in parts:
            continue
        from .sweep import CHECKPOINT

        d = out / f"sweep-{kind}"
        stem = checkpoint_path(CHECKPOINT[(kind, "learned")], checkpoints)
        if not checkpoint_exists(stem):
            skipped[d.name] = f"no checkpoint {stem}"
            log(f"targets: skipping {d.name} ({skipped[d.name]})")
            continue
        if (d / "config.json").exists():
            was = ((json.loads((d / "config.json").read_text())["config"].get("checkpoints") or {})
                   .get("learned") or {}).get("sha256")
            if was != json.loads(stem.with_suffix(".json").read_text())["weights"]["sha256"]:
                import shutil

                log(f"targets: {d} was run with other weights of {stem.name}; running it again")
                shutil.rmtree(d)
        if (d / "sweep.json").exists():
            continue
        sweep(kind, images=SWEEP_IMAGES, split=split, episodes=sweep_episodes, seed=seed, out=d, cache=cache,
              checkpoints=checkpoints, progress=progress, sensing=sensing)
    bars = evaluate(out, seed=seed, sensing=sensing, actuation=actuation)
    tabs = paper_tables(out, SETTINGS, POLICIES, FULL, seed=seed)
    seen = _buildings(out, [d for d, _ in plans])
    boot = bootstrap_info(seen)
    prov = provenance()
    cards = {}
    for name in SHIPPED:
        c = checkpoint_path(name, checkpoints).with_suffix(".json")
        if c.exists():
            card = json.loads(c.read_text())
            cards[name] = {"sha256": card.get("weights", {}).get("sha256"),
                           "iterations": card.get("iterations"), "finished": card.get("finished")}
    doc = json_safe({"split": split, "building_seeds": seen, "episodes": int(episodes), "seed": seed,
                     "parts": list(parts), "sensing": to_dict(sens), "actuation": to_dict(act),
                     "bootstrap": boot, "targets": bars, "tables": tabs, "skipped": skipped,
                     "checkpoints": cards, "checkpoint_selection": _selection_doc(checkpoints),
                     "versions": prov["versions"], "git_commit": prov["git_commit"]})
    flags = "".join(f" --{k} {v}" for k, v, d in (("sensing", sensing, "ideal"),
                                                   ("actuation", actuation, "lattice")) if v != d)
    also = (f" --parts {','.join(parts)}" if tuple(parts) != tuple(PARTS) else "") + \
        (f" --seed {seed}" if seed != 0 else "")
    header = (f"# Targets on split `{split}` ({episodes} episodes per row, seed {seed}"
              f"{flags.replace(' --', ', ')})\n\n"
              f"Produced by `compare targets --split {split} --episodes {episodes}{also}{flags} "
              f"--out {out}`.")
    md = markdown(bars, header, boot) + "\n".join(["", *tables_markdown(tabs, boot)])
    atomic_write_bytes(out / "targets.md", md.encode())
    atomic_write_bytes(out / "targets.json", (json.dumps(doc, indent=2) + "\n").encode())
    return doc
