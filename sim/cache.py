"""On-disk cache for buildings, lattices, episodes and renders.

Location: ``$NAVCOMPARE_CACHE`` if set, else the user cache dir
(``~/.cache/navcompare`` on Linux); every entry point also takes an explicit
``cache_dir``. Entries are keyed by a hash of the generator version and the
resolved config. Every file carries a SHA-256 of its payload; a file whose
hash does not match (truncated, corrupt, hand-edited) is discarded and
rebuilt, never trusted. Writes go to a temporary file in the same directory
and are moved into place atomically.

Entries made for one episode (a classical map from that episode's registered images: up to
20 MB each at 160 images, and a sweep makes thousands) are *evictable*: they live in
``lru/`` under the root and are kept within a disk budget (``$NAVCOMPARE_CACHE_LRU_GB``,
default :data:`DEFAULT_LRU_GB`); past it the least recently used are deleted. Losing one
costs its rebuild, never a result.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import platformdirs

log = logging.getLogger(__name__)

_MAGIC = b"NAVCACHE1\n"
ENV_VAR = "NAVCOMPARE_CACHE"
LRU_DIR = "lru"
"""The folder, under the cache root, of the evictable entries."""
LRU_ENV_VAR = "NAVCOMPARE_CACHE_LRU_GB"
DEFAULT_LRU_GB = 16.0
"""The evictable entries' disk budget in GB (10^9 bytes) when ``$NAVCOMPARE_CACHE_LRU_GB`` is
unset; range (0, 10^6]."""


class CacheError(ValueError):
    """A cache setting that is out of range (one line naming it)."""


def lru_budget_bytes() -> int:
    """The evictable entries' budget: ``$NAVCOMPARE_CACHE_LRU_GB`` GB, else :data:`DEFAULT_LRU_GB`."""
    raw = os.environ.get(LRU_ENV_VAR)
    if raw is None or raw == "":
        return int(DEFAULT_LRU_GB * 1e9)
    try:
        gb = float(raw)
    except ValueError:
        gb = float("nan")
    if not 0.0 < gb <= 1e6:
        raise CacheError(f"{LRU_ENV_VAR}={raw!r} is not a number of gigabytes in (0, 1000000]")
    return int(gb * 1e9)


def default_cache_dir() -> Path:
    """``$NAVCOMPARE_CACHE`` or the platform user cache dir for ``navcompare``."""
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else Path(platformdirs.user_cache_dir("navcompare"))


