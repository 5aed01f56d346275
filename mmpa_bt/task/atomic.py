"""Durable, atomic filesystem steps for taught data: fsync, exclusive create, directory exchange, locks.

Every write of a bundle or a task file goes through these so that a crash (power loss,
``kill -9``) leaves either the previous state or the new one, never a half-written file:
data is written to a uniquely named temporary file in the target's own directory, flushed
with ``fsync``, moved into place by a rename or a hard link, and the directory entry is
flushed with an ``fsync`` of the directory. No fixed temporary names are used anywhere.

POSIX only (the project runs on Linux). ``exchange`` uses Linux's ``renameat2(...,
RENAME_EXCHANGE)`` and reports False where the kernel, libc or filesystem lacks it, so that
callers fall back to two renames plus recovery.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

__all__ = ["fsync_dir", "write_new_file", "create_exclusive", "exchange", "locked"]

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2
#: errnos that mean "RENAME_EXCHANGE is not available here" (not a failure of this exchange)
_UNSUPPORTED = {errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP}


def fsync_dir(path: str | os.PathLike[str]) -> None:
    """Flush a directory's entries (renames, new files) to disk."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_new_file(path: str | os.PathLike[str], data: bytes, mode: int = 0o644) -> None:
    """Create ``path`` (it must not exist), write ``data``, fsync it. The directory is not synced."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def create_exclusive(path: str | os.PathLike[str], data: bytes, mode: int = 0o644) -> bool:
    """Atomically create ``path`` with ``data`` unless it exists; True when created.

    The content goes to a unique temporary file beside ``path`` and is fsynced; ``os.link``
    then gives it the final name, which fails when that name exists (no check-then-write
    race, and a reader never sees a partial file). The directory is fsynced after.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            return False
        except OSError as exc:          # a filesystem without hard links: exclusive create, not atomic
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP):
                raise
            try:
                write_new_file(path, data, mode)
            except FileExistsError:
                return False
        fsync_dir(path.parent)
        return True
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def _renameat2(a: bytes, b: bytes, flags: int) -> int:
    """libc ``renameat2``; returns 0 or raises OSError; AttributeError when libc lacks it."""
    libc = ctypes.CDLL(None, use_errno=True)
    fn = libc.renameat2
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    if fn(_AT_FDCWD, a, _AT_FDCWD, b, flags) != 0:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err), os.fsdecode(a), None, os.fsdecode(b))
    return 0


def exchange(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """Atomically swap the names ``a`` and ``b`` (both must exist); False when not supported here.

    A True return means the swap happened: no instant exists at which either name is missing.
    Other failures (permissions, I/O) raise OSError with nothing swapped.
    """
    try:
        _renameat2(os.fsencode(a), os.fsencode(b), _RENAME_EXCHANGE)
    except AttributeError:
        return False
    except OSError as exc:
        if exc.errno in _UNSUPPORTED:
            return False
        raise
    return True


_held = threading.local()   # (st_dev, st_ino) -> exclusive?, the locks this thread holds


@contextlib.contextmanager
def locked(path: str | os.PathLike[str], *, exclusive: bool, blocking: bool = True) -> Iterator[bool]:
    """Hold an advisory ``flock`` on the file or directory ``path`` for the ``with`` block.

    Yields True when the lock is held; with ``blocking=False`` yields False at once when
    another process (or thread) holds a conflicting lock. Released when the block ends (or the
    process dies). Re-entrant within a thread: a nested request the held lock covers is granted
    at once (asking for exclusive while holding shared is a bug: RuntimeError).
    """
    fd = os.open(path, os.O_RDONLY)
    try:
        held: dict[tuple[int, int], bool] = _held.__dict__.setdefault("locks", {})
        st = os.fstat(fd)
        key = (st.st_dev, st.st_ino)
        if key in held:
            if exclusive and not held[key]:
                raise RuntimeError(f"{path}: an exclusive lock was asked for while holding a shared one")
            yield True
            return
        flags = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        try:
            fcntl.flock(fd, flags | (0 if blocking else fcntl.LOCK_NB))
        except BlockingIOError:
            yield False
            return
        held[key] = exclusive
        try:
            yield True
        finally:
            del held[key]
    finally:
        os.close(fd)
