"""ChArUco detection in one colour image and the board's pose in the camera (``T_camera_board``).

``cv2.aruco.CharucoDetector`` finds the markers and interpolates the chessboard corners
(sub-pixel); ``CharucoBoard.matchImagePoints`` pairs them with their board points, and
``cv2.solvePnP`` (IPPE for a plane, then Levenberg-Marquardt) gives the board pose with the
frame's pinhole intrinsics (no distortion: the frames carry none). Pixels: (u, v) with pixel
centres at integer coordinates, as mmpa_bt.rgbd. Board points in OpenCV's board frame
(mmpa_bt.calibration.board), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpa_bt.calibration.board import BoardSpec, charuco_board
from mmpa_bt.geometry import make_T
from mmpa_bt.rgbd import Intrinsics

__all__ = ["MIN_CORNERS", "BoardObservation", "camera_matrix", "detect_board", "project", "solve_board_pose"]

#: fewer ChArUco corners than this in a frame: the board counts as not detected
MIN_CORNERS = 8


@dataclass(frozen=True)
class BoardObservation:
    """The board seen in one frame: corner ``ids`` (N,), pixels ``image_points`` (N, 2), their
    board points ``object_points`` (N, 3, m), the board pose ``T_camera_board`` (4x4) and the
    RMS reprojection error of that pose (px)."""

    ids: np.ndarray
    image_points: np.ndarray
    object_points: np.ndarray
    T_camera_board: np.ndarray
    rms_px: float

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))


def camera_matrix(K: Intrinsics) -> np.ndarray:
    """OpenCV's 3x3 camera matrix of pinhole intrinsics."""
    return np.array([[K.fx, 0.0, K.cx], [0.0, K.fy, K.cy], [0.0, 0.0, 1.0]])


def project(K: Intrinsics, T_camera_board: np.ndarray, object_points: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) of board points (N, 3, m) seen from the camera (pinhole, no distortion)."""
    p = object_points @ T_camera_board[:3, :3].T + T_camera_board[:3, 3]
    return np.stack([K.fx * p[:, 0] / p[:, 2] + K.cx, K.fy * p[:, 1] / p[:, 2] + K.cy], axis=1)


def detect_board(color_rgb: np.ndarray, K: Intrinsics, spec: BoardSpec,
                 min_corners: int = MIN_CORNERS) -> BoardObservation | None:
    """The board in an RGB uint8 image (H, W, 3) or a grey one (H, W), or None when fewer than
    ``min_corners`` corners are found, they are collinear, or the pose cannot be solved."""
    import cv2

    img = np.asarray(color_rgb)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"detect_board: expected a uint8 (H, W, 3) or (H, W) image, got {img.dtype} {img.shape}")
    board = charuco_board(spec)
    params = cv2.aruco.CharucoParameters()
    params.minMarkers = 2
    detector = cv2.aruco.CharucoDetector(board, params)
    corners, ids, _, _ = detector.detectBoard(img)
    if ids is None or corners is None or len(ids) < min_corners:
        return None
    if board.checkCharucoCornersCollinear(ids):
        return None
    obj, imgp = board.matchImagePoints(corners, ids)
    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3)
    imgp = np.asarray(imgp, dtype=np.float64).reshape(-1, 2)
    pose = solve_board_pose(obj, imgp, K)
    if pose is None:
        return None
    T, rms = pose
    return BoardObservation(ids=np.asarray(ids).reshape(-1).astype(int), image_points=imgp, object_points=obj,
                            T_camera_board=T, rms_px=rms)


def solve_board_pose(object_points: np.ndarray, image_points: np.ndarray, K: Intrinsics) -> tuple[np.ndarray, float] | None:
    """``(T_camera_board, RMS px)`` of planar board points (N, 3) seen at pixels (N, 2): solvePnP
    (IPPE, then Levenberg-Marquardt) with the pinhole ``K``; None when it fails or the board is
    behind the camera."""
    import cv2

    obj = np.ascontiguousarray(object_points, dtype=np.float64).reshape(-1, 3)
    imgp = np.ascontiguousarray(image_points, dtype=np.float64).reshape(-1, 2)
    Km = camera_matrix(K)
    dist = np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(obj, imgp, Km, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, imgp, Km, dist, rvec, tvec)
    T = make_T(cv2.Rodrigues(rvec)[0], tvec.reshape(3))
    if T[2, 3] <= 0:
        return None
    return T, float(np.sqrt(np.mean(np.sum((project(K, T, obj) - imgp) ** 2, axis=1))))
