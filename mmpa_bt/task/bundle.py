"""The taught-task bundle on disk (DESIGN.md §4): versioned, checksummed, content-checked, written atomically.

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

Loading trusts nothing it has not checked, and a matching checksum proves only that the
manifest and the file agree: ``files`` names must be plain names of the known data files
(no ``/``, ``..``, absolute paths; a symbolic link is refused), every file is a regular file
under a size cap, and its content is parsed completely: the PLY to its last byte with no
NaN and no zero-filled block (``mmpa_bt.task.ply``), the NPZ without unpickling and with
shapes, dtypes and finite depth checked (``mmpa_bt.task.npz_frame``), every path row, and
the manifest with bounded YAML (``mmpa_bt.task.safe_yaml``). Every problem is a
``BundleError`` line naming the file and the field.

Writing goes to a temporary sibling that is fsynced and swapped into place
(``mmpa_bt.task.bundle_swap``): a complete bundle is at the task's path at every instant
where the system can exchange two names atomically (Linux), otherwise after the recovery
that the next load or save runs. An interrupted teach leaves the old bundle or the new one.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import os
import re
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from mmpa_bt.errors import TaughtDataError
from mmpa_bt.geometry import T_from_xyz_quat, as_rigid, xyz_quat_from_T
from mmpa_bt.path import TaughtPath
from mmpa_bt.rgbd import Intrinsics, RGBDFrame
from mmpa_bt.task import atomic, bundle_swap
from mmpa_bt.task.npz_frame import MAX_SIDE_PX, FrameFileError, format_frame_npz, parse_frame_npz
from mmpa_bt.task.ply import PlyCloud, PlyError, format_ply, parse_ply
from mmpa_bt.task.safe_yaml import error_position, load_limited

if TYPE_CHECKING:
    import open3d as o3d

FORMAT_VERSION = 1
MANIFEST = "bundle.yaml"
REFERENCE = "reference.ply"
REFERENCE_FRAME = "reference_rgbd.npz"
PATH = "path.csv"
CACHE_DIR = "cache"
PATH_COLUMNS = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "q1", "q2", "q3", "q4", "q5", "q6", "tool"]
#: the data files a version-1 bundle may list, and the most bytes each may have
DATA_FILES: dict[str, int] = {REFERENCE: 512 * 2**20, PATH: 64 * 2**20, REFERENCE_FRAME: 512 * 2**20}
REQUIRED_FILES = (REFERENCE, PATH)
MAX_MANIFEST_BYTES = 2**20
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


class BundleError(TaughtDataError):
    """A bundle is missing, malformed or corrupted. The message names file and field."""


def _check_T(value: Any) -> list[list[float]]:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
    with np.errstate(all="ignore"):           # 1e308 entries overflow in the check, and fail it
        return as_rigid(T, "the matrix", tol=1e-5).tolist()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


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
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float
    width: int = Field(ge=1, le=MAX_SIDE_PX)
    height: int = Field(ge=1, le=MAX_SIDE_PX)


class _FileEntry(_Strict):
    sha256: str

    @field_validator("sha256")
    @classmethod
    def _hex(cls, v: str) -> str:
        if not _SHA256_RE.match(v):
            raise ValueError("expected 64 lowercase hexadecimal digits")
        return v


def plain_name_problem(name: str) -> str | None:
    """Why ``name`` is not a plain file name inside a bundle directory (None: it is)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name:
        return "must be a plain file name inside the bundle (no '/', '..' or absolute path)"
    if name not in DATA_FILES:
        return f"is not a data file of a version-{FORMAT_VERSION} bundle (known: {', '.join(DATA_FILES)})"
    return None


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

    @field_validator("files", mode="before")
    @classmethod
    def _plain_names(cls, v: Any) -> Any:
        if isinstance(v, dict):
            for name in v:
                why = plain_name_problem(name) if isinstance(name, str) else "must be a file name"
                if why:
                    raise ValueError(f"{str(name)[:80]!r} {why}")
        return v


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
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as exc:     # an over-long field, a stray quote
        raise BundleError(f"{where}: not valid CSV: {exc}") from None
    if not rows or rows[0] != PATH_COLUMNS:
        raise BundleError(f"{where}:1: header must be {','.join(PATH_COLUMNS)}")
    t, T, q, ev = [], [], [], []
    for lineno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(PATH_COLUMNS):
            raise BundleError(f"{where}:{lineno}: expected {len(PATH_COLUMNS)} columns, got {len(row)}")
        vals = []
        for col, v in enumerate(row[:14]):
            try:
                vals.append(float(v))
            except ValueError:
                raise BundleError(f"{where}:{lineno}: column {PATH_COLUMNS[col]}: not a number: {v[:40]!r}") from None
        if not np.all(np.isfinite(vals)):
            raise BundleError(f"{where}:{lineno}: non-finite value")
        quat = np.asarray(vals[4:8])
        with np.errstate(all="ignore"):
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
        raise BundleError(f"{where}: {str(exc)[:200]}") from None


