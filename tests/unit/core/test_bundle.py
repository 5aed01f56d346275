"""The taught-task bundle: round trip, atomic writes, and every corruption named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import yaml

from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.path import TaughtPath
from mmpa_bt.rgbd import Intrinsics
from mmpa_bt.task.bundle import Bundle, BundleError, load_bundle, now_iso, save_bundle, verify_bundle


def _bundle() -> Bundle:
    rng = np.random.default_rng(0)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(rng.uniform(-0.2, 0.2, (500, 3)) + [0, 0, 0.6])
    cloud.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (500, 3)))
    n = 20
    T = np.stack([T_from_xyzrpy([0.5, 0.01 * i, 0.2, 0, 90, 3 * i]) for i in range(n)])
    path = TaughtPath(t=np.arange(n) * 0.05, T_base_tcp=T, q=rng.uniform(-1, 1, (n, 6)),
                      events=["close" if i == 5 else "" for i in range(n)])
    return Bundle(task="t", robot_id="sim", arm_model="ur5e", created=now_iso(),
                  T_map_mobile=T_from_xyzrpy([1, 2, 0, 0, 0, 30]), sampling_q=np.zeros(6),
                  T_base_tcp_sampling=T_from_xyzrpy([0.3, 0, 0.4, 180, 0, 0]),
                  T_tcp_camera=T_from_xyzrpy([0, 0.07, 0.03, 0, 0, 0]),
                  intrinsics=Intrinsics(615, 615, 319.5, 239.5, 640, 480), reference=cloud, path=path)


def test_round_trip(tmp_path: Path) -> None:
    b = _bundle()
    d = save_bundle(b, tmp_path / "t.bundle")
    assert verify_bundle(d) == []
    loaded = load_bundle(d)
    assert np.allclose(loaded.T_map_mobile, b.T_map_mobile)
    assert np.allclose(loaded.path.T_base_tcp, b.path.T_base_tcp, atol=1e-8)
    assert np.allclose(loaded.path.q, b.path.q, atol=1e-8)
    assert loaded.path.events == b.path.events
    assert np.allclose(np.asarray(loaded.reference.points), np.asarray(b.reference.points))
    assert np.allclose(loaded.T_base_camera_sampling, b.T_base_tcp_sampling @ b.T_tcp_camera)


def test_overwrite_is_atomic_and_leaves_no_temporaries(tmp_path: Path) -> None:
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    b2 = _bundle()
    b2.task = "second"
    save_bundle(b2, d)
    assert load_bundle(d).task == "second"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.bundle"]


def test_failed_write_keeps_old_bundle(tmp_path: Path) -> None:
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    bad = _bundle()
    bad.T_map_mobile = np.full((4, 4), np.nan)
    with pytest.raises(ValueError):
        save_bundle(bad, d)
    assert load_bundle(d).task == "t"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.bundle"]


def test_missing_bundle(tmp_path: Path) -> None:
    with pytest.raises(BundleError, match="not found"):
        load_bundle(tmp_path / "nope.bundle")


def test_corrupted_file_is_named(tmp_path: Path) -> None:
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    with open(d / "reference.ply", "r+b") as f:
        f.seek(-10, 2)
        f.write(b"XXXXXXXXXX")
    problems = verify_bundle(d)
    assert len(problems) == 1 and "reference.ply" in problems[0] and "sha256" in problems[0]
    with pytest.raises(BundleError, match="reference.ply"):
        load_bundle(d)


def test_manifest_field_errors_are_named(tmp_path: Path) -> None:
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    m = yaml.safe_load((d / "bundle.yaml").read_text())
    m["sampling_pose"]["q"] = [0, 1]
    m["extra_key"] = 1
    (d / "bundle.yaml").write_text(yaml.safe_dump(m))
    problems = verify_bundle(d)
    text = "\n".join(problems)
    assert "sampling_pose.q" in text and "extra_key" in text


def test_wrong_version(tmp_path: Path) -> None:
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    m = yaml.safe_load((d / "bundle.yaml").read_text())
    m["format_version"] = 99
    (d / "bundle.yaml").write_text(yaml.safe_dump(m))
    with pytest.raises(BundleError, match="format_version"):
        load_bundle(d)


def test_the_reference_file_is_a_ply_that_open3d_reads_alike(tmp_path: Path) -> None:
    b = _bundle()
    d = save_bundle(b, tmp_path / "t.bundle")
    cloud = o3d.io.read_point_cloud(str(d / "reference.ply"), format="ply")
    assert np.array_equal(np.asarray(cloud.points), np.asarray(b.reference.points))
    assert np.allclose(np.asarray(cloud.colors), np.asarray(b.reference.colors), atol=0.5 / 255)
    assert np.array_equal(np.asarray(cloud.colors), np.asarray(load_bundle(d).reference.colors))


def test_every_file_and_the_directory_are_fsynced(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    synced: list[str] = []
    real = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: (synced.append(os.readlink(f"/proc/self/fd/{fd}")), real(fd))[1])
    d = save_bundle(_bundle(), tmp_path / "t.bundle")
    names = {Path(p).name for p in synced}
    assert {"reference.ply", "path.csv", "bundle.yaml", tmp_path.name} <= names
    assert any(Path(p).name.startswith(".t.bundle.new-") for p in synced)      # the new directory itself
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.bundle"] and verify_bundle(d) == []


def test_a_forged_cache_file_with_a_matching_checksum_is_a_miss(tmp_path: Path) -> None:
    import hashlib

    from mmpa_bt.task.bundle_cache import load_cached

    path = tmp_path / "prepared-x.npz"
    for junk in (b"PK\x03\x04 not a zip", b"", b"\x93NUMPY junk"):
        path.write_bytes(junk)
        path.with_name(path.name + ".sha256").write_text(hashlib.sha256(junk).hexdigest() + "\n")
        assert load_cached(path, "any") is None
