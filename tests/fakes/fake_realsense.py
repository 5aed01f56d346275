"""A fake of the part of the ``pyrealsense2`` interface the RealSense driver uses.

Names and return conventions follow pyrealsense2 2.5x: ``context().query_devices()``,
``device.get_info(camera_info.X)`` / ``supports``, ``config.enable_device`` /
``enable_stream(stream, w, h, format, fps)``, ``pipeline(ctx).start(cfg)`` -> a profile
with ``get_device()`` and ``get_stream(stream).as_video_stream_profile().get_intrinsics()``
(``fx fy ppx ppy width height model coeffs``), sensors with ``get_depth_scale``,
``supports/get_option/set_option/get_option_range`` (``min max step default``),
``wait_for_frames(timeout_ms)`` (raises ``RuntimeError("Frame didn't arrive within N")``),
``poll_for_frames()`` (a falsy frame set when none is queued), frames with ``get_data``
(a buffer: ``np.asanyarray`` gives HxWx3 uint8 for rgb8, HxW uint16 for z16),
``get_frame_number``, ``get_timestamp`` (ms), ``get_frame_timestamp_domain``; processing
blocks ``align(stream.color)``, ``decimation_filter``, ``spatial_filter``,
``temporal_filter``, ``hole_filling_filter``, ``disparity_transform(bool)`` with
``set_option`` and ``process(frame)`` (a frame set in, a frame set out).

Use an instance as the module: ``rs = FakeRealSense([FakeDevice()])`` then
``RealSenseCamera(cfg, rs_module=rs)``. Scripted faults on the device: ``timeouts``
(the next N waits time out), ``frozen`` (frame number and timestamp stop advancing),
``unplug()`` (gone from the device list; waits time out), unsupported stream modes.

The scene: a plane at ``plane_depth_m`` (z16 = depth / depth_scale) with a hole of no
readings in the top-left quarter, and a colour ramp; the aligned depth is the depth image
resampled to the colour size (nearest neighbour), as for a depth camera coaxial with colour.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np


class stream(enum.Enum):
    depth = 1
    color = 2
    infrared = 3


class format(enum.Enum):
    z16 = 1
    rgb8 = 2
    bgr8 = 3
    y8 = 4


class camera_info(enum.Enum):
    name = 0
    serial_number = 1
    firmware_version = 2
    product_line = 3
    usb_type_descriptor = 4
    product_id = 5


class option(enum.Enum):
    exposure = 1
    enable_auto_exposure = 2
    emitter_enabled = 3
    filter_magnitude = 4
    filter_smooth_alpha = 5
    filter_smooth_delta = 6
    holes_fill = 7
    gain = 8


class timestamp_domain(enum.Enum):
    hardware_clock = 0
    system_time = 1
    global_time = 2


class distortion(enum.Enum):
    none = 0
    brown_conrady = 1
    inverse_brown_conrady = 2


@dataclass
class option_range:
    min: float
    max: float
    step: float
    default: float


@dataclass
class intrinsics:
    width: int
    height: int
    ppx: float
    ppy: float
    fx: float
    fy: float
    model: distortion = distortion.inverse_brown_conrady
    coeffs: list[float] = field(default_factory=lambda: [0.0] * 5)


# ---------------------------------------------------------------------- device

class FakeSensor:
    """A sensor with options (ranges) and an optional depth scale."""

    def __init__(self, name: str, options: dict[option, option_range], depth_scale: float | None = None):
        self.name = name
        self.ranges = dict(options)
        self.values = {o: r.default for o, r in options.items()}
        self.depth_scale = depth_scale
        self.set_calls: list[tuple[option, float]] = []

    def supports(self, opt: option) -> bool:
        return opt in self.ranges

    def get_option(self, opt: option) -> float:
        if opt not in self.ranges:
            raise RuntimeError(f"object doesn't support option #{opt.value}")
        return self.values[opt]

    def set_option(self, opt: option, value: float) -> None:
        r = self.ranges.get(opt)
        if r is None:
            raise RuntimeError(f"object doesn't support option #{opt.value}")
        if not (r.min <= value <= r.max):
            raise RuntimeError(f"invalid value for option {opt.name}: {value} out of range [{r.min}, {r.max}]")
        self.values[opt] = float(value)
        self.set_calls.append((opt, float(value)))

    def get_option_range(self, opt: option) -> option_range:
        if opt not in self.ranges:
            raise RuntimeError(f"object doesn't support option #{opt.value}")
        return self.ranges[opt]

    def get_depth_scale(self) -> float:
        if self.depth_scale is None:
            raise RuntimeError("not a depth sensor")
        return self.depth_scale


#: Stream modes of a D435 used by the tests: (stream, width, height, format, fps).
D435_MODES: frozenset[tuple[stream, int, int, format, int]] = frozenset(
    {(stream.depth, w, h, format.z16, f) for (w, h) in ((1280, 720), (848, 480), (640, 480), (424, 240))
     for f in (6, 15, 30)}
    | {(stream.color, w, h, fm, f) for (w, h) in ((1280, 720), (640, 480), (424, 240), (320, 240))
       for fm in (format.rgb8, format.bgr8) for f in (6, 15, 30)})


class FakeDevice:
    """One attached camera (a D435 by default) with scripted faults."""

    def __init__(self, name: str = "Intel RealSense D435", serial: str = "123456789012",
                 product_line: str | None = "D400", firmware: str = "5.16.0.1", usb: str = "3.2",
                 depth_scale: float = 0.001, has_color: bool = True,
                 modes: frozenset = D435_MODES, plane_depth_m: float = 0.8,
                 color_coeffs: list[float] | None = None):
        self.info = {camera_info.name: name, camera_info.serial_number: serial,
                     camera_info.firmware_version: firmware, camera_info.usb_type_descriptor: usb,
                     camera_info.product_id: "0B07"}
        if product_line is not None:
            self.info[camera_info.product_line] = product_line
        self.depth_sensor = FakeSensor("Stereo Module", {
            option.exposure: option_range(1, 165000, 1, 8500),
            option.enable_auto_exposure: option_range(0, 1, 1, 1),
            option.emitter_enabled: option_range(0, 2, 1, 1),
            option.gain: option_range(16, 248, 1, 16)}, depth_scale=depth_scale)
        self.color_sensor = FakeSensor("RGB Camera", {
            option.exposure: option_range(1, 10000, 1, 156),
            option.enable_auto_exposure: option_range(0, 1, 1, 1),
            option.gain: option_range(0, 128, 1, 64)}) if has_color else None
        self.modes = modes
        self.plane_depth_m = plane_depth_m
        self.color_coeffs = color_coeffs or [0.0] * 5
        # scripted faults
        self.timeouts = 0              # the next N wait_for_frames time out
        self.frozen = False            # frame number / timestamp stop advancing
        self.attached = True
        self.queued = 0                # frame sets waiting (poll_for_frames returns them)
        # state
        self.streaming = False
        self.frame_number = 0
        self.timestamp_ms = 1.7e12
        self.starts = 0
        self.stops = 0
        self.waits = 0

    @property
    def serial(self) -> str:
        return self.info[camera_info.serial_number]

    def unplug(self) -> None:
        self.attached = False

    def supports(self, info: camera_info) -> bool:
        return info in self.info

    def get_info(self, info: camera_info) -> str:
        if info not in self.info:
            raise RuntimeError(f"info {info.name} is not supported by the device")
        return self.info[info]

    def first_depth_sensor(self) -> FakeSensor:
        return self.depth_sensor

    def first_color_sensor(self) -> FakeSensor:
        if self.color_sensor is None:
            raise RuntimeError("Could not find requested sensor type!")
        return self.color_sensor

    # frames ------------------------------------------------------------------

    def color_intrinsics(self, w: int, h: int) -> intrinsics:
        s = w / 640.0
        return intrinsics(width=w, height=h, ppx=w / 2.0 - 0.5 + 3.25 * s, ppy=h / 2.0 - 0.5 - 1.75 * s,
                          fx=615.25 * s, fy=615.5 * s, coeffs=list(self.color_coeffs))

    def next_frameset(self, color_size: tuple[int, int], depth_size: tuple[int, int]) -> FakeFrameset:
        if not self.frozen:
            self.frame_number += 1
            self.timestamp_ms += 1000.0 / 30.0
        (cw, ch), (dw, dh) = color_size, depth_size
        v, u = np.mgrid[0:ch, 0:cw]
        color = np.stack([(u * 255 // max(cw - 1, 1)), (v * 255 // max(ch - 1, 1)),
                          np.full_like(u, self.frame_number % 256)], axis=-1).astype(np.uint8)
        z = np.full((dh, dw), int(round(self.plane_depth_m / self.depth_sensor.depth_scale)), dtype=np.uint16)
        z[: dh // 4, : dw // 4] = 0            # a hole: no readings
        return FakeFrameset(color=FakeFrame(color, self.frame_number, self.timestamp_ms),
                            depth=FakeFrame(z, self.frame_number, self.timestamp_ms))


# ---------------------------------------------------------------------- frames

class FakeFrame:
    def __init__(self, data: np.ndarray, number: int, timestamp_ms: float,
                 domain: timestamp_domain = timestamp_domain.global_time):
        self._data = data
        self._number = number
        self._ts = timestamp_ms
        self._domain = domain

    def __bool__(self) -> bool:
        return True

    def get_data(self) -> memoryview:
        view = memoryview(self._data)   # np.asanyarray(view) gives the array back
        return view

    def get_frame_number(self) -> int:
        return self._number

    def get_timestamp(self) -> float:
        return self._ts

    def get_frame_timestamp_domain(self) -> timestamp_domain:
        return self._domain

    def get_width(self) -> int:
        return self._data.shape[1]

    def get_height(self) -> int:
        return self._data.shape[0]

    def replace(self, data: np.ndarray) -> FakeFrame:
        return FakeFrame(data, self._number, self._ts, self._domain)


class FakeFrameset:
    def __init__(self, color: FakeFrame | None = None, depth: FakeFrame | None = None, empty: bool = False):
        self.color, self.depth, self._empty = color, depth, empty

    def __bool__(self) -> bool:
        return not self._empty

    def as_frameset(self) -> FakeFrameset:
        return self

    def get_color_frame(self) -> FakeFrame | None:
        return self.color

    def get_depth_frame(self) -> FakeFrame | None:
        return self.depth

    def get_frame_number(self) -> int:
        return (self.color or self.depth).get_frame_number()


# ---------------------------------------------------------------- context/config

class FakeContext:
    def __init__(self, rs: FakeRealSense):
        self._rs = rs

    def query_devices(self) -> list[FakeDevice]:
        return [d for d in self._rs.devices if d.attached]


class FakeConfig:
    def __init__(self):
        self.serial: str | None = None
        self.streams: list[tuple[stream, int, int, format, int]] = []

    def enable_device(self, serial: str) -> None:
        self.serial = serial

    def enable_stream(self, s: stream, width: int, height: int, fmt: format, fps: int) -> None:
        self.streams.append((s, width, height, fmt, fps))


class FakeVideoStreamProfile:
    def __init__(self, intr: intrinsics):
        self._intr = intr

    def as_video_stream_profile(self) -> FakeVideoStreamProfile:
        return self

    def get_intrinsics(self) -> intrinsics:
        return self._intr


class FakePipelineProfile:
    def __init__(self, device: FakeDevice, color_size: tuple[int, int]):
        self._device = device
        self._color_size = color_size

    def get_device(self) -> FakeDevice:
        return self._device

    def get_stream(self, s: stream) -> FakeVideoStreamProfile:
        if s != stream.color:
            raise RuntimeError("fake: only the colour stream profile is modelled")
        return FakeVideoStreamProfile(self._device.color_intrinsics(*self._color_size))


class FakePipeline:
    def __init__(self, ctx: FakeContext | None = None):
        self._rs = ctx._rs if ctx is not None else None
        self.device: FakeDevice | None = None
        self.color_size = (0, 0)
        self.depth_size = (0, 0)

    def start(self, cfg: FakeConfig) -> FakePipelineProfile:
        devices = [d for d in self._rs.devices if d.attached] if self._rs else []
        if cfg.serial is not None:
            devices = [d for d in devices if d.serial == cfg.serial]
        if not devices:
            raise RuntimeError("No device connected")
        dev = devices[0]
        if dev.streaming:
            raise RuntimeError("xioctl(VIDIOC_S_FMT) failed, errno=16 Last Error: Device or resource busy")
        for req in cfg.streams:
            if req not in dev.modes or (req[0] == stream.color and dev.color_sensor is None):
                raise RuntimeError("Couldn't resolve requests")
        sizes = {s: (w, h) for (s, w, h, _f, _fps) in cfg.streams}
        self.color_size, self.depth_size = sizes[stream.color], sizes[stream.depth]
        dev.streaming = True
        dev.starts += 1
        self.device = dev
        return FakePipelineProfile(dev, self.color_size)

    def stop(self) -> None:
        if self.device is None or not self.device.streaming:
            raise RuntimeError("stop() cannot be called before start()")
        self.device.streaming = False
        self.device.stops += 1

    def wait_for_frames(self, timeout_ms: int = 5000) -> FakeFrameset:
        dev = self.device
        if dev is None or not dev.streaming:
            raise RuntimeError("wait_for_frames cannot be called before start()")
        dev.waits += 1
        if not dev.attached or dev.timeouts > 0:
            dev.timeouts = max(0, dev.timeouts - 1)
            raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
        dev.queued = 0
        return dev.next_frameset(self.color_size, self.depth_size)

    def poll_for_frames(self) -> FakeFrameset:
        dev = self.device
        if dev is None or not dev.streaming:
            raise RuntimeError("poll_for_frames cannot be called before start()")
        if dev.queued > 0 and dev.attached:
            dev.queued -= 1
            return dev.next_frameset(self.color_size, self.depth_size)
        return FakeFrameset(empty=True)


# ------------------------------------------------------------------ processing

class _Block:
    """A processing block with options; ``processed`` counts its frame sets."""

    options_supported: tuple[option, ...] = ()

    def __init__(self, rs: FakeRealSense):
        self.options: dict[option, float] = {}
        self.processed = 0
        rs.blocks.append(self)

    def set_option(self, opt: option, value: float) -> None:
        if opt not in self.options_supported:
            raise RuntimeError(f"object doesn't support option #{opt.value}")
        self.options[opt] = float(value)

    def process(self, fs: FakeFrameset) -> FakeFrameset:
        self.processed += 1
        return FakeFrameset(color=fs.color, depth=fs.depth.replace(self._depth(fs.depth._data)))

    def _depth(self, z: np.ndarray) -> np.ndarray:
        return z


class FakeDecimation(_Block):
    options_supported = (option.filter_magnitude,)

    def _depth(self, z: np.ndarray) -> np.ndarray:
        m = int(self.options.get(option.filter_magnitude, 2))
        return z[::m, ::m].copy()


class FakeSpatial(_Block):
    options_supported = (option.filter_magnitude, option.filter_smooth_alpha, option.filter_smooth_delta,
                         option.holes_fill)


class FakeTemporal(_Block):
    options_supported = (option.filter_smooth_alpha, option.filter_smooth_delta, option.holes_fill)


class FakeHoleFilling(_Block):
    """Fills every zero with the nearest reading to its right on the row (a fill-from-side rule)."""

    options_supported = (option.holes_fill,)

    def _depth(self, z: np.ndarray) -> np.ndarray:
        out = z.copy()
        for row in out:
            valid = np.flatnonzero(row)
            if valid.size:
                idx = np.searchsorted(valid, np.arange(row.size)).clip(0, valid.size - 1)
                row[row == 0] = row[valid[idx]][row == 0]
        return out


class FakeDisparity(_Block):
    def __init__(self, rs: FakeRealSense, to_disparity: bool):
        super().__init__(rs)
        self.to_disparity = bool(to_disparity)


class FakeAlign:
    """Resamples depth to the colour size (nearest neighbour)."""

    def __init__(self, rs: FakeRealSense, to: stream):
        if to != stream.color:
            raise RuntimeError("fake: only align(stream.color) is modelled")
        self.processed = 0
        rs.aligns.append(self)

    def process(self, fs: FakeFrameset) -> FakeFrameset:
        self.processed += 1
        ch, cw = fs.color._data.shape[:2]
        z = fs.depth._data
        rows = (np.arange(ch) * z.shape[0]) // ch
        cols = (np.arange(cw) * z.shape[1]) // cw
        return FakeFrameset(color=fs.color, depth=fs.depth.replace(z[rows][:, cols]))


# ---------------------------------------------------------------------- module

class FakeRealSense:
    """Stands in for the ``pyrealsense2`` module (pass it as ``rs_module``)."""

    stream = stream
    format = format
    camera_info = camera_info
    option = option
    timestamp_domain = timestamp_domain
    distortion = distortion
    intrinsics = intrinsics
    option_range = option_range
    config = FakeConfig

    def __init__(self, devices: list[FakeDevice] | None = None):
        self.devices = list(devices or [])
        self.blocks: list[_Block] = []
        self.aligns: list[FakeAlign] = []
        self.pipelines: list[FakePipeline] = []

    def context(self) -> FakeContext:
        return FakeContext(self)

    def pipeline(self, ctx: FakeContext | None = None) -> FakePipeline:
        p = FakePipeline(ctx if ctx is not None else self.context())
        self.pipelines.append(p)
        return p

    def align(self, to: stream) -> FakeAlign:
        return FakeAlign(self, to)

    def decimation_filter(self) -> FakeDecimation:
        return FakeDecimation(self)

    def spatial_filter(self) -> FakeSpatial:
        return FakeSpatial(self)

    def temporal_filter(self) -> FakeTemporal:
        return FakeTemporal(self)

    def hole_filling_filter(self) -> FakeHoleFilling:
        return FakeHoleFilling(self)

    def disparity_transform(self, transform_to_disparity: bool = True) -> FakeDisparity:
        return FakeDisparity(self, transform_to_disparity)
