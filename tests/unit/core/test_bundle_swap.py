"""Saving a bundle over an old one: a failure or a crash at any step leaves a complete bundle at the path.

Every durable step of ``save_bundle`` (each ``fsync``, ``rename``, ``replace`` and the
``RENAME_EXCHANGE``) is made to fail in turn, as an exception (the save's own clean-up runs)
and as a crash (a forked child ``_exit``s before the step: nothing else runs); after each,
``load_bundle`` of the task's path returns a complete bundle, the old one or the new one,
and the next save leaves no leftover. Both swap strategies are covered: the atomic exchange
(Linux) and the two renames used where it is not available.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import numpy as np
import pytest

from mmpa_bt.task import atomic, bundle_swap, swap_trials
from mmpa_bt.task.bundle import BundleError, load_bundle, save_bundle, verify_bundle
from tests.fakes.fake_bundle import make_small_bundle

OLD, NEW = make_small_bundle(task="old", seed=1), make_small_bundle(task="new", seed=2)


class _Steps:
    """Counts the durable steps of a save and fails the ``fail_at``-th (0-based) one."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, fail_at: int | None, crash: bool = False):
        self.calls: list[str] = []
        self.fail_at, self.crash = fail_at, crash
        for name in ("fsync", "rename", "replace"):
            monkeypatch.setattr(os, name, self._wrap(name, getattr(os, name)))
        monkeypatch.setattr(atomic, "_renameat2", self._wrap("renameat2", atomic._renameat2))

    def _wrap(self, name: str, real):
        def step(*args, **kwargs):
            if len(self.calls) == self.fail_at:
                if self.crash:
                    os._exit(0)                 # a crash: no clean-up, no rollback runs
                self.calls.append(f"{name} (failed)")
                raise OSError(5, f"injected failure of {name}")
            self.calls.append(name)
            return real(*args, **kwargs)
        return step


