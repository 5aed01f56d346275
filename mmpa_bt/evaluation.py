"""Ground-truth evaluation of a run in simulation (paper eq. 23-24 and the path error).

Frames: all poses in the map (world) frame, metres. ``dT_B`` maps points in the taught
arm-base frame to the current arm-base frame (DESIGN.md §3).
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.geometry import E_R, E_t, inv_T, xyzrpy_from_T


def true_base_offset(T_map_base_taught: np.ndarray, T_map_base_now: np.ndarray) -> np.ndarray:
    """The true ``dT_B = inv(T_map_base_now) @ T_map_base_taught``."""
    return inv_T(T_map_base_now) @ T_map_base_taught


def path_error_mm(T_map_tcp_taught: np.ndarray, T_map_tcp_executed: np.ndarray) -> dict[str, float]:
    """Sample-by-sample world distance (mm) between taught and executed TCP positions."""
    taught = np.asarray(T_map_tcp_taught, dtype=float).reshape(-1, 4, 4)[:, :3, 3]
    executed = np.asarray(T_map_tcp_executed, dtype=float).reshape(-1, 4, 4)[:, :3, 3]
    if taught.shape != executed.shape:
        raise ValueError(f"taught path has {len(taught)} samples, executed path {len(executed)}")
    d = np.linalg.norm(taught - executed, axis=1) * 1000.0
    return {"mean": float(d.mean()), "max": float(d.max()), "std": float(d.std()), "samples": int(len(d))}


def estimate_errors(dT_B_true: np.ndarray, dT_B_est: np.ndarray) -> dict[str, object]:
    """E_R, E_t (m) and the per-axis error ``[x,y,z,roll,pitch,yaw]`` (m, deg) of an estimate."""
    return {
        "E_R": E_R(dT_B_true, dT_B_est),
        "E_t": E_t(dT_B_true, dT_B_est),
        "axis_error": (xyzrpy_from_T(dT_B_est) - xyzrpy_from_T(dT_B_true)).tolist(),
    }
