"""Reading a run's flight record (``RUN/record/``) for ``report.html``: the manifest and the IPE captures.

The layout is the recorder's (``mmpa_bt.app.record``); this module reads only what the report
shows and never writes:

- ``record/manifest.json``: ``bundle_dir`` (absolute, or relative to the run directory),
  ``T_tcp_camera``, ``registration_config``, ...;
- ``record/captures/ipe-kKK.npz``: the RGB-D frame of IPE iteration ``k`` (the frame format of
  ``mmpa_bt.task.npz_frame``, zip-compressed members), and ``ipe-kKK.json`` beside it with ``k``,
  ``T_target_source`` (4x4 rows, or null when registration gave none: source = capture ``k``'s
  camera frame, target = the taught camera 0's, ``p_cam_0 = T_target_source @ p_cam_k``),
  ``init_T_target_source`` (registration's initial guess; absent: the identity), ``converged``
  (registration's), ``verdict``, ``dT_C``, and where given ``failure``, ``fitness``, ``inlier_rmse``;
- ``record/events.jsonl``: one JSON event a line; ``status`` events (``nodes``: [{path, status}])
  give each node's last status (:func:`final_statuses`).

A capture that cannot be read is kept with its ``error`` so that the report says so rather than
omitting it silently.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.rgbd import RGBDFrame

__all__ = ["RECORD_DIR", "RecordedCapture", "Record", "final_statuses", "read_record"]

RECORD_DIR = "record"
_CAPTURE_RE = re.compile(r"^ipe-k(\d{2,})\.json$")


@dataclass
class RecordedCapture:
    """One IPE iteration's capture: its frame (None when unreadable, see ``error``) and registration."""

    k: int
    frame: RGBDFrame | None
    T_target_source: np.ndarray | None      # capture k's camera -> taught camera 0 (None: no estimate)
    converged: bool | None
    verdict: str | None
    dT_C: Any                               # as recorded (6-vector [x y z roll pitch yaw] m/deg, or 4x4)
    error: str | None = None
    T_init: np.ndarray | None = None        # registration's initial guess ("before"; None: the identity)
    details: dict[str, Any] | None = None   # failure, fitness, inlier_rmse (m) as recorded


@dataclass
class Record:
    """What ``report.html`` reads of ``RUN/record/``: the manifest, its bundle directory, the captures by k."""

    manifest: dict[str, Any]
    bundle_dir: Path | None
    captures: list[RecordedCapture]
    node_statuses: dict[str, str]           # last status per node path, from events.jsonl ({}: none)


def _matrix(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_target_source is not a finite 4x4 matrix (shape {T.shape})")
    return T


def _read_capture(meta_path: Path) -> RecordedCapture:
    from mmpa_bt.task.npz_frame import parse_frame_npz

    k = int(_CAPTURE_RE.match(meta_path.name).group(1))   # type: ignore[union-attr]
    try:
        meta = json.loads(meta_path.read_text())
        if not isinstance(meta, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as exc:
        return RecordedCapture(k, None, None, None, None, None, error=f"{meta_path.name}: {exc}")
    capture = RecordedCapture(k=int(meta.get("k", k)), frame=None, T_target_source=None,
                              converged=meta.get("converged"), verdict=meta.get("verdict"), dT_C=meta.get("dT_C"))
    capture.details = {key: meta[key] for key in ("failure", "fitness", "inlier_rmse") if key in meta}
    try:
        capture.T_target_source = _matrix(meta.get("T_target_source"))
        capture.T_init = _matrix(meta.get("init_T_target_source"))
    except (TypeError, ValueError) as exc:
        capture.error = f"{meta_path.name}: {exc}"
    npz = meta_path.with_suffix(".npz")
    try:
        capture.frame = parse_frame_npz(npz.read_bytes())
    except (OSError, ValueError) as exc:
        capture.error = f"{npz.name}: {exc}"
    return capture


def final_statuses(events_path: Path) -> dict[str, str]:
    """The last status of every node path in the ``status`` events of ``events_path`` ({} when it is
    absent); a line that is not a JSON object is skipped (a record cut short)."""
    out: dict[str, str] = {}
    try:
        lines = events_path.read_text(encoding="utf-8").splitlines()
    except OSError:
        return out
    for line in lines:
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if isinstance(ev, dict) and ev.get("type") == "status":
            for node in ev.get("nodes") or []:
                if isinstance(node, dict) and isinstance(node.get("path"), str) and isinstance(node.get("status"), str):
                    out[node["path"]] = node["status"]
    return out


def read_record(run_dir: Path) -> Record | None:
    """The record of the run in ``run_dir``, or None when it has none (``--no-record``, an old run).

    Raises ValueError when ``record/manifest.json`` exists but is not a JSON object.
    """
    record = Path(run_dir) / RECORD_DIR
    manifest_path = record / "manifest.json"
    if not manifest_path.is_file():
        return None
    manifest = json.loads(manifest_path.read_text())
    if not isinstance(manifest, dict):
        raise ValueError(f"{manifest_path}: not a JSON object")
    bundle_dir = None
    if manifest.get("bundle_dir"):
        bundle_dir = Path(manifest["bundle_dir"])
        if not bundle_dir.is_absolute():
            bundle_dir = Path(run_dir) / bundle_dir
    metas = sorted((p for p in (record / "captures").glob("ipe-k*.json") if _CAPTURE_RE.match(p.name)),
                   key=lambda p: int(_CAPTURE_RE.match(p.name).group(1)))    # type: ignore[union-attr]
    return Record(manifest=manifest, bundle_dir=bundle_dir, captures=[_read_capture(p) for p in metas],
                  node_statuses=final_statuses(record / "events.jsonl"))
