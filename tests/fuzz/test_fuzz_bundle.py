"""Bundle files under attack (issue 12, part 4): whatever a bundle's files contain, ``verify_bundle``
returns problem lines that each name a file of the bundle, and ``load_bundle`` either returns the
bundle (exactly when there is no problem) or raises ``BundleError`` with those lines -- never
another exception.

A small valid bundle (``tests.fakes.fake_bundle.make_small_bundle``: no simulator) is the seed.
Each case mutates one of its files -- truncation, flipped bits, inserted, deleted or zeroed
bytes, header edits of the PLY, arrays of other dtypes, shapes and values in the NPZ, rows and
cells of the path, values and keys of the manifest -- and then, in most cases, recomputes the
file's sha256 in the manifest as a forger would, so that the content checks are what is tested.
"""

from __future__ import annotations

import hashlib
import io
import math
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from mmpa_bt.task.bundle import MANIFEST, PATH, REFERENCE, REFERENCE_FRAME, Bundle, BundleError, load_bundle, save_bundle, verify_bundle
from tests.fakes.fake_bundle import make_small_bundle

pytestmark = pytest.mark.fuzz

_counter = iter(range(10**9))


@pytest.fixture(scope="module")
def seed_files() -> Iterator[tuple[Path, dict[str, bytes]]]:
    with tempfile.TemporaryDirectory() as d:
        bundle_dir = save_bundle(make_small_bundle(points=200), Path(d) / "seed.bundle")
        files = {p.name: p.read_bytes() for p in bundle_dir.iterdir()}
        yield Path(d), files


def _check(root: Path, files: dict[str, bytes]) -> None:
    d = root / f"case{next(_counter)}.bundle"
    d.mkdir()
    try:
        for name, data in files.items():
            (d / name).write_bytes(data)
        problems = verify_bundle(d)
        assert isinstance(problems, list) and all(isinstance(p, str) for p in problems)
        for p in problems:
            assert p.startswith(str(d)) and "\n" not in p, p
        try:
            bundle = load_bundle(d)
        except BundleError as exc:
            assert problems and str(exc).splitlines() == problems
        else:
            assert not problems and isinstance(bundle, Bundle)
            assert np.isfinite(np.asarray(bundle.reference.points)).all()
    finally:
        shutil.rmtree(d)


def _resign(files: dict[str, bytes], name: str) -> dict[str, bytes]:
    """Recompute ``name``'s sha256 in the (seed's) manifest, as a forger would."""
    sha = hashlib.sha256(files[name]).hexdigest().encode()
    manifest, n = re.subn(rb"(\n  " + re.escape(name.encode()) + rb":\n    sha256: )[0-9a-f]{64}", rb"\g<1>" + sha,
                          files[MANIFEST])
    assert n == 1
    return {**files, MANIFEST: manifest}


# ------------------------------------------------------------------ byte-level mutations of any file

@st.composite
def _mutated_bytes(draw: st.DrawFn, data: bytes) -> bytes:
    out = bytearray(data)
    header_end = data.find(b"end_header\n") + 11 if data.startswith(b"ply") else min(len(data), 256)
    for _ in range(draw(st.integers(1, 4))):
        n = len(out)
        # half the edits land in the header, where the structure is
        hi = max(1, header_end if draw(st.booleans()) else n)
        i = draw(st.integers(0, max(0, min(hi, n) - 1)))
        op = draw(st.sampled_from(["truncate", "flip", "insert", "delete", "zero", "extend"]))
        if op == "truncate":
            del out[i:]
        elif op == "flip" and n:
            out[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            out[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del out[i:i + draw(st.integers(1, 64))]
        elif op == "zero":
            k = draw(st.integers(1, 4096))
            out[i:i + k] = bytes(len(out[i:i + k]))
        elif op == "extend":
            out += draw(st.binary(max_size=64))
    return bytes(out)


@given(st.data(), st.sampled_from([REFERENCE, REFERENCE_FRAME, PATH, MANIFEST]), st.integers(0, 9))
def test_mutated_bytes(seed_files, data: st.DataObject, name: str, resign: int) -> None:
    root, files = seed_files
    files = {**files, name: data.draw(_mutated_bytes(files[name]))}
    if name != MANIFEST and resign:                      # 9 in 10: the checksum is made to match
        files = _resign(files, name)
    _check(root, files)


# ------------------------------------------------------------------ structured mutations

_FLOATS = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, math.nan, math.inf, 1e308])
_JUNK = st.recursive(st.none() | st.booleans() | st.integers(-10**40, 10**40) | _FLOATS | st.text(max_size=10),
                     lambda inner: st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                     max_leaves=20)


