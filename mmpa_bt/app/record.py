"""The flight record of a run: ``<out>/record/`` beside ``report.json`` (DESIGN.md §10, issue 15).

Layout (version 1; ``mmpa replay`` and the HTML report read it, keep it stable):

- ``manifest.json``: ``{"version": 1, "run_id", "robot_id", "task", "task_file", "task_sha256",
  "bundle_dir", "bundle_files": {path relative to the bundle: sha256}, "software_version",
  "registration_config": RegistrationConfig.model_dump(mode="json"), "T_tcp_camera": 4x4,
  "arm_model", "kinematics": {"source": "nominal" | "controller", ...}, "started_wall": ISO 8601 UTC,
  "files": {record-relative path: sha256} | null, "errors": [str]}``. ``files`` is written LAST,
  when every other file is complete: a manifest whose ``files`` is null is a record that is not
  (yet, or ever) complete, and ``errors`` says why.
- ``events.jsonl``: one JSON object a line, every event of the run in order: ``{"seq", "t", "type",
  ...}`` with ``seq`` 1, 2, 3, ... (one numbering per run, the recorder's) and ``t`` monotonic
  seconds since the recorder started. Types: ``status`` (tree status changes: ``nodes`` [{path,
  status}], ``root``), the behaviours' progress events (``motion``, ``ipe``, ``ipe_iteration``,
  ``ipe_search``, ``failure``, ``navigate``, ``plan``, ``path_progress``, ...: the fields of
  RobotContext.on_event), ``capture`` (a capture file was written: ``k``, ``npz``, ``json``) and
  ``final`` (``status``, ``reason``, ``message``, ``seconds``), the last line of a finished run.
- ``captures/ipe-kKK.npz``: the RGB-D frame IPE registered at iteration K, in the layout of
  ``mmpa_bt.task.npz_frame`` (``color`` uint8 HxWx3, ``depth`` float32 HxW m, ``intrinsics``),
  zip-deflated; ``captures/ipe-kKK.json``: ``{"k", "q_capture" (rad), "T_base_tcp" (the FK IPE used,
  at q_capture, current base frame), "T_base_camera_k", "T_base_camera_0", "init_T_target_source",
  "T_target_source" (4x4 or null), "converged", "degenerate", "failure", "fitness" (registration's),
  "dT_C", "dT_B" (4x4 or null), "verdict" ("converged", "not_converged", "registration_failed",
  "implausible", "degenerate", "search"), "alpha", "max_base_offset", "search_yaw_deg" (null once
  the scene is recognised), "search_views_left", "inlier_rmse", "stamp"}``. A frame without depth
  (``SENSOR_FAULT``) is not registered and has no capture file.

``run.rrd`` (Rerun) lies beside ``report.json``, not in ``record/`` (mmpa_bt.app.record_rrd).

Writing never costs the run: every file is written by one background thread; a failure is
noted (:attr:`RunRecorder.warnings`, the manifest's ``errors``) and the run goes on.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import queue
import shutil
import subprocess
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mmpa_bt.app.run_stream import encode
from mmpa_bt.rgbd import RGBDFrame
from mmpa_bt.task.npz_frame import format_frame_npz

__all__ = ["RECORD_DIR", "MANIFEST", "EVENTS", "CAPTURES", "RECORD_VERSION", "VERDICTS", "RunRecorder",
           "build_manifest", "capture_name", "format_frame_npz_compressed", "sha256_bytes", "sha256_path",
           "software_version", "describe_kinematics"]

RECORD_DIR = "record"
MANIFEST = "manifest.json"
EVENTS = "events.jsonl"
CAPTURES = "captures"
RECORD_VERSION = 1
VERDICTS = ("converged", "not_converged", "registration_failed", "implausible", "degenerate", "search")
#: how long :meth:`RunRecorder.finish` waits for the writer thread (s)
FINISH_TIMEOUT_S = 60.0


def capture_name(k: int) -> str:
    """The stem of iteration ``k``'s capture files, relative to ``record/``: ``captures/ipe-k01``."""
    return f"{CAPTURES}/ipe-k{int(k):02d}"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_path(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def format_frame_npz_compressed(frame: RGBDFrame) -> bytes:
    """The bytes of :func:`~mmpa_bt.task.npz_frame.format_frame_npz` with its members deflated
    (``parse_frame_npz`` reads both)."""
    raw = format_frame_npz(frame)
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(raw)) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED, compresslevel=6) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
    return out.getvalue()


