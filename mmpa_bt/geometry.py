"""SE(3) helpers, the one rigid-transform check and the paper's pose-error metrics.

Conventions (DESIGN.md §3): a transform is a 4x4 float array named ``T_<to>_<from>``
so that ``p_to = T_to_from @ p_from``. Translations are metres. Human-facing
6-vectors are ``[x, y, z, roll, pitch, yaw]`` in metres and degrees, with
roll/pitch/yaw the extrinsic x-y-z Euler angles (``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "make_T",
    "inv_T",
    "as_rigid",
    "is_rigid",
    "T_from_xyzrpy",
    "xyzrpy_from_T",
    "T_from_xyz_quat",
    "xyz_quat_from_T",
    "rotation_angle_deg",
    "translation_norm",
    "E_R",
    "E_t",
    "transform_points",
]


def make_T(R: np.ndarray | None = None, t: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
    """A 4x4 transform from a 3x3 rotation and a translation (metres)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=float)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def inv_T(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``inv_T(T_a_b) == T_b_a``."""
    T = np.asarray(T, dtype=float)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def _rigid_problem(T: np.ndarray, tol: float, row_tol: float | None) -> str | None:
    """What keeps the float array ``T`` from being a finite 4x4 rigid transform, or None."""
    if T.shape != (4, 4):
        return f"must be 4x4, got shape {T.shape}"
    if not np.all(np.isfinite(T)):
        return "must be finite (contains NaN or inf)"
    R = T[:3, :3]
    if (not np.allclose(R @ R.T, np.eye(3), atol=tol) or abs(np.linalg.det(R) - 1.0) > tol
            or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol if row_tol is None else row_tol)):
        return "is not a rigid transform (rotation not orthonormal or bottom row not 0 0 0 1)"
    return None


def as_rigid(T: np.ndarray, name: str = "T", tol: float = 1e-6, row_tol: float | None = None) -> np.ndarray:
    """``T`` as a float array after checking that it is a finite 4x4 rigid transform.

    Rigid: ``R @ R.T`` is the identity and ``det(R)`` is 1 within ``tol`` (dimensionless),
    and the bottom row is ``0 0 0 1`` within ``row_tol`` (default ``tol``); ``np.allclose``
    with its default relative tolerance. Raises ValueError naming ``name`` (e.g. ``"dT_C is
    not a rigid transform (...)"``). No copy when ``T`` is already a float array.
    """
    arr = np.asarray(T, dtype=float)
    problem = _rigid_problem(arr, tol, row_tol)
    if problem is not None:
        raise ValueError(f"{name} {problem}")
    return arr


def is_rigid(T: np.ndarray, tol: float = 1e-6, row_tol: float | None = None) -> bool:
    """True when ``T`` is a finite 4x4 rigid transform: the check of :func:`as_rigid`."""
    return _rigid_problem(np.asarray(T, dtype=float), tol, row_tol) is None


def T_from_xyzrpy(v: Sequence[float]) -> np.ndarray:
    """``[x, y, z, roll, pitch, yaw]`` (m, m, m, deg, deg, deg) -> 4x4."""
    v = np.asarray(v, dtype=float).reshape(6)
    R = Rotation.from_euler("xyz", v[3:], degrees=True).as_matrix()
    return make_T(R, v[:3])


def xyzrpy_from_T(T: np.ndarray) -> np.ndarray:
    """4x4 -> ``[x, y, z, roll, pitch, yaw]`` (m and degrees)."""
    T = np.asarray(T, dtype=float)
    with warnings.catch_warnings():
        # at pitch +-90 deg roll and yaw are not unique: scipy sets yaw to 0 and warns
        warnings.filterwarnings("ignore", message="Gimbal lock detected")
        rpy = Rotation.from_matrix(T[:3, :3]).as_euler("xyz", degrees=True)
    return np.concatenate([T[:3, 3], rpy])


def T_from_xyz_quat(xyz: Sequence[float], quat_xyzw: Sequence[float]) -> np.ndarray:
    """Position (m) and unit quaternion (x, y, z, w) -> 4x4."""
    R = Rotation.from_quat(np.asarray(quat_xyzw, dtype=float)).as_matrix()
    return make_T(R, xyz)


def xyz_quat_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 -> (position (m), quaternion x y z w with w >= 0)."""
    T = np.asarray(T, dtype=float)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    if q[3] < 0:
        q = -q
    return T[:3, 3].copy(), q


def rotation_angle_deg(T_or_R: np.ndarray) -> float:
    """Angle (degrees) of the rotation part of a 4x4 transform or a 3x3 rotation."""
    R = np.asarray(T_or_R, dtype=float)[:3, :3]
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.degrees(np.arccos(c)))


def translation_norm(T: np.ndarray) -> float:
    """Length (m) of the translation part of a 4x4 transform."""
    return float(np.linalg.norm(np.asarray(T, dtype=float)[:3, 3]))


def E_R(T_gt: np.ndarray, T_est: np.ndarray) -> float:
    """Paper eq. 23: ``||I - R_gt @ inv(R_est)||_F`` (dimensionless)."""
    R_gt = np.asarray(T_gt, dtype=float)[:3, :3]
    R_est = np.asarray(T_est, dtype=float)[:3, :3]
    return float(np.linalg.norm(np.eye(3) - R_gt @ R_est.T, ord="fro"))


def E_t(T_gt: np.ndarray, T_est: np.ndarray) -> float:
    """Paper eq. 24: ``||t_gt - t_est||`` (metres)."""
    return float(np.linalg.norm(np.asarray(T_gt, dtype=float)[:3, 3] - np.asarray(T_est, dtype=float)[:3, 3]))


def transform_points(T_to_from: np.ndarray, points_from: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to an (N, 3) array of points."""
    P = np.asarray(points_from, dtype=float).reshape(-1, 3)
    T = np.asarray(T_to_from, dtype=float)
    return P @ T[:3, :3].T + T[:3, 3]
