"""``run.rrd``: a run for the Rerun viewer, written from its finished flight record (mmpa_bt.app.record).

File sink only (``RecordingStream.save``): nothing is spawned, nothing is connected. Written to a
temporary sibling and renamed, so a ``run.rrd`` is always whole. Open it with ``rerun run.rrd``.

Entities (frames and units: metres; colours uint8 RGB):

- ``camera0`` (static ``ViewCoordinates.RDF``): the taught camera's optical frame, where
  ``camera0/taught`` (static) is the taught cloud and, per IPE iteration K,
  ``camera0/ipe/kKK/before`` the capture's cloud as the camera saw it (camera K's frame drawn as if it
  were camera 0: the offset registration has to explain) and ``camera0/ipe/kKK/aligned`` the same
  points moved by the registration (``p_cam_0 = T_target_source @ p_cam_k``; only when it produced an
  estimate). Clouds are thinned to at most :data:`MAX_CLOUD_POINTS` points (a pixel stride, or a
  seeded sample for the taught cloud).
- ``ipe/dT_B`` (``Transform3D``, the estimate after iteration K), ``ipe/verdict`` (``TextLog``) and
  the scalars ``plots/dT_C/translation_mm``, ``plots/dT_C/rotation_deg``,
  ``plots/dT_B/translation_mm``, ``plots/dT_B/rotation_deg``.
- ``paths/taught`` and ``paths/executed`` (``LineStrips3D`` of TCP positions): in simulation the
  taught and the executed tool path in the map frame from the simulator's truth; otherwise
  ``paths/taught`` in the taught arm-base frame and ``paths/planned`` (the adapted path) in the
  current one.
- ``tree/status`` (``TextLog``: ``path: STATUS`` of every change), ``events/failure`` (``TextLog``).

Timelines: ``run`` (seconds since the run started, the events' ``t``) and ``ipe_k`` (the iteration).
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.app.record import EVENTS, MANIFEST
from mmpa_bt.geometry import rotation_angle_deg, translation_norm
from mmpa_bt.rgbd import frame_points
from mmpa_bt.task.npz_frame import parse_frame_npz

__all__ = ["RRD_NAME", "MAX_CLOUD_POINTS", "write_run_rrd", "capture_clouds"]

RRD_NAME = "run.rrd"
#: the most points of one cloud in run.rrd (the size bound: 7 clouds of 20 000 points are ~2 MB)
MAX_CLOUD_POINTS = 20_000
APPLICATION_ID = "mmpa_bt"


def _u8(colours: np.ndarray) -> np.ndarray:
    c = np.asarray(colours)
    return (c * 255.0).clip(0, 255).astype(np.uint8) if c.dtype.kind == "f" else c.astype(np.uint8)


def capture_clouds(frame: Any, T_target_source: np.ndarray | None,
                   max_points: int = MAX_CLOUD_POINTS) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A capture's cloud thinned by a pixel stride to at most ``max_points``: (points in camera k,
    colours uint8, the points moved into camera 0 by ``T_target_source`` or None)."""
    stride = 1
    while True:
        pts, cols = frame_points(frame, stride=stride)
        if len(pts) <= max_points:
            break
        stride += 1
    aligned = None
    if T_target_source is not None:
        T = np.asarray(T_target_source, dtype=float)
        aligned = pts @ T[:3, :3].T + T[:3, 3]
    return pts, _u8(cols), aligned


def _taught_cloud(bundle: Any, max_points: int) -> tuple[np.ndarray, np.ndarray | None]:
    ref = bundle.reference
    pts = np.asarray(ref.points)
    cols = np.asarray(ref.colors) if ref.has_colors() else None
    if len(pts) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(pts), size=max_points, replace=False))
        pts = pts[keep]
        cols = cols[keep] if cols is not None else None
    return pts, (_u8(cols) if cols is not None else None)


def _read_events(record_dir: Path) -> list[dict[str, Any]]:
    with open(record_dir / EVENTS, encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]