# ---------------------------------------------------------------- reading and checking

@dataclass
class _Inspection:
    """What reading a bundle directory found: the parsed parts (None where unsound) and the problems."""

    manifest: _Manifest | None = None
    cloud: PlyCloud | None = None
    path: TaughtPath | None = None
    frame: RGBDFrame | None = None
    problems: list[str] = field(default_factory=list)


def _read_member(dir_fd: int, bundle_dir: Path, name: str, limit: int) -> bytes:
    """The bytes of the regular file ``name`` of the opened bundle directory; BundleError otherwise.

    Opened relative to the directory (one consistent directory even if it is renamed meanwhile)
    and never through a symbolic link."""
    where = bundle_dir / name
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK, dir_fd=dir_fd)
    except FileNotFoundError:
        raise BundleError(f"{where}: missing" + ("" if name == MANIFEST else f" (listed in {MANIFEST} files)")) from None
    except OSError as exc:
        if os.path.islink(where):
            raise BundleError(f"{where}: is a symbolic link: bundle files must be regular files inside the bundle") from None
        raise BundleError(f"{where}: cannot be read: {exc.strerror}") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not (st.st_mode & 0o170000 == 0o100000):
            raise BundleError(f"{where}: not a regular file")
        if st.st_size > limit:
            raise BundleError(f"{where}: {st.st_size} bytes, over the {limit} byte limit of a bundle file")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise BundleError(f"{where}: over the {limit} byte limit of a bundle file")
    return data


def _parse_manifest(data: bytes, mpath: Path) -> _Manifest:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BundleError(f"{mpath}: not UTF-8 text (byte {exc.start})") from None
    try:
        raw = load_limited(text)
    except yaml.YAMLError as exc:
        where = error_position(exc, text)
        at = f":{where[0]}:{where[1]}" if where else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise BundleError(_one_line(f"{mpath}{at}: not valid YAML: {problem}")) from None
    if not isinstance(raw, dict):
        raise BundleError(f"{mpath}: expected a mapping at the top level")
    version = raw.get("format_version")
    if version != FORMAT_VERSION or type(version) is not int:
        raise BundleError(f"{mpath}: format_version: expected {FORMAT_VERSION}, got {str(version)[:40]!r}")
    try:
        return _Manifest.model_validate(raw)
    except ValidationError as exc:
        lines = []
        for e in exc.errors():
            loc = ".".join(str(p)[:80] for p in e["loc"])
            lines.append(_one_line(f"{mpath}: {loc}: {e['msg'].removeprefix('Value error, ')}"))
        raise BundleError("\n".join(lines)) from None


def _parse_member(name: str, data: bytes, where: Path, inspection: _Inspection) -> None:
    """Parse one data file's content into ``inspection``; BundleError naming the file and field."""
    try:
        if name == REFERENCE:
            inspection.cloud = parse_ply(data)
        elif name == REFERENCE_FRAME:
            inspection.frame = parse_frame_npz(data)
        elif name == PATH:
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError as exc:
                raise BundleError(f"{where}: not UTF-8 text (byte {exc.start})") from None
            inspection.path = path_from_csv(text, where=str(where))
    except (PlyError, FrameFileError) as exc:
        raise BundleError(f"{where}: {exc}") from None


