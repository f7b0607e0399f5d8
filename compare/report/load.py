"""`compare report` inputs: run and sweep directories, read and checked (bad input:
:class:`ReportError`, one line naming the path and what was expected)."""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.metrics import SUCCESS_ACTIONS

from ..errors import ReportError
from .format import _is_num

TASK_ORDER: tuple[str, ...] = ("path-following", "full-system", "long")


def _error(message: str) -> ReportError:
    """A :class:`ReportError` with ``message`` on one line."""
    return ReportError(" ".join(str(message).split()))


# --------------------------------------------------------------------------- inputs


@dataclass
class RunDir:
    """One ``compare run`` directory, read and checked."""

    path: Path
    label: str
    summary: dict
    episodes: pd.DataFrame
    config: dict
    """The resolved run config (``summary["config"]``, else ``config.json["config"]``)."""
    world_config: Any
    """The :class:`sim.world.WorldConfig` the run used."""

    @property
    def task(self) -> str:
        return str(self.summary.get("task", "path-following"))

    @property
    def setting(self) -> str:
        return str(self.summary.get("setting", ""))

    @property
    def methods(self) -> dict[str, dict]:
        return self.summary["methods"]


@dataclass
class SweepDir:
    """One ``compare sweep`` directory, read and checked."""

    path: Path
    label: str
    doc: dict
    maps: dict[str, np.ndarray] | None = None
    """Arrays of ``localization_maps.npz`` when present."""

    @property
    def name(self) -> str:
        return str(self.doc["sweep"])


@dataclass
class TargetsDir:
    """One ``compare targets`` directory (``targets.json``: its bars and the paper's tables)."""

    path: Path
    label: str
    doc: dict


@dataclass
class Inputs:
    """Every input directory of one report, runs and sweeps in command-line order."""

    runs: list[RunDir] = field(default_factory=list)
    sweeps: list[SweepDir] = field(default_factory=list)
    targets: list[TargetsDir] = field(default_factory=list)
    """``compare targets`` directories: their tables and bars (their sweeps are in ``sweeps``)."""


def _read_json(path: Path, what: str) -> dict:
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise _error(f"{path} is not readable JSON ({type(e).__name__}); expected {what}") from None
    if not isinstance(doc, dict):
        raise _error(f"{path} holds a {type(doc).__name__}, expected {what} (a JSON object)")
    return doc


def _is_run(p: Path) -> bool:
    return (p / "summary.json").is_file()


def _is_sweep(p: Path) -> bool:
    return (p / "sweep.json").is_file()


SUMMARY_KEYS = ("mean_distance", "p75_distance", "success_rate", "success_ci95")


def _check_summary(doc: dict, path: Path) -> None:
    methods = doc.get("methods")
    if not isinstance(methods, dict) or not methods:
        raise _error(f"{path} has no 'methods' object; expected a compare run summary.json")
    for m, s in methods.items():
        missing = [k for k in SUMMARY_KEYS if not isinstance(s, dict) or k not in s]
        if missing:
            raise _error(f"{path}: method {m!r} lacks {', '.join(missing)}; expected a compare run "
                         f"summary.json")
    task = doc.get("task", "path-following")
    if task not in TASK_ORDER:
        raise _error(f"{path}: task {task!r} is not one of {', '.join(TASK_ORDER)}")


def _world_config(doc: dict | None, path: Path):
    """A :class:`sim.world.WorldConfig` from its ``to_dict`` form (lists become tuples;
    unknown fields are ignored so older or newer files still load)."""
    from sim.building import BuildingConfig
    from sim.config import ConfigError
    from sim.lattice import LatticeConfig
    from sim.render import CameraConfig
    from sim.world import WorldConfig

    if not isinstance(doc, dict):
        return WorldConfig()

    def make(cls, d):
        names = {f.name for f in fields(cls)}
        d = d if isinstance(d, dict) else {}
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})

    try:
        return WorldConfig(building=make(BuildingConfig, doc.get("building")),
                           lattice=make(LatticeConfig, doc.get("lattice")),
                           camera=make(CameraConfig, doc.get("camera")))
    except (ConfigError, ValueError, TypeError) as e:
        raise _error(f"{path}: the world config is invalid ({e})") from None


