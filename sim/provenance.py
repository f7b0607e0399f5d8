"""What produced a result: package versions, git commit, host facts (every package's
result files and checkpoint cards use it, so it lives in the bottom layer)."""

from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path

PACKAGES = ("navcompare", "numpy", "scipy", "open3d", "pycolmap", "opencv-python-headless",
            "ompl", "gtsam", "torch", "gymnasium", "networkx", "pandas", "matplotlib")


def versions() -> dict[str, str]:
    """Installed versions of the suite's dependencies (``"missing"`` when absent)."""
    out = {"python": platform.python_version()}
    for p in PACKAGES:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = "missing"
    return out


GIT_COMMIT_ENV = "NAVCOMPARE_GIT_COMMIT"
"""For a tree that is not a git checkout (an exported copy that a long run trains from):
the commit it was exported from."""


_PINNED: str | None = None


def pin_commit() -> str:
    """Record the commit now: every later :func:`git_commit` of this process returns it. The
    CLI pins at its start, so a run that lasts hours names the code it loaded, not whatever
    HEAD has moved to when each of its files is written (a resumed run pins anew)."""
    global _PINNED
    _PINNED = None
    _PINNED = git_commit()
    return _PINNED


def git_commit() -> str:
    """The repository's HEAD commit (``+dirty`` if the tree has changes), or the commit pinned
    by :func:`pin_commit`; outside a git checkout ``$NAVCOMPARE_GIT_COMMIT`` (``+export``
    appended), else ``"unknown"``."""
    import os

    if _PINNED is not None:
        return _PINNED

    root = Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        env = os.environ.get(GIT_COMMIT_ENV, "").strip()
        return f"{env}+export" if env else "unknown"
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance() -> dict:
    return {"versions": versions(), "git_commit": git_commit(), "host": platform.node(),
            "machine": platform.machine(), "cpus": _cpus()}


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