def _log_paths(rec: Any, rr: Any, bundle: Any, paths: Any, planned: Any) -> None:
    if paths is not None:
        taught, executed = (np.asarray(p, dtype=float) for p in paths)
        rec.log("paths/taught", rr.LineStrips3D([taught[:, :3, 3]], colors=[(60, 160, 255)]), static=True)
        rec.log("paths/executed", rr.LineStrips3D([executed[:, :3, 3]], colors=[(255, 140, 0)]), static=True)
        return
    rec.log("paths/taught", rr.LineStrips3D([np.asarray(bundle.path.T_base_tcp)[:, :3, 3]], colors=[(60, 160, 255)]),
            static=True)
    if planned is not None:
        rec.log("paths/planned", rr.LineStrips3D([np.asarray(planned.T_base_tcp)[:, :3, 3]], colors=[(255, 140, 0)]),
                static=True)


def write_run_rrd(record_dir: Path, bundle: Any, report: dict[str, Any] | None = None, *, paths: Any = None,
                  planned: Any = None, max_points: int = MAX_CLOUD_POINTS) -> Path:
    """Write ``<record_dir>/../run.rrd`` (module docstring) and return its path.

    ``paths``: ``(taught, executed)`` T_map_tcp arrays (N, 4, 4) of a simulated run, or None;
    ``planned``: the adapted TaughtPath (current arm-base frame) when there is no truth.
    ``report`` is not needed (the record holds everything) and is accepted for symmetry."""
    import rerun as rr

    record_dir = Path(record_dir)
    manifest = json.loads((record_dir / MANIFEST).read_text())
    events = _read_events(record_dir)
    out = record_dir.parent / RRD_NAME
    fd, tmp = tempfile.mkstemp(prefix=f".{RRD_NAME}.", dir=out.parent)
    os.close(fd)
    try:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(manifest.get("run_id") or "run"))
        rec.save(tmp)
        rec.log("camera0", rr.ViewCoordinates.RDF, static=True)
        pts, cols = _taught_cloud(bundle, max_points)
        rec.log("camera0/taught", rr.Points3D(pts.astype(np.float32), colors=cols, radii=0.001), static=True)
        _log_paths(rec, rr, bundle, paths, planned)
        for ev in events:
            rec.set_time("run", duration=float(ev.get("t", 0.0)))
            kind = ev.get("type")
            if kind == "status":
                rec.log("tree/status", rr.TextLog("\n".join(f"{n['path']}: {n['status']}" for n in ev["nodes"])))
            elif kind == "failure":
                rec.log("events/failure", rr.TextLog(f"{ev.get('reason')}: {ev.get('message')}", level="ERROR"))
            elif kind == "capture":
                _log_capture(rec, rr, record_dir, ev, max_points)
        rec.flush()
        rec.disconnect()
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def _log_capture(rec: Any, rr: Any, record_dir: Path, ev: dict[str, Any], max_points: int) -> None:
    k = int(ev["k"])
    data = json.loads((record_dir / ev["json"]).read_text())
    frame = parse_frame_npz((record_dir / ev["npz"]).read_bytes())
    rec.set_time("ipe_k", sequence=k)
    T = data.get("T_target_source")
    pts, cols, aligned = capture_clouds(frame, None if T is None else np.asarray(T, dtype=float), max_points)
    base = f"camera0/ipe/k{k:02d}"
    rec.log(f"{base}/before", rr.Points3D(pts.astype(np.float32), colors=cols, radii=0.001))
    if aligned is not None:
        rec.log(f"{base}/aligned", rr.Points3D(aligned.astype(np.float32), colors=cols, radii=0.001))
    rec.log("ipe/verdict", rr.TextLog(f"k={k}: {data.get('verdict')}" + (f" ({data['failure']})" if data.get("failure") else "")))
    if data.get("dT_C") is not None:
        dT_C = np.asarray(data["dT_C"], dtype=float)
        rec.log("plots/dT_C/translation_mm", rr.Scalars(translation_norm(dT_C) * 1000.0))
        rec.log("plots/dT_C/rotation_deg", rr.Scalars(rotation_angle_deg(dT_C)))
    if data.get("dT_B") is not None:
        dT_B = np.asarray(data["dT_B"], dtype=float)
        rec.log("ipe/dT_B", rr.Transform3D(translation=dT_B[:3, 3], mat3x3=dT_B[:3, :3]))
        rec.log("plots/dT_B/translation_mm", rr.Scalars(translation_norm(dT_B) * 1000.0))
        rec.log("plots/dT_B/rotation_deg", rr.Scalars(rotation_angle_deg(dT_B)))
    rec.disable_timeline("ipe_k")
