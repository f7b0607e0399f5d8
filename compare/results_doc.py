"""``python -m compare.results_doc``: ``docs/results.md`` and the README's headline table from ``bench/``.

Every measured table of the documentation is rendered here from the JSON that the
benchmarks and ``compare targets`` wrote, so no number in ``docs/results.md`` (or in the
README block between ``<!-- results:headline -->`` and ``<!-- /results:headline -->``) is
typed by hand. Each table says which commit produced it (the file's own ``git_commit``)
and with which command (the file's ``command`` field where it records one, else the
command that writes that file, with the arguments its ``config`` records).

Inputs, relative to the repository root (:data:`BENCH_FILES`, :data:`TARGETS_DIR`):
``bench/{sim,classical,learned,compare,scale,train,train-jobs1}.json`` and
``bench/targets-*/{test,seeds}/targets.json`` and ``checkpoints/selection.json``.

The output is a function of the input bytes only: keys are visited in a fixed order,
numbers have fixed formats, nothing reads the clock or the environment. A file that is
missing, is not JSON or lacks a field raises :class:`ResultsDocError` with one line that
names the file; :func:`main` turns it into exit status 2.

    python -m compare.results_doc            # write docs/results.md and the README block
    python -m compare.results_doc --check    # exit 1 if either is not what the JSON gives
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .paper_tables import markdown as tables_markdown
from .paper_tables import side_by_side

ROOT = Path(__file__).resolve().parents[1]
RESULTS_MD = Path("docs/results.md")
README = Path("README.md")
TARGETS_DIR = Path("bench/targets-2026-12-25")
TARGET_SPLITS = ("test",)
CLASSICAL_TARGETS = Path("bench/targets-classical/test/targets.json")
"""``compare targets --parts classical`` on test (issue 41's bars); rendered when present."""
HEADLINE_BEGIN = "<!-- results:headline -->"
HEADLINE_END = "<!-- /results:headline -->"
ANSWER_DIR = Path("bench/answer")
"""``compare answer --out bench/answer/MODE`` (issue 43), rendered when present."""
ANSWER_FIGURES = Path("docs/figures")
ANSWER_BEGIN = "<!-- results:answer -->"
ANSWER_END = "<!-- /results:answer -->"


class ResultsDocError(Exception):
    """A bench or targets file that cannot be rendered (missing, not JSON, a field absent)."""


# ----------------------------------------------------------------------------- formatting
def _f(x: Any, nd: int) -> str:
    """A number with ``nd`` decimals and thousands separators."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise TypeError(f"expected a number, got {x!r}")
    return f"{x:,.{nd}f}"


def _pct(x: float) -> str:
    return f"{_f(100 * x, 1)}%"


def _pts(x: float) -> str:
    return _f(100 * x, 1)


def _commit(c: Any) -> str:
    """A recorded git commit, shortened to 7 hex digits, its suffix (``+dirty``) kept."""
    if not isinstance(c, str):
        raise TypeError(f"git_commit must be a string, got {c!r}")
    head, sep, tail = c.partition("+")
    if len(head) == 40 and all(ch in "0123456789abcdef" for ch in head):
        head = head[:7]
    return f"`{head}{sep}{tail}`"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return out


def _provenance(command: str, commit: Any, prov: dict[str, Any] | None = None) -> str:
    line = f"*Produced by `{command}` at commit {_commit(commit)}"
    if prov is not None:
        torch = prov.get("versions", {}).get("torch")
        line += f", host `{prov['host']}` ({prov['cpus']} CPUs"
        line += f", torch {torch})" if torch else ")"
    return line + ".*"


# ----------------------------------------------------------------------------- targets
def _bootstrap(d: dict[str, Any]) -> str:
    """Which bootstrap a targets file's intervals came from: its ``bootstrap`` record, or,
    in files from before it was recorded, the bootstrap over episodes."""
    b = d.get("bootstrap")
    if b is None:
        return "95% bootstrap over episodes (the file records no `bootstrap`)"
    if b["unit"] != "building":
        return f"95% bootstrap over {b['unit']}s, {b['resamples']:,} resamples"
    return (f"95% two-stage bootstrap over {b['buildings']:,} building{'' if b['buildings'] == 1 else 's'}, "
            f"then episodes within each drawn building, {b['resamples']:,} resamples; `*`: a paired "
            f"difference whose interval excludes 0")


def _target_value(t: dict[str, Any], *, short: bool) -> str:
    kind, v = t["kind"], t["value"]
    ci = t["ci95"]
    if v is None:  # its row did not run (a missing checkpoint, a part not asked for)
        return "-"
    if kind == "success rate":
        s = _pct(v)
        return s + (f" [{_pts(ci[0])}, {_pts(ci[1])}]" if ci else "")
    if kind.startswith("paired difference") or kind.startswith("success drop"):
        s = f"{_pts(v)} points"
        return s + (f" [{_pts(ci[0])}, {_pts(ci[1])}]" if ci else "") + ("*" if t.get("significant") else "")
    if kind == "success gap (oracle-loc - classical)":
        s = f"{_pts(v)} points"
        return s + (f" [{_pts(ci[0])}, {_pts(ci[1])}]" if ci else "") + ("*" if t.get("significant") else "")
    if kind == "median per-step position error (m)":
        return f"{_f(100 * v, 2)} cm" + ("" if short or t.get("p90") is None
                                          else f" (p90 {_f(100 * t['p90'], 2)} cm, {t['steps']:,} steps)")
    if kind in ("wrong-fix rate", "replan success rate", "episodes complete", "episodes the same"):
        n = {"wrong-fix rate": "fixes", "replan success rate": "replans",
             "episodes complete": "episodes", "episodes the same": "episodes"}[kind]
        return _pct(v) + ("" if short or n not in t else f" of {t[n]:,} {n}")
    if "learned" in t and "sift" in t:
        s = " / ".join(_f(x, 3) for x in t["learned"])
        if short:
            return s
        return s + " (SIFT " + " / ".join(_f(x, 3) for x in t["sift"]) + ")"
    if "classical" in t:
        s = " / ".join(_f(x, 3) for x in v)
        if short:
            return s
        return (s + " (SfM grid " + " / ".join(_f(x, 3) for x in t["classical"])
                + "; RGB-D grid " + " / ".join(_f(x, 3) for x in t["classical-rgbd"]) + ")")
    raise ValueError(f"target {t['target']!r} has an unknown kind {kind!r}")


OLD_TEST = "seeds:200000-200009"
"""The buildings the test split was while the suite was built (``sim.splits``)."""


def _split_md(d: dict[str, Any]) -> str:
    """A targets file's split as it reads today (Markdown): a file on ``test`` that does not
    record its buildings (written before ``building_seeds`` existed) ran on :data:`OLD_TEST`."""
    if d["split"] == "test" and "building_seeds" not in d:
        return f"`{OLD_TEST}` (the test split until 2026-12-21)"
    return f"`{d['split']}`"


def _targets_command(d: dict[str, Any]) -> str:
    parts = "" if "classical" not in d.get("parts", []) or len(d["parts"]) > 1 else " --parts classical"
    return f"compare targets --split {d['split']} --episodes {d['episodes']}{parts}"


def _targets_headline(docs: dict[str, dict[str, Any]], classical: dict[str, Any] | None = None) -> list[str]:
    """Every target row of the first split, one column per split; a bar the split's file has as
    missing is taken from ``classical`` (the classical part, run on its own) when that ran on the
    same split."""
    splits = [docs[s] for s in TARGET_SPLITS]
    names = [t["target"] for t in splits[0]["targets"]]
    by = [{t["target"]: t for t in d["targets"]} for d in splits]
    filled = False
    for d, b in zip(splits, by, strict=True):
        if classical is not None and classical["split"] == d["split"] and "building_seeds" in d:
            for t in classical["targets"]:
                if t["status"] != "missing" and b.get(t["target"], {}).get("status", "missing") == "missing":
                    b[t["target"]] = t
                    filled = True
    header = ["bar"] + [_split_md(d) for d in splits] + ["status"]
    rows = []
    for n in names:
        cells = [_target_value(b[n], short=True) if n in b else "missing" for b in by]
        status = " / ".join(b[n]["status"] if n in b else "missing" for b in by)
        rows.append([n] + cells + [status])
    out = _table(header, rows)
    out.append("")
    for d in splits + ([classical] if filled else []):
        out.append(_provenance(_targets_command(d), d["git_commit"])[:-2]
                   + f"; {d['episodes']:,} episodes per row, seed {d['seed']}; intervals: {_bootstrap(d)}.*")
    return out


def _targets_of_parts(d: dict[str, Any]) -> list[dict[str, Any]]:
    """The targets, less the missing ones of parts the run was not asked for (``--parts``: a
    run of one part lists every bar, the others as missing)."""
    parts = set(d["parts"])

    def asked(t: dict[str, Any]) -> bool:
        runs = t.get("runs") or []
        return (t["status"] != "missing" or not runs
                or any(r.split("/")[0].removeprefix("sweep-") in parts for r in runs))

    return [t for t in d["targets"] if asked(t)]


def _targets_section(name: str, d: dict[str, Any]) -> list[str]:
    out = [f"### Split {_split_md(d)}", "",
           f"Source: `{name}`. Parts: {', '.join(d['parts'])}; {d['episodes']:,} episodes per row, "
           f"seed {d['seed']}. Intervals: {_bootstrap(d)}.", ""]
    rows = []
    for t in _targets_of_parts(d):
        thr = t["threshold"]
        if thr is None:
            bar = "-"
        elif t["kind"] == "success rate":
            bar = f">= {_pct(thr)}"
        elif t["kind"].startswith("success drop") or t["kind"].startswith("success gap"):
            bar = f"<= {_pts(thr)} points"
        elif t["kind"] == "median per-step position error (m)":
            bar = f"<= {_f(100 * thr, 0)} cm"
        elif t["kind"] == "wrong-fix rate":
            bar = f"<= {_pct(thr)}"
        elif t["kind"] in ("replan success rate", "episodes complete", "episodes the same"):
            bar = f">= {_pct(thr)}"
        elif "|.| <= bar" in t["kind"]:
            bar = f"|.| <= {_pts(thr)} points"
        else:
            bar = f"> {_f(thr, 1)}"
        rows.append([t["target"], _target_value(t, short=False), bar, t["status"]])
    out += _table(["target", "measured [95% CI]", "bar", "status"], rows)
    if d.get("tables"):  # files before the tables were added have none
        out += ["", *tables_markdown(d["tables"], d.get("bootstrap"), level=4)]
    skipped = d["skipped"]
    if skipped:
        out += ["", "Skipped: " + "; ".join(f"{k}: {skipped[k]}" for k in sorted(skipped)) + "."]
    sel = d.get("checkpoint_selection")  # files from before the selection have none
    if sel:
        ran = set(((d.get("tables") or {}).get("path-following") or {}).get("settings") or ())
        base = [f"`{k}` at {s}" for k, per in sel["serve"].items() for s, v in per.items()
                if v == "base" and (not ran or s in ran)]  # the settings the rows ran in
        where = "checkpoints/" + sel["path"].rsplit("checkpoints/", 1)[-1]
        out += ["", f"Base or fine-tune per setting as `{where}` "
                    f"(SHA-256 `{sel['sha256'][:12]}`) decided on val: every row its setting's fine-tune"
                    + (f" except {', '.join(base)} (the base)." if base else ".")]
    ck = d["checkpoints"]
    if ck:
        out += ["", "Checkpoints evaluated:", ""]
        out += _table(["model", "iterations", "finished", "SHA-256 (first 12)"],
                      [[f"`{m}`", f"{ck[m]['iterations']:,}", str(ck[m]["finished"]).lower(),
                        f"`{ck[m]['sha256'][:12]}`"] for m in ck])
    out += ["", _provenance(_targets_command(d), d["git_commit"])]
    return out


# ----------------------------------------------------------------------------- benches
def _sim(d: dict[str, Any]) -> list[str]:
    out = _table(["", "64x64", "128x128"], [
        ["RGB+depth frames/s, 1 process", _f(d["fps_64_1proc"], 0), _f(d["fps_128_1proc"], 0)],
        ["RGB+depth frames/s, 2 processes", _f(d["fps_64_2proc"], 0), _f(d["fps_128_2proc"], 0)],
        ["bare `cast_rays`, same rays", _f(d["raycast_fps_64"], 0), _f(d["raycast_fps_128"], 0)],
        ["full frame / bare cast", f"{_f(d['frame_over_raycast_64'], 2)}x",
         f"{_f(d['frame_over_raycast_128'], 2)}x"],
        *([["`--sensing realistic` frames/s, 2 processes", _f(d["fps_64_2proc_realistic"], 0),
            _f(d["fps_128_2proc_realistic"], 0)],
           ["realistic cost (ideal / realistic frames/s; target <= 1.3x)",
            f"{_f(d['realistic_cost_64_2proc'], 2)}x", f"{_f(d['realistic_cost_128_2proc'], 2)}x"]]
          if "fps_64_2proc_realistic" in d else []),
        *([[f"imported scene ({k}, {d[f'scene_{k}_triangles']:,} triangles) frames/s, 1 process; cost "
            "(target <= 1.5x)", f"{_f(d[f'scene_{k}_fps_64_1proc'], 0)} "
            f"({_f(d[f'scene_{k}_cost_64'], 2)}x)", "(64 only)"]
           for k, _ in (("glb", "texture"), ("ply", "vertex colours"), ("glb_fine", "texture, 16x triangles"))
           if f"scene_{k}_cost_64" in d]),
    ])
    out += ["", f"Batches of {d['batch']} random poses, median of {d['repeats']}. One building from "
            f"scratch: median {_f(d['building_seconds'], 2)} s, max {_f(d['building_seconds_max'], 2)} s; "
            f"BFS over all states from one goal: {_f(1000 * d['bfs_seconds'], 1)} ms.", ""]
    out += _table(["building seed", "geometry + textures (s)", "lattice (s)", "BFS (ms)", "total (s)",
                   "lattice states", "triangles"],
                  [[str(b["seed"]), _f(b["geometry_textures_s"], 2), _f(b["lattice_s"], 3),
                    _f(1000 * b["bfs_s"], 1), _f(b["total_s"], 2), f"{b['lattice_states']:,}",
                    f"{b['triangles']:,}"] for b in d["per_building"]])
    return out


def _classical(d: dict[str, Any]) -> list[str]:
    oc = d["ompl_query_outcomes"]

    def opt(key: str, fmt) -> str:  # keys a bench before the tracking executor did not write
        v = d.get(key)
        return fmt(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and v == v else "-"

    rows = [
        ["map building, 40 images (median / max)",
         f"{_f(d['map_build_seconds_40'], 2)} s / {_f(d['map_build_seconds_40_max'], 2)} s"],
        ["triangulated points (median)", f"{d['points_40_median']:,}"],
        ["closed-loop step (median / 90th pct)",
         f"{_f(d['closed_loop_step_ms'], 1)} ms / {_f(d['closed_loop_step_ms_p90'], 1)} ms"],
        ["executor per episode, map excluded (median)",
         opt("executor_s_per_episode", lambda v: f"{_f(v, 3)} s")],
        ["steps with an accepted fix", opt("fix_rate", _pct)],
        ["accepted fixes > 0.5 m from the truth", opt("wrong_fix_rate", _pct)],
        ["position error per step (median)",
         opt("position_error_m_median", lambda v: f"{_f(100 * v, 2)} cm")],
        ["replans that succeeded (where the true lattice reaches the goal)",
         opt("replan_success_rate", _pct)
         + (f" of {d['replan_attempts']}" if "replan_attempts" in d else "")],
    ]
    if "unknown_pose_registered_fraction" in d:
        rows.append(["unknown poses: views registered (median over maps)",
                     opt("unknown_pose_registered_fraction", _pct)])
    if "localization_outcomes" in d:
        lo = d["localization_outcomes"]
        rows.append(["localization outcomes (steps)", ", ".join(f"{k}: {lo[k]}" for k in sorted(lo))])
    rows += [
        ["OMPL query, solved (median)", f"{_f(d['ompl_query_ms'], 1)} ms"],
        ["OMPL query, failed (median)", f"{_f(d['ompl_query_ms_failed'], 1)} ms"],
        ["OMPL query outcomes", ", ".join(f"{k}: {oc[k]}" for k in oc)],
        ["closed-loop final distances", ", ".join(str(x) for x in d["closed_loop_final_distances"])],
    ]
    out = _table(["measure", "value"], rows)
    out += ["", "Per-map stage times (s):", ""]
    out += _table(["map", "SfM", "occupancy", "total"],
                  [[str(i + 1), _f(s["sfm"], 2), _f(s["occupancy"], 3), _f(s["total"], 2)]
                   for i, s in enumerate(d["map_stage_seconds"])])
    cfg = d["config"]
    where = (f"the first {len(cfg['buildings'])} {cfg.get('split', '')} buildings "
             f"({', '.join(str(b) for b in cfg['buildings'])})" if "buildings" in cfg
             else f"building {cfg['building']}")
    out += ["", f"{cfg['episodes']} path-following episodes on each of {where}"
            + (f", executor variant `{cfg['variant']}`." if "variant" in cfg else ".")]
    return out


def _learned(d: dict[str, Any]) -> list[str]:
    c = d["config"]
    return _table(["measure", "value"], [
        ["DAgger iterations/s", _f(d["dagger_iters_per_second"], 2)],
        ["batched evaluation, episodes/s", _f(d["eval_episodes_per_second"], 1)],
        ["mapper + planner, 40 images", f"{_f(d['mapper_planner_ms_40'], 1)} ms"],
        ["rendering every lattice state at 64x64", f"{_f(d['render_all_states_64_seconds'], 2)} s"],
    ]) + ["", f"Untrained weights; building {d['building']}; DAgger batch {c['dagger_batch']}, "
          f"{c['steps']} steps at {c['resolution']}x{c['resolution']}, {c['eval_episodes']} evaluation "
          f"episodes, {c['torch_threads']} torch threads."]


def _compare(d: dict[str, Any]) -> list[str]:
    r, e = d["default_run"], d["learned_eval"]
    out = _table(["measure", "value"], [
        ["default run, path following", f"{_f(r['path-following_seconds'], 1)} s"],
        ["default run, full system", f"{_f(r['full-system_seconds'], 1)} s"],
        ["default run, from the files' times", f"{_f(r['seconds_from_file_times'], 1)} s"],
        [f"batched learned evaluation, {e['episodes']:,} episodes x {len(e['methods'])} methods",
         f"{_f(e['seconds'], 1)} s ({_f(e['episodes_per_second'], 1)} episodes/s)"],
    ])
    out += ["", f"Default run: `{r['command']}` at commit {_commit(r['git_commit'])}; "
            f"{len(r['methods']['path-following'])} path-following and "
            f"{len(r['methods']['full-system'])} full-system methods. Note recorded with it: "
            f"{r['note']}.", "", f"Learned evaluation: {', '.join(e['methods'])}."]
    return out


def _scale(d: dict[str, Any]) -> list[str]:
    ev = d["eval"]
    rows = []
    for name, c in ev["configs"].items():
        rows.append([f"`{name}`", c["method"], c["executor"], str(c["workers"]),
                     _f(c["steady_eps_per_s"], 2), _f(c["eps_per_s"], 2), _f(c["seconds"], 1),
                     _f(c["ray_startup_s"], 1) if "ray_startup_s" in c else ""])
    out = _table(["config", "method", "executor", "workers", "episodes/s (steady)",
                  "episodes/s (with start-up)", "seconds", "Ray start-up (s)"], rows)
    out += ["", f"{ev['episodes']} `{ev['split']}` episodes, `{ev['setting']}`; learned checkpoint: "
            f"{ev['learned_checkpoint']}; rows identical in every configuration: "
            f"{str(ev['rows_identical']).lower()}.", ""]
    tr = d["train"]
    out += _table(["ranks", "launcher", "global batch", "samples/s", "iterations/s", "loop (s)",
                   "process (s)"],
                  [[str(r["ranks"]), r["launcher"], str(r["global_batch"]), _f(r["samples_per_s"], 1),
                    _f(r["iterations_per_s"], 1), _f(r["loop_seconds"], 2), _f(r["process_seconds"], 1)]
                   for r in tr["runs"].values()])
    la, lb = d["loadavg_before"], d["loadavg_after"]
    out += ["", f"Training: `{tr['model']}`, preset `{tr['preset']}`, {tr['iterations']} iterations. "
            f"Load average before / after: {_f(la[0], 1)} / {_f(lb[0], 1)} (1 min); "
            f"{_f(d['seconds'], 1)} s in all."]
    return out


def _train_command(d: dict[str, Any], out_path: str) -> str:
    c = d["config"]
    return (f"compare bench train --iterations {c['iterations']} --jobs {c['jobs']} "
            f"--preset {c['preset']} --out {out_path}")


def _train(d: dict[str, Any]) -> list[str]:
    ms = d["models"]
    rows = [[f"`{m}`", f"{ms[m]['iterations']:,}", str(ms[m]["evaluations"]), _f(ms[m]["s_per_iteration"], 2),
             _f(ms[m]["eval_s"], 1), _f(ms[m]["startup_s"], 1), str(ms[m]["torch_threads"]),
             _f(ms[m]["projected_minutes"], 1)] for m in ms]
    out = _table(["model", "iterations", "evaluations", "s / iteration", "eval (s)", "start-up (s)",
                  "torch threads", "projected (min)"], rows)
    out += ["", "Scheduler replayed on those minutes:", ""]
    out += _table(["model", "start (min)", "end (min)"],
                  [[f"`{s['model']}`", _f(s["start_min"], 1), _f(s["end_min"], 1)] for s in d["schedule"]])
    c = d["config"]
    out += ["", f"{c['iterations']} timed iterations per model, {c['jobs']} job(s) at a time, preset "
            f"`{c['preset']}`. Projected sum {_f(d['projected_sum_hours'], 2)} h, from start to end "
            f"{_f(d['projected_makespan_hours'], 2)} h (budget {_f(d['budget_hours'], 1)} h: within "
            f"budget {str(d['within_budget']).lower()})."]
    return out


def _git(d: dict[str, Any]) -> Any:
    return d["provenance"]["git_commit"] if "provenance" in d else d["git_commit"]


def _prov(d: dict[str, Any]) -> dict[str, Any]:
    return d["provenance"] if "provenance" in d else d


#: (file, section title, renderer, the command that writes the file).
BENCH_FILES: tuple[tuple[str, str, Callable[[dict[str, Any]], list[str]], str | None], ...] = (
    ("bench/sim.json", "Simulator speed", _sim, "compare bench sim --out bench/sim.json"),
    ("bench/classical.json", "Classical pipeline speed", _classical,
     "compare bench classical --out bench/classical.json"),
    ("bench/learned.json", "Learned modules speed", _learned,
     "compare bench learned --out bench/learned.json"),
    ("bench/compare.json", "Default run and batched learned evaluation", _compare,
     "compare bench compare --out bench/compare.json"),
    ("bench/scale.json", "Scaling with workers", _scale, "compare bench scale --out bench/scale.json"),
    ("bench/train.json", "Training time, two jobs (`make checkpoints`)", _train, None),
    ("bench/train-jobs1.json", "Training time, one job (`make checkpoints JOBS=1`)", _train, None),
)


FAMILIES_DIR = Path("bench/families-2026-12-25")
"""Issue 45's family check (:mod:`compare.families`), one ``SPLIT.json`` per split run."""


def _families(d: dict[str, Any]) -> list[str]:
    from .families import table

    return [f"Split `{d['split']}`, {d['episodes']} path-following episodes per count, the same for every "
            f"row; success in %, differences in points with their 95% two-stage bootstrap "
            f"({_bootstrap(d)}). `family`: `policy-KIND@env` at every count; `per-count`: "
            f"`policy-KIND@40-from-env` at every count (what N-from-env fell back to before).", "",
            table(d)]


SENSING_TARGETS: tuple[tuple[str, str, str, Path], ...] = (
    ("realistic", "realistic", "lattice", Path("bench/targets-realistic/test/targets.json")),
    ("realistic + drift", "realistic", "drift", Path("bench/targets-realistic-drift/test/targets.json")))
"""``(label, sensing mode, actuation mode, file)`` of ``compare targets --sensing ... --actuation
...`` on test (issue 42), rendered beside the ideal run of :data:`TARGETS_DIR` when present."""


def _modes(root: Path) -> list[tuple[str, Path, dict[str, Any]]]:
    """The sensing modes' targets documents present, checked against the modes they claim."""
    got = []
    for label, sensing, actuation, rel in SENSING_TARGETS:
        if not (root / rel).exists():
            continue
        d = _load(root, rel)
        was = ((d.get("sensing") or {}).get("mode"), (d.get("actuation") or {}).get("mode"))
        if was != (sensing, actuation):
            raise ResultsDocError(f"{rel}: ran under sensing {was[0]!r} and actuation {was[1]!r}, not "
                                  f"{sensing!r} and {actuation!r} as its place says")
        got.append((label, rel, d))
    return got


def _sensing_sections(root: Path, ideal: dict[str, Any] | None) -> list[str]:
    modes = _modes(root)
    if not modes:
        return []
    docs = ([("ideal", ideal)] if ideal is not None else []) + [(label, d) for label, _, d in modes]
    out = ["## The paper's tables under realistic sensing and drift (issue 42)", "",
           "The same test episodes and shipped models in each mode: `ideal` (deterministic renders on "
           "the lattice, the paper's setting), `realistic` (jittered cameras and photometric noise, "
           "`sim.sensing`), `realistic + drift` (also a continuous true pose with noisy forwards and "
           "turns). Success with its interval (two-stage bootstrap over buildings, then episodes); the "
           "modes are not paired here (each file holds its own rows).", ""]
    for _key, title, header, rows in side_by_side([(label, d.get("tables") or {}) for label, d in docs]):
        out += [f"### {title}", "", *_table(header, rows), ""]
    for label, rel, d in modes:
        out += [f"## The paper's bars under {label} sensing", ""]
        out += _render(rel, lambda rel=rel, d=d: _targets_section(str(rel), d))
        out.append("")
    return out


SELECTION = Path("checkpoints/selection.json")
"""Which checkpoint each setting serves, decided on val (``compare select``)."""


def _selection(d: dict[str, Any]) -> list[str]:
    rows = []
    for kind, per in d["choices"].items():
        for setting, c in per.items():
            diff = c["fine_tune_minus_base"]
            lo, hi = diff["ci95"]
            star = " *" if diff["significant"] else ""
            tuned = c["fine_tune"]
            other = "" if tuned.get("name", f"policy-{kind}@{setting}") == f"policy-{kind}@{setting}" \
                else f" (`{tuned['name']}`)"  # an environment count served by the nearest count's model
            rows.append([f"`{kind}`", setting, _pct(c["base"]["val_success"]),
                         _pct(tuned["val_success"]) + other,
                         f"{_pts(diff['difference'])} [{_pts(lo)}, {_pts(hi)}]{star}",
                         f"**{c['serve']}**" if c["serve"] == "base" else c["serve"]])
    n = sorted({c["base"]["episodes"] for per in d["choices"].values() for c in per.values()})
    return [f"Rule: {d['rule']}. Val success of each candidate on the same {', '.join(map(str, n))} "
            f"path-following episodes; the paired difference fine-tune minus base in points, with its "
            f"95% two-stage bootstrap over buildings (`*`: excludes 0). `compare run` serves the last "
            f"column (`--checkpoint-selection fine-tune`: every fine-tune). At an environment count "
            f"without its own fine-tune, the fine-tune column is the nearest count's model, named.", "",
            *_table(["kind", "setting", "base", "fine-tune", "fine-tune - base", "serves"], rows)]


# ----------------------------------------------------------------------------- loading
def _load(root: Path, rel: str | Path) -> dict[str, Any]:
    path = root / rel
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultsDocError(f"{rel}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ResultsDocError(f"{rel}: not valid JSON ({e})") from None
    if not isinstance(d, dict):
        raise ResultsDocError(f"{rel}: expected a JSON object, got {type(d).__name__}")
    return d


def _render(rel: str | Path, fn: Callable[[], list[str]]) -> list[str]:
    """``fn()``, with any missing field or wrong type reported as one line naming ``rel``."""
    try:
        return fn()
    except KeyError as e:
        raise ResultsDocError(f"{rel}: missing field {e}") from None
    except (TypeError, ValueError, IndexError, AttributeError) as e:
        raise ResultsDocError(f"{rel}: malformed ({e})") from None


def _targets(root: Path) -> dict[str, tuple[Path, dict[str, Any]]]:
    return {s: (TARGETS_DIR / s / "targets.json", _load(root, TARGETS_DIR / s / "targets.json"))
            for s in TARGET_SPLITS}


def render_headline(root: Path = ROOT) -> str:
    """The README's headline block (between the markers, markers excluded)."""
    t = _targets(root)
    docs = {s: d for s, (_, d) in t.items()}
    classical = _load(root, CLASSICAL_TARGETS) if (root / CLASSICAL_TARGETS).exists() else None
    rels = " and ".join(f"`{p}`" for p, _ in t.values())
    lines = _render(rels, lambda: _targets_headline(docs, classical))
    return "\n".join(lines) + "\n"


def render_answer(root: Path = ROOT) -> tuple[list[str], str, dict[Path, bytes]]:
    """``(results.md section lines, README answer block, {figure: PNG bytes})`` from
    :data:`ANSWER_DIR`; a block that says what to run while it is absent.

    Only then are the plotting and report modules imported (:mod:`compare.report.answer_doc`),
    so the other tables render without them."""
    if not (root / ANSWER_DIR).is_dir():
        return [], ("Where learning wins is not measured yet: `compare answer --out runs/answer/ideal --ship "
                    "bench/answer/ideal` (and `--sensing realistic` into `bench/answer/realistic`), then "
                    "`make results`, put it here "
                    "([the machinery](docs/notes/2026-12-25-the-answer-machinery.md)).\n"), {}
    from .report.answer_doc import AnswerDocError, render

    try:
        md, readme, figures = render(root, ANSWER_DIR, ANSWER_FIGURES)
    except (AnswerDocError, KeyError, TypeError, ValueError) as e:
        raise ResultsDocError(f"{ANSWER_DIR}: cannot render ({e})") from None
    return md, "\n".join(readme).rstrip("\n") + "\n", figures


def render_results(root: Path = ROOT, answer: list[str] | None = None) -> str:
    """The whole of ``docs/results.md`` (``answer``: :func:`render_answer`'s section, rendered
    here when not given)."""
    answer = render_answer(root)[0] if answer is None else answer
    out = [
        "# Measured results",
        "",
        "<!-- Generated by `python -m compare.results_doc` (`make results`) from the JSON in bench/. "
        "Do not edit by hand: tests/compare/test_results_doc.py fails if this file differs. -->",
        "",
        "Every table here is rendered from a JSON file in `bench/` that a command of this suite wrote; "
        "each says which file, command and commit. A commit with `+dirty` had uncommitted changes, "
        "`+export` was an exported tree, `unknown` was not recorded. Measurements with no JSON behind "
        "them are in the dated notes of their investigations (`docs/notes/`).",
        "",
        *answer,
        "## The paper's bars (`compare targets`)",
        "",
    ]
    for rel, d in _targets(root).values():
        out += _render(rel, lambda rel=rel, d=d: _targets_section(str(rel), d))
        out.append("")
    out += _sensing_sections(root, _targets(root)["test"][1] if "test" in TARGET_SPLITS else None)
    if (root / CLASSICAL_TARGETS).exists():
        d = _load(root, CLASSICAL_TARGETS)
        out += ["## The classical pipeline's bars (`compare targets --parts classical`)", "",
                "The tracking executor (`classical`, the tuned card `checkpoints/classical.json`) "
                "against the same executor with the true pose (`classical-oracle-loc`), path following "
                "from 40 environment images with p_fail 0.2, ideal sensing; the texture-richness-0 rows "
                "on at most 200 episodes. A gap is oracle-loc minus classical, paired over episodes.", ""]
        out += _render(CLASSICAL_TARGETS, lambda d=d: _targets_section(str(CLASSICAL_TARGETS), d))
        out.append("")
    for split in ("val", "test"):
        rel = FAMILIES_DIR / f"{split}.json"
        if (root / rel).exists():
            d = _load(root, rel)
            out += [f"## One policy for any number of environment images, on {split} (issue 45)", "",
                    f"Source: `{rel}`.", "", *_render(rel, lambda d=d: _families(d)), "",
                    _provenance(d["produced_by"], d["git_commit"], _prov(d)), ""]
    if (root / SELECTION).exists():
        d = _load(root, SELECTION)
        out += ["## Base or fine-tune in each setting, decided on val (`compare select`)", "",
                f"Source: `{SELECTION}`.", "",
                *_render(SELECTION, lambda d=d: _selection(d)), "",
                _provenance("compare select --runs ... (docs/notes/2026-12-25-setting-families.md)",
                            d["git_commit"]), ""]
    for rel, title, fn, command in BENCH_FILES:
        d = _load(root, rel)

        def section(rel=rel, title=title, fn=fn, command=command, d=d) -> list[str]:
            cmd = command or _train_command(d, rel)
            return [f"## {title}", "", f"Source: `{rel}`.", "", *fn(d), "",
                    _provenance(cmd, _git(d), _prov(d)), ""]

        out += _render(rel, section)
    return "\n".join(out).rstrip("\n") + "\n"


def replace_headline(readme: str, block: str, begin: str = HEADLINE_BEGIN, end: str = HEADLINE_END) -> str:
    """``readme`` with the text between the markers (the headline's by default) replaced by ``block``."""
    i, j = readme.find(begin), readme.find(end)
    if i < 0 or j < i:
        raise ResultsDocError(f"{README}: no {begin} ... {end} block")
    return readme[: i + len(begin)] + "\n" + block + readme[j:]


def outputs(root: Path = ROOT, figures: bool = False) -> dict[Path, str | bytes]:
    """What the generator writes: ``{path relative to root: content}`` (text; with ``figures``,
    also the answer's PNG figures as bytes)."""
    readme = (root / README).read_text(encoding="utf-8") if (root / README).exists() else ""
    if not readme:
        raise ResultsDocError(f"{README}: file not found")
    md, block, figs = render_answer(root)
    readme = replace_headline(readme, render_headline(root))
    readme = replace_headline(readme, block, ANSWER_BEGIN, ANSWER_END)
    return {RESULTS_MD: render_results(root, md), README: readme, **(figs if figures else {})}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m compare.results_doc", description=__doc__.split("\n")[0])
    p.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this checkout)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file is out of date")
    a = p.parse_args(argv)
    try:
        outs = outputs(a.root, figures=True)
    except ResultsDocError as e:
        print(f"results_doc: error: {e}", file=sys.stderr)
        return 2

    def as_bytes(v: str | bytes) -> bytes:
        return v if isinstance(v, bytes) else v.encode("utf-8")

    stale = [rel for rel, v in outs.items()
             if not (a.root / rel).exists() or (a.root / rel).read_bytes() != as_bytes(v)]
    if a.check:
        for rel in stale:
            print(f"results_doc: {rel} is out of date; run `make results`", file=sys.stderr)
        return 1 if stale else 0
    for rel in stale:
        (a.root / rel).parent.mkdir(parents=True, exist_ok=True)
        (a.root / rel).write_bytes(as_bytes(outs[rel]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
