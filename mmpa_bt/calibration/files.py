"""Files of a hand-eye calibration: ``hand_eye.json`` and the robot config's update.

Both are written atomically (a unique temporary file beside the target, fsync, ``os.replace``,
fsync of the directory), so an interrupted write leaves the old file or the new one.

The robot config update replaces the top-level ``T_tcp_camera_xyzrpy: [...]`` line (a flow
list on one line, as configs/robots/*.yaml write it) and keeps every other line and comment;
above it two comment lines record when and from which file it was calibrated and the previous
value (``# hand-eye calibrated <UTC time> ...`` / ``# previous T_tcp_camera_xyzrpy: [...]``).
The whole old file is kept beside it as ``<name>.bak-<UTC time>`` first. The new text is
validated as a robot config before it replaces the old one.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

from mmpa_bt.errors import ConfigurationError
from mmpa_bt.task.atomic import create_exclusive, fsync_dir

__all__ = ["CALIBRATED_COMMENT", "atomic_write", "format_xyzrpy", "update_robot_config_hand_eye", "write_hand_eye_json"]

#: the comment that marks a calibrated hand-eye (``# hand-eye calibrated <ISO time> ...``)
CALIBRATED_COMMENT = "# hand-eye calibrated"
_KEY = re.compile(r"^T_tcp_camera_xyzrpy:\s*(\[[^\]]*\])\s*(#.*)?$")
_PREVIOUS = re.compile(r"^(# hand-eye calibrated |# previous T_tcp_camera_xyzrpy:)")


def atomic_write(path: Path, data: bytes) -> None:
    """Replace (or create) ``path`` with ``data`` atomically (module doc)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            shutil.copymode(path, tmp)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_hand_eye_json(out_dir: Path, report: dict[str, Any]) -> Path:
    """Write ``out_dir/hand_eye.json`` (the directory is created) and return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "hand_eye.json"
    atomic_write(path, (json.dumps(report, indent=2) + "\n").encode())
    return path


def format_xyzrpy(v: list[float]) -> str:
    """``[x, y, z, roll, pitch, yaw]`` as a YAML flow list: metres to 0.1 um, degrees to 1e-5."""
    xyz = ", ".join(f"{float(a):.7f}" for a in v[:3])
    rpy = ", ".join(f"{float(a):.5f}" for a in v[3:])
    return f"[{xyz}, {rpy}]"


def update_robot_config_hand_eye(config_path: Path, xyzrpy: list[float], stamp: str, source: str) -> Path:
    """Set ``T_tcp_camera_xyzrpy`` of the robot config at ``config_path`` to ``xyzrpy`` (m, deg)
    (module doc); returns the backup's path. ``ConfigurationError`` naming the file when the key
    is not a one-line flow list at the top level or the result would not be a valid config."""
    from mmpa_bt.robot_config import RobotConfigError, load_robot_config

    path = Path(config_path)
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if _KEY.match(line.rstrip("\n"))]
    if len(hits) != 1:
        raise ConfigurationError(f"{path}: T_tcp_camera_xyzrpy: expected one top-level line 'T_tcp_camera_xyzrpy: [x, y, z, "
                                 f"roll, pitch, yaw]' to update, found {len(hits)}")
    i = hits[0]
    old = _KEY.match(lines[i].rstrip("\n")).group(1)
    start = i
    while start > 0 and _PREVIOUS.match(lines[start - 1]):   # an earlier calibration's comments
        start -= 1
    new_block = [f"{CALIBRATED_COMMENT} {stamp} by `mmpa calibrate hand-eye` ({source})\n",
                 f"# previous T_tcp_camera_xyzrpy: {old}\n",
                 f"T_tcp_camera_xyzrpy: {format_xyzrpy(xyzrpy)}\n"]
    new_text = "".join(lines[:start] + new_block + lines[i + 1:])
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.check.", suffix=".yaml", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new_text)
        try:
            load_robot_config(tmp)
        except RobotConfigError as exc:
            raise ConfigurationError(f"{path}: the updated config would be invalid: {exc}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    safe_stamp = re.sub(r"[^0-9A-Za-z]", "", stamp)
    backup = path.with_name(f"{path.name}.bak-{safe_stamp}")
    k = 1
    while not create_exclusive(backup, text.encode("utf-8")):
        k += 1
        backup = path.with_name(f"{path.name}.bak-{safe_stamp}-{k}")
    atomic_write(path, new_text.encode("utf-8"))
    return backup
