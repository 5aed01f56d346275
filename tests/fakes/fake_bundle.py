"""A Bundle for the demo world (drivers/sim/scene/workbench.py), without a reference cloud (registration is faked).

Frames: T_map_mobile = identity (taught parking pose), T_mobile_base = (0.25, 0, 0.55),
hand-eye T_tcp_camera = (0, 0.07, 0.03). Sampling camera at map (0.50, 0, 0.95) looking
forward and 30 deg down (optical x = -y of the map). The path is a quarter turn of the
valve handwheel (centre map (0.79, 0.15, 0.70), axis -x, radius 0.05 m): the TCP on the
rim, tool z along +x (into the wheel), rotating with the wheel.
"""

from __future__ import annotations

import numpy as np

from mmpa_bt.geometry import inv_T, make_T
from mmpa_bt.path import TaughtPath
from mmpa_bt.rgbd import Intrinsics
from mmpa_bt.task.bundle import Bundle

T_MOBILE_BASE = make_T(t=[0.25, 0.0, 0.55])
T_TCP_CAMERA = make_T(t=[0.0, 0.07, 0.03])
CAMERA_INTRINSICS = Intrinsics(fx=615.0, fy=615.0, cx=319.5, cy=239.5, width=640, height=480)
VALVE_CENTRE_MAP = np.array([0.79, 0.15, 0.70])
VALVE_RADIUS_M = 0.05
SEED_Q = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


def _Rx(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def sampling_T_map_camera() -> np.ndarray:
    """The taught sampling camera pose in the map."""
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    x = np.array([0.0, -1.0, 0.0])
    z = np.array([c, 0.0, -s])
    y = np.cross(z, x)
    return make_T(np.column_stack([x, y, z]), [0.50, 0.0, 0.95])


def valve_path(n: int = 12, quarter_turn_s: float = 3.0, T_base_map: np.ndarray | None = None) -> TaughtPath:
    """TCP poses (arm-base frame) on the handwheel rim for a quarter turn, ``n`` samples."""
    T_base_map = inv_T(T_MOBILE_BASE) if T_base_map is None else T_base_map
    R0 = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])   # tool z = map +x
    poses = []
    for theta in np.linspace(0.0, np.pi / 2, n):
        p_map = VALVE_CENTRE_MAP + VALVE_RADIUS_M * np.array([0.0, np.cos(theta), np.sin(theta)])
        poses.append(T_base_map @ make_T(_Rx(theta) @ R0, p_map))
    events = [""] * n
    events[0], events[-1] = "close", "open"
    return TaughtPath(t=np.linspace(0.0, quarter_turn_s, n), T_base_tcp=np.array(poses), q=None, events=events)


def make_bundle(kinematics=None, path_samples: int = 12) -> Bundle:
    """The demo world's taught bundle (sampling pose and path joints from IK near SEED_Q)."""
    if kinematics is None:
        from mmpa_bt.kinematics import UR5E as kinematics
    T_base_camera_0 = inv_T(T_MOBILE_BASE) @ sampling_T_map_camera()
    T_base_tcp_sampling = T_base_camera_0 @ inv_T(T_TCP_CAMERA)
    sampling_q = kinematics.ik_nearest(T_base_tcp_sampling, SEED_Q)
    if sampling_q is None:
        raise RuntimeError("fake bundle: the sampling pose is not reachable")
    path = valve_path(path_samples)
    q_path, q_prev = [], sampling_q
    for T in path.T_base_tcp:
        q_prev = kinematics.ik_nearest(T, q_prev)
        if q_prev is None:
            raise RuntimeError("fake bundle: a valve path sample is not reachable")
        q_path.append(q_prev)
    path = TaughtPath(t=path.t, T_base_tcp=path.T_base_tcp, q=np.array(q_path), events=path.events)
    return Bundle(task="open_valve", robot_id="fake", arm_model="ur5e", created="2024-01-01T00:00:00Z",
                  T_map_mobile=np.eye(4), sampling_q=np.asarray(sampling_q), T_base_tcp_sampling=T_base_tcp_sampling,
                  T_tcp_camera=T_TCP_CAMERA.copy(), intrinsics=CAMERA_INTRINSICS, reference=None, path=path)


def make_small_bundle(points: int = 400, with_frame: bool = True, seed: int = 0, task: str = "small") -> Bundle:
    """A complete bundle that is cheap to save and load (no simulator, no IK): a random coloured cloud
    of ``points`` points 0.4..0.8 m in front of the camera, a 12-sample path with joints, and (with
    ``with_frame``) a 16x12 reference RGB-D frame. For tests of the bundle files themselves."""
    import open3d as o3d

    from mmpa_bt.geometry import T_from_xyzrpy
    from mmpa_bt.rgbd import RGBDFrame

    rng = np.random.default_rng(seed)
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(rng.uniform(-0.2, 0.2, (points, 3)) + [0.0, 0.0, 0.6])
    cloud.colors = o3d.utility.Vector3dVector(rng.uniform(0.0, 1.0, (points, 3)))
    n = 12
    T = np.stack([T_from_xyzrpy([0.5, 0.01 * i, 0.2, 0.0, 90.0, 3.0 * i]) for i in range(n)])
    path = TaughtPath(t=np.arange(n) * 0.05, T_base_tcp=T, q=rng.uniform(-1.0, 1.0, (n, 6)),
                      events=["close" if i == 3 else "" for i in range(n)])
    K = Intrinsics(fx=12.0, fy=12.0, cx=7.5, cy=5.5, width=16, height=12)
    frame = None
    if with_frame:
        depth = rng.uniform(0.4, 0.8, (12, 16)).astype(np.float32)
        depth[0, :3] = 0.0                                  # no reading
        frame = RGBDFrame(color=rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), depth=depth, intrinsics=K)
    return Bundle(task=task, robot_id="fake", arm_model="ur5e", created="2024-01-01T00:00:00+00:00",
                  T_map_mobile=T_from_xyzrpy([1.0, 2.0, 0.0, 0.0, 0.0, 30.0]), sampling_q=np.zeros(6),
                  T_base_tcp_sampling=T_from_xyzrpy([0.3, 0.0, 0.4, 180.0, 0.0, 0.0]),
                  T_tcp_camera=T_TCP_CAMERA.copy(), intrinsics=K, reference=cloud, path=path, reference_frame=frame)
