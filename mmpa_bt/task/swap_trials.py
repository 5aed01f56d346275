"""Fault injection over a real bundle swap: the evidence that every interrupted save leaves a bundle.

``swap_failure_trials(task_file)`` re-saves the task's own bundle over itself (a "new" bundle,
told apart from the "old" one by its ``created`` text) once per durable step of the save
(every ``fsync``, ``rename``, ``replace``, ``link`` and ``RENAME_EXCHANGE``), for both swap
strategies (the atomic exchange, and the two renames used where it is not available), and
two ways of being interrupted at step k:

- ``failure``: step k raises ``OSError`` (the save's own clean-up and rollback run);
- ``crash``: from step k on every durable step and every removal raises a ``BaseException``,
  as if the process had died there: no clean-up runs, the disk stays as it was left.

After each, with the injection gone (the next process), ``load_bundle`` of the task's path
(which recovers a leftover first) must return a complete bundle, old or new. The old bundle
is put back at the end. Used by ``mmpa bench security``; the unit tests also crash a forked
child for real (tests/unit/core/test_bundle_swap.py).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mmpa_bt.task import atomic, bundle_swap
from mmpa_bt.task.bundle import Bundle, BundleError, load_bundle, save_bundle
from mmpa_bt.task.safe_yaml import load_limited

__all__ = ["SwapTrial", "swap_failure_trials"]

_DURABLE = ("fsync", "rename", "replace", "link")
_REMOVALS = ("unlink", "rmdir")


@dataclass(frozen=True)
class SwapTrial:
    """One interrupted save: ``step`` (0-based) of ``mode``, what that step was, what loaded after."""

    mode: str            # "exchange" or "two-renames"
    kind: str            # "failure" or "crash"
    step: int
    what: str            # the step: fsync, rename, renameat2, ...
    complete: bool       # a complete bundle loaded at the task's path afterwards
    which: str | None    # "old" or "new" (None when nothing loaded)
    detail: str


class _Died(BaseException):
    """The simulated death of the saving process (not an Exception: nothing catches it)."""


class _Injector:
    def __init__(self, fail_at: int | None, kind: str):
        self.fail_at, self.kind, self.steps = fail_at, kind, []
        self.dead = False

    def wrap(self, name: str, real, durable: bool = True):
        def step(*args, **kwargs):
            if self.dead:
                raise _Died(name)
            if durable:
                if len(self.steps) == self.fail_at:
                    self.steps.append(name)
                    if self.kind == "crash":
                        self.dead = True
                        raise _Died(name)
                    raise OSError(5, f"injected failure of {name}")
                self.steps.append(name)
            return real(*args, **kwargs)
        return step


@contextlib.contextmanager
def _injected(fail_at: int | None, kind: str, exchange: bool) -> Iterator[_Injector]:
    inj = _Injector(fail_at, kind)
    saved = {name: getattr(os, name) for name in _DURABLE + _REMOVALS}
    saved_exchange, saved_renameat2 = atomic.exchange, atomic._renameat2
    try:
        for name in _DURABLE:
            setattr(os, name, inj.wrap(name, saved[name]))
        for name in _REMOVALS:
            setattr(os, name, inj.wrap(name, saved[name], durable=False))
        if exchange:
            atomic._renameat2 = inj.wrap("renameat2", saved_renameat2)
        else:
            atomic.exchange = lambda a, b: False
        yield inj
    finally:
        for name, fn in saved.items():
            setattr(os, name, fn)
        atomic.exchange, atomic._renameat2 = saved_exchange, saved_renameat2


def _bundle_dir(task_file: Path) -> Path:
    spec = load_limited(task_file.read_text())
    return (task_file.parent / spec["bundle"]).resolve()


def _which(bundle: Bundle, old: Bundle, new: Bundle) -> str | None:
    return {old.created: "old", new.created: "new"}.get(bundle.created)


def _reset(bundle_dir: Path, old: Bundle) -> None:
    """The old bundle alone at the path, no leftovers."""
    for d in bundle_swap.leftovers(bundle_dir):
        shutil.rmtree(d)
    save_bundle(old, bundle_dir)


def swap_failure_trials(task_file: Path) -> list[SwapTrial]:
    """Interrupt a save of ``task_file``'s bundle at every step (module docstring); one trial each."""
    bundle_dir = _bundle_dir(Path(task_file))
    old = load_bundle(bundle_dir)
    new = dataclasses.replace(old, created=f"{old.created} (re-taught by a swap trial)", source_dir=None)
    trials: list[SwapTrial] = []
    for exchange in (True, False):
        _reset(bundle_dir, old)
        with _injected(None, "failure", exchange) as counting:
            save_bundle(new, bundle_dir)
        steps = counting.steps
        mode = "exchange" if "renameat2" in steps else "two-renames"
        if exchange and mode != "exchange":
            continue                          # no RENAME_EXCHANGE here: the second pass covers the fallback
        for kind in ("failure", "crash"):
            for k, what in enumerate(steps):
                _reset(bundle_dir, old)
                with _injected(k, kind, exchange):
                    with contextlib.suppress(OSError, _Died):
                        save_bundle(new, bundle_dir)
                try:
                    got = load_bundle(bundle_dir)        # the next process: recovers, then loads
                except BundleError as exc:
                    trials.append(SwapTrial(mode, kind, k, what, False, None, str(exc).splitlines()[0]))
                    continue
                which = _which(got, old, new)
                trials.append(SwapTrial(mode, kind, k, what, which is not None, which,
                                        f"{which} bundle at the path after {kind} at step {k} ({what})"))
    _reset(bundle_dir, old)
    return trials
