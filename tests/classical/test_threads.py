"""The classical step and map build run numpy's BLAS on one thread, and give the threads back."""

from __future__ import annotations

from threadpoolctl import threadpool_info

from classical.threads import one_blas_thread


def _blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_blas_thread_limits_inside_and_restores_after():
    import numpy as np

    np.ones((4, 4)) @ np.ones((4, 4))  # numpy's BLAS is loaded
    before = _blas_threads()
    assert before, "no BLAS library found loaded"
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_the_executor_steps_inside_the_limit(monkeypatch):
    import classical.executor as executor

    seen = []

    class Probe(executor.ClassicalExecutor):
        def _act(self, observation):
            seen.append(_blas_threads())
            return 0

    ex = Probe.__new__(Probe)
    assert ex.act({}) == 0
    assert seen and seen[0] and all(n == 1 for n in seen[0]), seen