def _read_episodes(path: Path) -> pd.DataFrame:
    try:
        df = pd.read_parquet(path)
    except Exception as e:  # pyarrow raises several types for a truncated or foreign file
        raise _error(f"{path} is not a readable parquet file ({type(e).__name__}); expected the "
                     f"episodes table of compare run") from None
    missing = [c for c in ("method", "episode_id", "final_distance") if c not in df.columns]
    if missing:
        raise _error(f"{path} lacks column(s) {', '.join(missing)}; expected the episodes table of "
                     f"compare run")
    if "success" not in df.columns:
        df["success"] = df["final_distance"] <= SUCCESS_ACTIONS
    df["episode_id"] = df["episode_id"].astype(str)
    return df


def load_run(path: Path, label: str) -> RunDir:
    """Read and check a run directory (raises the one-line usage error on bad content)."""
    summary = _read_json(path / "summary.json", "a compare run summary.json")
    _check_summary(summary, path / "summary.json")
    if not (path / "episodes.parquet").is_file():
        raise _error(f"{path} has summary.json but no episodes.parquet; expected a compare run directory")
    episodes = _read_episodes(path / "episodes.parquet")
    config = summary.get("config") if isinstance(summary.get("config"), dict) else None
    if (path / "config.json").is_file():
        cdoc = _read_json(path / "config.json", "the config.json of compare run")
        config = config or (cdoc.get("config") if isinstance(cdoc.get("config"), dict) else None)
    config = config or {}
    return RunDir(path, label, summary, episodes, config,
                  _world_config(config.get("world"), path / "summary.json"))


def _check_sweep(doc: dict, path: Path) -> None:
    for k in ("sweep", "axis", "values", "methods"):
        if k not in doc:
            raise _error(f"{path} lacks {k!r}; expected a compare sweep sweep.json")
    values, methods = doc["values"], doc["methods"]
    if not isinstance(values, list) or not values:
        raise _error(f"{path}: 'values' must be a non-empty list of axis values")
    if not isinstance(methods, dict):
        raise _error(f"{path}: 'methods' must map each method to one value per axis value")
    for m, ys in methods.items():
        if not isinstance(ys, list) or len(ys) != len(values) or not all(_is_num(y) or y is None for y in ys):
            raise _error(f"{path}: method {m!r} must have {len(values)} numbers (or null), one per "
                         f"{doc['axis']} value")
    for m, cis in (doc.get("ci95") or {}).items():
        if not isinstance(cis, list) or len(cis) != len(values):
            raise _error(f"{path}: ci95 of {m!r} must have one [lo, hi] (or null) per axis value")
        for ci in cis:
            if ci is not None and not (isinstance(ci, list) and len(ci) == 2
                                       and all(_is_num(v) or v is None for v in ci)):
                raise _error(f"{path}: ci95 of {m!r} holds {ci!r}; expected [lo, hi] or null")


