"""Provenance: the commit on result files and cards, also for an exported (non-git) tree."""

from __future__ import annotations

import importlib.util
import shutil

from sim import provenance


def _exported_copy(tmp_path):
    (tmp_path / "sim").mkdir()
    shutil.copy(provenance.__file__, tmp_path / "sim" / "provenance.py")
    spec = importlib.util.spec_from_file_location("exported_provenance", tmp_path / "sim" / "provenance.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_an_exported_tree_names_the_commit_it_came_from(tmp_path, monkeypatch):
    mod = _exported_copy(tmp_path)
    monkeypatch.delenv(provenance.GIT_COMMIT_ENV, raising=False)
    assert mod.git_commit() == "unknown"
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "94e6251")
    assert mod.git_commit() == "94e6251+export"


def test_the_checkout_reports_its_head(monkeypatch):
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "ignored-in-a-checkout")
    got = provenance.git_commit()
    assert got == "unknown" or len(got.split("+")[0]) == 40  # no git binary: unknown
    assert "ignored" not in got and set(provenance.versions()) >= {"python", "torch", "numpy"}


def test_a_pinned_commit_outlives_a_moved_head(tmp_path, monkeypatch):
    """A process that pinned its commit (the CLI does at its start) keeps naming it after HEAD
    moves; unpinned, the copy reads its HEAD anew."""
    mod = _exported_copy(tmp_path)  # an exported copy: its commit comes from the environment
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "1111111")
    assert mod.pin_commit() == "1111111+export"
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "2222222")  # the tree moved on
    assert mod.git_commit() == "1111111+export"
    assert mod.pin_commit() == "2222222+export"  # a new run pins anew
    monkeypatch.setattr(mod, "_PINNED", None)
    monkeypatch.setenv(provenance.GIT_COMMIT_ENV, "3333333")
    assert mod.git_commit() == "3333333+export"
