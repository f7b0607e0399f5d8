"""`compare checkpoints --jobs`: the dependency-aware order in which training runs start."""

from __future__ import annotations

import threading

import pytest

from compare.schedule import TRAINING_ORDER, run_with_dependencies
from learned.loops import PER_SETTING
from learned.pretrained import SHIPPED


def test_one_job_runs_in_order_and_waits_for_the_base():
    started: list[str] = []
    done = run_with_dependencies(["fine", "base", "other"], {"fine": "base"}, 1,
                                 lambda t: started.append(t) or True)
    # "fine" is first in order but waits for "base"; then it goes before "other"
    assert started == ["base", "fine", "other"]
    assert done == {"base": True, "fine": True, "other": True}


def test_a_dependent_starts_as_soon_as_its_base_ends_not_after_everything():
    """Two jobs: while "long" still runs, "fine" starts once "base" is done."""
    release_long = threading.Event()
    events: list[str] = []
    lock = threading.Lock()

    def run(t: str) -> bool:
        with lock:
            events.append(f"start {t}")
        if t == "long":
            assert release_long.wait(10)
        if t == "fine":
            release_long.set()  # only reachable while "long" is still running
        with lock:
            events.append(f"end {t}")
        return True

    done = run_with_dependencies(["long", "base", "fine"], {"fine": "base"}, 2, run)
    assert all(done.values())
    assert events.index("start fine") > events.index("end base")
    assert events.index("start fine") < events.index("end long")


def test_a_failed_base_skips_its_dependents_and_reports_them():
    seen: list[tuple[str, bool, object]] = []
    started: list[str] = []

    def run(t: str) -> bool:
        started.append(t)
        return t != "base"

    done = run_with_dependencies(["base", "fine", "other"], {"fine": "base"}, 2, run,
                                 on_done=lambda t, ok, res: seen.append((t, ok, res)))
    assert done == {"base": False, "fine": False, "other": True}
    assert "fine" not in started
    assert ("fine", False, None) in seen


def test_a_base_not_being_trained_does_not_hold_its_dependent():
    started: list[str] = []
    done = run_with_dependencies(["fine"], {"fine": "base"}, 1, lambda t: started.append(t) or True)
    assert started == ["fine"] and done == {"fine": True}


def test_the_training_order_names_every_shipped_model_once_with_bases_first():
    assert sorted(TRAINING_ORDER) == sorted(SHIPPED)
    for m, r in PER_SETTING.items():
        if m in SHIPPED:  # the family models not shipped yet train by name (`compare train`)
            assert TRAINING_ORDER.index(r.base_model) < TRAINING_ORDER.index(m)


def test_a_chain_after_a_failed_base_is_settled_and_a_cycle_is_refused():
    done = run_with_dependencies(["c", "b", "a"], {"c": "b", "b": "a"}, 2, lambda t: t != "a")
    assert done == {"a": False, "b": False, "c": False}
    with pytest.raises(ValueError, match="wait on each other"):
        run_with_dependencies(["x", "y"], {"x": "y", "y": "x"}, 2, lambda t: True)
