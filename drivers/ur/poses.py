"""UR poses <-> 4x4 transforms (DESIGN.md §3: converted only inside drivers/ur).

A UR pose is ``[x, y, z, rx, ry, rz]``: position in metres and a rotation vector (axis
times angle, radians), as ur_rtde's getActualTCPPose / moveL / getInverseKinematics use.
The transform is ``T_base_tcp`` (base frame of the UR controller, tcp = flange).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def T_from_ur_pose(pose: Sequence[float] | np.ndarray) -> np.ndarray:
    """``[x, y, z, rx, ry, rz]`` (m, rotation vector rad) -> 4x4 transform.
    Raises ValueError unless it is 6 finite numbers."""
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"UR pose must be 6 finite numbers [x, y, z, rx, ry, rz], got {list(np.asarray(pose).ravel())}")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(p[3:]).as_matrix()
    T[:3, 3] = p[:3]
    return T


def ur_pose_from_T(T: np.ndarray) -> list[float]:
    """4x4 rigid transform -> ``[x, y, z, rx, ry, rz]`` (rotation vector angle in [0, pi])."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"expected a finite 4x4 transform, got shape {T.shape}")
    rotvec = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    return [float(v) for v in T[:3, 3]] + [float(v) for v in rotvec]
