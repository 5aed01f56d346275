"""The monitor's pictures of an IPE iteration: the capture, the taught image, the overlay.

Frames: the capture's cloud is in camera k's optical frame; registration maps it into the
taught camera's (camera 0) frame, ``p_cam_0 = inv(dT_C) @ p_cam_k`` (mmpa_bt.ipe), where it is
projected with the taught frame's pinhole intrinsics (pixels) onto the taught image. A good
estimate lays the capture's points onto the same scene points of the taught image.

Images are downsampled to at most :data:`MAX_WIDTH` pixels wide and JPEG-encoded, so that one
``runner/images`` message stays under :data:`MAX_MESSAGE_BYTES`.
"""

from __future__ import annotations

import base64
import threading
from typing import Any

import numpy as np

from mmpa_bt.rgbd import Intrinsics, RGBDFrame, frame_points

MAX_WIDTH = 320
JPEG_QUALITY = 80
#: a bound on one images message (base64 JSON); tests check it
MAX_MESSAGE_BYTES = 256 * 1024
#: at most this many capture points are projected (a stride over the depth image)
MAX_OVERLAY_POINTS = 40_000


class CaptureTap:
    """A camera client that keeps the last frame it returned (thread-safe); everything else
    is the wrapped client's. The IPE behaviour captures through it in its worker thread."""

    def __init__(self, camera: Any):
        self._camera = camera
        self._lock = threading.Lock()
        self._last: RGBDFrame | None = None

    def capture(self) -> RGBDFrame:
        frame = self._camera.capture()
        with self._lock:
            self._last = frame
        return frame

    def is_alive(self) -> bool:
        return bool(self._camera.is_alive())

    @property
    def last(self) -> RGBDFrame | None:
        with self._lock:
            return self._last

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)


def _jpeg(image_rgb: np.ndarray) -> bytes:
    import cv2

    h, w = image_rgb.shape[:2]
    if w > MAX_WIDTH:
        image_rgb = cv2.resize(image_rgb, (MAX_WIDTH, max(1, round(h * MAX_WIDTH / w))), interpolation=cv2.INTER_AREA)
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(image_rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return data.tobytes()


def project(points_cam: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u, v) as int arrays of the points (N, 3, camera frame, metres) in front
    of the camera that fall inside the image, and the mask of those points."""
    z = points_cam[:, 2]
    front = z > 1e-6
    u = np.full(len(z), -1.0)
    v = np.full(len(z), -1.0)
    u[front] = K.fx * points_cam[front, 0] / z[front] + K.cx
    v[front] = K.fy * points_cam[front, 1] / z[front] + K.cy
    inside = front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    return np.stack([u[inside], v[inside]], axis=1).astype(int), inside


def overlay_image(taught_rgb: np.ndarray, K_taught: Intrinsics, capture: RGBDFrame, dT_C: np.ndarray) -> tuple[np.ndarray, int]:
    """The taught image, dimmed, with the capture's points registered into the taught camera
    (``inv(dT_C)``) drawn in their own colours; returns (image, points drawn)."""
    stride = max(1, int(np.ceil(np.sqrt(capture.depth.size / MAX_OVERLAY_POINTS))))
    pts, cols = frame_points(capture, stride=stride)
    out = (np.asarray(taught_rgb, dtype=np.float32) * 0.35).astype(np.uint8)
    if len(pts) == 0:
        return out, 0
    T = np.linalg.inv(np.asarray(dT_C, dtype=float))
    p0 = pts @ T[:3, :3].T + T[:3, 3]
    uv, inside = project(p0, K_taught)
    colours = np.asarray(cols)[inside]
    colours = (colours * 255.0).clip(0, 255).astype(np.uint8) if colours.dtype.kind == "f" else colours.astype(np.uint8)
    dot = min(stride, 3)         # stride x stride dots: a dense overlay, visible after the downsampling
    for du in range(dot):
        for dv in range(dot):
            u = np.clip(uv[:, 0] + du, 0, K_taught.width - 1)
            v = np.clip(uv[:, 1] + dv, 0, K_taught.height - 1)
            out[v, u] = colours
    return out, int(len(uv))


def cloud_image(points_cam: np.ndarray, colours: np.ndarray, K: Intrinsics) -> np.ndarray:
    """An image of a coloured cloud (camera frame) through ``K``: the taught image of a bundle
    that keeps only its reference cloud."""
    img = np.zeros((K.height, K.width, 3), dtype=np.uint8)
    uv, inside = project(np.asarray(points_cam, dtype=float), K)
    c = np.asarray(colours)[inside]
    img[uv[:, 1], uv[:, 0]] = (c * 255.0).clip(0, 255).astype(np.uint8) if c.dtype.kind == "f" else c
    return img


def taught_view(bundle: Any, fallback: Intrinsics) -> tuple[np.ndarray, Intrinsics]:
    """The taught colour image and its intrinsics: the bundle's reference frame, else its
    reference cloud drawn through ``fallback`` (the capture's intrinsics)."""
    frame = getattr(bundle, "reference_frame", None)
    if frame is not None:
        return np.asarray(frame.color, dtype=np.uint8), frame.intrinsics
    ref = bundle.reference
    pts = np.asarray(ref.points)
    cols = np.asarray(ref.colors) if ref.has_colors() else np.ones_like(pts)
    return cloud_image(pts, cols, fallback), fallback


def render_images(capture: RGBDFrame, dT_C: np.ndarray | None, bundle: Any) -> dict[str, Any]:
    """The images message body (without envelope): base64 JPEGs ``capture``, ``taught`` and,
    when the iteration produced an estimate, ``overlay`` (registered capture on the taught view)."""
    taught_rgb, K0 = taught_view(bundle, capture.intrinsics)
    body: dict[str, Any] = {"capture": _b64(_jpeg(np.asarray(capture.color, dtype=np.uint8))),
                            "taught": _b64(_jpeg(taught_rgb)), "overlay": None, "overlay_points": 0}
    if dT_C is not None:
        img, n = overlay_image(taught_rgb, K0, capture, dT_C)
        body["overlay"] = _b64(_jpeg(img))
        body["overlay_points"] = n
    return body


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")