def _inspect(bundle_dir: Path) -> _Inspection:
    """Read and check everything in ``bundle_dir`` (no recovery, no lock: the callers' part)."""
    out = _Inspection()
    mpath = bundle_dir / MANIFEST
    try:
        dir_fd = os.open(bundle_dir, os.O_RDONLY | os.O_DIRECTORY)
    except FileNotFoundError:
        out.problems.append(f"{bundle_dir}: bundle directory not found")
        return out
    except OSError as exc:
        out.problems.append(f"{bundle_dir}: not a readable bundle directory: {exc.strerror}")
        return out
    try:
        try:
            out.manifest = _parse_manifest(_read_member(dir_fd, bundle_dir, MANIFEST, MAX_MANIFEST_BYTES), mpath)
        except BundleError as exc:
            out.problems.extend(str(exc).split("\n"))
            return out
        files = out.manifest.files
        for required in REQUIRED_FILES:
            if required not in files:
                out.problems.append(f"{mpath}: files: {required} is not listed")
        for name, entry in files.items():
            where = bundle_dir / name
            try:
                data = _read_member(dir_fd, bundle_dir, name, DATA_FILES[name])
                if hashlib.sha256(data).hexdigest() != entry.sha256:
                    raise BundleError(f"{where}: sha256 does not match {MANIFEST} files.{name}.sha256 "
                                      "(file corrupted or edited)")
                _parse_member(name, data, where, out)
            except BundleError as exc:
                out.problems.extend(str(exc).split("\n"))
        K = out.manifest.camera_intrinsics
        if out.frame is not None and (out.frame.intrinsics.width, out.frame.intrinsics.height) != (K.width, K.height):
            out.problems.append(f"{bundle_dir / REFERENCE_FRAME}: intrinsics: image {out.frame.intrinsics.width}x"
                                f"{out.frame.intrinsics.height} differs from {MANIFEST} camera_intrinsics "
                                f"{K.width}x{K.height}")
    finally:
        os.close(dir_fd)
    return out


_ONE_LINE = {c: f"\\x{c:02x}" if c < 256 else f"\\u{c:04x}" for c in [*range(32), 127, 0x85, 0x2028, 0x2029]}


def _one_line(problem: str) -> str:
    """A problem as one line, whatever the file contained (names and keys are echoed)."""
    return problem.translate(_ONE_LINE)


def _is_complete(bundle_dir: Path) -> bool:
    return not _inspect(bundle_dir).problems


def recover_bundle(bundle_dir: str | os.PathLike[str]) -> str:
    """Repair what an interrupted save left (``bundle_swap.recover``): when ``bundle_dir`` is missing
    and a complete copy of it was left beside it, move that back. Returns what was done ('' if
    nothing); BundleError when a complete copy exists but cannot be moved back."""
    bundle_dir = Path(bundle_dir)
    try:
        return str(bundle_swap.recover(bundle_dir, _is_complete))
    except OSError as exc:
        raise BundleError(f"{bundle_dir}: missing; a complete copy left by an interrupted save could not be "
                          f"moved back: {exc}") from None


def _checked(bundle_dir: Path) -> _Inspection:
    try:
        recovered = recover_bundle(bundle_dir)
    except BundleError as exc:
        return _Inspection(problems=[str(exc)])
    with bundle_swap.reading(bundle_dir):
        out = _inspect(bundle_dir)
    if recovered and out.problems:
        out.problems.append(f"{bundle_dir}: {recovered}")
    if not os.path.lexists(bundle_dir):
        out.problems.extend(f"{d}: left by an interrupted save, not a complete bundle (not restored)"
                            for d in bundle_swap.leftovers(bundle_dir))
    if not out.problems and out.manifest is not None and (out.cloud is None or out.path is None):
        out.problems.append(f"{bundle_dir / MANIFEST}: files: the reference cloud or the path is missing")
    out.problems = [_one_line(p) for p in out.problems]
    return out


def verify_bundle(bundle_dir: str | os.PathLike[str]) -> list[str]:
    """Check manifest, checksums and the content of every file (numpy only, no open3d).

    Returns one problem per line (file and field named); empty when the bundle is sound.
    Repairs an interrupted save first (``recover_bundle``).
    """
    return _checked(Path(bundle_dir)).problems


