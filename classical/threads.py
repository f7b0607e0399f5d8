"""One BLAS thread for the classical pipeline's numpy work.

The tracker's and the matcher's matrix products are small (a view's few hundred descriptors
against a few thousand map points), and OpenBLAS's worker threads cost more than they save on
them: measured on this 2-core machine with the same six val episodes alternated in one process
(`docs/notes/2026-12-21-classical-tracking.md`, Part 4), a closed-loop step took 15.0 ms with
numpy's default two threads against 12.9 ms with one, and beside two training jobs 67 ms
against 35 ms (the threads wait on cores the other jobs hold). One thread also makes the
products' rounding independent of the core count. OpenCV's own thread pool is left alone:
SIFT's pyramid gains from it (one OpenCV thread: 15.5 ms)."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator

from threadpoolctl import ThreadpoolController

_CONTROLLER: tuple[int, ThreadpoolController] | None = None


def _controller() -> ThreadpoolController:
    """The libraries loaded now. Finding them takes about 2 ms, so the controller is kept
    until a module is imported (the way a new BLAS library arrives, e.g. with ``cv2``)."""
    global _CONTROLLER
    n = len(sys.modules)
    if _CONTROLLER is None or _CONTROLLER[0] != n:
        _CONTROLLER = (n, ThreadpoolController())
    return _CONTROLLER[1]


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Limit every loaded BLAS library to one thread inside the block (about 5 us a use)."""
    with _controller().limit(limits=1, user_api="blas"):
        yield


__all__ = ["one_blas_thread"]
