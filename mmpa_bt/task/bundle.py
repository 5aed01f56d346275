"""The taught-task bundle on disk (DESIGN.md §4): versioned, checksummed, written atomically.

A bundle is a directory ``<task>.bundle/`` holding
- ``bundle.yaml``: format version, robot id, arm model, creation time, ``T_map_mobile``
  (taught parking pose, map frame), the sampling pose (``q`` rad, ``T_base_tcp``),
  ``T_tcp_camera`` used at teaching, camera intrinsics, and the sha256 of every data file;
- ``reference.ply``: the taught coloured cloud in the camera frame (binary PLY, metres);
- ``path.csv``: one row per sample: ``t`` (s), ``T_base_tcp`` as x y z qx qy qz qw (m),
  joints q1..q6 (rad), and a tool event (empty, ``open``, ``close``);
- optionally ``reference_rgbd.npz``: the reference RGB-D frame (``color`` uint8 HxWx3,
  ``depth`` float32 HxW m, ``intrinsics`` fx fy cx cy width height), so that registration can
  use the image (listed in ``files`` with its sha256 like the others; older bundles lack it);
- optionally ``cache/``: derived data (the prepared registration reference,
  mmpa_bt.task.bundle_cache), keyed by the sha256 of the files it derives from, never
  listed in ``files``, rebuilt when missing or stale.

Writing goes to a temporary sibling directory that is renamed into place, so an
interrupted teach leaves the old bundle or the new one, never a half-written one.
Loading checks the version and every checksum and names the file and field that is wrong.
"""

from __future__ import annotations

import csv
import hashlib
import io
import os
import shutil
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from mmpa_bt.errors import TaughtDataError
from mmpa_bt.geometry import T_from_xyz_quat, as_rigid, xyz_quat_from_T
from mmpa_bt.path import TaughtPath
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

if TYPE_CHECKING:
    import open3d as o3d

FORMAT_VERSION = 1
MANIFEST = "bundle.yaml"
REFERENCE = "reference.ply"
REFERENCE_FRAME = "reference_rgbd.npz"
PATH = "path.csv"
CACHE_DIR = "cache"
PATH_COLUMNS = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "q1", "q2", "q3", "q4", "q5", "q6", "tool"]


class BundleError(TaughtDataError):
    """A bundle is missing, malformed or corrupted. The message names file and field."""


def _check_T(value: Any) -> list[list[float]]:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
    return as_rigid(T, "the matrix", tol=1e-5).tolist()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _SamplingPose(_Strict):
    q: list[float]
    T_base_tcp: list[list[float]]

    @field_validator("q")
    @classmethod
    def _six(cls, v: list[float]) -> list[float]:
        if len(v) != 6 or not all(np.isfinite(v)):
            raise ValueError("expected 6 finite joint angles (rad)")
        return v

    _T = field_validator("T_base_tcp")(_check_T)


class _Intrinsics(_Strict):
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class _FileEntry(_Strict):
    sha256: str


class _Manifest(_Strict):
    format_version: int
    task: str
    robot_id: str
    arm_model: str
    created: str
    T_map_mobile: list[list[float]]
    sampling_pose: _SamplingPose
    T_tcp_camera: list[list[float]]
    camera_intrinsics: _Intrinsics
    files: dict[str, _FileEntry]

    _T1 = field_validator("T_map_mobile")(_check_T)
    _T2 = field_validator("T_tcp_camera")(_check_T)


@dataclass
class Bundle:
    """A taught task in memory. Frames: ``T_map_mobile`` map; sampling pose and path in the
    taught arm-base frame B_0; ``reference`` in the camera frame at the sampling pose."""

    task: str
    robot_id: str
    arm_model: str
    created: str
    T_map_mobile: np.ndarray
    sampling_q: np.ndarray
    T_base_tcp_sampling: np.ndarray
    T_tcp_camera: np.ndarray
    intrinsics: Intrinsics
    reference: o3d.geometry.PointCloud
    path: TaughtPath
    #: the RGB-D frame the reference was made from (None in bundles without reference_rgbd.npz)
    reference_frame: RGBDFrame | None = None
    #: the directory it was loaded from (None when built in memory); home of ``cache/``
    source_dir: Path | None = None
    #: sha256 per data file as listed in the manifest (filled by load_bundle)
    file_sha256: dict[str, str] | None = None

    @property
    def T_base_camera_sampling(self) -> np.ndarray:
        """The taught camera pose in the taught arm-base frame (``T_base_camera_0``)."""
        return self.T_base_tcp_sampling @ self.T_tcp_camera


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


# ---------------------------------------------------------------- path.csv

