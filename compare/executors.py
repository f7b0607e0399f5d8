"""Where ``compare run``'s per-episode shards run: one interface, three engines.

A **shard** is one episode with the methods still to run on it, ``(episode, [method,
...])``; running it gives that episode's rows (:meth:`compare.worker.Worker.episode`). An
executor is built from the :class:`compare.worker.Worker` arguments (the run config and the
cache root) and ``map(shards)`` yields each shard's rows **as it finishes** (in any
order: ``compare run`` appends them to ``episodes.jsonl`` at once and sorts the rows at
the end, so the results are identical, row for row, whatever the executor and the number
of workers):

* :class:`InProcess`: this process, in order (the default for tests and ``--workers 1``);
* :class:`LocalPool`: ``workers`` spawned processes on this machine, one shard in flight
  per process (the default of ``compare run``, one worker per core);
* :class:`RayExecutor`: ``workers`` Ray actors on a local Ray instance it starts, or on a
  cluster (``address="auto"`` or ``"HOST:PORT"``); needs the optional extra
  (``pip install -e .[ray]``).

Large read-only inputs are never re-sent per shard: each worker builds its
:class:`~compare.worker.Worker` once (the config is sent once; buildings and lattices are
generated or read from the on-disk cache once per worker and building, checkpoints loaded
once per worker); with Ray the checkpoint files go once through the object store, so
workers on other machines need neither the checkpoint directory nor a shared file
system.

A worker that dies (killed, out of memory, a crash in native code) loses only the shard
it had in flight: that shard is given to a fresh worker, up to ``retries`` more times,
then the run stops with an :class:`ExecutorError` naming the episode. An exception
raised in a worker (not a method's failure on a scene, which is data) stops the run with
the worker's traceback. Nothing is written here: the caller writes each yielded shard, so
a shard is written once or not at all, and ``--resume`` works whatever executor ran
before.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Protocol

EXECUTORS: tuple[str, ...] = ("inprocess", "local", "ray")
"""``--executor`` choices."""
RAY_EXTRA = "the Ray executor needs the optional extra: pip install -e '.[ray]'"
DEFAULT_RETRIES = 2
"""A dead worker's shard is retried this many times (on a fresh worker) before the run stops."""

Shard = tuple[Any, list[str]]
"""``(episode, methods)``: one episode and the methods still to run on it."""


class ExecutorError(RuntimeError):
    """A shard could not be run (its worker kept dying, or raised); the first line says which."""


class Executor(Protocol):
    """Runs shards; ``map`` yields each shard's rows as it finishes. A context manager."""

    workers: int

    def map(self, shards: Iterable[Shard]) -> Iterator[list[dict]]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Executor: ...

    def __exit__(self, *exc) -> None: ...


