"""The simulated D435-like sensor model: depth error ~ z^2, correlation, quantisation, dropouts,
range limits, per-capture exposure / white balance, colour-to-depth misalignment, parameter listing."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from drivers.sim.camera import SimCamera, render
from drivers.sim.config import (
    PARKING_PRESETS,
    CameraNoiseConfig,
    ColorNoiseConfig,
    DepthNoiseConfig,
    WorldConfig,
    load_world_config,
)
from drivers.sim.sensor import correlated_field, depth_edges, noise_model_dict
from drivers.sim.world import SimWorld
from mmpa_bt.geometry import T_from_xyzrpy, make_T
from mmpa_bt.rgbd import Intrinsics
from tests.fakes.clock import ManualClock

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)


@pytest.fixture(scope="module")
def scene():
    from drivers.sim.scene import build_scene

    return build_scene(WorldConfig())


def _down_at_floor(height_m: float) -> np.ndarray:
    """Optical z = -z(map), over the bare floor far from the table."""
    return make_T(np.diag([1.0, -1.0, -1.0]), [3.0, -3.0, height_m])


@pytest.mark.parametrize("z", [0.4, 0.8, 1.2])
def test_depth_rms_follows_the_square_law(scene, z):
    cfg = DepthNoiseConfig(quantization_m=0.0)
    frame = render(scene, _down_at_floor(z), K, CameraNoiseConfig(depth=cfg), np.random.default_rng(1))
    err = frame.depth[frame.depth > 0] - z
    expected = z * z * 0.08 / (643.0 * 0.050)
    assert cfg.sigma_m(z) == pytest.approx(expected)
    assert err.std() == pytest.approx(expected, rel=0.2)
    assert abs(err.mean()) < 0.2 * expected
    # with 1 mm quantisation the RMS adds the uniform quantisation error
    q = render(scene, _down_at_floor(z), K, CameraNoiseConfig(), np.random.default_rng(1))
    assert (q.depth[q.depth > 0] - z).std() == pytest.approx(np.hypot(expected, 0.001 / np.sqrt(12)), rel=0.2)


def test_depth_is_quantised_to_one_millimetre(scene):
    frame = render(scene, _down_at_floor(0.9), K, CameraNoiseConfig(), np.random.default_rng(2))
    d = frame.depth[frame.depth > 0].astype(np.float64)
    assert np.allclose(d * 1000.0, np.round(d * 1000.0), atol=1e-3)
    assert len(np.unique(np.round(d * 1000))) > 5              # noise spans several steps


def _lag1_correlation(e: np.ndarray) -> float:
    e = e - e.mean()
    return float((e[:, 1:] * e[:, :-1]).mean() / e.var())


def test_depth_error_is_spatially_correlated(scene):
    z = 1.2
    corr = render(scene, _down_at_floor(z), K, CameraNoiseConfig(depth=DepthNoiseConfig(quantization_m=0.0)),
                  np.random.default_rng(3))
    white = render(scene, _down_at_floor(z), K,
                   CameraNoiseConfig(depth=DepthNoiseConfig(quantization_m=0.0, correlated_fraction=0.0)),
                   np.random.default_rng(3))
    assert _lag1_correlation(corr.depth - z) > 0.35             # half the variance, smooth over 8 px
    assert abs(_lag1_correlation(white.depth - z)) < 0.05
    # the field itself: unit variance everywhere (renormalised upsampling), correlated over its cell
    f = correlated_field(np.random.default_rng(4), 480, 640, 8)
    assert f.std() == pytest.approx(1.0, rel=0.05)
    assert f[:, 0::8].std() == pytest.approx(1.0, rel=0.1) and f[:, 4::8].std() == pytest.approx(1.0, rel=0.1)
    assert _lag1_correlation(f) > 0.9


def test_readings_are_dropped_at_depth_edges(scene):
    config = load_world_config()
    T = config.demo.sampling_camera.T_map_camera()
    ideal = render(scene, T, K, None, None)
    noisy = render(scene, T, K, CameraNoiseConfig(), np.random.default_rng(5))
    hit = ideal.depth > 0
    edges = depth_edges(ideal.depth, hit, 0.04, 0)
    assert edges.sum() > 500                                    # the view has object silhouettes
    assert np.all(noisy.depth[edges] == 0)
    grown = depth_edges(ideal.depth, hit, 0.04, 1)
    assert grown.sum() > edges.sum()
    # away from edges almost every reading survives
    interior = hit & ~grown
    assert np.mean(noisy.depth[interior] > 0) > 0.95
    # a step of 10 % between neighbours is an edge, 1 % is not
    z = np.full((5, 6), 1.0, dtype=np.float32)
    z[:, 3:] = 1.1
    assert depth_edges(z, np.ones_like(z, bool), 0.04, 0)[:, 2:4].all()
    z[:, 3:] = 1.01
    assert not depth_edges(z, np.ones_like(z, bool), 0.04, 0).any()


def test_range_limits(scene):
    frame = render(scene, _down_at_floor(1.2), K, CameraNoiseConfig(), np.random.default_rng(6),
                   depth_min_m=0.28, depth_max_m=1.0)
    assert frame.valid_count() == 0
    near = render(scene, _down_at_floor(0.2), K, CameraNoiseConfig(), np.random.default_rng(6),
                  depth_min_m=0.28, depth_max_m=4.0)
    assert near.valid_count() == 0
    assert WorldConfig().camera.depth_min_m == 0.28


def _world(seed: int) -> SimWorld:
    return SimWorld(WorldConfig(seed=seed), clock=ManualClock())


def test_exposure_and_white_balance_change_per_capture_and_follow_the_seed(scene):
    w1, w2, w3 = _world(7), _world(7), _world(8)
    c1, c2, c3 = (SimCamera(w, scene=scene) for w in (w1, w2, w3))
    a, b = c1.capture(), c1.capture()
    ga, gb = np.asarray(a.meta["color_gains"]), np.asarray(b.meta["color_gains"])
    assert not np.allclose(ga, gb)                              # teaching and automation differ
    assert np.all(np.abs(np.log(ga)) < 0.5)
    assert not np.allclose(ga / ga[1], [1, 1, 1])               # white balance, not only exposure
    a2 = c2.capture()                                           # same seed: the same first capture
    assert a2.meta["color_gains"] == a.meta["color_gains"]
    assert np.array_equal(a2.color, a.color) and np.array_equal(a2.depth, a.depth)
    assert c3.capture().meta["color_gains"] != a.meta["color_gains"]
    # the gains scale the image: the mean colour follows them
    ratio = b.color.reshape(-1, 3).mean(0) / a.color.reshape(-1, 3).mean(0)
    assert np.allclose(ratio, gb / ga, rtol=0.03)


def test_colour_is_misaligned_against_depth(scene):
    import cv2

    config = load_world_config()
    T = config.demo.sampling_camera.T_map_camera()
    still = ColorNoiseConfig(sigma=0.0, misalignment_px=[0.0, 0.0], misalignment_deg=0.0)
    shifted = ColorNoiseConfig(sigma=0.0, misalignment_px=[0.8, -0.5], misalignment_deg=0.0)
    g = np.ones(3)
    a = render(scene, T, K, CameraNoiseConfig(color=still), np.random.default_rng(9), color_gains=g)
    b = render(scene, T, K, CameraNoiseConfig(color=shifted), np.random.default_rng(9), color_gains=g)
    ga = a.color.astype(np.float32).mean(axis=2)
    gb = b.color.astype(np.float32).mean(axis=2)
    (du, dv), _ = cv2.phaseCorrelate(ga, gb)
    assert du == pytest.approx(0.8, abs=0.25) and dv == pytest.approx(-0.5, abs=0.25)    # sub-pixel estimate
    assert np.array_equal(a.depth, b.depth)                     # depth stays where it was
    rotated = ColorNoiseConfig(sigma=0.0, misalignment_px=[0.0, 0.0], misalignment_deg=0.5)
    c = render(scene, T, K, CameraNoiseConfig(color=rotated), np.random.default_rng(9), color_gains=g)
    diff = np.abs(c.color.astype(np.float32) - a.color.astype(np.float32)).mean(axis=2)
    assert diff[:40].mean() > 2 * diff[220:260, 300:340].mean()  # rotation about the centre: edges move most


def test_colour_noise_level(scene):
    T = _down_at_floor(1.0)
    g = np.ones(3)
    base = {"misalignment_px": [0.0, 0.0], "misalignment_deg": 0.0}
    a = render(scene, T, K, CameraNoiseConfig(color=ColorNoiseConfig(sigma=0.0, **base)), np.random.default_rng(1),
               color_gains=g)
    b = render(scene, T, K, CameraNoiseConfig(color=ColorNoiseConfig(sigma=4.0, **base)), np.random.default_rng(1),
               color_gains=g)
    d = b.color.astype(float) - a.color.astype(float)
    assert d.std() == pytest.approx(4.0, rel=0.1)


def test_noise_model_dict_lists_every_parameter():
    cfg = load_world_config()
    d = noise_model_dict(cfg, believed_T_tcp_camera=T_from_xyzrpy([0.0, 0.07, 0.03, 0, 0, 0]))
    json.dumps(d)
    for key in DepthNoiseConfig.model_fields:
        assert key in d["depth"]
    for key in ColorNoiseConfig.model_fields:
        assert key in d["color"]
    assert d["depth"]["rms_mm_at"]["0.6m"] == pytest.approx(0.896, abs=0.002)
    assert set(d["arm"]["true_dh_error"]) == {"theta_deg", "d_m", "a_m", "alpha_deg"}
    assert d["arm"]["repeatability_joint_std_rad"] > 0
    assert 0.8 < d["hand_eye_error"]["translation_mm"] < 1.5 and 0.2 < d["hand_eye_error"]["rotation_deg"] < 0.4
    assert d["camera"]["depth_min_m"] == 0.28 and d["parking_error"]["mean"] == PARKING_PRESETS["site1"]["mean"]
    cam_only = noise_model_dict(cfg.camera)
    assert "arm" not in cam_only and cam_only["depth"] == d["depth"]


def test_disabled_noise_gives_the_ideal_frame(scene):
    T = load_world_config().demo.sampling_camera.T_map_camera()
    a = render(scene, T, K, CameraNoiseConfig(enabled=False), np.random.default_rng(0))
    b = render(scene, T, K, None, None)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)


def test_render_time(scene):
    T = load_world_config().demo.sampling_camera.T_map_camera()
    rng = np.random.default_rng(0)
    render(scene, T, K, CameraNoiseConfig(), rng)              # warm caches / imports
    t0 = time.perf_counter()
    for _ in range(3):
        render(scene, T, K, CameraNoiseConfig(), rng)
    per_frame = (time.perf_counter() - t0) / 3
    assert per_frame < 0.6                                      # ~0.12 s on an idle core; generous for CI load
