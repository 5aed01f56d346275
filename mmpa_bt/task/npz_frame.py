"""The reference RGB-D frame file ``reference_rgbd.npz``: a strict reader and its writer.

The file is an uncompressed numpy ``.npz`` (a zip of ``.npy`` arrays) holding exactly
``color`` (uint8 H x W x 3), ``depth`` (float32 H x W, metres, 0 where there is no reading)
and ``intrinsics`` (float64: fx fy cx cy width height, pixels). The reader never unpickles,
reads no more than each array's header announces (checked against the zip's sizes first,
so a forged header cannot make it allocate), lets the zip's CRC catch flipped bits, and
checks the content: shapes and dtypes, width/height equal to the image size, positive focal
lengths, finite non-negative depth. Every failure of the zip or npy layers is a
:class:`FrameFileError` (a ``ValueError``) naming the array; the caller adds the file name.
"""

from __future__ import annotations

import io
import math
import struct
import zipfile
import zlib

import numpy as np

from mmpa_bt.rgbd import Intrinsics, RGBDFrame

__all__ = ["FrameFileError", "parse_frame_npz", "format_frame_npz", "MAX_SIDE_PX"]

MAX_SIDE_PX = 16384
_ARRAYS = ("color", "depth", "intrinsics")
#: what the zip and npy layers raise on malformed input (zipfile, zlib, numpy.lib.format)
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError, KeyError,
               NotImplementedError, RuntimeError, zlib.error, struct.error, OverflowError, TypeError,
               SyntaxError, UnicodeDecodeError)


class FrameFileError(ValueError):
    """``reference_rgbd.npz`` is not a complete, sound reference frame."""


def _read_array(zf: zipfile.ZipFile, name: str) -> np.ndarray:
    try:
        info = zf.getinfo(f"{name}.npy")
    except KeyError:
        raise FrameFileError(f"{name}: array missing") from None
    with zf.open(info) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(f, max_header_size=4096)
        elif version == (2, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(f, max_header_size=4096)
        else:
            raise FrameFileError(f"{name}: unsupported .npy format version {version}")
        if dtype.hasobject or dtype.fields is not None or dtype.subdtype is not None:
            raise FrameFileError(f"{name}: dtype {dtype} is not a plain numeric type")
        if not all(isinstance(s, int) and 0 <= s <= MAX_SIDE_PX for s in shape) or len(shape) > 3:
            raise FrameFileError(f"{name}: implausible shape {shape}")
        nbytes = math.prod(shape) * dtype.itemsize
        if nbytes > info.file_size:
            raise FrameFileError(f"{name}: truncated: its header announces {shape} {dtype} ({nbytes} bytes), "
                                 f"the archive holds {info.file_size} bytes")
        raw = f.read(nbytes + 1)        # reading to the end makes zipfile check the CRC
        if len(raw) != nbytes:
            raise FrameFileError(f"{name}: {len(raw)} bytes of array data, its header announces {nbytes}")
    return np.frombuffer(raw, dtype=dtype).reshape(shape, order="F" if fortran else "C")


def _arrays(data: bytes) -> dict[str, np.ndarray]:
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            names = zf.namelist()
            extra = sorted(set(names) - {f"{a}.npy" for a in _ARRAYS})
            if extra:
                raise FrameFileError(f"unexpected member {extra[0][:60]!r} (a reference frame holds "
                                     f"{', '.join(_ARRAYS)})")
            return {name: _read_array(zf, name) for name in _ARRAYS}
    except FrameFileError:
        raise
    except _ZIP_ERRORS as exc:
        raise FrameFileError(f"not a readable .npz archive: {type(exc).__name__}: {exc}") from None


def parse_frame_npz(data: bytes) -> RGBDFrame:
    """Parse and check the bytes of ``reference_rgbd.npz`` (module docstring); FrameFileError when unsound."""
    a = _arrays(data)
    color, depth, k = a["color"], a["depth"], a["intrinsics"]
    if k.dtype != np.float64 or k.shape != (6,):
        raise FrameFileError(f"intrinsics: expected 6 float64 numbers fx fy cx cy width height, got {k.dtype} {k.shape}")
    if not np.all(np.isfinite(k)):
        raise FrameFileError("intrinsics: non-finite value")
    fx, fy, cx, cy, w, h = (float(v) for v in k)
    if not (fx > 0 and fy > 0):
        raise FrameFileError(f"intrinsics: focal lengths must be positive, got fx {fx:g} fy {fy:g}")
    if w != int(w) or h != int(h) or not (1 <= w <= MAX_SIDE_PX and 1 <= h <= MAX_SIDE_PX):
        raise FrameFileError(f"intrinsics: width and height must be whole pixel counts, got {w:g} x {h:g}")
    H, W = int(h), int(w)
    if color.dtype != np.uint8 or color.shape != (H, W, 3):
        raise FrameFileError(f"color: expected uint8 {H}x{W}x3, got {color.dtype} {color.shape}")
    if depth.dtype != np.float32 or depth.shape != (H, W):
        raise FrameFileError(f"depth: expected float32 {H}x{W}, got {depth.dtype} {depth.shape}")
    bad = ~(np.isfinite(depth) & (depth >= 0))
    if bad.any():
        v, u = np.argwhere(bad)[0]
        raise FrameFileError(f"depth: {int(bad.sum())} readings are NaN, infinite or negative (first at row {v}, "
                             f"column {u}); no reading is 0")
    return RGBDFrame(color=np.array(color), depth=np.array(depth),
                     intrinsics=Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=W, height=H))


def format_frame_npz(frame: RGBDFrame) -> bytes:
    """The bytes of ``reference_rgbd.npz`` for ``frame`` (uncompressed arrays)."""
    frame.validate()
    K = frame.intrinsics
    buf = io.BytesIO()
    np.savez(buf, color=frame.color, depth=frame.depth,
             intrinsics=np.array([K.fx, K.fy, K.cx, K.cy, K.width, K.height], dtype=np.float64))
    return buf.getvalue()
