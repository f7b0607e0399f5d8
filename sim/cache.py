"""On-disk cache for buildings, lattices, episodes and renders.

Location: ``$NAVCOMPARE_CACHE`` if set, else the user cache dir
(``~/.cache/navcompare`` on Linux); every entry point also takes an explicit
``cache_dir``. Entries are keyed by a hash of the generator version and the
resolved config. Every file carries a SHA-256 of its payload; a file whose
hash does not match (truncated, corrupt, hand-edited) is discarded and
rebuilt, never trusted. Writes go to a temporary file in the same directory
and are moved into place atomically.
"""

from __future__ import annotations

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

    def __init__(self, root: str | Path | None = None, *, enabled: bool = True) -> None:
        self.root = Path(root) if root is not None else default_cache_dir()
        self.enabled = enabled

    def path(self, name: str) -> Path:
        return self.root / name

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
    ) -> Any:
        """Load ``name`` if present and intact (and ``load`` accepts it), else build and store it."""
        if self.enabled:
            payload = self.read(name)
            if payload is not None:
                try:
                    return load(payload)
                except (ValueError, KeyError, OSError) as e:
                    log.warning("cache file %s failed to load (%s); rebuilding it", self.path(name), e)
                    self.path(name).unlink(missing_ok=True)
        obj = build()
        if self.enabled:
            self.write(name, dump(obj))
        return obj
