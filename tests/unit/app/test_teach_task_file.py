"""Teaching writes its task file without ever overwriting one, atomically, and says which it wrote."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.app.teach import MAX_TASK_FILE_VARIANTS, TeachError, _write_task, write_task_file
from mmpa_bt.app.tree import NODE_TYPES
from mmpa_bt.robot_config import load_robot_config
from mmpa_bt.task import atomic
from mmpa_bt.task.bundle import load_bundle
from mmpa_bt.task.taskfile import load_task
from tests.fakes.fake_bundle import make_small_bundle


class _Lines(ProgressPrinter):
    def __init__(self) -> None:
        super().__init__(quiet=True)
        self.lines: list[str] = []

    def line(self, text: str) -> None:
        self.lines.append(text)


def _teach(out: Path, seed: int) -> tuple[object, list[str]]:
    b = make_small_bundle(seed=seed)
    printer = _Lines()
    result = _write_task("t", out, load_robot_config(), b.T_map_mobile, b.sampling_q, b.T_base_tcp_sampling,
                         b.reference_frame, b.reference, b.path, demo="test", printer=printer)
    return result, printer.lines


def test_first_teach_writes_name_yaml_then_never_overwrites_it(tmp_path: Path) -> None:
    first, lines = _teach(tmp_path, seed=1)
    assert first.task_file == tmp_path / "t.yaml" and first.kept_task_file is None
    assert lines[-1] == f"wrote {tmp_path / 't.yaml'} and {tmp_path / 't.bundle'}"
    edited = first.task_file.read_text().replace("attempts: 5", "attempts: 7")   # the operator edits the tree
    first.task_file.write_text(edited)

    second, lines = _teach(tmp_path, seed=2)
    assert second.task_file == tmp_path / "t.new.yaml" and second.kept_task_file == tmp_path / "t.yaml"
    assert (tmp_path / "t.yaml").read_text() == edited                          # the edited tree is kept
    assert "kept" in lines[-1] and str(tmp_path / "t.new.yaml") in lines[-1]
    third, _ = _teach(tmp_path, seed=3)
    assert third.task_file == tmp_path / "t.new-2.yaml"
    assert (tmp_path / "t.new.yaml").read_text() == second.task_file.read_text()

    for f in (first.task_file, second.task_file, third.task_file):                # each runs the newest bundle
        spec = load_task(f, node_types=NODE_TYPES, named_poses={"stow"})
        assert spec.bundle == tmp_path / "t.bundle"
    assert load_bundle(tmp_path / "t.bundle").reference_frame is not None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.bundle", "t.new-2.yaml", "t.new.yaml", "t.yaml"]


def test_all_names_taken_is_an_error_and_nothing_is_replaced(tmp_path: Path) -> None:
    names = [tmp_path / "t.yaml", tmp_path / "t.new.yaml"] + [tmp_path / f"t.new-{k}.yaml"
                                                              for k in range(2, MAX_TASK_FILE_VARIANTS)]
    for p in names:
        p.write_text("mine\n")
    with pytest.raises(TeachError, match="all exist"):
        write_task_file(tmp_path, "t", lambda name: "new\n")
    assert all(p.read_text() == "mine\n" for p in names)
    assert len(list(tmp_path.iterdir())) == len(names)                            # no temporary left


def test_create_exclusive_never_replaces_and_leaves_no_temporary(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "x.yaml"
    assert atomic.create_exclusive(target, b"first\n")
    assert not atomic.create_exclusive(target, b"second\n")
    assert target.read_bytes() == b"first\n" and os.listdir(tmp_path) == ["x.yaml"]
    synced: list[int] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(fd), real(fd))[1])
    assert atomic.create_exclusive(tmp_path / "y.yaml", b"y\n")
    assert len(synced) == 2                                                       # the file, then the directory


def test_a_failed_link_leaves_no_file_and_no_temporary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(src, dst):
        raise OSError(5, "injected failure")
    monkeypatch.setattr(os, "link", broken)
    with pytest.raises(OSError, match="injected"):
        atomic.create_exclusive(tmp_path / "x.yaml", b"x\n")
    assert os.listdir(tmp_path) == []
