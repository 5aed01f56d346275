"""Putting a new bundle directory in place of the old one, and repairing an interrupted swap.

A new bundle is written into a unique hidden sibling ``.<name>.new-XXXX`` (``staging_dir``),
every file and the directory fsynced, then ``install`` makes it the directory at the task's
path:

- where Linux's ``renameat2(RENAME_EXCHANGE)`` works, one atomic exchange swaps the two
  names (the path always names a complete bundle: the old one, then the new one) and the old
  bundle, now at the staging name, is removed;
- elsewhere two renames: old -> ``.<name>.old-XXXX``, staging -> path. Between them the
  path is briefly missing; a failure there puts the old one back, and a crash there is
  repaired by ``recover`` on the next load or save.

``recover(path)`` (under an exclusive ``flock`` of the parent directory): when the path is
missing, the newest *complete* leftover (``is_complete``, i.e. the bundle verifies) is
renamed back to it; with ``clean=True`` (before a save) leftovers are removed, but only
when the path holds a complete bundle, so the only complete copy is never deleted. A
leftover that another process is still writing (it holds a ``flock`` on it) is never
touched. Readers take a shared ``flock`` of the parent while they read (``reading``), so an
install never swaps a bundle under a reader.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from mmpa_bt.task import atomic

__all__ = ["staging_dir", "leftovers", "install", "recover", "abandon", "reading", "Recovered"]

_NEW, _OLD = ".new-", ".old-"


class Recovered(str):
    """What ``recover`` did, in words (empty: nothing to do)."""


def staging_dir(target: Path) -> Path:
    """A fresh, empty, uniquely named sibling of ``target`` to write a new bundle into."""
    d = Path(tempfile.mkdtemp(prefix=f".{target.name}{_NEW}", dir=target.parent))
    os.chmod(d, 0o755)
    return d


def leftovers(target: Path) -> list[Path]:
    """Hidden siblings a save of ``target`` left behind (staging or old copies), oldest first."""
    try:
        names = os.listdir(target.parent)
    except OSError:
        return []
    prefixes = (f".{target.name}{_NEW}", f".{target.name}{_OLD}")
    found = [target.parent / n for n in names if n.startswith(prefixes)]
    return sorted((p for p in found if p.is_dir() and not p.is_symlink()), key=_age)


def _age(d: Path) -> int:
    """mtime (ns) of a bundle's manifest, or of the directory when it has none."""
    for p in (d / "bundle.yaml", d):
        with contextlib.suppress(OSError):
            return os.lstat(p).st_mtime_ns
    return 0


def _remove(d: Path) -> None:
    shutil.rmtree(d, ignore_errors=True)


def install(staged: Path, target: Path) -> None:
    """Make the complete, fsynced bundle ``staged`` the directory at ``target`` (module docstring).

    Raises OSError when a step fails; what is on disk then still holds a complete bundle at
    ``target`` or, after a crash, one that ``recover`` restores.
    """
    parent = target.parent
    with atomic.locked(parent, exclusive=True):
        if not os.path.lexists(target):
            os.rename(staged, target)
            atomic.fsync_dir(parent)
            return
        if atomic.exchange(staged, target):
            atomic.fsync_dir(parent)
            _remove(staged)                      # the old bundle, now under the staging name
            atomic.fsync_dir(parent)
            return
        old = parent / f".{target.name}{_OLD}{secrets.token_hex(4)}"
        os.rename(target, old)
        try:
            os.rename(staged, target)
        except BaseException:
            with contextlib.suppress(OSError):   # put the old one back; if that fails too, recover() will
                os.rename(old, target)
            raise
        atomic.fsync_dir(parent)
        _remove(old)
        atomic.fsync_dir(parent)


def recover(target: Path, is_complete: Callable[[Path], bool], *, clean: bool = False) -> Recovered:
    """Repair what an interrupted save left at ``target`` (module docstring); OSError when a rename fails."""
    if not os.path.isdir(target.parent) or (os.path.lexists(target) and not clean):
        return Recovered("")
    if not leftovers(target):
        return Recovered("")
    done = []
    with atomic.locked(target.parent, exclusive=True):
        if not os.path.lexists(target):
            for d in reversed(leftovers(target)):            # newest first
                with atomic.locked(d, exclusive=True, blocking=False) as free:
                    if free and is_complete(d):
                        os.rename(d, target)
                        atomic.fsync_dir(target.parent)
                        done.append(f"restored {target.name} from {d.name} (an interrupted save had left it)")
                        break
        if clean and os.path.isdir(target) and is_complete(target):
            for d in leftovers(target):
                with atomic.locked(d, exclusive=True, blocking=False) as free:
                    if free:
                        _remove(d)
                        done.append(f"removed the leftover {d.name}")
            atomic.fsync_dir(target.parent)
    return Recovered("; ".join(done))


def abandon(staged: Path, target: Path, is_complete: Callable[[Path], bool]) -> None:
    """After a failed save: make sure ``target`` names a complete bundle when one exists, then drop
    ``staged`` unless it is the only complete copy. Never raises."""
    with contextlib.suppress(OSError):
        recover(target, is_complete)     # skips ``staged`` while its writer holds it locked
    if os.path.lexists(target) and os.path.isdir(staged):
        _remove(staged)


@contextlib.contextmanager
def reading(target: Path) -> Iterator[None]:
    """Hold a shared lock of ``target``'s parent while a bundle is read (no install meanwhile)."""
    try:
        lock = atomic.locked(target.parent, exclusive=False)
        lock.__enter__()
    except OSError:                  # no parent, or not readable: read unlocked (the read reports it)
        yield
        return
    try:
        yield
    finally:
        lock.__exit__(None, None, None)

