"""RunRecorder: numbered events in order, tree status changes, capture files in the frame format
(deflated), the manifest's ``files`` written last, and failures that never reach the run."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import py_trees
import pytest

import mmpa_bt.app.record as record
from mmpa_bt.app.record import RunRecorder, capture_name, format_frame_npz_compressed, sha256_path
from mmpa_bt.rgbd import Intrinsics, RGBDFrame
from mmpa_bt.task.npz_frame import format_frame_npz, parse_frame_npz
from tests.fakes.clock import ManualClock


def _frame(h: int = 48, w: int = 64) -> RGBDFrame:
    rng = np.random.default_rng(3)
    depth = np.full((h, w), 0.6, dtype=np.float32)
    depth[:4] = 0.0
    color = np.zeros((h, w, 3), dtype=np.uint8)
    color[:, : w // 2] = (200, 30, 30)
    color[::7] = rng.integers(0, 255, size=(len(range(0, h, 7)), w, 3), dtype=np.uint8)
    return RGBDFrame(color=color, depth=depth, intrinsics=Intrinsics(fx=60.0, fy=60.0, cx=w / 2, cy=h / 2, width=w, height=h))


def _manifest() -> dict:
    return {"version": 1, "run_id": "r1", "files": None, "errors": []}


def _lines(rec: RunRecorder) -> list[dict]:
    return [json.loads(line) for line in (rec.dir / record.EVENTS).read_text().splitlines()]


def test_events_are_numbered_and_stamped_in_order_and_the_manifest_lists_every_file(tmp_path: Path) -> None:
    clock = ManualClock()
    rec = RunRecorder(tmp_path, _manifest(), clock=clock)
    assert json.loads((rec.dir / record.MANIFEST).read_text())["files"] is None     # incomplete until finish
    rec.event({"type": "motion", "state": "started", "q": np.arange(3.0)})
    clock.advance(0.25)
    rec.event({"type": "failure", "reason": "X", "value": float("nan")})
    frame = _frame()
    rec.on_iteration(frame, {"k": 1, "verdict": "converged", "T_target_source": np.eye(4), "dT_C": None})
    clock.advance(0.5)
    assert rec.finish("failure", "X", "why", 1.5) is True
    lines = _lines(rec)
    assert [e["seq"] for e in lines] == [1, 2, 3, 4]
    assert [e["type"] for e in lines] == ["motion", "failure", "capture", "final"]
    assert [e["t"] for e in lines] == [0.0, 0.25, 0.25, 0.75]
    assert lines[0]["q"] == [0.0, 1.0, 2.0] and lines[1]["value"] is None          # numpy and NaN as JSON
    assert lines[3] == {"seq": 4, "t": 0.75, "type": "final", "status": "failure", "reason": "X", "message": "why",
                        "seconds": 1.5}
    manifest = json.loads((rec.dir / record.MANIFEST).read_text())
    stem = capture_name(1)
    assert set(manifest["files"]) == {record.EVENTS, f"{stem}.npz", f"{stem}.json"}
    for rel, sha in manifest["files"].items():
        assert sha256_path(rec.dir / rel) == sha
    assert manifest["errors"] == [] and manifest["run_id"] == "r1"
    data = json.loads((rec.dir / f"{stem}.json").read_text())
    assert data["k"] == 1 and data["verdict"] == "converged" and data["T_target_source"] == np.eye(4).tolist()
    back = parse_frame_npz((rec.dir / f"{stem}.npz").read_bytes())
    np.testing.assert_array_equal(back.color, frame.color)
    np.testing.assert_array_equal(back.depth, frame.depth)
    assert back.intrinsics == frame.intrinsics
    assert rec.finish("success", None, None, 2.0) is True                              # idempotent
    assert len(_lines(rec)) == 4
    rec.event({"type": "late"})                                                          # after the end: dropped
    assert len(_lines(rec)) == 4


def test_the_compressed_capture_is_the_frame_format_deflated_and_smaller() -> None:
    frame = _frame(240, 320)
    data = format_frame_npz_compressed(frame)
    with zipfile.ZipFile(__import__("io").BytesIO(data)) as zf:
        assert sorted(zf.namelist()) == ["color.npy", "depth.npy", "intrinsics.npy"]
        assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in zf.infolist())
    assert len(data) < len(format_frame_npz(frame)) / 3
    np.testing.assert_array_equal(parse_frame_npz(data).depth, frame.depth)


def test_tree_status_changes_are_events(tmp_path: Path) -> None:
    root = py_trees.composites.Sequence("root", memory=True, children=[py_trees.behaviours.Success("a"),
                                                                       py_trees.behaviours.Running("b")])
    rec = RunRecorder(tmp_path, _manifest())
    rec.watch(root)
    rec.post_tick()                       # nothing changed yet
    root.tick_once()
    rec.post_tick()
    root.tick_once()
    rec.post_tick()                       # still RUNNING everywhere: no event
    rec.finish("success", None, None, 0.1)
    lines = _lines(rec)
    assert [e["type"] for e in lines] == ["status", "final"]
    assert {n["path"]: n["status"] for n in lines[0]["nodes"]} == {"root": "RUNNING", "root/a": "SUCCESS",
                                                                    "root/b": "RUNNING"}
    assert lines[0]["root"] == "RUNNING"


def test_a_failed_write_leaves_an_incomplete_record_and_raises_nothing(tmp_path: Path, monkeypatch) -> None:
    def broken(frame):
        raise OSError("No space left on device")

    monkeypatch.setattr(record, "format_frame_npz_compressed", broken)
    rec = RunRecorder(tmp_path, _manifest())
    rec.on_iteration(_frame(), {"k": 2, "verdict": "search"})      # the writer thread fails, not the caller
    rec.event({"type": "after"})
    assert rec.finish("success", None, None, 0.1) is False
    manifest = json.loads((rec.dir / record.MANIFEST).read_text())
    assert manifest["files"] is None
    assert any("No space left on device" in e for e in manifest["errors"])
    assert [e["type"] for e in _lines(rec)] == ["capture", "after", "final"]           # the events still went on


def test_an_earlier_record_in_the_directory_is_replaced(tmp_path: Path) -> None:
    old = tmp_path / record.RECORD_DIR / record.CAPTURES
    old.mkdir(parents=True)
    (old / "ipe-k07.npz").write_bytes(b"old run")
    rec = RunRecorder(tmp_path, _manifest())
    rec.finish("success", None, None, 0.1)
    assert not (old / "ipe-k07.npz").exists()
    assert set(json.loads((rec.dir / record.MANIFEST).read_text())["files"]) == {record.EVENTS}


def test_a_record_directory_that_cannot_be_made_raises_oserror(tmp_path: Path) -> None:
    (tmp_path / record.RECORD_DIR).write_text("a file where the directory should be")
    with pytest.raises(OSError):
        RunRecorder(tmp_path, _manifest())