def software_version() -> str:
    """The package version, with ``git describe`` of the source tree when it is a git checkout."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("mmpa-bt")
    except PackageNotFoundError:
        v = "unknown"
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return v
    try:
        done = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=root, capture_output=True,
                              text=True, timeout=2.0, check=False)
    except (OSError, subprocess.SubprocessError):
        return v
    described = done.stdout.strip()
    return f"{v} (git {described})" if done.returncode == 0 and described else v


def describe_kinematics(kinematics: Any) -> dict[str, Any]:
    """What forward kinematics IPE used: ``{"source": "controller", "where", "dh"}`` for the arm
    controller's calibrated DH, else ``{"source": "nominal", "dh"}`` (m, rad)."""
    from mmpa_bt.kinematics import CalibratedURKinematics

    nominal = getattr(kinematics, "dh", None)
    out: dict[str, Any] = {"source": "nominal"}
    if nominal is not None:
        out["dh"] = {"d": list(nominal.d), "a": list(nominal.a), "alpha": list(nominal.alpha)}
    if isinstance(kinematics, CalibratedURKinematics):
        cal = kinematics.calibrated
        out = {"source": "controller", "where": kinematics.source,
               "dh": {"theta": list(cal.theta), "d": list(cal.d), "a": list(cal.a), "alpha": list(cal.alpha)}}
    return out


def bundle_checksums(bundle_dir: Path) -> dict[str, str]:
    """sha256 of the bundle's manifest and of each of its data files (``cache/`` is derived: not
    included), keyed by the path relative to the bundle."""
    from mmpa_bt.task.bundle import DATA_FILES
    from mmpa_bt.task.bundle import MANIFEST as BUNDLE_MANIFEST

    out = {BUNDLE_MANIFEST: sha256_path(bundle_dir / BUNDLE_MANIFEST)}
    for name in sorted(DATA_FILES):
        if (bundle_dir / name).is_file():
            out[name] = sha256_path(bundle_dir / name)
    return out


def build_manifest(*, run_id: str, robot_id: str, task: str, task_file: Path, bundle_dir: Path, arm_model: str,
                   T_tcp_camera: np.ndarray, kinematics: Any, registration_config: Any) -> dict[str, Any]:
    """The manifest of a run (its ``files`` null until :meth:`RunRecorder.finish`)."""
    from mmpa_bt.registration import RegistrationConfig

    cfg = registration_config if registration_config is not None else RegistrationConfig()
    return {"version": RECORD_VERSION, "run_id": run_id, "robot_id": robot_id, "task": task,
            "task_file": str(Path(task_file).resolve()), "task_sha256": sha256_path(Path(task_file)),
            "bundle_dir": str(Path(bundle_dir).resolve()), "bundle_files": bundle_checksums(Path(bundle_dir)),
            "software_version": software_version(), "registration_config": cfg.model_dump(mode="json"),
            "T_tcp_camera": np.asarray(T_tcp_camera, dtype=float).tolist(), "arm_model": arm_model,
            "kinematics": describe_kinematics(kinematics),
            "started_wall": datetime.now(UTC).isoformat(timespec="milliseconds"), "files": None, "errors": []}