def _paths(obj, prefix=()) -> list[tuple]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, prefix + (i,))
    return out


@given(st.data())
def test_mutated_manifest_values(seed_files, data: st.DataObject) -> None:
    root, files = seed_files
    m = yaml.load(files[MANIFEST], Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    for _ in range(data.draw(st.integers(1, 3))):
        where = data.draw(st.sampled_from(_paths(m)[1:]))
        parent = m
        for k in where[:-1]:
            parent = parent[k]
        if data.draw(st.booleans()):
            parent[where[-1]] = data.draw(_JUNK)
        elif isinstance(parent, dict):
            parent.pop(where[-1])
            if data.draw(st.booleans()):
                parent[data.draw(st.sampled_from(["../../x", "/etc/passwd", "a/b", "..", "notes.txt", "cache",
                                                  "path.csv", "extra"]))] = data.draw(_JUNK)
    text = yaml.dump(m, Dumper=getattr(yaml, "CSafeDumper", yaml.SafeDumper), sort_keys=False, allow_unicode=True)
    _check(root, {**files, MANIFEST: text.encode("utf-8", "surrogatepass")})


_DTYPES = st.sampled_from([np.uint8, np.int8, np.uint16, np.int32, np.float16, np.float32, np.float64, np.bool_,
                           np.complex64])


@given(st.data())
def test_mutated_frame_arrays(seed_files, data: st.DataObject) -> None:
    root, files = seed_files
    with np.load(io.BytesIO(files[REFERENCE_FRAME])) as z:
        arrays = {k: z[k] for k in z.files}
    for _ in range(data.draw(st.integers(1, 3))):
        _mutate_array(arrays, data)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    _check(root, _resign({**files, REFERENCE_FRAME: buf.getvalue()}, REFERENCE_FRAME))


def _mutate_array(arrays: dict[str, np.ndarray], data: st.DataObject) -> None:
    with np.errstate(all="ignore"), warnings.catch_warnings():    # lossy casts are the point
        warnings.simplefilter("ignore")
        key = data.draw(st.sampled_from(sorted(arrays) + ["extra"]))
        op = data.draw(st.sampled_from(["drop", "dtype", "shape", "value", "fortran"]))
        a = arrays.get(key, np.zeros(3))
        if op == "drop":
            arrays.pop(key, None)
        elif op == "dtype":
            arrays[key] = a.astype(data.draw(_DTYPES))
        elif op == "shape":
            arrays[key] = a.reshape(-1)[: data.draw(st.integers(0, a.size))] if a.size else a
        elif op == "value" and a.size:
            a = a.astype(np.float64) if a.dtype.kind not in "fu" else a.copy()
            a.reshape(-1)[data.draw(st.integers(0, a.size - 1))] = data.draw(_FLOATS) if a.dtype.kind == "f" else 7
            arrays[key] = a
        elif op == "fortran":
            arrays[key] = np.asfortranarray(a)


@given(st.data())
def test_mutated_path_rows(seed_files, data: st.DataObject) -> None:
    root, files = seed_files
    rows = [line.split(",") for line in files[PATH].decode().splitlines()]
    for _ in range(data.draw(st.integers(1, 4))):
        r = data.draw(st.integers(0, len(rows) - 1))
        op = data.draw(st.sampled_from(["cell", "drop_row", "dup_row", "drop_cell", "add_cell"]))
        if op == "cell" and rows[r]:
            c = data.draw(st.integers(0, len(rows[r]) - 1))
            rows[r][c] = data.draw(st.sampled_from(["nan", "inf", "-1e400", "", "open", "close", "x", '"', "1" * 400,
                                                    "0", "1e308"]) | st.text(max_size=6))
        elif op == "drop_row" and len(rows) > 1:
            rows.pop(r)
        elif op == "dup_row":
            rows.insert(r, list(rows[r]))
        elif op == "drop_cell" and rows[r]:
            rows[r].pop()
        elif op == "add_cell":
            rows[r].append("0")
    text = "\n".join(",".join(row) for row in rows) + "\n"
    _check(root, _resign({**files, PATH: text.encode("utf-8", "surrogatepass")}, PATH))
