"""The monitor's pictures: the capture tap, projection, the overlay of the registered capture on
the taught view, the cloud-only fallback, and the size bound of one images message."""

from __future__ import annotations

import base64
import json

import cv2
import numpy as np
import open3d as o3d
import pytest

from mmpa_bt.app.run_images import (
    MAX_MESSAGE_BYTES,
    MAX_WIDTH,
    CaptureTap,
    overlay_image,
    project,
    render_images,
    taught_view,
)
from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.rgbd import Intrinsics, RGBDFrame

K = Intrinsics(fx=400.0, fy=400.0, cx=319.5, cy=239.5, width=640, height=480)


def plane(colour: tuple[int, int, int] = (250, 10, 10), depth_m: float = 1.0) -> RGBDFrame:
    """A fronto-parallel plane at ``depth_m`` whose right half has depth (left half: no reading)."""
    depth = np.zeros((K.height, K.width), dtype=np.float32)
    depth[:, K.width // 2:] = depth_m
    return RGBDFrame(color=np.full((K.height, K.width, 3), colour, dtype=np.uint8), depth=depth, intrinsics=K)


def test_project_keeps_points_in_front_inside_the_image() -> None:
    pts = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [10.0, 0.0, 1.0], [0.1, -0.05, 2.0]])
    uv, inside = project(pts, K)
    assert inside.tolist() == [True, False, False, True]
    assert uv.tolist() == [[319, 239], [339, 229]]


def test_overlay_identity_lands_where_the_capture_saw() -> None:
    taught = np.zeros((K.height, K.width, 3), dtype=np.uint8)
    img, n = overlay_image(taught, K, plane(), np.eye(4))
    assert n > 1000
    assert img[:, K.width // 2 + 5:K.width - 5, 0].mean() > 200        # the capture's red on its own half
    assert img[:, : K.width // 2 - 5, 0].max() == 0                    # nothing where it had no depth


def test_overlay_follows_the_camera_offset() -> None:
    """dT_C maps camera 0 to camera k: a capture from a camera 0.1 m to the right (x) of the taught
    one sees the scene 0.1 m further left; registered back into camera 0 its points move 0.1 m to the
    right: 0.1 m * fx / z = 40 px."""
    dT_C = T_from_xyzrpy([-0.1, 0, 0, 0, 0, 0])        # p_cam_k = dT_C @ p_cam_0
    taught = np.zeros((K.height, K.width, 3), dtype=np.uint8)
    shifted, _ = overlay_image(taught, K, plane(), dT_C)
    cols = np.nonzero(shifted[K.height // 2, :, 0] > 200)[0]
    assert K.width // 2 + 40 - 1 <= cols.min() <= K.width // 2 + 40 + 1
    assert shifted[:, : K.width // 2 + 38, 0].max() == 0


def test_capture_tap_keeps_the_last_frame_and_delegates() -> None:
    class Camera:
        serial = "abc"

        def __init__(self):
            self.frames = [plane((1, 2, 3)), plane((4, 5, 6))]

        def capture(self):
            return self.frames.pop(0)

        def is_alive(self):
            return True

    tap = CaptureTap(Camera())
    assert tap.last is None and tap.is_alive() and tap.serial == "abc"
    first = tap.capture()
    assert tap.last is first
    second = tap.capture()
    assert tap.last is second and tuple(second.color[0, 0]) == (4, 5, 6)


class CloudOnlyBundle:
    reference_frame = None

    def __init__(self):
        cloud = o3d.geometry.PointCloud()
        cloud.points = o3d.utility.Vector3dVector(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]]))
        cloud.colors = o3d.utility.Vector3dVector(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]))
        self.reference = cloud


def test_taught_view_falls_back_to_the_reference_cloud() -> None:
    img, K0 = taught_view(CloudOnlyBundle(), K)
    assert K0 == K and img.shape == (K.height, K.width, 3)
    assert tuple(img[239, 319]) == (0, 255, 0) and tuple(img[239, 359]) == (0, 0, 255)


class FrameBundle:
    def __init__(self, frame: RGBDFrame):
        self.reference_frame = frame
        self.reference = None


@pytest.mark.parametrize("with_estimate", [True, False])
def test_images_are_small_jpegs(with_estimate: bool) -> None:
    rng = np.random.default_rng(0)
    noisy = RGBDFrame(color=rng.integers(0, 256, (K.height, K.width, 3), dtype=np.uint8),   # JPEG's worst case
                      depth=np.full((K.height, K.width), 0.8, dtype=np.float32), intrinsics=K)
    body = render_images(noisy, np.eye(4) if with_estimate else None, FrameBundle(noisy))
    assert len(json.dumps(body)) < MAX_MESSAGE_BYTES
    assert (body["overlay"] is not None) == with_estimate
    for name in ("capture", "taught") + (("overlay",) if with_estimate else ()):
        img = cv2.imdecode(np.frombuffer(base64.b64decode(body[name]), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (K.height * MAX_WIDTH // K.width, MAX_WIDTH, 3)
