"""The bundle's reference RGB-D frame and its cache of the prepared registration reference."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

o3d = pytest.importorskip("open3d")

import mmpa_bt.registration as registration  # noqa: E402
from mmpa_bt.registration import RegistrationConfig, register  # noqa: E402
from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_to_cloud  # noqa: E402
from mmpa_bt.task.bundle import CACHE_DIR, REFERENCE_FRAME, BundleError, load_bundle, save_bundle, verify_bundle  # noqa: E402
from mmpa_bt.task.bundle_cache import cache_path, prepared_reference_for  # noqa: E402
from tests.fakes.fake_bundle import make_bundle  # noqa: E402

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)


def _frame(seed: int = 0) -> RGBDFrame:
    """A wavy, textured surface 0.6-0.9 m in front of the camera (enough structure to register)."""
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0:K.height, 0:K.width]
    depth = (0.75 + 0.08 * np.sin(u / 40.0) * np.cos(v / 35.0) + 0.0005 * rng.standard_normal(u.shape))
    color = np.stack([(128 + 100 * np.sin(u / 9.0)), (128 + 100 * np.cos(v / 7.0)), 128 + 60 * np.sin((u + v) / 13.0)],
                     axis=-1)
    return RGBDFrame(color=np.clip(color, 0, 255).astype(np.uint8), depth=depth.astype(np.float32), intrinsics=K)


@pytest.fixture
def bundle_dir(tmp_path: Path) -> Path:
    frame = _frame()
    bundle = dataclasses.replace(make_bundle(), reference=frame_to_cloud(frame).voxel_down_sample(0.003),
                                 reference_frame=frame)
    return save_bundle(bundle, tmp_path / "task.bundle")


def test_reference_frame_round_trips_and_is_checksummed(bundle_dir: Path) -> None:
    manifest = yaml.safe_load((bundle_dir / "bundle.yaml").read_text())
    assert REFERENCE_FRAME in manifest["files"]
    loaded = load_bundle(bundle_dir)
    assert loaded.reference_frame is not None
    np.testing.assert_array_equal(loaded.reference_frame.color, _frame().color)
    np.testing.assert_array_equal(loaded.reference_frame.depth, _frame().depth)
    assert loaded.reference_frame.intrinsics == K
    assert loaded.source_dir == bundle_dir.resolve()
    with open(bundle_dir / REFERENCE_FRAME, "r+b") as f:
        f.seek(200)
        f.write(b"\x00\x01\x02")
    assert any(REFERENCE_FRAME in p and "sha256" in p for p in verify_bundle(bundle_dir))
    with pytest.raises(BundleError, match=REFERENCE_FRAME):
        load_bundle(bundle_dir)


def test_bundle_without_frame_still_loads(tmp_path: Path) -> None:
    bundle = dataclasses.replace(make_bundle(), reference=frame_to_cloud(_frame(), stride=4))
    d = save_bundle(bundle, tmp_path / "old.bundle")
    assert REFERENCE_FRAME not in yaml.safe_load((d / "bundle.yaml").read_text())["files"]
    loaded = load_bundle(d)
    assert loaded.reference_frame is None
    prep = prepared_reference_for(loaded)
    assert prep.image is not None and prep.image.rendered   # no frame: features of the cloud's rendering


def test_prepared_reference_is_cached_and_reused(bundle_dir: Path, monkeypatch) -> None:
    cfg = RegistrationConfig()
    bundle = load_bundle(bundle_dir)
    path = cache_path(bundle, cfg)
    assert path is not None and path.parent == bundle_dir.resolve() / CACHE_DIR
    first = prepared_reference_for(bundle, cfg)
    assert path.is_file() and path.with_name(path.name + ".sha256").is_file()
    assert first.image is not None and len(first.image) > 50

    def no_prepare(*args, **kwargs):
        raise AssertionError("prepared again although the cache is valid")

    monkeypatch.setattr(registration, "prepare_reference", no_prepare)
    second = prepared_reference_for(load_bundle(bundle_dir), cfg)
    for a, b in zip(first.levels, second.levels):
        np.testing.assert_array_equal(a.points, b.points)
        np.testing.assert_array_equal(a.gradient, b.gradient)
        assert b.nearest_index().ready          # built at load, not in IPE's first registration
    np.testing.assert_allclose(first.fpfh, second.fpfh, rtol=1e-6)
    # the cached one registers exactly like the fresh one
    source = _frame(seed=1)
    ra, rb = register(source, first, config=cfg), register(source, second, config=cfg)
    assert ra.converged, ra.failure
    np.testing.assert_allclose(ra.T_target_source, rb.T_target_source, atol=1e-6)


def test_corrupted_cache_is_never_trusted(bundle_dir: Path) -> None:
    cfg = RegistrationConfig()
    bundle = load_bundle(bundle_dir)
    fresh = prepared_reference_for(bundle, cfg)
    path = cache_path(bundle, cfg)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))                  # checksum no longer matches
    again = prepared_reference_for(load_bundle(bundle_dir), cfg)
    np.testing.assert_array_equal(again.fine.points, fresh.fine.points)
    # rebuilt and rewritten with a matching checksum
    from mmpa_bt.task.bundle import sha256_file

    assert sha256_file(path) == path.with_name(path.name + ".sha256").read_text().strip()


def test_another_config_gets_its_own_entry_and_stale_ones_go(bundle_dir: Path) -> None:
    bundle = load_bundle(bundle_dir)
    a, b = RegistrationConfig(), RegistrationConfig(voxel_per_depth=0.01)
    pa, pb = cache_path(bundle, a), cache_path(bundle, b)
    assert pa != pb
    prepared_reference_for(bundle, a)
    prep_b = prepared_reference_for(bundle, b)
    assert pb.is_file() and not pa.exists()        # the stale entry was replaced
    assert prep_b.voxel_m > prepared_reference_for(bundle, a).voxel_m


def test_unwritable_bundle_works_without_cache(bundle_dir: Path) -> None:
    # a plain file where the cache directory would go: the cache cannot be written
    # (as on a read-only bundle; root ignores permission bits, a file in the way it cannot)
    (bundle_dir / CACHE_DIR).write_text("not a directory")
    prep = prepared_reference_for(load_bundle(bundle_dir))
    assert len(prep.fine) > 0
    assert (bundle_dir / CACHE_DIR).read_text() == "not a directory"


def test_in_memory_bundle_is_prepared_without_cache() -> None:
    bundle = dataclasses.replace(make_bundle(), reference=frame_to_cloud(_frame(), stride=2))
    assert cache_path(bundle, RegistrationConfig()) is None
    assert len(prepared_reference_for(bundle).levels) == 3
