"""RealSense camera driver on a fake pyrealsense2: frames, intrinsics, depth scale,
exposure, filters, device checks (none / wrong / ambiguous), capture faults
(timeout, frozen stream, unplugged), config errors, and the driver served on the bus."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drivers.bus.client import ZenohCameraClient
from drivers.bus.serve import serve_drivers
from drivers.bus.session import open_loopback_pair
from drivers.interfaces import CameraClient, DriverError
from drivers.realsense.config import RealSenseConfig, RealSenseConfigError
from drivers.realsense.driver import RealSenseCamera
from mmpa_bt.robot_config import RobotConfig
from tests.fakes.fake_realsense import FakeDevice, FakeRealSense, option, stream
from tests.fakes.fake_realsense import format as rs_format

SMALL = dict(width=640, height=480, fps=30, depth_width=848, depth_height=480, warmup_frames=2)


def make(devices=None, **overrides) -> tuple[RealSenseCamera, FakeRealSense]:
    rs = FakeRealSense([FakeDevice()] if devices is None else devices)
    cfg = RealSenseConfig(**{**SMALL, **overrides})
    return RealSenseCamera(cfg, rs_module=rs), rs


def fault(fn) -> DriverError:
    with pytest.raises(DriverError) as info:
        fn()
    assert info.value.code == "SENSOR_FAULT"
    return info.value


# ------------------------------------------------------------------ frames

def test_capture_is_colour_and_depth_aligned_to_colour_with_device_intrinsics():
    cam, rs = make()
    assert isinstance(cam, CameraClient)
    frame = cam.capture()
    dev = rs.devices[0]
    # streams requested: depth z16 848x480 and colour rgb8 640x480 at 30 fps, on this serial
    pipe = rs.pipelines[0]
    assert pipe.device is dev and pipe.color_size == (640, 480) and pipe.depth_size == (848, 480)
    frame.validate()
    assert frame.color.dtype == np.uint8 and frame.color.shape == (480, 640, 3)
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (480, 640)
    intr = dev.color_intrinsics(640, 480)
    K = frame.intrinsics
    assert (K.fx, K.fy, K.cx, K.cy, K.width, K.height) == (intr.fx, intr.fy, intr.ppx, intr.ppy, 640, 480)
    assert cam.intrinsics == K
    # depth: z16 * depth scale (0.001) = 0.8 m, the hole has no reading
    assert np.allclose(frame.depth[200:, 200:], 0.8, atol=1e-6)
    assert np.all(frame.depth[:100, :150] == 0.0)
    # colour is RGB as delivered (red ramp along u, green along v)
    assert frame.color[0, 0, 0] == 0 and frame.color[0, -1, 0] == 255 and frame.color[-1, 0, 1] == 255
    assert frame.stamp == pytest.approx(dev.timestamp_ms / 1000.0)
    assert frame.meta["serial"] == "123456789012" and frame.meta["frame_number"] == dev.frame_number
    assert frame.meta["timestamp_domain"].endswith("global_time")
    assert len(rs.aligns) == 1 and rs.aligns[0].processed == 1


def test_depth_scale_comes_from_the_device():
    cam, _ = make([FakeDevice(name="Intel RealSense D405", depth_scale=0.0001, plane_depth_m=0.25)])
    frame = cam.capture()
    assert cam.depth_scale == pytest.approx(1e-4)
    assert np.allclose(frame.depth[300:, 300:], 0.25, atol=1e-6)


def test_depth_outside_the_configured_range_is_no_reading():
    cam, _ = make(depth_max_m=0.5)
    assert cam.capture().valid_count() == 0


def test_warmup_frames_are_dropped_and_each_capture_takes_a_new_frame():
    cam, rs = make(warmup_frames=5)
    f1 = cam.capture()
    f2 = cam.capture()
    dev = rs.devices[0]
    assert dev.waits == 5 + 2
    assert f2.meta["frame_number"] == f1.meta["frame_number"] + 1
    assert f2.stamp > f1.stamp


def test_frames_queued_before_the_request_are_dropped():
    cam, rs = make()
    cam.capture()
    dev = rs.devices[0]
    before = dev.frame_number
    dev.queued = 3
    frame = cam.capture()
    assert dev.queued == 0
    assert frame.meta["frame_number"] == before + 4   # 3 stale frame sets drained, then a fresh one


def test_distortion_is_reported_in_meta():
    cam, _ = make([FakeDevice(color_coeffs=[0.1, -0.05, 0.0, 0.0, 0.01])])
    frame = cam.capture()
    assert frame.meta["distortion"]["coeffs"] == [0.1, -0.05, 0.0, 0.0, 0.01]
    assert "inverse_brown_conrady" in frame.meta["distortion"]["model"]


# --------------------------------------------------------------- exposure

def test_fixed_exposure_turns_auto_off_and_uses_each_sensors_units():
    cam, rs = make(color_exposure_us=10000, depth_exposure_us=8500, emitter_enabled=False)
    cam.start()
    dev = rs.devices[0]
    # RGB sensor counts in 100 us: 10000 us -> 100
    assert dev.color_sensor.set_calls == [(option.enable_auto_exposure, 0.0), (option.exposure, 100.0)]
    assert dev.depth_sensor.values[option.enable_auto_exposure] == 0.0
    assert dev.depth_sensor.values[option.exposure] == 8500.0
    assert dev.depth_sensor.values[option.emitter_enabled] == 0.0


def test_auto_exposure_is_switched_on():
    cam, rs = make()
    cam.start()
    dev = rs.devices[0]
    assert dev.color_sensor.set_calls == [(option.enable_auto_exposure, 1.0)]
    assert dev.depth_sensor.set_calls == [(option.enable_auto_exposure, 1.0)]


def test_exposure_outside_the_sensor_range_is_refused_before_streaming():
    cam, rs = make(color_exposure_us=2_000_000)
    err = fault(cam.start)
    assert "realsense.color_exposure_us" in err.message and "[100, 1e+06] us" in err.message
    assert not cam.started and rs.devices[0].streaming is False


# ---------------------------------------------------------------- filters

def test_filters_run_in_the_recommended_order_with_their_options():
    filters = {"decimation": {"enabled": True, "magnitude": 2},
               "spatial": {"enabled": True, "magnitude": 3, "smooth_alpha": 0.6, "smooth_delta": 25, "holes_fill": 1},
               "temporal": {"enabled": True, "smooth_alpha": 0.3, "smooth_delta": 30, "persistence": 4},
               "hole_filling": {"enabled": True, "mode": 2}}
    cam, rs = make(filters=filters, frames_per_capture=3)
    frame = cam.capture()
    kinds = [type(b).__name__ for b in rs.blocks]
    assert kinds == ["FakeDecimation", "FakeDisparity", "FakeSpatial", "FakeTemporal", "FakeDisparity",
                     "FakeHoleFilling"]
    assert [b.to_disparity for b in rs.blocks if type(b).__name__ == "FakeDisparity"] == [True, False]
    dec, _, sp, tp, _, hf = rs.blocks
    assert dec.options == {option.filter_magnitude: 2.0}
    assert sp.options == {option.filter_magnitude: 3.0, option.filter_smooth_alpha: 0.6,
                          option.filter_smooth_delta: 25.0, option.holes_fill: 1.0}
    assert tp.options == {option.filter_smooth_alpha: 0.3, option.filter_smooth_delta: 30.0,
                          option.holes_fill: 4.0}
    assert hf.options == {option.holes_fill: 2.0}
    # every frame of the capture went through the chain (temporal needs a history), then align
    assert all(b.processed == 3 for b in rs.blocks) and rs.aligns[0].processed == 3
    # decimated depth is aligned back to the colour size; the hole is filled
    assert frame.depth.shape == (480, 640) and frame.valid_count() == 480 * 640


def test_no_filters_when_all_disabled():
    off = {"spatial": {"enabled": False}}
    cam, rs = make(filters=off)
    frame = cam.capture()
    assert rs.blocks == []
    assert np.all(frame.depth[:100, :150] == 0.0)


# ------------------------------------------------------------ device checks

def test_no_device_attached():
    cam, rs = make([])
    err = fault(cam.capture)
    assert "no RealSense device attached" in err.message
    assert not cam.is_alive()
    assert rs.pipelines == []


def test_no_device_with_the_real_library():
    rs = pytest.importorskip("pyrealsense2")
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense device is attached to this machine")
    cam = RealSenseCamera(RealSenseConfig(), rs_module=rs)
    err = fault(cam.start)
    assert "no RealSense device attached (librealsense found 0 devices" in err.message
    assert not cam.is_alive()


def test_wrong_product_line_is_refused_and_never_streamed():
    l515 = FakeDevice(name="Intel RealSense L515", serial="f0000001", product_line="L500")
    cam, rs = make([l515])
    err = fault(cam.start)
    assert err.message == ("wrong device: Intel RealSense L515 (serial f0000001) has product line L500; "
                           "expected a D400 camera (e.g. D435)")
    assert l515.starts == 0 and rs.pipelines == []


def test_device_without_product_line_info_is_refused():
    cam, _ = make([FakeDevice(name="Some UVC camera", product_line=None)])
    assert "has product line unknown" in fault(cam.start).message


def test_device_without_a_colour_sensor_is_refused():
    cam, _ = make([FakeDevice(name="Intel RealSense D430", has_color=False)])
    assert "has no colour sensor" in fault(cam.start).message


def test_serial_not_attached_names_what_is_attached():
    cam, _ = make([FakeDevice(serial="111")], serial="222")
    assert fault(cam.start).message == ("RealSense with serial 222 not attached; attached: "
                                        "Intel RealSense D435 (serial 111)")


def test_two_devices_need_a_serial_and_the_serial_picks_one():
    devices = [FakeDevice(serial="111"), FakeDevice(name="Intel RealSense D415", serial="222")]
    cam, _ = make(devices)
    assert "2 RealSense devices attached" in fault(cam.start).message and "set realsense.serial" in \
        fault(cam.start).message
    cam, _ = make(devices, serial="222")
    assert cam.capture().meta["device"] == "Intel RealSense D415"
    assert devices[1].streaming and not devices[0].streaming


def test_unsupported_stream_mode_is_a_clear_error():
    cam, _ = make(width=1920, height=1080, fps=90)
    err = fault(cam.start)
    assert "cannot start colour 1920x1080 rgb8 and depth 848x480 z16 at 90 fps: Couldn't resolve requests" \
        in err.message and "USB 3.2" in err.message
    assert not cam.started


# -------------------------------------------------------------- capture faults

def test_frame_timeout_is_a_sensor_fault_and_the_next_capture_restarts():
    cam, rs = make()
    cam.capture()
    dev = rs.devices[0]
    dev.timeouts = 1
    err = fault(cam.capture)
    assert "Frame didn't arrive within 5000" in err.message and "frame_timeout_ms=5000" in err.message
    assert dev.stops == 1 and not cam.started and cam.faults == 1
    frame = cam.capture()                     # restarted with the device checks
    assert dev.starts == 2 and frame.valid_count() > 0


def test_frozen_frame_number_is_a_sensor_fault():
    cam, rs = make()
    cam.capture()
    rs.devices[0].frozen = True
    err = fault(cam.capture)
    assert "frozen stream" in err.message and "did not advance" in err.message


def test_unplugged_device_is_a_sensor_fault_and_not_alive():
    cam, rs = make()
    cam.capture()
    assert cam.is_alive()
    rs.devices[0].unplug()
    assert not cam.is_alive()
    assert "Frame didn't arrive" in fault(cam.capture).message
    assert "no RealSense device attached" in fault(cam.capture).message


def test_timeout_during_warmup_is_a_sensor_fault():
    dev = FakeDevice()
    dev.timeouts = 1
    cam, _ = make([dev])
    assert "Frame didn't arrive within 5000" in fault(cam.start).message
    assert not cam.started and dev.streaming is False


def test_closed_driver_refuses_captures_and_stops_the_pipeline():
    cam, rs = make()
    cam.capture()
    cam.close()
    assert rs.devices[0].streaming is False and not cam.is_alive()
    assert "closed" in fault(cam.capture).message


# ------------------------------------------------------------------ config

def robot_cfg(section) -> RobotConfig:
    cfg = RobotConfig.model_validate({"robot_id": "r1", "kind": "real", "arm_model": "ur5e",
                                      "T_tcp_camera_xyzrpy": [0, 0, 0, 0, 0, 0], "realsense": section})
    cfg.source = Path("/robots/r1.yaml")
    return cfg


def test_from_robot_config_validates_the_section():
    rs = FakeRealSense([FakeDevice()])
    cam = RealSenseCamera.from_robot_config(robot_cfg({"width": 640, "height": 480, "serial": "123456789012",
                                                       "color_exposure_us": "auto", "depth_exposure_us": 8500}),
                                            rs_module=rs)
    assert cam.config.width == 640 and cam.config.depth_exposure_us == 8500.0
    assert not cam.started                     # the device is opened by start() / the first capture
    assert cam.capture().intrinsics.width == 640


@pytest.mark.parametrize("section, message", [
    ({"width": -1}, "/robots/r1.yaml: realsense.width: Input should be greater than 0"),
    ({"widht": 640}, "/robots/r1.yaml: realsense.widht: Extra inputs are not permitted"),
    ({"color_exposure_us": "dark"}, "/robots/r1.yaml: realsense.color_exposure_us"),
    ({"depth_exposure_us": -5}, "depth_exposure_us: expected 'auto' or a positive number"),
    ({"filters": {"spatial": {"magnitude": 9}}}, "/robots/r1.yaml: realsense.filters.spatial.magnitude:"),
    ({"depth_width": 848}, "depth_width and depth_height: give both or neither"),
    (None, "/robots/r1.yaml: realsense: section missing"),
])
def test_config_errors_name_file_and_field(section, message):
    with pytest.raises(RealSenseConfigError) as info:
        RealSenseCamera.from_robot_config(robot_cfg(section), rs_module=FakeRealSense())
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


# ------------------------------------------------------------------ served

def test_served_camera_over_loopback_zenoh():
    cam, rs = make()
    with open_loopback_pair() as (server, client):
        with serve_drivers(server, "r1", camera=cam), ZenohCameraClient(client, "r1", timeout_s=10.0) as remote:
            assert remote.wait_alive(10.0)
            frame = remote.capture()
            assert frame.intrinsics == cam.intrinsics
            assert frame.color.shape == (480, 640, 3) and frame.depth.dtype == np.float32
            assert np.allclose(frame.depth[200:, 200:], 0.8, atol=1e-6)
            assert frame.meta["serial"] == "123456789012"
            rs.devices[0].timeouts = 1
            with pytest.raises(DriverError) as info:
                remote.capture()
            assert info.value.code == "SENSOR_FAULT" and "Frame didn't arrive within 5000" in info.value.message
            assert remote.capture().meta["frame_number"] > frame.meta["frame_number"]
    cam.close()


def test_fake_keeps_pyrealsense2_names():
    """The fake's names exist in the real module (so the driver cannot rely on fake-only names)."""
    real = pytest.importorskip("pyrealsense2")
    for name in ("context", "pipeline", "config", "align", "decimation_filter", "spatial_filter",
                 "temporal_filter", "hole_filling_filter", "disparity_transform", "stream", "format",
                 "camera_info", "option", "timestamp_domain"):
        assert hasattr(real, name), name
    for enum_name, fake_enum in (("stream", stream), ("format", rs_format), ("option", option)):
        for member in fake_enum:
            assert hasattr(getattr(real, enum_name), member.name), f"{enum_name}.{member.name}"
    for attr in ("name", "serial_number", "product_line", "firmware_version", "usb_type_descriptor"):
        assert hasattr(real.camera_info, attr)
    for cls, methods in ((real.pipeline, ("start", "stop", "wait_for_frames", "poll_for_frames")),
                         (real.config, ("enable_device", "enable_stream")),
                         (real.composite_frame, ("get_depth_frame", "get_color_frame", "as_frameset")),
                         (real.frame, ("get_data", "get_frame_number", "get_timestamp",
                                       "get_frame_timestamp_domain")),
                         (real.sensor, ("supports", "set_option", "get_option", "get_option_range")),
                         (real.depth_sensor, ("get_depth_scale",)),
                         (real.device, ("first_depth_sensor", "first_color_sensor", "get_info", "supports")),
                         (real.pipeline_profile, ("get_device", "get_stream")),
                         (real.video_stream_profile, ("get_intrinsics",))):
        for m in methods:
            assert hasattr(cls, m), f"{cls.__name__}.{m}"
    for attr in ("fx", "fy", "ppx", "ppy", "width", "height", "model", "coeffs"):
        assert hasattr(real.intrinsics(), attr)
