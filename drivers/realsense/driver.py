"""The RealSense D4xx camera driver (CameraClient) on ``pyrealsense2``.

A capture is colour (RGB8, uint8 HxWx3) and depth aligned to colour (z16 times the
device's depth scale -> float32 metres, 0 = no reading), with the pinhole intrinsics of
the colour stream as the device reports them (``fx fy ppx ppy``; librealsense puts pixel
centres at integer coordinates, the convention of ``mmpa_bt.rgbd``). ``stamp`` is the
colour frame's timestamp in seconds (the device's timestamp domain, in ``meta``).

Device checks (at :meth:`RealSenseCamera.start`, and again whenever a capture restarts
the pipeline after a fault): a device is attached, the configured serial (or the only
device) is found, its ``camera_info.product_line`` is the expected one (D400), it has a
depth and a colour sensor, and the requested streams resolve. Each failure raises
``DriverError(ErrorCode.SENSOR_FAULT, <what is attached and what was expected>)``.

Capture faults (frame timeout ``RuntimeError("Frame didn't arrive within N")``, a lost
device, a frozen stream whose frame number or timestamp does not advance, frames of the
wrong size) raise ``DriverError(ErrorCode.SENSOR_FAULT, ...)``; the pipeline is stopped and the
next capture starts it again (with the device checks).

The library is injected: ``RealSenseCamera(config, rs_module=pyrealsense2)``; tests pass
``tests.fakes.fake_realsense``.
"""

from __future__ import annotations

import logging
import threading
import time
from types import ModuleType
from typing import Any

import numpy as np

from drivers.interfaces import DriverError
from drivers.realsense.config import RealSenseConfig
from mmpa_bt.reasons import ErrorCode
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

log = logging.getLogger(__name__)

__all__ = ["RealSenseCamera"]


def _import_pyrealsense2() -> ModuleType:
    try:
        import pyrealsense2 as rs
    except ImportError as exc:   # an optional dependency (extra "robot")
        raise DriverError(ErrorCode.SENSOR_FAULT, f"pyrealsense2 is not installed ({exc}); "
                                                  f"install mmpa-bt[robot]") from None
    return rs


