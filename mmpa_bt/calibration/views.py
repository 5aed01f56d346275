"""The poses to visit around a board: the camera on a cone of directions, looking at it.

View ``k`` puts the camera at ``distance_m`` from the board centre (plus a small offset of the
aimed point), tilted ``tilt_deg`` from the board's outward normal at azimuth ``azimuth_deg``
about it, rolled ``roll_deg`` about its optical axis (image x near the board's x at roll 0).
Candidates follow a golden-angle spiral over the cone (tilts ``tilt_range_deg``, distances
``distance_range_m``, rolls alternating within +-``roll_max_deg``), so any N of them spread over
directions. A candidate is kept when the arm's IK reaches it within the joint limits and the
arm clears the surface the board lies on (``SurfaceClearance``) at the pose and along the
joint-space move from the previous one. Frames: ``T_base_board`` (OpenCV's board frame, z into
the board), TCP goals ``T_base_tcp``; metres, degrees, radians for joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmpa_bt.geometry import inv_T, make_T
from mmpa_bt.kinematics import URKinematics

__all__ = ["SurfaceClearance", "ViewPlan", "camera_views", "plan_views"]

_GOLDEN_DEG = 137.50776405003785


@dataclass(frozen=True)
class SurfaceClearance:
    """The arm stays ``margin_m`` above the plane the board lies on (the table): every DH frame
    origin from the elbow on, points every ~5 cm between them, the camera and a point ``tool_m``
    beyond the flange along the tool z axis. ``T_base_board``: the board (its z into the board,
    i.e. into the table)."""

    T_base_board: np.ndarray
    margin_m: float = 0.06
    tool_m: float = 0.05

    def height(self, points_base: np.ndarray) -> np.ndarray:
        """Height (m) of points (N, 3, base frame) above the board's plane (along -z of the board)."""
        n = -self.T_base_board[:3, 2]
        return (np.asarray(points_base) - self.T_base_board[:3, 3]) @ n

    def ok(self, kin: URKinematics, q: np.ndarray, T_tcp_camera: np.ndarray) -> bool:
        frames = kin.fk_all(q)
        origins = frames[2:, :3, 3]
        pts = [origins]
        for a, b in zip(origins[:-1], origins[1:]):
            k = max(int(np.linalg.norm(b - a) / 0.05), 1)
            pts.append(a + (b - a) * (np.arange(1, k)[:, None] / k))
        T_flange = frames[-1]
        pts.append((T_flange @ T_tcp_camera)[:3, 3][None])
        pts.append((T_flange @ make_T(None, (0.0, 0.0, self.tool_m)))[:3, 3][None])
        return bool(np.all(self.height(np.concatenate(pts)) > self.margin_m))


@dataclass(frozen=True)
class ViewPlan:
    """The views kept (``T_base_camera``, ``T_base_tcp``, joints ``q``, rad) and how many
    candidates were rejected for reach or clearance."""

    T_base_camera: list[np.ndarray]
    T_base_tcp: list[np.ndarray]
    q: list[np.ndarray]
    rejected_reach: int
    rejected_clearance: int


def camera_views(T_base_board: np.ndarray, board_size_m: tuple[float, float], n: int,
                 distance_range_m: tuple[float, float] = (0.32, 0.42), tilt_range_deg: tuple[float, float] = (12.0, 38.0),
                 roll_max_deg: float = 30.0, aim_offset_m: float = 0.02, azimuth0_deg: float = 0.0) -> list[np.ndarray]:
    """``n`` candidate camera poses ``T_base_camera`` looking at the board (module doc)."""
    c_board = np.array([board_size_m[0] / 2, board_size_m[1] / 2, 0.0])
    out = []
    for k in range(n):
        f = (k + 0.5) / n
        tilt = np.radians(tilt_range_deg[0] + (tilt_range_deg[1] - tilt_range_deg[0]) * np.sqrt(f))
        az = np.radians(azimuth0_deg + _GOLDEN_DEG * k)
        dist = distance_range_m[0] + (distance_range_m[1] - distance_range_m[0]) * ((k * 0.618034) % 1.0)
        roll = np.radians(roll_max_deg * np.sin(2.4 * k + 0.7))
        aim = c_board + aim_offset_m * np.array([np.cos(3.1 * k), np.sin(3.1 * k), 0.0])
        # in the board frame the outward normal is -z
        d = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)])
        p = aim + dist * d
        z = (aim - p) / np.linalg.norm(aim - p)
        x = np.array([1.0, 0.0, 0.0]) - z * z[0]
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        cr, sr = np.cos(roll), np.sin(roll)
        x, y = cr * x + sr * y, -sr * x + cr * y
        out.append(T_base_board @ make_T(np.stack([x, y, z], axis=1), p))
    return out


def plan_views(kin: URKinematics, T_base_board: np.ndarray, board_size_m: tuple[float, float], n: int,
               T_tcp_camera: np.ndarray, q_start: np.ndarray, clearance: SurfaceClearance | None = None,
               candidates_per_view: int = 4, move_step_rad: float = 0.05, **view_options: float) -> ViewPlan:
    """Up to ``n`` reachable, clear views from ``candidates_per_view * n`` candidates, in the
    order of the spiral, each IK solution nearest the previous joints (so moves stay short)."""
    clearance = clearance or SurfaceClearance(T_base_board)
    cands = camera_views(T_base_board, board_size_m, max(n * candidates_per_view, n), **view_options)
    # take every candidates_per_view-th first (spread over the cone), the others fill in
    order = [i for s in range(candidates_per_view) for i in range(s, len(cands), candidates_per_view)]
    iTc = inv_T(T_tcp_camera)
    kept_cam, kept_tcp, kept_q = [], [], []
    rej_reach = rej_clear = 0
    q_prev = np.asarray(q_start, dtype=float)
    for i in order:
        if len(kept_q) >= n:
            break
        T_tcp = cands[i] @ iTc
        q = kin.ik_nearest(T_tcp, q_prev)
        if q is None or not kin.within_limits(q):
            rej_reach += 1
            continue
        steps = max(int(np.max(np.abs(q - q_prev)) / move_step_rad), 1)
        path = q_prev[None] + (q - q_prev)[None] * (np.arange(1, steps + 1)[:, None] / steps)
        if not all(clearance.ok(kin, qi, T_tcp_camera) for qi in path):
            rej_clear += 1
            continue
        kept_cam.append(cands[i])
        kept_tcp.append(T_tcp)
        kept_q.append(q)
        q_prev = q
    return ViewPlan(kept_cam, kept_tcp, kept_q, rej_reach, rej_clear)
