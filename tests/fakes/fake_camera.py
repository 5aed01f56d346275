"""FakeCamera: a CameraClient returning given frames, an empty frame, or raising."""

from __future__ import annotations

import threading

import numpy as np

from drivers.interfaces import DriverError
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

SMALL_INTRINSICS = Intrinsics(fx=10.0, fy=10.0, cx=3.5, cy=2.5, width=8, height=6)


def small_frame(depth_m: float = 1.0, intrinsics: Intrinsics = SMALL_INTRINSICS) -> RGBDFrame:
    """An 8x6 frame with a constant depth (0 -> an empty frame) and a colour ramp."""
    H, W = intrinsics.height, intrinsics.width
    color = np.zeros((H, W, 3), dtype=np.uint8)
    color[..., 0] = np.linspace(0, 255, W, dtype=np.uint8)[None, :]
    color[..., 1] = np.linspace(0, 255, H, dtype=np.uint8)[:, None]
    depth = np.full((H, W), depth_m, dtype=np.float32)
    return RGBDFrame(color=color, depth=depth, intrinsics=intrinsics)


class FakeCamera:
    """Returns ``frames`` in turn (the last one repeats), or scripted faults.

    ``gate``: when set, ``capture`` waits for it (up to ``gate_timeout_s``) before
    returning, to hold a capture in flight (preemption tests).
    """

    def __init__(self, frames: list[RGBDFrame] | None = None, gate: threading.Event | None = None,
                 gate_timeout_s: float = 10.0):
        self.frames = list(frames) if frames else [small_frame()]
        self.gate = gate
        self.gate_timeout_s = gate_timeout_s
        self.alive = True
        self.captures = 0
        self._error: DriverError | None = None
        self._empty = False

    def return_empty(self) -> None:
        """Every capture returns a frame without depth readings."""
        self._empty = True

    def raise_on_capture(self, code: str = "CAMERA_FAULT", message: str = "fake camera fault") -> None:
        self._error = DriverError(code, message)

    def drop(self) -> None:
        self.alive = False

    def is_alive(self) -> bool:
        return self.alive

    def capture(self) -> RGBDFrame:
        if self.gate is not None:
            self.gate.wait(self.gate_timeout_s)
        if not self.alive:
            raise DriverError("DRIVER_LOST", "fake camera driver is gone")
        self.captures += 1
        if self._error is not None:
            raise self._error
        if self._empty:
            return small_frame(depth_m=0.0, intrinsics=self.frames[0].intrinsics)
        return self.frames[min(self.captures, len(self.frames)) - 1]