def default_workers() -> int:
    """One worker per core this process may run on (at most 64)."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(64, n))


def ray_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def check_executor(name: str) -> None:
    """Refuse an unknown executor, or Ray without its extra, with a one-line ``ValueError``
    (before anything is written)."""
    if name not in EXECUTORS:
        raise ValueError(f"unknown executor {name!r}; choose one of {', '.join(EXECUTORS)}")
    if name == "ray" and not ray_available():
        raise ValueError(RAY_EXTRA)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError(RAY_EXTRA) from None
    return ray


def _episode_name(shard: Shard) -> str:
    e = shard[0]
    return str(getattr(e, "episode_id", e))


class _Base:
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        pass


# ----------------------------------------------------------------------------- in process
class InProcess(_Base):
    """Shards one after another in this process (``worker``: reuse an existing
    :class:`compare.worker.Worker`, e.g. the one that ran the batched rows)."""

    def __init__(self, cfg, cache_root: str | None, *, worker=None) -> None:
        if worker is None:
            from .worker import Worker

            worker = Worker(cfg, cache_root)
        self.worker = worker

    def map(self, shards: Iterable[Shard]) -> Iterator[list[dict]]:
        for e, methods in shards:
            yield self.worker.episode(e, methods)


# ----------------------------------------------------------------------------- local processes
def _pool_main(conn, cfg, cache_root, torch_threads, sys_path) -> None:
    """A pool process: build the worker once, then run shards until told to stop."""
    for p in sys_path:
        if p not in sys.path:
            sys.path.append(p)
    try:
        from .worker import Worker

        worker = Worker(cfg, cache_root, torch_threads=torch_threads)
    except BaseException:
        conn.send(("error", None, traceback.format_exc()))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        key, (e, methods) = msg
        try:
            rows = worker.episode(e, methods)
        except BaseException:
            conn.send(("error", key, traceback.format_exc()))
            return
        conn.send(("ok", key, rows))


@dataclasses.dataclass
class _Slot:
    proc: Any
    conn: Any
    key: int | None = None


class LocalPool(_Base):
    """``workers`` spawned processes, each with its own :class:`compare.worker.Worker`
    (torch at one thread) and one shard in flight. A process that dies is replaced and its
    shard retried (``retries`` times); the other processes keep their shards."""

    def __init__(self, cfg, cache_root: str | None, workers: int, *, retries: int = DEFAULT_RETRIES,
                 torch_threads: int = 1) -> None:
        import multiprocessing as mp

        self.cfg, self.cache_root = cfg, cache_root
        self.workers = int(workers)
        self.retries = int(retries)
        self.torch_threads = torch_threads
        self.ctx = mp.get_context("spawn")
        self.restarts = 0
        """Processes that died and were replaced (for tests and benchmarks)."""
        self._slots: list[_Slot] = []

    def _start(self) -> _Slot:
        parent, child = self.ctx.Pipe()
        p = self.ctx.Process(target=_pool_main, name="navcompare-worker", daemon=True,
                             args=(child, self.cfg, self.cache_root, self.torch_threads, list(sys.path)))
        p.start()
        child.close()
        return _Slot(p, parent)

    def _stop(self, s: _Slot, *, kill: bool = False) -> None:
        if not kill:
            try:
                s.conn.send(None)
            except (OSError, ValueError):
                pass
            s.proc.join(timeout=10)
        if s.proc.is_alive():
            s.proc.terminate()
            s.proc.join(timeout=5)
        s.conn.close()

    def map(self, shards: Iterable[Shard]) -> Iterator[list[dict]]:
        from multiprocessing.connection import wait

        items = dict(enumerate(shards))
        queue = collections.deque(items)
        attempts: collections.Counter[int] = collections.Counter()
        try:
            self._slots = [self._start() for _ in range(min(self.workers, len(queue)))]
            while True:
                for s in self._slots:
                    if s.key is None and queue:
                        s.key = queue.popleft()
                        try:
                            s.conn.send((s.key, items[s.key]))
                        except OSError:
                            pass  # the process is gone: its sentinel says so below
                busy = [s for s in self._slots if s.key is not None]
                if not busy:
                    return
                ready = set(wait([s.conn for s in busy] + [s.proc.sentinel for s in busy]))
                for i, s in enumerate(self._slots):
                    if s.key is None or not (s.conn in ready or s.proc.sentinel in ready):
                        continue
                    msg = None
                    try:
                        if s.conn.poll():
                            msg = s.conn.recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is not None and msg[0] == "ok":
                        key, s.key = s.key, None
                        yield msg[2]
                        items.pop(key, None)
                        continue
                    if msg is not None:  # an exception in the worker: not retried
                        name = _episode_name(items[s.key])
                        tb = msg[2].strip().splitlines()
                        raise ExecutorError(f"a worker raised on episode {name}: {tb[-1]}\n" + "\n".join(tb))
                    if s.proc.is_alive() and s.proc.sentinel not in ready:
                        continue  # woke up without a message
                    # the process died with the shard in flight: replace it, retry the shard
                    s.proc.join(timeout=5)
                    code = s.proc.exitcode
                    key = s.key
                    attempts[key] += 1
                    self._stop(s, kill=True)
                    if attempts[key] > self.retries:
                        raise ExecutorError(f"episode {_episode_name(items[key])}: its worker died "
                                            f"{attempts[key]} times (last exit code {code}); giving up")
                    self.restarts += 1
                    queue.appendleft(key)
                    self._slots[i] = self._start()
        finally:
            self.close()

    def close(self) -> None:
        for s in self._slots:
            self._stop(s, kill=s.key is not None)
        self._slots = []


# ----------------------------------------------------------------------------- Ray
class _RayWorker:
    """A Ray actor: one :class:`compare.worker.Worker`, built once. The checkpoints the run
    loads come once through the object store (``checkpoints``: ``{file name: bytes}``) and
    are written to a private folder, so a node needs no copy of the checkpoint
    directory."""

    def __init__(self, cfg, cache_root, checkpoints: dict[str, bytes], sys_path, torch_threads) -> None:
        for p in sys_path:
            if p not in sys.path and os.path.isdir(p):
                sys.path.append(p)
        if checkpoints:
            cfg = dataclasses.replace(cfg, checkpoints=str(node_checkpoints(checkpoints)))
        from .worker import Worker

        self.worker = Worker(cfg, cache_root, torch_threads=torch_threads)

    def ready(self) -> int:
        return os.getpid()

    def episode(self, e, methods) -> list[dict]:
        return self.worker.episode(e, methods)


def node_checkpoints(checkpoints: dict[str, bytes]) -> Path:
    """The folder on this node holding ``checkpoints`` (``{file name: bytes}``): one per user
    and set of contents (a hash of names and bytes) under the temporary directory, so the
    actors and runs of a node share one copy and leave no new folder behind (a folder per actor
    filled /tmp with a copy of the weights per actor and run). Files are written atomically
    and only where they differ; a folder another user owns is not used (a private one then)."""
    import hashlib

    from sim.cache import atomic_write_bytes

    h = hashlib.sha256()
    for name in sorted(checkpoints):
        h.update(name.encode() + b"\0" + hashlib.sha256(checkpoints[name]).digest())
    d = Path(tempfile.gettempdir()) / f"navcompare-ckpt-{os.getuid()}-{h.hexdigest()[:16]}"
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        ok = not d.is_symlink() and d.stat().st_uid == os.getuid()
    except OSError:
        ok = False
    if not ok:
        d = Path(tempfile.mkdtemp(prefix="navcompare-ckpt-"))
    for name, data in checkpoints.items():
        p = d / name
        if not (p.is_file() and p.stat().st_size == len(data) and p.read_bytes() == data):
            atomic_write_bytes(p, data)
    return d


def checkpoint_files(cfg) -> dict[str, bytes]:
    """``{file name: bytes}`` of every checkpoint file (weights and card) the run loads."""
    from learned.checkpoint import checkpoint_paths

    from . import methods as M

    ck = None if cfg.checkpoints is None else Path(cfg.checkpoints)
    out: dict[str, bytes] = {}
    for m in cfg.methods:
        for stem in M.checkpoints_needed(m, cfg.task, cfg.setting, ck, cfg.selection):
            for p in checkpoint_paths(stem)[:2]:
                out[p.name] = p.read_bytes()
    return out


class RayExecutor(_Base):
    """``workers`` Ray actors (one CPU each), one shard in flight per actor.

    ``address``: None starts a private local Ray instance with ``workers`` CPUs (or uses
    the one this process is already connected to); ``"auto"`` or ``"HOST:PORT"`` joins a
    running cluster (``ray start --head``). An actor that dies is replaced and its shard
    retried. ``startup_s``: seconds from here until every actor had built its worker
    (Ray's start-up cost, including the connection)."""

    def __init__(self, cfg, cache_root: str | None, workers: int, *, address: str | None = None,
                 retries: int = DEFAULT_RETRIES, torch_threads: int = 1,
                 object_store_memory: int = 256 * 1024**2) -> None:
        t0 = time.perf_counter()
        ray = _import_ray()
        self.ray = ray
        self.workers = int(workers)
        self.retries = int(retries)
        self.restarts = 0
        self._connected_here = False
        if not ray.is_initialized():
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports leave the machine
            kw: dict[str, Any] = dict(log_to_driver=True, logging_level="warning")
            if address is None:  # a private instance on the loopback interface, never a running one
                kw.update(num_cpus=self.workers, object_store_memory=int(object_store_memory),
                          include_dashboard=False, _node_ip_address="127.0.0.1")
            ray.init(address=address or "local", **kw)
            self._connected_here = True
        self.init_s = time.perf_counter() - t0
        cpus = float(ray.cluster_resources().get("CPU", 0))
        if cpus < self.workers:
            self.close()
            raise ExecutorError(f"the Ray cluster has {cpus:g} CPUs; {self.workers} workers need one each "
                                f"(pass --workers {max(int(cpus), 1)})")
        self._args = (ray.put(cfg), cache_root, ray.put(checkpoint_files(cfg)), list(sys.path), torch_threads)
        self._actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        self._actors = [self._new_actor() for _ in range(self.workers)]
        try:
            ray.get([a.ready.remote() for a in self._actors])
        except Exception:
            self.close()
            raise
        self.startup_s = time.perf_counter() - t0

    def _new_actor(self):
        return self._actor_cls.remote(*self._args)

    def map(self, shards: Iterable[Shard]) -> Iterator[list[dict]]:
        ray = self.ray
        dead = tuple(getattr(ray.exceptions, n) for n in ("RayActorError", "WorkerCrashedError",
                                                          "ObjectLostError", "NodeDiedError")
                     if hasattr(ray.exceptions, n))
        items = dict(enumerate(shards))
        queue = collections.deque(items)
        attempts: collections.Counter[int] = collections.Counter()
        inflight: dict[Any, tuple[int, int]] = {}  # ref -> (actor slot, shard key)
        idle = list(range(len(self._actors)))
        while queue or inflight:
            while idle and queue:
                i, key = idle.pop(0), queue.popleft()
                e, methods = items[key]
                inflight[self._actors[i].episode.remote(e, methods)] = (i, key)
            (ref,), _ = ray.wait(list(inflight), num_returns=1)
            i, key = inflight.pop(ref)
            try:
                rows = ray.get(ref)
            except dead as err:
                attempts[key] += 1
                if attempts[key] > self.retries:
                    raise ExecutorError(f"episode {_episode_name(items[key])}: its Ray worker died "
                                        f"{attempts[key]} times ({type(err).__name__}); giving up") from None
                self.restarts += 1
                try:
                    ray.kill(self._actors[i], no_restart=True)
                except Exception:  # noqa: BLE001 - already gone
                    pass
                self._actors[i] = self._new_actor()
                queue.appendleft(key)
                idle.append(i)
                continue
            except ray.exceptions.RayTaskError as err:
                first = str(err).strip().splitlines()
                raise ExecutorError(f"a Ray worker raised on episode {_episode_name(items[key])}: "
                                    f"{first[-1] if first else type(err).__name__}\n{err}") from None
            idle.append(i)
            items.pop(key, None)
            yield rows

    def close(self) -> None:
        ray = self.ray
        for a in getattr(self, "_actors", []):
            try:
                ray.kill(a, no_restart=True)
            except Exception:  # noqa: BLE001
                pass
        self._actors = []
        if self._connected_here and ray.is_initialized():
            ray.shutdown()
            self._connected_here = False


# ----------------------------------------------------------------------------- choice
def make_executor(name: str, cfg, cache_root: str | None, *, workers: int = 1, address: str | None = None,
                  worker=None, retries: int = DEFAULT_RETRIES) -> Executor:
    """The executor ``name`` (``inprocess``, ``local``, ``ray``). ``local`` with one worker
    runs in this process (reusing ``worker`` when given); ``address`` is for Ray only."""
    check_executor(name)
    if address is not None and name != "ray":
        raise ValueError(f"--address {address!r} is for --executor ray only")
    if name == "inprocess" or (name == "local" and int(workers) <= 1):
        return InProcess(cfg, cache_root, worker=worker)
    if name == "local":
        return LocalPool(cfg, cache_root, workers, retries=retries)
    return RayExecutor(cfg, cache_root, workers, address=address, retries=retries)


__all__ = ["EXECUTORS", "Executor", "ExecutorError", "InProcess", "LocalPool", "RayExecutor", "Shard",
           "check_executor", "checkpoint_files", "default_workers", "make_executor", "ray_available"]