def path_to_csv(path: TaughtPath) -> str:
    """Serialise a taught path to the CSV text of ``path.csv``."""
    if path.q is None:
        raise ValueError("a taught path needs joints q for every sample")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(PATH_COLUMNS)
    for i in range(len(path)):
        xyz, quat = xyz_quat_from_T(path.T_base_tcp[i])
        w.writerow([f"{path.t[i]:.6f}", *(f"{v:.9f}" for v in xyz), *(f"{v:.9f}" for v in quat),
                    *(f"{v:.9f}" for v in path.q[i]), path.events[i]])
    return buf.getvalue()


def path_from_csv(text: str, where: str = PATH) -> TaughtPath:
    """Parse ``path.csv`` text; errors name the file, line and column."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or rows[0] != PATH_COLUMNS:
        raise BundleError(f"{where}:1: header must be {','.join(PATH_COLUMNS)}")
    t, T, q, ev = [], [], [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(PATH_COLUMNS):
            raise BundleError(f"{where}:{lineno}: expected {len(PATH_COLUMNS)} columns, got {len(row)}")
        try:
            vals = [float(v) for v in row[:14]]
        except ValueError as exc:
            raise BundleError(f"{where}:{lineno}: {exc}") from None
        if not np.all(np.isfinite(vals)):
            raise BundleError(f"{where}:{lineno}: non-finite value")
        quat = np.asarray(vals[4:8])
        n = np.linalg.norm(quat)
        if abs(n - 1.0) > 1e-3:
            raise BundleError(f"{where}:{lineno}: column qx..qw: quaternion norm {n:.4f} is not 1")
        t.append(vals[0])
        T.append(T_from_xyz_quat(vals[1:4], quat / n))
        q.append(vals[8:14])
        ev.append(row[14])
    if not t:
        raise BundleError(f"{where}: no samples")
    try:
        return TaughtPath(t=np.array(t), T_base_tcp=np.array(T), q=np.array(q), events=ev)
    except ValueError as exc:
        raise BundleError(f"{where}: {exc}") from None


# ---------------------------------------------------------------- loading

def _read_manifest(bundle_dir: Path) -> _Manifest:
    mpath = bundle_dir / MANIFEST
    if not bundle_dir.is_dir():
        raise BundleError(f"{bundle_dir}: bundle directory not found")
    if not mpath.is_file():
        raise BundleError(f"{mpath}: missing")
    try:
        raw = yaml.safe_load(mpath.read_text())
    except yaml.YAMLError as exc:
        raise BundleError(f"{mpath}: not valid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise BundleError(f"{mpath}: expected a mapping at the top level")
    version = raw.get("format_version")
    if version != FORMAT_VERSION:
        raise BundleError(f"{mpath}: format_version: expected {FORMAT_VERSION}, got {version!r}")
    try:
        return _Manifest.model_validate(raw)
    except ValidationError as exc:
        lines = [f"{mpath}: {'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in exc.errors()]
        raise BundleError("\n".join(lines)) from None


def verify_bundle(bundle_dir: str | os.PathLike[str]) -> list[str]:
    """Check manifest, checksums and the path file without loading the cloud (no open3d).

    Returns one problem per line (file and field named); empty when the bundle is sound.
    """
    bundle_dir = Path(bundle_dir)
    try:
        manifest = _read_manifest(bundle_dir)
    except BundleError as exc:
        return str(exc).splitlines()
    problems = []
    for required in (REFERENCE, PATH):
        if required not in manifest.files:
            problems.append(f"{bundle_dir / MANIFEST}: files: {required} is not listed")
    for name, entry in manifest.files.items():
        fpath = bundle_dir / name
        if not fpath.is_file():
            problems.append(f"{fpath}: missing (listed in {MANIFEST} files)")
        elif sha256_file(fpath) != entry.sha256:
            problems.append(f"{fpath}: sha256 does not match {MANIFEST} files.{name}.sha256 (file corrupted or edited)")
    if not problems:
        try:
            path_from_csv((bundle_dir / PATH).read_text(), where=str(bundle_dir / PATH))
        except BundleError as exc:
            problems.append(str(exc))
    return problems


def load_bundle(bundle_dir: str | os.PathLike[str]) -> Bundle:
    """Load and verify a bundle; raises ``BundleError`` naming the file and field."""
    bundle_dir = Path(bundle_dir)
    problems = verify_bundle(bundle_dir)
    if problems:
        raise BundleError("\n".join(problems))
    import open3d as o3d

    m = _read_manifest(bundle_dir)
    ref_path = bundle_dir / REFERENCE
    reference = o3d.io.read_point_cloud(str(ref_path), format="ply")
    if not reference.has_points():
        raise BundleError(f"{ref_path}: no points")
    path = path_from_csv((bundle_dir / PATH).read_text(), where=str(bundle_dir / PATH))
    frame = None
    if REFERENCE_FRAME in m.files:
        frame = read_reference_frame(bundle_dir / REFERENCE_FRAME)
    return Bundle(
        task=m.task, robot_id=m.robot_id, arm_model=m.arm_model, created=m.created,
        T_map_mobile=np.asarray(m.T_map_mobile), sampling_q=np.asarray(m.sampling_pose.q),
        T_base_tcp_sampling=np.asarray(m.sampling_pose.T_base_tcp),
        T_tcp_camera=np.asarray(m.T_tcp_camera),
        intrinsics=Intrinsics(**m.camera_intrinsics.model_dump()),
        reference=reference, path=path, reference_frame=frame, source_dir=bundle_dir.resolve(),
        file_sha256={name: entry.sha256 for name, entry in m.files.items()},
    )


def write_reference_frame(frame: RGBDFrame, path: Path) -> None:
    """Write the reference RGB-D frame as ``reference_rgbd.npz`` (uncompressed arrays)."""
    frame.validate()
    K = frame.intrinsics
    with open(path, "wb") as f:
        np.savez(f, color=frame.color, depth=frame.depth,
                 intrinsics=np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], dtype=np.float64))


def read_reference_frame(path: Path) -> RGBDFrame:
    """Read ``reference_rgbd.npz``; ``BundleError`` naming the file and field when malformed."""
    try:
        with np.load(path, allow_pickle=False) as z:
            color, depth, k = z["color"], z["depth"], z["intrinsics"]
    except (OSError, ValueError, KeyError) as exc:
        raise BundleError(f"{path}: not a reference frame: {exc}") from None
    if k.shape != (6,):
        raise BundleError(f"{path}: intrinsics: expected 6 numbers fx fy cx cy width height, got shape {k.shape}")
    frame = RGBDFrame(color=color, depth=depth, intrinsics=Intrinsics(fx=float(k[0]), fy=float(k[1]), cx=float(k[2]),
                                                                    cy=float(k[3]), width=int(k[4]), height=int(k[5])))
    try:
        frame.validate()
    except ValueError as exc:
        raise BundleError(f"{path}: {exc}") from None
    return frame


# ---------------------------------------------------------------- saving

def save_bundle(bundle: Bundle, bundle_dir: str | os.PathLike[str]) -> Path:
    """Write ``bundle`` to ``bundle_dir`` atomically (temporary sibling, then rename)."""
    import open3d as o3d

    bundle_dir = Path(bundle_dir).resolve()
    bundle_dir.parent.mkdir(parents=True, exist_ok=True)
    if not bundle.reference.has_points():
        raise ValueError("bundle reference cloud is empty")
    tmp = Path(tempfile.mkdtemp(prefix=f".{bundle_dir.name}.tmp-", dir=bundle_dir.parent))
    os.chmod(tmp, 0o755)
    try:
        ref_path = tmp / REFERENCE
        if not o3d.io.write_point_cloud(str(ref_path), bundle.reference, write_ascii=False):
            raise OSError(f"{ref_path}: open3d could not write the cloud")
        (tmp / PATH).write_text(path_to_csv(bundle.path))
        data_files = [REFERENCE, PATH]
        if bundle.reference_frame is not None:
            write_reference_frame(bundle.reference_frame, tmp / REFERENCE_FRAME)
            data_files.append(REFERENCE_FRAME)
        manifest = {
            "format_version": FORMAT_VERSION,
            "task": bundle.task,
            "robot_id": bundle.robot_id,
            "arm_model": bundle.arm_model,
            "created": bundle.created,
            "T_map_mobile": np.asarray(bundle.T_map_mobile).tolist(),
            "sampling_pose": {"q": np.asarray(bundle.sampling_q, dtype=float).tolist(),
                              "T_base_tcp": np.asarray(bundle.T_base_tcp_sampling).tolist()},
            "T_tcp_camera": np.asarray(bundle.T_tcp_camera).tolist(),
            "camera_intrinsics": bundle.intrinsics.to_dict(),
            "files": {name: {"sha256": sha256_file(tmp / name)} for name in data_files},
        }
        _Manifest.model_validate(manifest)  # never write a bundle we could not load
        (tmp / MANIFEST).write_text(yaml.safe_dump(manifest, sort_keys=False))
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        old = None
        if bundle_dir.exists():
            old = bundle_dir.with_name(f".{bundle_dir.name}.old-{os.getpid()}")
            os.rename(bundle_dir, old)
        os.rename(tmp, bundle_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return bundle_dir