def _read_maps(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            maps = {k: np.asarray(z[k]) for k in z.files}
    except Exception as e:  # zipfile / numpy raise several types for a corrupt archive
        raise _error(f"{path} is not a readable .npz archive ({type(e).__name__}); expected the "
                     f"localization maps of compare sweep") from None
    q, c = maps.get("quality"), maps.get("contribution")
    if q is None and c is None:
        raise _error(f"{path} holds neither 'quality' nor 'contribution'; expected localization maps")
    if q is not None and q.ndim != 3:
        raise _error(f"{path}: 'quality' has shape {q.shape}; expected (orientations, H, W)")
    if c is not None and c.ndim != 3:
        raise _error(f"{path}: 'contribution' has shape {c.shape}; expected (N, H, W) or (H, W, N)")
    if "extent" in maps and maps["extent"].shape != (4,):
        raise _error(f"{path}: 'extent' has shape {maps['extent'].shape}; expected (4,) xmin, ymin, "
                     f"xmax, ymax")
    return maps


def load_sweep(path: Path, label: str) -> SweepDir:
    """Read and check a sweep directory (and its optional localization maps)."""
    doc = _read_json(path / "sweep.json", "a compare sweep sweep.json")
    _check_sweep(doc, path / "sweep.json")
    npz = path / "localization_maps.npz"
    return SweepDir(path, label, doc, _read_maps(npz) if npz.is_file() else None)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "-", s).strip("-.") or "input"


def load_targets(path: Path, label: str) -> TargetsDir:
    """A ``compare targets`` directory's ``targets.json``, checked."""
    doc = _read_json(path / "targets.json", "targets file")
    if not isinstance(doc, dict) or not isinstance(doc.get("targets"), list) or "split" not in doc:
        raise _error(f"{path / 'targets.json'} is not a compare targets file (no split or targets list)")
    return TargetsDir(path, label, doc)


def _kids(p: Path) -> list[tuple[Path, str]]:
    """``p``'s run and sweep subdirectories, in task order, with their names."""
    kids = sorted((c for c in p.iterdir() if c.is_dir() and (_is_run(c) or _is_sweep(c))),
                  key=lambda c: (TASK_ORDER.index(c.name) if c.name in TASK_ORDER else 99, c.name))
    return [(c, c.name) for c in kids]


def load_inputs(dirs: Sequence[str | Path]) -> Inputs:
    """Read every input directory (a parent of run/sweep directories expands to its
    children, in task order, and a folder of such parents to its grandchildren, as
    ``bench/answer``; a ``compare targets`` directory gives its tables and its sweeps).
    Raises the one-line usage error on the first bad one."""
    if not dirs:
        raise _error("give at least one run or sweep directory")
    found: list[tuple[Path, str, str]] = []  # (path, label, kind)
    for d in dirs:
        p = Path(d)
        if not p.is_dir():
            raise _error(f"{p} is not a directory; expected a run directory (summary.json) or a sweep "
                         f"directory (sweep.json)")
        if _is_run(p) or _is_sweep(p):
            found.append((p, p.resolve().name, "run" if _is_run(p) else "sweep"))
            continue
        if (p / "targets.json").is_file():
            found.append((p, p.resolve().name, "targets"))
            found += [(c, f"{p.resolve().name}/{c.name}", "sweep") for c in sorted(p.iterdir())
                      if c.is_dir() and _is_sweep(c)]
            continue
        kids = _kids(p)
        prefix = p.resolve().name
        if not kids:  # a folder of such parents, as bench/answer/{ideal,realistic}/
            kids = [(g, f"{c.name}/{g.name}") for c in sorted(p.iterdir()) if c.is_dir() for g, _ in _kids(c)]
        if not kids:
            raise _error(f"{p} holds neither summary.json nor sweep.json (nor subdirectories with them, one "
                         f"or two levels down); expected a compare run or compare sweep directory")
        found += [(c, f"{prefix}/{name}", "run" if _is_run(c) else "sweep") for c, name in kids]
    out, seen, labels = Inputs(), set(), set()
    for p, label, kind in found:
        key = p.resolve()
        if key in seen:
            continue
        seen.add(key)
        slug, k = _slug(label), 2
        while slug in labels:
            slug, k = f"{_slug(label)}-{k}", k + 1
        labels.add(slug)
        if kind == "run":
            out.runs.append(load_run(p, slug))
        elif kind == "targets":
            out.targets.append(load_targets(p, slug))
        else:
            out.sweeps.append(load_sweep(p, slug))
    return out
