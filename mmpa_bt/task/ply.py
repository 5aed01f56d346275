"""The reference cloud file ``reference.ply``: a strict binary PLY reader and its writer.

Open3D's reader pads a truncated file with zeros and only warns, so a cut file whose sha256
was recomputed would load as a cloud of which part is (0, 0, 0). This reader accepts only
what a bundle holds and checks the content completely:

- header: ``ply``, ``format binary_little_endian 1.0``, one ``element vertex N`` (N >= 1),
  scalar properties ``x y z`` (float or double), optionally ``nx ny nz`` (float or double)
  and ``red green blue`` (uchar, or float/double in [0, 1]); comments allowed;
- size: the file is exactly the header plus N records (no truncation, nothing after);
- values: every coordinate and normal finite; colours in range; no zero-filled block
  (``zero_block_size(N)`` or more points exactly at (0, 0, 0), which a camera-frame cloud
  never has and a truncated or crashed write leaves).

Points are in the camera frame (metres); colours are RGB in [0, 1]. Errors are
:class:`PlyError` (a ``ValueError``) with a message that names the field; the caller adds
the file name. numpy only (no Open3D), so ``mmpa validate`` can check a bundle cheaply.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PlyError", "PlyCloud", "parse_ply", "format_ply", "zero_block_size", "MAX_HEADER_BYTES", "MAX_VERTICES"]

MAX_HEADER_BYTES = 64 * 1024
MAX_VERTICES = 50_000_000
_MAGIC = b"ply\n"
_END = b"end_header\n"
_FORMAT = "binary_little_endian 1.0"
_TYPES: dict[str, str] = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
    "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}
_GROUPS = {"point": ("x", "y", "z"), "normal": ("nx", "ny", "nz"), "colour": ("red", "green", "blue")}
_FLOATS = {"<f4", "<f8"}


class PlyError(ValueError):
    """``reference.ply`` is not a complete, sound cloud of the bundle format."""


@dataclass(frozen=True)
class PlyCloud:
    """A parsed cloud: ``points`` (N, 3) m, ``colors`` (N, 3) in [0, 1] or None, ``normals`` (N, 3) or None."""

    points: np.ndarray
    colors: np.ndarray | None
    normals: np.ndarray | None


def zero_block_size(n: int) -> int:
    """How many points exactly at (0, 0, 0) make a cloud of ``n`` points a zero-filled one:
    1 % of the points, at most 100, at least 1."""
    return max(1, min(100, math.ceil(n / 100)))


def _header(data: bytes) -> tuple[int, int, list[tuple[str, str]]]:
    """(header length in bytes, vertex count, [(property, numpy dtype)]) of a PLY file."""
    if not data.startswith(_MAGIC):
        raise PlyError("not a PLY file (it must begin with 'ply' and a newline)")
    end = data.find(_END, 0, MAX_HEADER_BYTES)
    if end < 0:
        raise PlyError(f"header: no 'end_header' line in the first {MAX_HEADER_BYTES} bytes")
    try:
        lines = data[len(_MAGIC):end].decode("ascii").split("\n")[:-1]
    except UnicodeDecodeError:
        raise PlyError("header: not ASCII text") from None
    fmt, count, props = None, None, []
    for lineno, line in enumerate(lines, start=2):
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        where = f"header line {lineno}"
        if words[0] == "format":
            if " ".join(words[1:]) != _FORMAT or fmt is not None:
                raise PlyError(f"{where}: format must be '{_FORMAT}' (once), got {line[:60]!r}")
            fmt = _FORMAT
        elif words[0] == "element":
            if len(words) != 3 or words[1] != "vertex" or count is not None:
                raise PlyError(f"{where}: a reference cloud has one 'element vertex N', got {line[:60]!r}")
            if not (words[2].isdigit() and len(words[2]) <= 9 and 1 <= int(words[2]) <= MAX_VERTICES):
                raise PlyError(f"{where}: vertex count must be 1..{MAX_VERTICES}, got {words[2][:20]!r}")
            count = int(words[2])
        elif words[0] == "property":
            if count is None:
                raise PlyError(f"{where}: property before 'element vertex'")
            if len(words) != 3 or words[1] not in _TYPES:
                raise PlyError(f"{where}: expected 'property <scalar type> <name>', got {line[:60]!r}")
            if any(name == words[2] for name, _ in props):
                raise PlyError(f"{where}: property '{words[2]}' given twice")
            props.append((words[2], _TYPES[words[1]]))
        else:
            raise PlyError(f"{where}: unexpected header line {line[:60]!r}")
    if fmt is None:
        raise PlyError(f"header: no 'format {_FORMAT}' line")
    if count is None:
        raise PlyError("header: no 'element vertex N' line")
    return end + len(_END), count, props


def _groups(props: list[tuple[str, str]]) -> dict[str, bool]:
    """Which property groups are present; PlyError for unknown or incomplete ones."""
    names = {name for name, _ in props}
    known = {n for group in _GROUPS.values() for n in group}
    unknown = sorted(names - known)
    if unknown:
        raise PlyError(f"header: unexpected vertex property '{unknown[0]}' (a reference holds "
                       "x y z, optionally nx ny nz and red green blue)")
    present = {}
    for group, members in _GROUPS.items():
        have = [m for m in members if m in names]
        if have and len(have) != 3:
            raise PlyError(f"header: {group} properties need all of {' '.join(members)}, got {' '.join(have)}")
        present[group] = bool(have)
    if not present["point"]:
        raise PlyError("header: the vertex properties x y z are missing")
    types = dict(props)
    for group in ("point", "normal"):
        for m in _GROUPS[group] if present[group] else ():
            if types[m] not in _FLOATS:
                raise PlyError(f"header: property '{m}' must be float or double")
    if present["colour"] and len({types[m] for m in _GROUPS["colour"]}) != 1 or \
            present["colour"] and types["red"] not in _FLOATS | {"u1"}:
        raise PlyError("header: colours red green blue must all be uchar, or all float/double in [0, 1]")
    return present


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def parse_ply(data: bytes) -> PlyCloud:
    """Parse and check the bytes of ``reference.ply`` (module docstring); PlyError when unsound."""
    start, n, props = _header(data)
    present = _groups(props)
    dtype = np.dtype([(name, t) for name, t in props])
    expected = n * dtype.itemsize
    held = len(data) - start
    if held < expected:
        raise PlyError(f"truncated: the header announces {n} vertices ({expected} bytes), the file holds "
                       f"{held} bytes ({held // dtype.itemsize} complete vertices)")
    if held > expected:
        raise PlyError(f"{held - expected} bytes after the last of the {n} vertices the header announces")
    rec = np.frombuffer(data, dtype=dtype, count=n, offset=start)
    points = np.stack([rec[c].astype(np.float64) for c in _GROUPS["point"]], axis=1)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        raise PlyError(f"vertex {_first_bad(bad)}: non-finite coordinate ({int(bad.sum())} such vertices)")
    zero = ~points.any(axis=1)
    if int(zero.sum()) >= zero_block_size(n):
        raise PlyError(f"{int(zero.sum())} of {n} points are exactly (0, 0, 0) (first: vertex {_first_bad(zero)}): "
                       "a zero-filled block, as a truncated or interrupted write leaves")
    normals = None
    if present["normal"]:
        normals = np.stack([rec[c].astype(np.float64) for c in _GROUPS["normal"]], axis=1)
        bad = ~np.isfinite(normals).all(axis=1)
        if bad.any():
            raise PlyError(f"vertex {_first_bad(bad)}: non-finite normal")
    colors = None
    if present["colour"]:
        raw = np.stack([rec[c] for c in _GROUPS["colour"]], axis=1)
        if raw.dtype == np.uint8:
            colors = raw.astype(np.float64) / 255.0
        else:
            colors = raw.astype(np.float64)
            bad = ~(np.isfinite(colors) & (colors >= 0.0) & (colors <= 1.0)).all(axis=1)
            if bad.any():
                raise PlyError(f"vertex {_first_bad(bad)}: colour outside [0, 1]")
    return PlyCloud(points=points, colors=colors, normals=normals)


def format_ply(points: np.ndarray, colors: np.ndarray | None = None, normals: np.ndarray | None = None) -> bytes:
    """The bytes of a binary PLY cloud: double x y z [nx ny nz], uchar red green blue (the layout Open3D
    writes and reads). ``colors`` in [0, 1] are rounded to 8 bits. ValueError for mismatched shapes."""
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    if points.shape != (n, 3) or n == 0:
        raise ValueError(f"points: expected (N>=1, 3), got {points.shape}")
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    columns: dict[str, np.ndarray] = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != (n, 3):
            raise ValueError(f"normals: expected ({n}, 3), got {normals.shape}")
        fields += [("nx", "<f8"), ("ny", "<f8"), ("nz", "<f8")]
        columns.update(nx=normals[:, 0], ny=normals[:, 1], nz=normals[:, 2])
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float64)
        if colors.shape != (n, 3):
            raise ValueError(f"colors: expected ({n}, 3), got {colors.shape}")
        rgb = np.round(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.uint8)
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns.update(red=rgb[:, 0], green=rgb[:, 1], blue=rgb[:, 2])
    rec = np.empty(n, dtype=np.dtype(fields))
    for name, col in columns.items():
        rec[name] = col
    names = {"<f8": "double", "u1": "uchar"}
    header = ["ply", f"format {_FORMAT}", "comment mmpa-bt reference cloud (camera frame, metres)",
              f"element vertex {n}", *(f"property {names[t]} {name}" for name, t in fields), "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + rec.tobytes()