def load_bundle(bundle_dir: str | os.PathLike[str]) -> Bundle:
    """Load and verify a bundle; raises ``BundleError`` naming the file and field."""
    import open3d as o3d

    bundle_dir = Path(bundle_dir)
    got = _checked(bundle_dir)
    if got.problems:
        raise BundleError("\n".join(got.problems))
    m, cloud = got.manifest, got.cloud
    assert m is not None and cloud is not None and got.path is not None
    reference = o3d.geometry.PointCloud()
    reference.points = o3d.utility.Vector3dVector(cloud.points)
    if cloud.colors is not None:
        reference.colors = o3d.utility.Vector3dVector(cloud.colors)
    if cloud.normals is not None:
        reference.normals = o3d.utility.Vector3dVector(cloud.normals)
    return Bundle(
        task=m.task, robot_id=m.robot_id, arm_model=m.arm_model, created=m.created,
        T_map_mobile=np.asarray(m.T_map_mobile), sampling_q=np.asarray(m.sampling_pose.q),
        T_base_tcp_sampling=np.asarray(m.sampling_pose.T_base_tcp),
        T_tcp_camera=np.asarray(m.T_tcp_camera),
        intrinsics=Intrinsics(**m.camera_intrinsics.model_dump()),
        reference=reference, path=got.path, reference_frame=got.frame, source_dir=bundle_dir.resolve(),
        file_sha256={name: entry.sha256 for name, entry in m.files.items()},
    )


def write_reference_frame(frame: RGBDFrame, path: Path) -> None:
    """Write the reference RGB-D frame as ``reference_rgbd.npz`` (uncompressed arrays)."""
    with open(path, "wb") as f:
        f.write(format_frame_npz(frame))


def read_reference_frame(path: Path) -> RGBDFrame:
    """Read ``reference_rgbd.npz``; ``BundleError`` naming the file and field when malformed."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise BundleError(f"{path}: cannot be read: {exc.strerror}") from None
    try:
        return parse_frame_npz(data)
    except FrameFileError as exc:
        raise BundleError(f"{path}: {exc}") from None


# ---------------------------------------------------------------- saving

def _serialise(bundle: Bundle) -> dict[str, bytes]:
    """The bytes of every file of ``bundle``, manifest last; ValueError when the bundle is unsound."""
    ref = bundle.reference
    if ref is None or not ref.has_points():
        raise ValueError("bundle reference cloud is empty")
    files = {
        REFERENCE: format_ply(np.asarray(ref.points), np.asarray(ref.colors) if ref.has_colors() else None,
                              np.asarray(ref.normals) if ref.has_normals() else None),
        PATH: path_to_csv(bundle.path).encode(),
    }
    if bundle.reference_frame is not None:
        files[REFERENCE_FRAME] = format_frame_npz(bundle.reference_frame)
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
        "files": {name: {"sha256": hashlib.sha256(data).hexdigest()} for name, data in files.items()},
    }
    _Manifest.model_validate(manifest)  # never write a bundle we could not load
    files[MANIFEST] = yaml.safe_dump(manifest, sort_keys=False).encode()
    return files


def save_bundle(bundle: Bundle, bundle_dir: str | os.PathLike[str]) -> Path:
    """Write ``bundle`` to ``bundle_dir`` atomically and durably; returns the (absolute) directory.

    Every file is written to a fresh hidden sibling and fsynced, the sibling is read back and
    checked like a load, then swapped into place (``bundle_swap.install``); leftovers of an
    earlier interrupted save are repaired or removed first. ValueError (nothing written) for
    an unsound bundle; OSError when the disk fails, with the old bundle or the new one in place.
    """
    bundle_dir = Path(bundle_dir).resolve()
    bundle_dir.parent.mkdir(parents=True, exist_ok=True)
    files = _serialise(bundle)
    bundle_swap.recover(bundle_dir, _is_complete, clean=True)
    staged = bundle_swap.staging_dir(bundle_dir)
    with atomic.locked(staged, exclusive=True):        # marks it in use: no recovery touches it
        try:
            for name, data in files.items():
                atomic.write_new_file(staged / name, data)
            atomic.fsync_dir(staged)
            problems = _inspect(staged).problems
            if problems:
                raise BundleError("the bundle written does not read back:\n" + "\n".join(problems))
            bundle_swap.install(staged, bundle_dir)
        except BaseException:
            bundle_swap.abandon(staged, bundle_dir, _is_complete)
            raise
    with contextlib.suppress(OSError):                  # best effort: drop what earlier crashes left
        bundle_swap.recover(bundle_dir, _is_complete, clean=True)
    return bundle_dir