def _write_atomic(path: Path, data: bytes) -> None:
    """``data`` to ``path`` through a temporary sibling, fsync and rename."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _node_path(node: Any) -> str:
    names = []
    while node is not None:
        names.append(node.name)
        node = node.parent
    return "/".join(reversed(names))


class RunRecorder:
    """Writes one run's ``record/`` under ``out_dir`` (module docstring). Thread-safe sinks
    (:meth:`event`, :meth:`post_tick`, :meth:`on_iteration`) only queue; one writer thread writes.

    ``clock``: monotonic seconds; the events' ``t`` counts from ``t0`` (the run's start on that clock;
    default: now). An existing ``record/`` (an earlier run into the same directory) is replaced.
    Raises ``OSError`` when the directory cannot be made.
    """

    def __init__(self, out_dir: Path, manifest: dict[str, Any], *, clock: Callable[[], float] = time.monotonic,
                 t0: float | None = None):
        self.dir = Path(out_dir) / RECORD_DIR
        self.manifest = dict(manifest)
        self.clock = clock
        self.t0 = clock() if t0 is None else float(t0)
        self.warnings: list[str] = []
        self.iterations: list[int] = []
        self._seq = 0
        self._lock = threading.Lock()
        self._queue: queue.Queue[Callable[[], None] | None] = queue.Queue()
        self._root: Any = None
        self._last: dict[int, str] = {}
        self._finished = False
        if self.dir.exists():
            shutil.rmtree(self.dir)
        (self.dir / CAPTURES).mkdir(parents=True)
        self._events = open(self.dir / EVENTS, "w", encoding="utf-8")  # closed by finish()
        _write_atomic(self.dir / MANIFEST, json.dumps(self.manifest, indent=2).encode())
        self._thread = threading.Thread(target=self._loop, name="run-recorder", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------- sinks (any thread)

    def watch(self, root: Any) -> None:
        """Record the status changes of the tree under ``root`` (:meth:`post_tick`)."""
        self._root = root
        self._last = {id(n): n.status.name for n in root.iterate()}

    def post_tick(self, tree: Any = None) -> None:
        """py_trees post-tick handler: one ``status`` event with every node whose status changed."""
        if self._root is None:
            return
        changed = []
        for node in self._root.iterate():
            status = node.status.name
            if self._last.get(id(node)) != status:
                self._last[id(node)] = status
                changed.append({"path": _node_path(node), "status": status})
        if changed:
            self.event({"type": "status", "nodes": changed, "root": self._root.status.name})

    def event(self, ev: dict[str, Any]) -> None:
        """One event: numbered and stamped now, written in order by the writer thread."""
        with self._lock:
            if self._finished:
                return
            self._seq += 1
            line = {"seq": self._seq, "t": round(self.clock() - self.t0, 6), **ev}
        self._queue.put(lambda: self._write_event(line))

    def on_iteration(self, frame: RGBDFrame, data: dict[str, Any]) -> None:
        """IPE iteration ``data["k"]`` registered ``frame``: its capture files (module docstring)."""
        k = int(data["k"])
        self.iterations.append(k)
        stem = capture_name(k)
        record = {key: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for key, v in data.items()}
        record["stamp"] = float(getattr(frame, "stamp", 0.0) or 0.0)

        def write() -> None:
            _write_atomic(self.dir / f"{stem}.npz", format_frame_npz_compressed(frame))
            _write_atomic(self.dir / f"{stem}.json", encode(record))

        self._queue.put(write)
        self.event({"type": "capture", "k": k, "npz": f"{stem}.npz", "json": f"{stem}.json",
                    "verdict": data.get("verdict")})

    # ---------------------------------------------------------------- the end

    def finish(self, status: str, reason: str | None, message: str | None, seconds: float | None) -> bool:
        """The ``final`` event, then wait for the writer; when everything was written, the manifest
        with its ``files`` (sha256 of every file in ``record/``). True when the record is complete.
        Idempotent: a second call changes nothing."""
        if self._finished:
            return self.manifest.get("files") is not None
        self.event({"type": "final", "status": status, "reason": reason, "message": message, "seconds": seconds})
        with self._lock:
            self._finished = True
        self._queue.put(None)
        self._thread.join(FINISH_TIMEOUT_S)
        if self._thread.is_alive():
            self._warn(f"the record's writer did not finish within {FINISH_TIMEOUT_S:.0f} s")
        try:
            self._events.close()
        except OSError as exc:
            self._warn(f"{EVENTS}: {exc}")
        files: dict[str, str] | None = None
        if not self.warnings:
            try:
                files = {p.relative_to(self.dir).as_posix(): sha256_path(p) for p in sorted(self.dir.rglob("*"))
                         if p.is_file() and p.name != MANIFEST and not p.name.startswith(".")}
            except OSError as exc:
                self._warn(f"checksums: {exc}")
        self.manifest["files"] = files if not self.warnings else None
        self.manifest["errors"] = list(self.warnings)
        try:
            _write_atomic(self.dir / MANIFEST, json.dumps(self.manifest, indent=2).encode())
        except OSError as exc:
            self._warn(f"{MANIFEST}: {exc}")
            return False
        return self.manifest["files"] is not None

    # ---------------------------------------------------------------- writer thread

    def _warn(self, message: str) -> None:
        self.warnings.append(message)

    def _write_event(self, line: dict[str, Any]) -> None:
        self._events.write(encode(line).decode() + "\n")
        self._events.flush()

    def _loop(self) -> None:
        while True:
            job = self._queue.get()
            if job is None:
                return
            try:
                job()
            except Exception as exc:     # a full disk, a bad value: noted, never raised into the run
                self._warn(f"{type(exc).__name__}: {exc}")