def config_key(*parts: Any) -> str:
    """A short stable hash of JSON-serializable parts (versions, configs, seeds)."""
    blob = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and ``os.replace``; the file gets the
    permissions of a plain ``open(path, "wb")`` (the umask's), not mkstemp's 0600."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class Cache:
    """A directory of checksummed blobs. ``get_or_build(name, build)`` is the main entry point."""

    def __init__(self, root: str | Path | None = None, *, enabled: bool = True,
                 lru_bytes: int | None = None) -> None:
        """``lru_bytes``: the evictable entries' budget (default :func:`lru_budget_bytes`)."""
        self.root = Path(root) if root is not None else default_cache_dir()
        self.enabled = enabled
        self.lru_bytes = lru_budget_bytes() if lru_bytes is None else int(lru_bytes)
        if self.lru_bytes <= 0:
            raise CacheError(f"Cache.lru_bytes {lru_bytes} must be > 0")

    def path(self, name: str) -> Path:
        return self.root / name

    def evict(self, keep: str | None = None) -> int:
        """Delete the least recently used evictable entries (``lru/``, by modification time,
        which a hit refreshes) until they fit :attr:`lru_bytes`; never ``keep``. Returns the
        bytes freed. Safe beside other processes doing the same (a file already gone is
        skipped)."""
        entries = []
        try:
            with os.scandir(self.root / LRU_DIR) as it:
                for d in it:
                    if d.name.startswith(".") or not d.is_file(follow_symlinks=False):
                        continue
                    try:
                        st = d.stat(follow_symlinks=False)
                    except FileNotFoundError:
                        continue
                    entries.append((st.st_mtime_ns, d.name, st.st_size))
        except FileNotFoundError:
            return 0
        total = sum(e[2] for e in entries)
        freed = 0
        for _, name, size in sorted(entries):
            if total - freed <= self.lru_bytes:
                break
            if name == keep:
                continue
            (self.root / LRU_DIR / name).unlink(missing_ok=True)
            freed += size
        if freed:
            log.debug("cache: evicted %d bytes of %s", freed, self.root / LRU_DIR)
        return freed

    def write(self, name: str, payload: bytes) -> None:
        digest = hashlib.sha256(payload).hexdigest().encode()
        atomic_write_bytes(self.path(name), _MAGIC + digest + b"\n" + payload)

    def read(self, name: str) -> bytes | None:
        """The payload, or ``None`` if missing or corrupt (a corrupt file is deleted)."""
        p = self.path(name)
        try:
            raw = p.read_bytes()
        except FileNotFoundError:
            return None
        head = len(_MAGIC) + 65
        if raw[: len(_MAGIC)] == _MAGIC and len(raw) >= head:
            digest, payload = raw[len(_MAGIC) : head - 1], raw[head:]
            if hashlib.sha256(payload).hexdigest().encode() == digest:
                return payload
        log.warning("cache file %s is corrupt or truncated; rebuilding it", p)
        p.unlink(missing_ok=True)
        return None

    def read_array(self, name: str):
        """An ``.npy`` payload as a read-only ``np.memmap`` of the cache file (its pages are the
        OS's page cache, shared between processes and never copied into this one), after the
        whole payload's SHA-256 is checked in chunks; ``None`` if missing or corrupt (a corrupt
        file is deleted). Another process replacing the file keeps this map on the old one."""
        import numpy as np

        p = self.path(name)
        head = len(_MAGIC) + 65
        try:
            f = open(p, "rb")
        except FileNotFoundError:
            return None
        with f:
            top = f.read(head)
            ok = len(top) == head and top[: len(_MAGIC)] == _MAGIC
            if ok:
                h = hashlib.sha256()
                for chunk in iter(lambda: f.read(1 << 22), b""):
                    h.update(chunk)
                ok = h.hexdigest().encode() == top[len(_MAGIC) : head - 1]
            if ok:
                try:
                    f.seek(head)
                    major, _ = np.lib.format.read_magic(f)
                    read_header = (np.lib.format.read_array_header_1_0 if major == 1
                                   else np.lib.format.read_array_header_2_0)
                    shape, fortran, dtype = read_header(f)
                    offset = f.tell()
                except ValueError:
                    ok = False
        if ok and not dtype.hasobject:
            n = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
            if p.stat().st_size - offset == n:
                if n == 0:
                    return np.zeros(shape, dtype)
                return np.memmap(p, dtype=dtype, mode="r", offset=offset, shape=shape,
                                 order="F" if fortran else "C")
        log.warning("cache file %s is corrupt or truncated; rebuilding it", p)
        p.unlink(missing_ok=True)
        return None

    def get_or_build_array(self, name: str, build: Callable[[], Any], check: Callable[[Any], None]) -> Any:
        """:meth:`get_or_build` for one numpy array stored as ``.npy``: a hit is memory-mapped
        (:meth:`read_array`), not read into memory; ``check(array)`` raises ValueError on an
        array that does not fit (it is then rebuilt); a miss is built, stored, and mapped back."""
        import io

        import numpy as np

        if self.enabled:
            a = self.read_array(name)
            if a is not None:
                try:
                    check(a)
                    return a
                except ValueError as e:
                    log.warning("cache file %s failed to load (%s); rebuilding it", self.path(name), e)
                    del a
                    self.path(name).unlink(missing_ok=True)
        obj = build()
        if not self.enabled:
            return obj
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(obj), allow_pickle=False)
        self.write(name, buf.getvalue())
        return obj

    def get_or_build(
        self,
        name: str,
        build: Callable[[], Any],
        dump: Callable[[Any], bytes],
        load: Callable[[bytes], Any],
        *,
        evictable: bool = False,
    ) -> Any:
        """Load ``name`` if present and intact (and ``load`` accepts it), else build and store it.
        ``evictable``: the entry is kept in ``lru/`` within the budget (:meth:`evict`)."""
        key = f"{LRU_DIR}/{name}" if evictable else name
        if self.enabled:
            payload = self.read(key)
            if payload is not None:
                try:
                    obj = load(payload)
                except (ValueError, KeyError, OSError) as e:
                    log.warning("cache file %s failed to load (%s); rebuilding it", self.path(key), e)
                    self.path(key).unlink(missing_ok=True)
                else:
                    if evictable:  # a hit is a use: the entry goes to the back of the queue
                        with contextlib.suppress(FileNotFoundError):
                            os.utime(self.path(key))
                    return obj
        obj = build()
        if self.enabled:
            self.write(key, dump(obj))
            if evictable:
                self.evict(keep=name)
        return obj
