"""Bundle files that cannot lie: a matching sha256 is not enough, the content itself is checked.

Every case recomputes the checksum of the file it breaks (as whoever cut or forged it
would), so that what is tested is the content check. Each gives one ``BundleError`` line
naming the file and the field, from ``load_bundle`` and from ``verify_bundle``; through the
CLI, ``mmpa run`` exits 2 and ``mmpa validate`` exits 1, with no traceback.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import zipfile
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import yaml
from typer.testing import CliRunner

from mmpa_bt.task.bundle import BundleError, load_bundle, save_bundle, verify_bundle
from tests.fakes.fake_bundle import make_small_bundle
from tests.paths import EXAMPLE_TASK


@pytest.fixture
def bundle_dir(tmp_path: Path) -> Path:
    return save_bundle(make_small_bundle(), tmp_path / "t.bundle")


def _manifest(d: Path) -> dict:
    return yaml.safe_load((d / "bundle.yaml").read_text())


def _write_manifest(d: Path, m: dict) -> None:
    (d / "bundle.yaml").write_text(yaml.safe_dump(m, sort_keys=False))


def _rewrite(d: Path, name: str, data: bytes) -> None:
    """Replace a data file and recompute its sha256 in the manifest (a forged, consistent bundle)."""
    (d / name).write_bytes(data)
    m = _manifest(d)
    m["files"][name] = {"sha256": hashlib.sha256(data).hexdigest()}
    _write_manifest(d, m)


def _fails(d: Path, file: str, *needles: str) -> str:
    """The one problem of ``d``: it names ``file`` and contains every needle (load and verify agree)."""
    problems = verify_bundle(d)
    assert len(problems) == 1, problems
    assert str(d / file) in problems[0] and all(n in problems[0] for n in needles), problems[0]
    with pytest.raises(BundleError) as exc:
        load_bundle(d)
    assert str(exc.value) == problems[0]
    return problems[0]


def _ply(d: Path) -> tuple[bytes, int]:
    data = (d / "reference.ply").read_bytes()
    return data, data.index(b"end_header\n") + len(b"end_header\n")


# ------------------------------------------------------------------ reference.ply

def test_a_truncated_cloud_with_a_matching_sha_fails(bundle_dir: Path) -> None:
    data, start = _ply(bundle_dir)
    cut = data[: start + (len(data) - start) // 2 + 5]          # half the points and part of one record
    (bundle_dir / "cut.ply").write_bytes(cut)
    padded = o3d.io.read_point_cloud(str(bundle_dir / "cut.ply"), format="ply")
    assert len(padded.points) == 400      # why Open3D's reader is not used: it fills the missing half (zeros or junk)
    (bundle_dir / "cut.ply").unlink()
    _rewrite(bundle_dir, "reference.ply", cut)
    _fails(bundle_dir, "reference.ply", "truncated", "400 vertices", "200 complete vertices")


def test_a_zero_filled_block_fails(bundle_dir: Path) -> None:
    data, start = _ply(bundle_dir)
    record = (len(data) - start) // 400
    zeroed = data[: start + 300 * record] + bytes(100 * record)  # same size: the tail a crashed write leaves
    _rewrite(bundle_dir, "reference.ply", zeroed)
    _fails(bundle_dir, "reference.ply", "100 of 400 points are exactly (0, 0, 0)", "vertex 300")


def test_four_zero_points_of_400_fail_and_none_is_fine(bundle_dir: Path) -> None:
    data, start = _ply(bundle_dir)
    record = (len(data) - start) // 400
    zeroed = bytearray(data)
    for i in (10, 20, 30, 40):
        zeroed[start + i * record: start + i * record + 24] = bytes(24)
    _rewrite(bundle_dir, "reference.ply", bytes(zeroed))
    _fails(bundle_dir, "reference.ply", "4 of 400 points")


def test_nan_points_trailing_bytes_and_foreign_headers_fail(bundle_dir: Path) -> None:
    data, start = _ply(bundle_dir)
    nan = bytearray(data)
    nan[start + 8: start + 16] = np.float64(np.nan).tobytes()    # y of vertex 0
    cases = {
        bytes(nan): "vertex 0: non-finite coordinate",
        data + b"\0" * 7: "7 bytes after the last of the 400 vertices",
        data.replace(b"binary_little_endian", b"binary_big_endian", 1): "format must be 'binary_little_endian 1.0'",
        data.replace(b"element vertex 400", b"element vertex 401", 1): "truncated",
        data.replace(b"element vertex 400", b"element vertex 99999999999", 1): "vertex count must be",
        data.replace(b"property double x", b"property list uchar int x", 1): "expected 'property <scalar type> <name>'",
        data.replace(b"property uchar red", b"property uchar alpha", 1): "unexpected vertex property 'alpha'",
        data.replace(b"end_header\n", b"end_headr\n", 1): "no 'end_header'",
        b"solid cube\n": "not a PLY file",
    }
    for bad, needle in cases.items():
        _rewrite(bundle_dir, "reference.ply", bad)
        _fails(bundle_dir, "reference.ply", needle)


def test_float_colours_out_of_range_fail(bundle_dir: Path) -> None:
    pts = np.random.default_rng(0).uniform(0.1, 1.0, (50, 3))
    rec = np.empty(50, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "<f4"), ("green", "<f4"),
                              ("blue", "<f4")])
    for i, c in enumerate("xyz"):
        rec[c] = pts[:, i]
    rec["red"], rec["green"], rec["blue"] = 0.5, 0.5, 0.5
    rec["green"][7] = 1.5
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 50\n"
              + "".join(f"property float {c}\n" for c in ("x", "y", "z", "red", "green", "blue")) + "end_header\n")
    _rewrite(bundle_dir, "reference.ply", header.encode() + rec.tobytes())
    _fails(bundle_dir, "reference.ply", "vertex 7: colour outside [0, 1]")


def test_a_cloud_written_by_open3d_loads_as_open3d_reads_it(tmp_path: Path, bundle_dir: Path) -> None:
    cloud = o3d.io.read_point_cloud(str(bundle_dir / "reference.ply"))
    cloud.estimate_normals()
    o3d.io.write_point_cloud(str(tmp_path / "o3d.ply"), cloud, write_ascii=False)
    _rewrite(bundle_dir, "reference.ply", (tmp_path / "o3d.ply").read_bytes())
    loaded = load_bundle(bundle_dir).reference
    for attr in ("points", "colors", "normals"):
        assert np.allclose(np.asarray(getattr(loaded, attr)), np.asarray(getattr(cloud, attr)), atol=1e-12), attr


def test_the_shipped_bundle_is_sound() -> None:
    assert verify_bundle(EXAMPLE_TASK.parent / "open_valve.bundle") == []


# ------------------------------------------------------------------ reference_rgbd.npz

def _npz(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _frame_arrays(d: Path) -> dict[str, np.ndarray]:
    with np.load(d / "reference_rgbd.npz") as z:
        return {k: z[k] for k in z.files}


def test_a_truncated_npz_with_a_matching_sha_fails(bundle_dir: Path) -> None:
    data = (bundle_dir / "reference_rgbd.npz").read_bytes()
    _rewrite(bundle_dir, "reference_rgbd.npz", data[: len(data) // 2])
    _fails(bundle_dir, "reference_rgbd.npz", "not a readable .npz archive")


def test_npz_content_is_checked(bundle_dir: Path) -> None:
    good = _frame_arrays(bundle_dir)
    nan_depth = dict(good, depth=good["depth"].copy())
    nan_depth["depth"][5, 6] = np.nan
    flipped = bytearray((bundle_dir / "reference_rgbd.npz").read_bytes())
    flipped[400] ^= 0x10                                         # inside the colour array's data
    cases = {
        _npz(color=good["color"], intrinsics=good["intrinsics"]): "depth: array missing",
        _npz(**dict(good, depth=good["depth"].astype(np.float64))): "depth: expected float32 12x16",
        _npz(**nan_depth): "depth: 1 readings are NaN, infinite or negative (first at row 5, column 6)",
        _npz(**dict(good, intrinsics=good["intrinsics"][:5])): "intrinsics: expected 6 float64 numbers",
        _npz(**dict(good, intrinsics=np.array([12.0, 12.0, 7.5, 5.5, 17.0, 12.0]))): "color: expected uint8 12x17x3",
        _npz(**dict(good, extra=np.zeros(3))): "unexpected member 'extra.npy'",
        _npz(**dict(good, color=np.array([{"a": 1}], dtype=object))): "not a plain numeric type",
        bytes(flipped): "CRC",
    }
    for bad, needle in cases.items():
        _rewrite(bundle_dir, "reference_rgbd.npz", bad)
        _fails(bundle_dir, "reference_rgbd.npz", needle)


def test_a_forged_npy_header_cannot_make_the_reader_allocate(bundle_dir: Path) -> None:
    """A well-formed zip (valid CRCs) whose depth.npy header announces 9999 x 9999 floats (400 MB)."""
    good = _frame_arrays(bundle_dir)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, array in good.items():
            member = io.BytesIO()
            np.save(member, array)
            data = member.getvalue()
            if name == "depth":
                data = data.replace(b"'shape': (12, 16), }    ", b"'shape': (9999, 9999), }", 1)   # same length
                assert b"9999" in data
            zf.writestr(f"{name}.npy", data)
    _rewrite(bundle_dir, "reference_rgbd.npz", buf.getvalue())
    _fails(bundle_dir, "reference_rgbd.npz", "depth: truncated: its header announces (9999, 9999) float32")


# ------------------------------------------------------------------ bundle.yaml files:

@pytest.mark.parametrize("name", ["../../../../../../etc/passwd", "/etc/passwd", "sub/reference.ply", "..", ""])
def test_files_entries_must_be_plain_names_inside_the_bundle(bundle_dir: Path, name: str) -> None:
    m = _manifest(bundle_dir)
    m["files"][name] = {"sha256": "0" * 64}
    _write_manifest(bundle_dir, m)
    problem = _fails(bundle_dir, "bundle.yaml", "files:", "must be a plain file name inside the bundle")
    assert repr(name) in problem


def test_files_entries_must_be_known_data_files(bundle_dir: Path) -> None:
    m = _manifest(bundle_dir)
    m["files"]["notes.txt"] = {"sha256": "0" * 64}
    _write_manifest(bundle_dir, m)
    _fails(bundle_dir, "bundle.yaml", "'notes.txt' is not a data file of a version-1 bundle")


def test_a_symbolic_link_is_refused_even_with_a_matching_sha(bundle_dir: Path, tmp_path: Path) -> None:
    outside = tmp_path / "outside.csv"
    shutil.copy(bundle_dir / "path.csv", outside)
    (bundle_dir / "path.csv").unlink()
    os.symlink(outside, bundle_dir / "path.csv")
    _fails(bundle_dir, "path.csv", "is a symbolic link")


def test_manifest_yaml_is_bounded(bundle_dir: Path) -> None:
    text = (bundle_dir / "bundle.yaml").read_text()
    cases = {
        text.replace("format_version: 1", "format_version: " + "9" * 5000, 1): "integer out of range",
        text + "extra: " + "[" * 150 + "]" * 150 + "\n": "nested deeper than 64 levels",
        text + "extra: &a [1]\nmore: *a\n": "aliases",
        text.replace("task: small", "task: 'small\x07'", 1): "not allowed",
    }
    for bad, needle in cases.items():
        (bundle_dir / "bundle.yaml").write_text(bad)
        problem = _fails(bundle_dir, "bundle.yaml", needle)
        assert "not valid YAML" in problem or "format_version" in problem
    (bundle_dir / "bundle.yaml").write_bytes(b"task: \xff\n")
    _fails(bundle_dir, "bundle.yaml", "not UTF-8")


def test_manifest_numbers_must_be_finite_and_sane(bundle_dir: Path) -> None:
    m = _manifest(bundle_dir)
    m["camera_intrinsics"]["fx"] = float("nan")
    m["camera_intrinsics"]["width"] = 0
    _write_manifest(bundle_dir, m)
    problems = verify_bundle(bundle_dir)
    assert any("camera_intrinsics.fx" in p for p in problems) and any("camera_intrinsics.width" in p for p in problems)


# ------------------------------------------------------------------ path.csv

def test_path_csv_oddities_fail_by_name(bundle_dir: Path) -> None:
    text = (bundle_dir / "path.csv").read_text()
    lines = text.splitlines()
    cases = {
        (text + "1," + "9" * 200_000 + "\n").encode(): "not valid CSV",
        text.encode() + b"\xff\n": "not UTF-8",
        text.replace(",close", ",explode", 1).encode(): "unknown tool event",
        "\n".join(lines[:1] + [lines[2], lines[1]] + lines[3:]).encode(): "times must increase",
        "\n".join(lines[:2] + [lines[2].replace(lines[2].split(",")[1], "nan", 1)] + lines[3:]).encode(): "non-finite",
    }
    for bad, needle in cases.items():
        _rewrite(bundle_dir, "path.csv", bad)
        _fails(bundle_dir, "path.csv", needle)


# ------------------------------------------------------------------ through the CLI

@pytest.fixture
def task_copy(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The example task and its bundle, free to break; contacting a driver fails the test."""
    import mmpa_bt.app.connection

    def forbidden(*args, **kwargs):
        raise AssertionError("a driver was contacted")

    monkeypatch.setattr(mmpa_bt.app.connection, "connect_robot", forbidden)
    shutil.copytree(EXAMPLE_TASK.parent / "open_valve.bundle", tmp_path / "open_valve.bundle")
    shutil.copy(EXAMPLE_TASK, tmp_path / "open_valve.yaml")
    return tmp_path / "open_valve.yaml"