def _no_exchange(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make RENAME_EXCHANGE unavailable, as on a system without renameat2."""
    monkeypatch.setattr(atomic, "exchange", lambda a, b: False)


def _assert_complete(target: Path, allowed: set[str]) -> str:
    bundle = load_bundle(target)
    assert bundle.task in allowed
    assert verify_bundle(target) == []
    return bundle.task


def _siblings(target: Path) -> list[str]:
    return sorted(p.name for p in target.parent.iterdir())


def _count_steps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[str]:
    target = tmp_path / "count" / "t.bundle"
    save_bundle(OLD, target)
    with monkeypatch.context() as m:
        steps = _Steps(m, fail_at=None)
        save_bundle(NEW, target)
    return steps.calls


@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_a_failure_at_every_step_leaves_a_complete_bundle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                         exchange: bool) -> None:
    if not exchange:
        _no_exchange(monkeypatch)
    steps = _count_steps(tmp_path, monkeypatch)
    assert ("renameat2" in steps) == exchange and ("rename" in steps) != exchange
    assert steps.count("fsync") >= 7          # 4 files, the new directory, the parent after the swap
    swapped = max(i for i, s in enumerate(steps) if s in ("rename", "renameat2"))   # the new one is in place
    for k in range(len(steps)):
        target = tmp_path / f"fail{k}" / "t.bundle"
        save_bundle(OLD, target)
        with monkeypatch.context() as m:
            injected = _Steps(m, fail_at=k)
            with pytest.raises(OSError, match="injected failure"):
                save_bundle(NEW, target)
        got = _assert_complete(target, {"old", "new"})
        assert got == ("new" if k > swapped else "old"), injected.calls
        save_bundle(NEW, target)                        # the next save cleans up whatever was left
        assert _siblings(target) == ["t.bundle"], k


@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_a_crash_at_every_step_leaves_a_bundle_that_the_next_load_restores(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, exchange: bool) -> None:
    if not exchange:
        _no_exchange(monkeypatch)
    steps = _count_steps(tmp_path, monkeypatch)
    outcomes = set()
    for k in range(len(steps) + 1):
        target = tmp_path / f"crash{k}" / "t.bundle"
        save_bundle(OLD, target)
        pid = os.fork()
        if pid == 0:                                    # the child saves and dies before step k
            try:
                with monkeypatch.context() as m:
                    _Steps(m, fail_at=k, crash=True)
                    save_bundle(NEW, target)
            finally:
                os._exit(0)
        os.waitpid(pid, 0)
        outcomes.add(_assert_complete(target, {"old", "new"}))
        save_bundle(NEW, target)
        assert _siblings(target) == ["t.bundle"], k
    assert outcomes == {"old", "new"}


def test_the_two_rename_window_is_repaired_on_the_next_load(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The state a crash between the two renames leaves: no bundle at the path, the old one and the
    complete new one beside it. Loading restores the newest complete copy and keeps the other."""
    target = save_bundle(OLD, tmp_path / "t.bundle")
    staged = bundle_swap.staging_dir(target)
    save_bundle(NEW, tmp_path / "n.bundle")
    for f in (tmp_path / "n.bundle").iterdir():
        os.rename(f, staged / f.name)
    os.rename(target, tmp_path / ".t.bundle.old-1234")
    assert not target.exists()
    assert load_bundle(target).task == "new"
    assert sorted(_siblings(target)) == [".t.bundle.old-1234", "n.bundle", "t.bundle"]


def test_only_complete_copies_are_restored_and_none_is_deleted(tmp_path: Path) -> None:
    target = save_bundle(OLD, tmp_path / "t.bundle")
    partial = tmp_path / ".t.bundle.new-abcd"
    os.rename(target, partial)
    (partial / "reference.ply").write_bytes(b"ply\n")            # damaged: not a complete copy
    with pytest.raises(BundleError, match="bundle directory not found"):
        load_bundle(target)
    assert partial.is_dir()                                      # kept: it is evidence, never deleted by a load
    save_bundle(NEW, target)                                     # a save cleans it once a complete one is in place
    assert _siblings(target) == ["t.bundle"]


def test_a_save_keeps_a_complete_leftover_while_the_path_holds_a_damaged_bundle(tmp_path: Path) -> None:
    target = save_bundle(OLD, tmp_path / "t.bundle")
    copy = tmp_path / ".t.bundle.old-beef"
    save_bundle(OLD, tmp_path / "copy.bundle").rename(copy)
    (target / "path.csv").write_text("garbage\n")                # the bundle at the path is damaged
    assert bundle_swap.recover(target, lambda d: verify_bundle(d) == [], clean=True) == ""
    assert copy.is_dir()                                         # possibly the only complete copy: kept


def test_a_leftover_in_use_by_another_writer_is_left_alone(tmp_path: Path) -> None:
    target = save_bundle(OLD, tmp_path / "t.bundle")
    staged = bundle_swap.staging_dir(target)
    holding, done = threading.Event(), threading.Event()

    def writer() -> None:                                        # another save is writing into it
        with atomic.locked(staged, exclusive=True):
            holding.set()
            done.wait(30.0)

    t = threading.Thread(target=writer)
    t.start()
    try:
        assert holding.wait(30.0)
        bundle_swap.recover(target, lambda d: True, clean=True)
        assert staged.is_dir()
    finally:
        done.set()
        t.join()
    bundle_swap.recover(target, lambda d: verify_bundle(d) == [], clean=True)
    assert not staged.exists()


def test_the_first_save_and_a_save_without_old_bundle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "deep" / "t.bundle"
    with monkeypatch.context() as m:
        steps = _Steps(m, fail_at=None)
        save_bundle(NEW, target)
    assert "rename" in steps.calls and "renameat2" not in steps.calls
    assert _assert_complete(target, {"new"}) == "new"
    assert _siblings(target) == ["t.bundle"]
    assert np.allclose(load_bundle(target).path.q, NEW.path.q, atol=1e-8)


def test_exchange_swaps_two_directories(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    if not atomic.exchange(a, b):
        pytest.skip("RENAME_EXCHANGE is not available on this system")
    assert (b / "x").read_text() == "a" and not (a / "x").exists()


def test_validate_restores_an_interrupted_swap_before_checking(tmp_path: Path) -> None:
    """``mmpa validate`` and ``mmpa run`` check the task file first: a bundle missing after a crash
    between the two renames is restored there, not reported as 'not found'."""
    from mmpa_bt.app.tree import NODE_TYPES
    from mmpa_bt.task.taskfile import validate_task

    target = save_bundle(OLD, tmp_path / "t.bundle")
    os.rename(target, tmp_path / ".t.bundle.old-0042")
    task = tmp_path / "t.yaml"
    task.write_text("version: 1\ntask: t\nbundle: t.bundle\ntree:\n  fail: {}\n")
    assert validate_task(task, check_bundle=verify_bundle, node_types=NODE_TYPES) == []
    assert _siblings(target) == ["t.bundle", "t.yaml"]


def test_the_bench_trials_interrupt_every_step_in_both_modes(tmp_path: Path) -> None:
    """``mmpa bench security`` runs these: failure and simulated death at every step, both strategies."""
    target = save_bundle(OLD, tmp_path / "t.bundle")
    task = tmp_path / "t.yaml"
    task.write_text("version: 1\ntask: t\nbundle: t.bundle\ntree:\n  fail: {}\n")
    trials = swap_trials.swap_failure_trials(task)
    assert {(t.mode, t.kind) for t in trials} == {(m, k) for m in ("exchange", "two-renames")
                                                  for k in ("failure", "crash")}
    assert all(t.complete for t in trials), [t for t in trials if not t.complete]
    assert {t.which for t in trials} == {"old", "new"}
    assert load_bundle(target).task == "old" and _siblings(target) == ["t.bundle", "t.yaml"]
