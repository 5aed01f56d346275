"""Scripted demonstrations for teaching in simulation.

A demonstration is what an operator would show by hand: here a valve-turning arc with
approach and retreat, written in the map frame from the demo world's landmarks and
sampled at a fixed rate. Frames: map poses in, arm-base poses out (metres, seconds).
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.geometry import inv_T, make_T


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ValueError("zero-length direction")
    return v / n


def look_at_T_map_camera(position: np.ndarray, look_at: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera optical frame (x right, y down, z forward) at ``position`` looking at ``look_at``."""
    z = _unit(np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float))
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look direction is parallel to up")
    x = _unit(x)
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), position)


def _min_jerk(tau: np.ndarray) -> np.ndarray:
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def valve_turn_T_map_tcp(center: np.ndarray, axis: np.ndarray, radius: float, *, rate_hz: float = 20.0,
                         standoff_m: float = 0.10, turn_deg: float = 90.0, approach_s: float = 2.0,
                         turn_s: float = 3.0, retreat_s: float = 2.0) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A valve-turning demonstration in the map frame.

    ``axis`` points out of the handwheel toward the robot. The tool's z axis points into
    the wheel (``-axis``); its x axis points from the wheel centre to the grasp point on
    the rim, so turning the wheel turns the tool about its z axis. Returns sample times
    (s), ``T_map_tcp`` poses (N, 4, 4) and tool events (``close`` on grasp, ``open`` on release).
    """
    a = _unit(axis)
    z_tool = -a
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = _unit(np.cross(helper, a))          # in the wheel plane
    v = np.cross(a, u)                       # in the wheel plane, "up" for a horizontal axis
    center = np.asarray(center, dtype=float)

    def pose(theta: float, out_m: float) -> np.ndarray:
        radial = np.cos(theta) * u + np.sin(theta) * v
        x_tool = radial
        y_tool = np.cross(z_tool, x_tool)
        p = center + radius * radial + out_m * a
        return make_T(np.column_stack([x_tool, y_tool, z_tool]), p)

    theta0 = np.pi / 2
    theta1 = theta0 - np.radians(turn_deg)
    segments = [
        (approach_s, lambda s: pose(theta0, standoff_m * (1 - s))),
        (turn_s, lambda s: pose(theta0 + (theta1 - theta0) * s, 0.0)),
        (retreat_s, lambda s: pose(theta1, standoff_m * s)),
    ]
    times, poses, events = [], [], []
    t0 = 0.0
    for index, (duration, f) in enumerate(segments):
        n = max(2, int(round(duration * rate_hz)))
        first = 0 if index == 0 else 1       # segment boundaries are shared, not repeated
        for i in range(first, n + 1):
            s = float(_min_jerk(np.array(i / n)))
            times.append(t0 + i * duration / n)
            poses.append(f(s))
            events.append("")
        if index == 0:
            events[-1] = "close"
        if index == 1:
            events[-1] = "open"
        t0 += duration
    return np.asarray(times), np.stack(poses), events


def map_path_to_base(T_map_tcp: np.ndarray, T_map_base: np.ndarray) -> np.ndarray:
    """Express map-frame TCP poses in the arm-base frame: ``inv(T_map_base) @ T_map_tcp``."""
    return np.einsum("ij,njk->nik", inv_T(T_map_base), np.asarray(T_map_tcp, dtype=float))