def _truncate(name: str):
    def cut(d: Path) -> None:
        data = (d / name).read_bytes()
        _rewrite(d, name, data[: len(data) // 2])
    return cut


def _outside(d: Path) -> None:
    m = _manifest(d)
    m["files"]["../../../../../../../../etc/passwd"] = {"sha256": hashlib.sha256(b"x").hexdigest()}
    _write_manifest(d, m)


BAD_FILES = {"truncated ply": (_truncate("reference.ply"), "reference.ply: truncated"),
             "truncated npz": (_truncate("reference_rgbd.npz"), "reference_rgbd.npz: not a readable .npz archive"),
             "file outside": (_outside, "bundle.yaml: files: '../../../../../../../../etc/passwd' must be a plain")}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_exit_2_on_run_and_1_on_validate_with_one_line(task_copy: Path, case: str) -> None:
    from mmpa_bt.app.cli import app

    mutate, needle = BAD_FILES[case]
    mutate(task_copy.parent / "open_valve.bundle")
    runner = CliRunner()
    for command, code in (("run", 2), ("validate", 1)):
        result = runner.invoke(app, [command, str(task_copy)])
        assert result.exit_code == code, (command, result.output)
        lines = [line for line in result.output.splitlines() if line.strip()]
        assert len(lines) == 1 and needle in lines[0] and str(task_copy) in lines[0], (command, result.output)
        assert "Traceback" not in result.output and result.exception is None or isinstance(result.exception, SystemExit)
