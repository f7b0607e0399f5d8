"""Base or fine-tune, decided on val: what ``compare select`` writes into a checkpoint directory.

Every learned policy kind with per-setting fine-tunes (``ours``, ``ours-paper``, ``gru``,
``nearest-neighbor``) has two candidates in each memory setting: its base, of the setting's
family (:func:`learned.catalog.base_candidate`: ``policy-KIND``, trained on all-from-path
references, in a path setting; the environment family model ``policy-KIND@env`` in an
environment setting), and its per-count model (:func:`learned.catalog.fine_tune_candidate`:
the fine-tune ``policy-KIND@SETTING``; at an environment count without one, the per-count
model of the nearest count, e.g. ``policy-KIND@40-from-env`` at 20-from-env). One rule,
the same for every kind (:data:`RULE`), picks which a setting serves, from path-following
runs on the **val** split that evaluated both on the same episodes; the result goes to the
directory's ``selection.json`` (:data:`learned.catalog.SELECTION_FILE`), which ``compare
run`` reads (``--checkpoint-selection val``, the default) and records in each run's
``config.json``.

The document holds, per kind and setting: what is served, each candidate's checkpoint name,
weights SHA-256, val success with its building-clustered 95% interval and episodes, and the
paired difference fine-tune minus base over the same episodes (:func:`compare.metrics.
paired_difference`); plus the rule, the runs' directories and configs, versions and commit.
A choice whose weights are not the directory's files any more is refused when it is read
(:func:`learned.catalog.policy_checkpoint`).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pandas as pd

from learned.data import FAMILY_EVAL_COUNTS
from sim.cache import atomic_write_bytes
from sim.config import json_safe
from sim.metrics import SUCCESS_ACTIONS
from sim.provenance import provenance

from .errors import RunError
from .metrics import bootstrap_ci, paired_difference

KINDS: tuple[str, ...] = ("ours", "ours-paper", "gru", "nearest-neighbor")
"""The policy kinds with per-setting fine-tunes (:data:`learned.configs.PER_SETTING`); each is
evaluated as the path-following method of the same name."""
SETTINGS: tuple[str, ...] = ("5-from-path", "10-from-path", "all-from-path",
                             *(f"{n}-from-env" for n in FAMILY_EVAL_COUNTS["env"]))
"""The settings ``compare select`` decides by default: the paper's memory settings and the
environment counts of the sweeps (:data:`learned.data.FAMILY_EVAL_COUNTS`)."""
CALIBRATED: dict[str, str] = {"ours": "ours-no-calibration"}
"""The kinds whose row runs behind a start-view calibration (:func:`compare.methods.calibrated`),
with the row of the same weights without it. ``compare select`` decides on val, for the candidate
a setting serves, whether the calibration stays (:data:`CALIBRATION_RULE`)."""
CALIBRATION_RULE = ("keep the start-view calibration of a calibrated kind (ours) unless the same served "
                    "weights without it have the higher val success on the same episodes (a tie keeps it)")
WINDOWED: dict[str, tuple[str, str, int]] = {
    "ours": ("ours-no-calibration", "ours-ahead-2-no-calibration", 2)}
"""The kinds whose matched pointer's window ``compare select`` decides on val: the row of the
served weights with the card's window, the row with the wider one, and how many entries ahead
that one looks (both rows without the start-view calibration, so that each option is decided on
its own; docs/notes/2026-12-25-pointer-window.md). ``ours-no-calibration`` follows a decided
window, but candidate runs pick their checkpoint by ``fine-tune`` or ``base``, where none
applies (:func:`_window` refuses a run whose card row ran a decided one)."""
WINDOW_RULE = ("keep the card's matched-pointer window (one entry ahead) unless the same served weights "
               "with a window two entries ahead have the higher val success on the same episodes (a tie "
               "keeps the card's); decided without the calibration, and applied with it as decided")
RULE = ("serve the per-count model (the fine-tune policy-KIND@SETTING; for an environment count without "
        "one, the per-count policy-KIND@M-from-env of the nearest count M) unless the base of its setting "
        "family (policy-KIND in a path setting, policy-KIND@env in an environment setting) has the higher "
        "val success on the same path-following episodes (a tie serves the model trained for the "
        "setting's count: its fine-tune, else the family base); the same rule for every kind")


class SelectionError(RunError):
    """Runs that cannot decide a selection (wrong split, unpaired, other weights): one line."""


def _read_run(d: Path) -> dict:
    conf, eps = d / "config.json", d / "episodes.parquet"
    if not conf.is_file() or not eps.is_file():
        raise SelectionError(f"{d} is not a finished `compare run` directory (needs config.json and "
                             f"episodes.parquet)")
    doc = json.loads(conf.read_text())
    c = doc["config"]
    if c.get("split") != "val":
        raise SelectionError(f"{d} ran on split {c.get('split')!r}; a selection is decided on val only")
    if c.get("task") != "path-following":
        raise SelectionError(f"{d} ran task {c.get('task')!r}; a selection is decided on path-following runs")
    return {"dir": d, "config": c, "checkpoints": doc.get("checkpoints") or {},
            "served": doc.get("checkpoint_served") or {}, "episodes": pd.read_parquet(eps)}


def _pairing_key(c: dict) -> str:
    """What two runs must share to be compared: everything but where and how the checkpoints
    were picked."""
    return json.dumps({k: v for k, v in c.items() if k not in ("checkpoints", "selection", "methods")},
                      sort_keys=True)


def _candidate(run: dict, kind: str, name: str) -> dict:
    df = run["episodes"]
    d = df[df["method"] == kind].sort_values("episode_id")
    success = (d["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    lo, hi = bootstrap_ci(success.to_numpy(), d["building_seed"].to_numpy(),
                          seed=int(run["config"].get("seed", 0)))
    return {"name": name, "sha256": run["checkpoints"][name].get("sha256"), "run": str(run["dir"]),
            "episodes": int(len(d)), "val_success": float(success.mean()), "val_success_ci95": [lo, hi],
            "_frame": d, "_episodes": df, "_served": run["served"]}


def _calibration(kind: str, served: dict, seed: int) -> dict | None:
    """The start-view calibration's choice for ``served`` (a candidate of a calibrated kind),
    from its run's rows with and without it; None where the run has no row without it."""
    plain = CALIBRATED.get(kind)
    df = served["_episodes"]
    if plain is None or plain not in set(df["method"]):
        return None
    on = df[df["method"] == kind].set_index("episode_id").sort_index()
    off = df[df["method"] == plain].set_index("episode_id").sort_index()
    if list(on.index) != list(off.index):
        raise SelectionError(f"{served['run']}: {kind} and {plain} ran other episodes")
    s_on = (on["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    s_off = (off["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    diff = paired_difference(s_off, s_on, groups=on["building_seed"], seed=seed)
    return {"serve": "off" if s_off.mean() > s_on.mean() else "on", "row_without": plain,
            "val_success_on": float(s_on.mean()), "val_success_off": float(s_off.mean()),
            "off_minus_on": diff, "episodes": int(len(on))}


def _window(kind: str, served: dict, seed: int) -> dict | None:
    """The matched pointer's window for ``served`` (a candidate of a :data:`WINDOWED` kind), from
    its run's rows with the card's window and the wider one; None where the run lacks either."""
    rows = WINDOWED.get(kind)
    df = served["_episodes"]
    if rows is None or not {rows[0], rows[1]} <= set(df["method"]):
        return None
    ran = (served["_served"].get(rows[0]) or {}).get("pointer_match_ahead", "card")
    if ran != "card":  # a run made with --checkpoint-selection val: the window decided before
        raise SelectionError(f"{served['run']}: {rows[0]} ran with the window a selection decided "
                             f"({ran} ahead), not the card's; decide from runs made with "
                             f"--checkpoint-selection fine-tune or base")
    card = df[df["method"] == rows[0]].set_index("episode_id").sort_index()
    wide = df[df["method"] == rows[1]].set_index("episode_id").sort_index()
    if list(card.index) != list(wide.index):
        raise SelectionError(f"{served['run']}: {rows[0]} and {rows[1]} ran other episodes")
    s_card = (card["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    s_wide = (wide["final_distance"] <= SUCCESS_ACTIONS).astype(float)
    diff = paired_difference(s_wide, s_card, groups=card["building_seed"], seed=seed)
    return {"ahead": rows[2] if s_wide.mean() > s_card.mean() else None, "rows": list(rows[:2]),
            "val_success_card": float(s_card.mean()), "val_success_wide": float(s_wide.mean()),
            "wide_minus_card": diff, "episodes": int(len(card))}


def decide(run_dirs, checkpoints: str | Path | None = None) -> dict:
    """The selection document from ``compare run`` directories on val (path following, the
    methods of :data:`KINDS`): each (kind, setting) needs one run that loaded the base and one
    that loaded the fine-tune, on the same episodes, with the weights now in ``checkpoints``."""
    from learned.catalog import (
        base_candidate,
        checkpoint_exists,
        checkpoint_path,
        fine_tune_candidate,
        read_card,
    )

    runs = [_read_run(Path(d)) for d in run_dirs]
    if not runs:
        raise SelectionError("no run directory given")
    modes = sorted({str((r["config"].get("sensing") or {}).get("mode", "ideal")) for r in runs})
    if len(modes) > 1:
        raise SelectionError(f"the runs were sensed in several modes ({', '.join(modes)}); decide each mode "
                             f"from its own runs")
    found: dict[tuple[str, str], dict[str, dict]] = {}
    for run in runs:
        c = run["config"]
        setting = c["setting"]
        for kind in KINDS:
            if kind not in c.get("methods", ()):
                continue
            base_stem, tuned_stem = base_candidate(kind, setting, checkpoints), \
                fine_tune_candidate(kind, setting, checkpoints)
            base, tuned = base_stem.name, tuned_stem.name
            if base == tuned or not checkpoint_exists(base_stem) or not checkpoint_exists(tuned_stem):
                continue  # one candidate: nothing to decide (it is served)
            loaded = run["checkpoints"]
            which = "fine_tune" if tuned in loaded else "base" if base in loaded else None
            if which is None:
                continue
            name = tuned if which == "fine_tune" else base
            prev = found.setdefault((kind, setting), {}).get(which)
            if prev is not None:
                raise SelectionError(f"{prev['run']} and {run['dir']} both evaluated {name} at {setting}; "
                                     f"give one run per candidate")
            cand = _candidate(run, kind, name)
            cand["_key"] = _pairing_key(c)
            now = checkpoint_path(name, checkpoints)
            now_sha = (read_card(now).get("weights") or {}).get("sha256") if checkpoint_exists(now) else None
            if now_sha != cand["sha256"]:
                raise SelectionError(f"{run['dir']} evaluated other weights of {name} than {now} holds; "
                                     f"run it again with the current checkpoints")
            found[(kind, setting)][which] = cand
    choices: dict[str, dict[str, dict]] = {}
    order = {(k, s): (KINDS.index(k), SETTINGS.index(s) if s in SETTINGS else len(SETTINGS), s)
             for k, s in found}
    for (kind, setting), pair in sorted(found.items(), key=lambda kv: order[kv[0]]):
        if set(pair) != {"base", "fine_tune"}:
            missing = "fine-tune" if "base" in pair else "base"
            raise SelectionError(f"{kind} at {setting}: no val run of its {missing}; give a run of both")
        b, t = pair["base"], pair["fine_tune"]
        if b["_key"] != t["_key"]:
            raise SelectionError(f"{b['run']} and {t['run']} ran other episodes or settings; pair runs that "
                                 f"differ only in their checkpoints")
        fb, ft = b.pop("_frame").set_index("episode_id"), t.pop("_frame").set_index("episode_id")
        if list(fb.index) != list(ft.index):
            raise SelectionError(f"{b['run']} and {t['run']} hold other episodes of {kind}")
        b.pop("_key"), t.pop("_key")
        eps_b, eps_t = b.pop("_episodes"), t.pop("_episodes")
        srv_b, srv_t = b.pop("_served"), t.pop("_served")
        diff = paired_difference((ft["final_distance"] <= SUCCESS_ACTIONS).astype(float),
                                 (fb["final_distance"] <= SUCCESS_ACTIONS).astype(float),
                                 groups=fb["building_seed"], seed=int(runs[0]["config"].get("seed", 0)))
        own = t["name"] == f"policy-{kind}@{setting}"  # else trained for the nearest count
        ahead = b["val_success"] > t["val_success"] or (b["val_success"] == t["val_success"] and not own)
        serve = "base" if ahead else "fine-tune"
        choices.setdefault(kind, {})[setting] = {"serve": serve, "base": b, "fine_tune": t,
                                                 "fine_tune_minus_base": diff}
        served = {**(b if ahead else t), "_episodes": eps_b if ahead else eps_t,
                  "_served": srv_b if ahead else srv_t}
        cal = _calibration(kind, served, int(runs[0]["config"].get("seed", 0)))
        if cal is not None:
            choices[kind][setting]["calibration"] = cal
        win = _window(kind, served, int(runs[0]["config"].get("seed", 0)))
        if win is not None:
            choices[kind][setting]["window"] = win
    prov = provenance()
    return json_safe({"format": "navcompare-selection/1", "rule": RULE, "calibration_rule": CALIBRATION_RULE,
                      "window_rule": WINDOW_RULE, "split": "val", "sensing": modes[0],
                      "choices": choices, "runs": [str(r["dir"]) for r in runs],
                      "versions": prov["versions"], "git_commit": prov["git_commit"]})


def write_selection(doc: dict, checkpoints: str | Path | None = None, out: str | Path | None = None) -> Path:
    """Write ``doc`` to ``out`` (default: the checkpoint directory's selection file). A file there
    decided under another sensing mode (``sensing``; ideal where it has none) is refused, not
    replaced: each mode's decision belongs to the set that serves it."""
    from learned.catalog import selection_path

    p = Path(out) if out is not None else selection_path(checkpoints)
    if p.is_file():
        try:
            was = json.loads(p.read_text()).get("sensing", "ideal")
        except (OSError, ValueError, AttributeError):
            was = None  # not a selection file: read_selection says so where it is read
        now = doc.get("sensing", "ideal")
        if was is not None and was != now:
            raise SelectionError(f"{p} was decided under {was} sensing; a decision under {now} sensing goes "
                                 f"to the set that serves it (pass --checkpoints; under realistic sensing, "
                                 f"checkpoints/realistic once it holds models)")
    atomic_write_bytes(p, (json.dumps(doc, indent=2, sort_keys=False) + "\n").encode())
    return p


def unserved(doc: dict, checkpoints: str | Path | None = None) -> list[str]:
    """The per-setting fine-tunes (``policy-KIND@SETTING``, not a family model) in ``checkpoints``
    that the selection ``doc`` weighed and rejected at their setting and serves nowhere else
    (e.g. not as the nearest count's model of another environment count). A setting the
    document does not decide serves no such model: a path setting serves its own fine-tune
    (which the document then decided), an environment count the family model ``policy-KIND@env``
    (a per-count model is only ever rejected where the family model exists)."""
    from learned.catalog import checkpoint_exists, checkpoint_path
    from sim.episodes import SETTING_FAMILIES

    per = [c for kinds in doc.get("choices", {}).values() for c in kinds.values()]
    served = {c["base" if c["serve"] == "base" else "fine_tune"]["name"] for c in per}
    rejected = {c["fine_tune"]["name"] for c in per if c["serve"] == "base"}
    return sorted(n for n in rejected - served
                  if "@" in n and n.split("@", 1)[1] not in SETTING_FAMILIES
                  and checkpoint_exists(checkpoint_path(n, checkpoints)))


def train_command(name: str, checkpoints: str | Path | None = None) -> str:
    """The ``compare checkpoints`` command that trains ``name`` back into ``checkpoints`` as its
    card records it was trained (preset, sensing, actuation, weights dtype)."""
    from learned.catalog import checkpoint_dir, checkpoint_path, read_card
    from learned.loops import POLICY_PRESETS
    from learned.pretrained import is_finished

    stem = checkpoint_path(name, checkpoints)
    card = read_card(stem)
    seeds = card.get("seeds") or {}
    sensing, actuation = seeds.get("sensing", "ideal"), seeds.get("actuation", "lattice")
    preset = next((p for p in POLICY_PRESETS if is_finished(stem, p, sensing, actuation)), "cpu")
    parts = [f"compare checkpoints --preset {preset} --models {name} --out {checkpoint_dir(checkpoints)}"]
    if sensing != "ideal" or actuation != "lattice":
        parts.append(f"--sensing {sensing} --actuation {actuation}")
    dtype = (card.get("weights") or {}).get("dtype", "float32")
    if dtype != "float32":
        parts.append(f"--weights-dtype {dtype}")
    return " ".join(parts)


def leave_out(doc: dict, names, checkpoints: str | Path | None = None) -> dict[str, dict]:
    """Record ``names`` (from :func:`unserved`) as left out in ``doc`` (``doc["left_out"]``: each
    one's weights SHA-256, bytes, why and the command that trains it back), write ``doc`` as the
    directory's selection file, then delete the checkpoints' files. Returns the entries. The
    file is written before anything is deleted, so an interruption leaves a consistent directory
    (a left-out entry whose files are still there is ignored)."""
    from learned.catalog import checkpoint_path, read_card

    entries = {}
    for n in names:
        stem = checkpoint_path(n, checkpoints)
        files = sorted(stem.parent.glob(f"{stem.name}.*"))
        where = [f"{s} (serves {c['base']['name']}: {100 * c['base']['val_success']:.1f}% against "
                 f"{100 * c['fine_tune']['val_success']:.1f}% on val)"
                 for per in doc["choices"].values() for s, c in per.items() if c["fine_tune"]["name"] == n]
        entries[n] = {"sha256": (read_card(stem).get("weights") or {}).get("sha256"),
                      "bytes": int(sum(f.stat().st_size for f in files)),
                      "why": "served at no setting: rejected at " + "; ".join(where),
                      "train": train_command(n, checkpoints)}
    doc = {**doc, "left_out": {**(doc.get("left_out") or {}), **entries}}
    write_selection(doc, checkpoints)
    for n in names:
        stem = checkpoint_path(n, checkpoints)
        for f in stem.parent.glob(f"{stem.name}.*"):
            if f.name in (f"{stem.name}.pt", f"{stem.name}.json") or f.name.startswith(f"{stem.name}.state"):
                f.unlink()
    return entries


def run_candidates(workdir: str | Path, *, settings=SETTINGS, episodes: int = 200, seed: int = 0,
                   checkpoints: str | Path | None = None, workers: int = 1, cache=None,
                   base_config=None, progress: bool = True) -> list[Path]:
    """Evaluate every kind's base and fine-tune in each setting on val (path following, the
    same episodes; ``WORKDIR/SETTING-base`` and ``WORKDIR/SETTING-fine-tune``, resumed where they
    exist); returns the run directories for :func:`decide`. ``base_config``: a
    :class:`compare.run.RunConfig` whose sensing and actuation the runs take."""
    from .run import RunConfig, run

    out = []
    for setting in settings:
        for selection in ("fine-tune", "base"):
            rows = dict.fromkeys([*KINDS, *CALIBRATED.values(), *(w[1] for w in WINDOWED.values())])
            cfg = RunConfig(setting=setting, task="path-following", methods=tuple(rows),
                            episodes=episodes,
                            split="val", seed=seed, selection=selection,
                            checkpoints=None if checkpoints is None else str(checkpoints))
            if base_config is not None:
                cfg = replace(cfg, sensing=base_config.sensing, actuation=base_config.actuation)
            d = Path(workdir) / f"{setting}-{selection}"
            run(cfg, d, resume=True, cache=cache, progress=progress, workers=workers)
            out.append(d)
    return out


def table(doc: dict) -> str:
    """The selection as a plain-text table (one row per kind and setting)."""
    lines = [f"{'kind':<18} {'setting':<14} {'base':>7} {'fine-tune':>10} {'ft - base [95% CI]':>26}  serves"]
    for kind, per in doc["choices"].items():
        for setting, c in per.items():
            d = c["fine_tune_minus_base"]
            ci = f"{100 * d['difference']:+6.1f} [{100 * d['ci95'][0]:+6.1f}, {100 * d['ci95'][1]:+6.1f}]"
            cal = c.get("calibration")
            said = "" if cal is None else (
                f"; calibration {cal['serve']} (on {100 * cal['val_success_on']:.1f}%, "
                f"off {100 * cal['val_success_off']:.1f}%)")
            win = c.get("window")
            if win is not None:
                said += (f"; window {'+' + str(win['ahead']) if win['ahead'] else 'card'} (card "
                         f"{100 * win['val_success_card']:.1f}%, wide {100 * win['val_success_wide']:.1f}%)")
            lines.append(f"{kind:<18} {setting:<14} {100 * c['base']['val_success']:6.1f}% "
                         f"{100 * c['fine_tune']['val_success']:9.1f}% {ci:>26}  {c['serve']}{said}")
    return "\n".join(lines)