class RealSenseCamera:
    """CameraClient of one RealSense D4xx (thread-safe: one capture at a time).

    ``start()`` opens the device (raises DriverError SENSOR_FAULT naming the problem);
    ``capture()`` starts it on first use. ``close()`` stops the pipeline.
    """

    def __init__(self, config: RealSenseConfig | None = None, rs_module: ModuleType | None = None):
        self.config = config or RealSenseConfig()
        self._rs = rs_module
        self._lock = threading.RLock()
        self._context: Any = None
        self._pipeline: Any = None
        self._align: Any = None
        self._filters: list[Any] = []
        self._intrinsics: Intrinsics | None = None
        self._depth_scale = 0.0
        self._device_info: dict[str, str] = {}
        self._distortion: dict[str, Any] = {}
        self._last_frame_number: int | None = None
        self._last_timestamp_ms: float | None = None
        self._closed = False
        self.captures = 0
        self.faults = 0

    @classmethod
    def from_robot_config(cls, cfg: Any, rs_module: ModuleType | None = None) -> RealSenseCamera:
        """The camera of ``cfg.realsense`` (a RobotConfig); raises RealSenseConfigError
        (a ValueError naming ``<file>: realsense.<field>``). Does not open the device:
        call :meth:`start` to check it at once."""
        config = RealSenseConfig.from_section(getattr(cfg, "realsense", None), getattr(cfg, "source", None))
        return cls(config, rs_module=rs_module)

    # ------------------------------------------------------------------ properties

    @property
    def rs(self) -> ModuleType:
        if self._rs is None:
            self._rs = _import_pyrealsense2()
        return self._rs

    @property
    def started(self) -> bool:
        return self._pipeline is not None

    @property
    def intrinsics(self) -> Intrinsics | None:
        """Colour intrinsics read from the device at start (None before)."""
        return self._intrinsics

    @property
    def device_info(self) -> dict[str, str]:
        """name, serial, product_line, firmware, usb of the opened device."""
        return dict(self._device_info)

    @property
    def depth_scale(self) -> float:
        """Metres per z16 depth unit (from the depth sensor)."""
        return self._depth_scale

    # -------------------------------------------------------------------- protocol

    def is_alive(self) -> bool:
        """True while the driver is open and its device is attached (queried, cheap)."""
        if self._closed:
            return False
        try:
            return self._find_device(raise_errors=False) is not None
        except Exception:
            return False

    def capture(self) -> RGBDFrame:
        """One RGB-D frame; raises DriverError(ErrorCode.SENSOR_FAULT, ...) on any device fault."""
        with self._lock:
            if self._closed:
                raise DriverError(ErrorCode.SENSOR_FAULT, "RealSense driver is closed")
            if self._pipeline is None:
                self.start()
            try:
                frame = self._capture_locked()
            except DriverError:
                self.faults += 1
                self._stop_pipeline()
                raise
            self.captures += 1
            return frame

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Find and check the device, start colour + depth, read intrinsics and depth
        scale, set exposure, build the filters, drop the warm-up frames."""
        with self._lock:
            if self._closed:
                raise DriverError(ErrorCode.SENSOR_FAULT, "RealSense driver is closed")
            if self._pipeline is not None:
                return
            rs = self.rs
            cfg = self.config
            device = self._find_device(raise_errors=True)
            info = self._describe(device)
            serial = info["serial"]
            self._check_device(device, info)
            dw, dh = cfg.depth_size
            rs_cfg = rs.config()
            rs_cfg.enable_device(serial)
            rs_cfg.enable_stream(rs.stream.depth, dw, dh, rs.format.z16, cfg.fps)
            rs_cfg.enable_stream(rs.stream.color, cfg.width, cfg.height, rs.format.rgb8, cfg.fps)
            pipeline = rs.pipeline(self._context)
            try:
                profile = pipeline.start(rs_cfg)
            except RuntimeError as exc:
                raise DriverError(ErrorCode.SENSOR_FAULT, (
                    f"{_who(info)}: cannot start colour {cfg.width}x{cfg.height} rgb8 and depth {dw}x{dh} z16 "
                    f"at {cfg.fps} fps: {exc} (USB {info.get('usb', '?')}; a USB 2 link offers fewer modes)")) from None
            try:
                self._configure(profile, info)
                self._pipeline = pipeline
                self._align = rs.align(rs.stream.color)
                self._filters = self._make_filters()
                self._last_frame_number = None
                self._last_timestamp_ms = None
                self._device_info = info
                for _ in range(cfg.warmup_frames):
                    self._wait_frames()
            except BaseException:
                self._pipeline = None
                _safe_stop(pipeline)
                raise
            log.info("RealSense %s started: colour %dx%d, depth %dx%d, %d fps, depth scale %.6g m",
                     _who(info), cfg.width, cfg.height, dw, dh, cfg.fps, self._depth_scale)

    def close(self) -> None:
        """Stop the pipeline (idempotent); later captures raise SENSOR_FAULT."""
        with self._lock:
            self._closed = True
            self._stop_pipeline()

    def __enter__(self) -> RealSenseCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ device

    def _find_device(self, raise_errors: bool) -> Any:
        rs = self.rs
        self._context = rs.context()
        devices = list(self._context.query_devices())
        want = self.config.serial
        if not devices:
            if raise_errors:
                raise DriverError(
                    ErrorCode.SENSOR_FAULT,
                    "no RealSense device attached (librealsense found 0 devices; "
                    "check the USB 3 cable and udev rules)")
            return None
        described = [self._describe(d) for d in devices]
        if want is not None:
            for d, info in zip(devices, described):
                if info["serial"] == want:
                    return d
            if raise_errors:
                raise DriverError(
                    ErrorCode.SENSOR_FAULT,
                    f"RealSense with serial {want} not attached; attached: "
                    f"{', '.join(_who(i) for i in described)}")
            return None
        if len(devices) > 1:
            if raise_errors:
                raise DriverError(
                    ErrorCode.SENSOR_FAULT,
                    f"{len(devices)} RealSense devices attached "
                    f"({', '.join(_who(i) for i in described)}): set realsense.serial")
            return None
        return devices[0]

    def _describe(self, device: Any) -> dict[str, str]:
        rs = self.rs
        info = {}
        for key, attr in (("name", "name"), ("serial", "serial_number"), ("product_line", "product_line"),
                          ("firmware", "firmware_version"), ("usb", "usb_type_descriptor")):
            field = getattr(rs.camera_info, attr)
            try:
                info[key] = str(device.get_info(field)) if device.supports(field) else ""
            except RuntimeError:
                info[key] = ""
        return info

    def _check_device(self, device: Any, info: dict[str, str]) -> None:
        expected = self.config.expected_product_line
        if info["product_line"] != expected:
            line = info["product_line"] or "unknown"
            raise DriverError(ErrorCode.SENSOR_FAULT, f"wrong device: {_who(info)} has product line {line}; "
                                                      f"expected a {expected} camera (e.g. D435)")
        for what, getter in (("depth", "first_depth_sensor"), ("colour", "first_color_sensor")):
            try:
                getattr(device, getter)()
            except RuntimeError as exc:
                raise DriverError(
                    ErrorCode.SENSOR_FAULT,
                    f"wrong device: {_who(info)} has no {what} sensor ({exc})") from None

    def _configure(self, profile: Any, info: dict[str, str]) -> None:
        rs = self.rs
        cfg = self.config
        device = profile.get_device()
        depth_sensor = device.first_depth_sensor()
        color_sensor = device.first_color_sensor()
        self._depth_scale = float(depth_sensor.get_depth_scale())
        if not (self._depth_scale > 0):
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{_who(info)}: depth scale {self._depth_scale} is not positive")
        # Exposure: the RGB sensor of a D4xx counts in 100 us, the stereo module in us.
        _set_exposure(rs, color_sensor, cfg.color_exposure_us, 100.0, "color_exposure_us", info)
        _set_exposure(rs, depth_sensor, cfg.depth_exposure_us, 1.0, "depth_exposure_us", info)
        if cfg.emitter_enabled is not None:
            if not depth_sensor.supports(rs.option.emitter_enabled):
                raise DriverError(
                    ErrorCode.SENSOR_FAULT,
                    f"{_who(info)}: has no emitter (realsense.emitter_enabled)")
            depth_sensor.set_option(rs.option.emitter_enabled, 1.0 if cfg.emitter_enabled else 0.0)
        intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
        if (int(intr.width), int(intr.height)) != (cfg.width, cfg.height):
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{_who(info)}: colour stream is {intr.width}x{intr.height}, "
                f"expected {cfg.width}x{cfg.height}")
        self._intrinsics = Intrinsics(fx=float(intr.fx), fy=float(intr.fy), cx=float(intr.ppx), cy=float(intr.ppy),
                                      width=int(intr.width), height=int(intr.height))
        coeffs = [float(c) for c in intr.coeffs]
        self._distortion = {"model": str(intr.model), "coeffs": coeffs}
        if any(abs(c) > 1e-6 for c in coeffs):
            log.warning("RealSense %s: colour distortion %s %s is not modelled (pinhole intrinsics are used)",
                        _who(info), intr.model, coeffs)

    def _make_filters(self) -> list[Any]:
        rs = self.rs
        f = self.config.filters
        chain: list[Any] = []
        if f.decimation.enabled:
            dec = rs.decimation_filter()
            dec.set_option(rs.option.filter_magnitude, float(f.decimation.magnitude))
            chain.append(dec)
        use_disparity = f.disparity_domain and (f.spatial.enabled or f.temporal.enabled)
        if use_disparity:
            chain.append(rs.disparity_transform(True))
        if f.spatial.enabled:
            sp = rs.spatial_filter()
            sp.set_option(rs.option.filter_magnitude, float(f.spatial.magnitude))
            sp.set_option(rs.option.filter_smooth_alpha, float(f.spatial.smooth_alpha))
            sp.set_option(rs.option.filter_smooth_delta, float(f.spatial.smooth_delta))
            sp.set_option(rs.option.holes_fill, float(f.spatial.holes_fill))
            chain.append(sp)
        if f.temporal.enabled:
            tp = rs.temporal_filter()
            tp.set_option(rs.option.filter_smooth_alpha, float(f.temporal.smooth_alpha))
            tp.set_option(rs.option.filter_smooth_delta, float(f.temporal.smooth_delta))
            tp.set_option(rs.option.holes_fill, float(f.temporal.persistence))
            chain.append(tp)
        if use_disparity:
            chain.append(rs.disparity_transform(False))
        if f.hole_filling.enabled:
            hf = rs.hole_filling_filter()
            hf.set_option(rs.option.holes_fill, float(f.hole_filling.mode))
            chain.append(hf)
        return chain

    # ------------------------------------------------------------------ capture

    def _wait_frames(self) -> Any:
        try:
            return self._pipeline.wait_for_frames(self.config.frame_timeout_ms)
        except RuntimeError as exc:
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{_who(self._device_info)}: {exc} ms "
                f"(realsense.frame_timeout_ms={self.config.frame_timeout_ms})") from None

    def _capture_locked(self) -> RGBDFrame:
        cfg = self.config
        who = _who(self._device_info)
        # Drop frames queued before this request, so the capture shows the scene as it is now.
        for _ in range(16):
            try:
                if not self._pipeline.poll_for_frames():
                    break
            except RuntimeError as exc:
                raise DriverError(ErrorCode.SENSOR_FAULT, f"{who}: {exc}") from None
        try:
            aligned = None
            for _ in range(cfg.frames_per_capture):
                frames = self._wait_frames()
                for block in self._filters:
                    frames = block.process(frames).as_frameset()
                aligned = self._align.process(frames)
            depth_frame = aligned.get_depth_frame()
            color_frame = aligned.get_color_frame()
        except RuntimeError as exc:
            raise DriverError(ErrorCode.SENSOR_FAULT, f"{who}: processing failed: {exc}") from None
        if not color_frame or not depth_frame:
            missing = "colour" if not color_frame else "depth"
            raise DriverError(ErrorCode.SENSOR_FAULT, f"{who}: the frame set has no {missing} frame")
        number = int(color_frame.get_frame_number())
        ts_ms = float(color_frame.get_timestamp())
        if self._last_frame_number is not None and number <= self._last_frame_number:
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{who}: frozen stream: colour frame number {number} did not advance "
                f"(last {self._last_frame_number})")
        if self._last_timestamp_ms is not None and ts_ms <= self._last_timestamp_ms:
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{who}: frozen stream: colour timestamp {ts_ms} ms did not advance "
                f"(last {self._last_timestamp_ms} ms)")
        K = self._intrinsics
        assert K is not None
        color = np.array(np.asanyarray(color_frame.get_data()), dtype=np.uint8, copy=True)
        z16 = np.asanyarray(depth_frame.get_data())
        if color.shape != (K.height, K.width, 3):
            raise DriverError(
                ErrorCode.SENSOR_FAULT,
                f"{who}: colour frame is {color.shape}, expected ({K.height}, {K.width}, 3)")
        if z16.shape != (K.height, K.width) or z16.dtype != np.uint16:
            raise DriverError(ErrorCode.SENSOR_FAULT, f"{who}: aligned depth is {z16.dtype} {z16.shape}, "
                                                      f"expected uint16 ({K.height}, {K.width})")
        depth = z16.astype(np.float32) * np.float32(self._depth_scale)
        depth[(depth < cfg.depth_min_m) | (depth > cfg.depth_max_m)] = 0.0
        self._last_frame_number = number
        self._last_timestamp_ms = ts_ms
        try:
            domain = str(color_frame.get_frame_timestamp_domain())
        except RuntimeError:
            domain = "unknown"
        meta = {"source": "realsense", "device": self._device_info.get("name", ""),
                "serial": self._device_info.get("serial", ""), "frame_number": number,
                "timestamp_ms": ts_ms, "timestamp_domain": domain, "depth_scale_m": self._depth_scale,
                "distortion": self._distortion, "host_time": time.time()}
        frame = RGBDFrame(color=color, depth=depth, intrinsics=K, stamp=ts_ms / 1000.0, meta=meta)
        frame.validate()
        return frame

    def _stop_pipeline(self) -> None:
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            _safe_stop(pipeline)


# ---------------------------------------------------------------------- helpers

def _who(info: dict[str, str]) -> str:
    name = info.get("name") or "RealSense"
    serial = info.get("serial") or "?"
    return f"{name} (serial {serial})"


def _safe_stop(pipeline: Any) -> None:
    try:
        pipeline.stop()
    except RuntimeError as exc:   # already stopped, or the device is gone
        log.debug("pipeline.stop(): %s", exc)


def _set_exposure(rs: ModuleType, sensor: Any, exposure_us: Any, unit_us: float, field: str,
                  info: dict[str, str]) -> None:
    """Auto exposure on, or off with a fixed exposure (``unit_us`` microseconds per option unit)."""
    auto = rs.option.enable_auto_exposure
    if exposure_us == "auto":
        if sensor.supports(auto):
            sensor.set_option(auto, 1.0)
        return
    if not (sensor.supports(auto) and sensor.supports(rs.option.exposure)):
        raise DriverError(ErrorCode.SENSOR_FAULT, f"{_who(info)}: exposure cannot be set (realsense.{field})")
    value = float(exposure_us) / unit_us
    rng = sensor.get_option_range(rs.option.exposure)
    if not (rng.min <= value <= rng.max):
        raise DriverError(ErrorCode.SENSOR_FAULT, (
            f"{_who(info)}: realsense.{field}={exposure_us} us is outside the sensor's range "
            f"[{rng.min * unit_us:g}, {rng.max * unit_us:g}] us"))
    sensor.set_option(auto, 0.0)
    sensor.set_option(rs.option.exposure, value)
