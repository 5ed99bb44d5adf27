"""Safe storage: atomic file writes, advisory file locks and content hashes of arrays.

A write goes to a temporary file in the target's folder, then a rename, so a crash never leaves half a
file behind (readers see the old file or the new one). The new file keeps the mode of the file it replaces,
and a write to a symlink replaces the file the link points to (the link stays a link). `locked` holds an
exclusive `fcntl.flock` lock so that two processes do not do the same work at once; `content_hash` lets a
reader detect a damaged file.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux / macOS: locks are no-ops
    fcntl = None


def _umask() -> int:
    """The process umask, read without changing it where /proc allows (os.umask would race with threads)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def fsync_dir(folder: str | os.PathLike) -> None:
    """Flush a folder's entries (renames, new files) to disk; a no-op where folders cannot be opened."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Call `write(fh)` on a binary temp file next to `path`, then rename it onto `path`.

    If `path` is a symlink, the file it points to is replaced and the link kept. An existing file keeps
    its permission bits; a new one gets the usual 0o666 minus the umask.
    """
    target = Path(os.path.realpath(path)) if os.path.islink(path) else Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())  # the bytes are on disk before the rename makes them visible
        os.chmod(tmp, mode)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(target.parent)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8, newlines as given) to `path` atomically."""
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


_held = threading.local()


def _held_counts() -> dict[str, int]:
    if not hasattr(_held, "counts"):
        _held.counts = {}
    return _held.counts


def lock_held(path: str | os.PathLike) -> bool:
    """Whether this thread holds `locked(path)` now."""
    return os.path.realpath(path) in _held_counts()


@contextlib.contextmanager
def locked(path: str | os.PathLike, *, required: bool = True) -> Iterator[None]:
    """Hold an exclusive advisory lock (`fcntl.flock`) on `path` while the block runs.

    `path` is a folder, or a lock file: created for the lock and removed (while still held) when the block
    ends, so no lock file stays behind. Another process (or thread) asking for the same lock waits until the
    block ends; the lock is released when the block ends, however it ends, and by the OS if the process
    dies. Re-entrant within a thread. A no-op without fcntl, and with `required=False` where the lock file
    cannot be created (e.g. a read-only folder).
    """
    key = os.path.realpath(path)
    counts = _held_counts()
    fd = None
    if key not in counts and fcntl is not None:
        try:
            fd = _acquire(key)
        except OSError:
            if required:
                raise
    if fd is None:
        counts[key] = counts.get(key, 0) + 1
        try:
            yield
        finally:
            counts[key] -= 1
            if not counts[key]:
                del counts[key]
        return
    counts[key] = 1
    try:
        yield
    finally:
        del counts[key]
        if not os.path.isdir(key):
            with contextlib.suppress(OSError):
                os.unlink(key)  # still holding the lock: a waiting process notices and locks a new file
        os.close(fd)  # closing the descriptor releases the lock


def _acquire(key: str) -> int:
    """A descriptor holding the flock of `key` (a folder, or a lock file that is still at `key`)."""
    if os.path.isdir(key):
        fd = os.open(key, os.O_RDONLY)
        fcntl.flock(fd, fcntl.LOCK_EX)
        return fd
    Path(key).parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if os.stat(key).st_ino == os.fstat(fd).st_ino:  # not removed by the previous holder meanwhile
                return fd
        except FileNotFoundError:
            pass
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


def content_hash(arrays: dict[str, np.ndarray]) -> str:
    """sha256 over the names, dtypes, shapes and bytes of the arrays, in name order."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        arr = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}|{arr.dtype.str}|{arr.shape}|".encode())
        digest.update(memoryview(arr).cast("B"))
    return digest.hexdigest()
