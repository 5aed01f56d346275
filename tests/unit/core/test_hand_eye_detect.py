"""ChArUco boards and their detection (mmpa_bt.calibration.board / detect), without the simulator."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.calibration.board import BoardSpec, board_image
from mmpa_bt.calibration.detect import camera_matrix, detect_board, project
from mmpa_bt.geometry import T_from_xyzrpy, inv_T, make_T, rotation_angle_deg
from mmpa_bt.rgbd import Intrinsics

K = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)
SPEC = BoardSpec()


@pytest.mark.parametrize("kwargs, match", [
    ({"squares_x": 2}, "3 x 3"),
    ({"marker_m": 0.035}, "marker_m"),
    ({"square_m": -1.0}, "square_m"),
    ({"dictionary": "DICT_9X9_1"}, "unknown dictionary"),
    ({"squares_x": 12, "squares_y": 10, "dictionary": "DICT_4X4_50"}, "need 60 markers"),
])
def test_bad_boards_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BoardSpec(**kwargs)


def test_board_image_size_and_margin():
    img = board_image(SPEC, px_per_square=20, margin_px=5)
    assert img.shape == (5 * 20 + 10, 7 * 20 + 10) and img.dtype == np.uint8
    assert np.all(img[:5] == 255) and np.all(img[:, :5] == 255)
    with pytest.raises(ValueError):
        board_image(SPEC, px_per_square=4)


def _view(T_camera_board: np.ndarray, px_per_square: int = 64) -> np.ndarray:
    """The printed board (white margin) warped into a 640 x 480 image by the plane's homography."""
    import cv2

    margin = 20
    img = board_image(SPEC, px_per_square, margin)
    texel = SPEC.square_m / px_per_square
    # texture pixel (u, v) centre -> board point ((u + 0.5) * texel - margin_m, ...), z = 0
    S = np.array([[texel, 0, 0.5 * texel - margin * texel], [0, texel, 0.5 * texel - margin * texel], [0, 0, 1.0]])
    R, t = T_camera_board[:3, :3], T_camera_board[:3, 3]
    H = camera_matrix(K) @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
    out = cv2.warpPerspective(img, H, (K.width, K.height), flags=cv2.INTER_AREA, borderValue=120)
    return np.repeat(out[..., None], 3, axis=2)


def test_detection_gives_the_board_pose():
    T = make_T(None, [-0.12, -0.08, 0.38]) @ T_from_xyzrpy([0, 0, 0, 18.0, -12.0, 8.0])
    obs = detect_board(_view(T), K, SPEC)
    assert obs is not None and obs.n_corners == SPEC.n_corners
    assert np.linalg.norm(obs.T_camera_board[:3, 3] - T[:3, 3]) < 0.5e-3
    assert rotation_angle_deg(inv_T(T) @ obs.T_camera_board) < 0.15
    assert obs.rms_px < 0.3
    assert np.allclose(project(K, obs.T_camera_board, obs.object_points), obs.image_points, atol=1.0)


def test_no_board_and_a_bad_image():
    assert detect_board(np.full((480, 640, 3), 128, np.uint8), K, SPEC) is None
    # too far away: markers too small to decode
    far = make_T(None, [-0.12, -0.08, 3.5])
    assert detect_board(_view(far), K, SPEC) is None
    with pytest.raises(ValueError, match="uint8"):
        detect_board(np.zeros((480, 640), np.float32), K, SPEC)
