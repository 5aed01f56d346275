"""Ray-cast RGB-D rendering of a scene, and the simulated wrist camera driver.

Camera frame: optical (x right, y down, z forward). Pixel (u, v) looks along
``((u - cx) / fx, (v - cy) / fy, 1)`` in the camera frame: pixel centres at integer
coordinates, the convention of ``mmpa_bt.rgbd.frame_points`` (so back-projection
of a noiseless frame gives the exact hit points). Depth is the z-coordinate in the
camera frame (not the ray length), float32 metres, 0 where there is no reading.
"""

from __future__ import annotations

import functools
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from mmpa_bt.rgbd import Intrinsics, RGBDFrame
from drivers.sim.textures import rotate_points

if TYPE_CHECKING:
    from drivers.sim.config import CameraNoiseConfig
    from drivers.sim.scene import Scene
    from drivers.sim.world import SimWorld

__all__ = ["render", "SimCamera"]


@functools.lru_cache(maxsize=8)
def _camera_rays(fx: float, fy: float, cx: float, cy: float, width: int, height: int) -> np.ndarray:
    """(H*W, 3) float32 ray directions in the camera frame with z = 1."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float32)
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    d.setflags(write=False)
    return d


_NORMAL_BANK_SIZE = 1 << 22
_normal_bank: np.ndarray | None = None


def _std_normal(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` standard normal float32 samples: a random window of a fixed bank of 4M samples.

    Drawing ~1.2M fresh normals per frame costs more than the rest of the noise model; a
    window at a random offset (from ``rng``, so seeded runs are reproducible) is
    statistically the same per frame. Falls back to fresh draws for larger requests.
    """
    global _normal_bank
    if n > _NORMAL_BANK_SIZE // 2:
        return rng.standard_normal(n, dtype=np.float32)
    if _normal_bank is None:
        _normal_bank = np.random.default_rng(0x5EED).standard_normal(_NORMAL_BANK_SIZE, dtype=np.float32)
        _normal_bank.setflags(write=False)
    off = int(rng.integers(0, _NORMAL_BANK_SIZE - n + 1))
    return _normal_bank[off:off + n]


def render(scene: "Scene", T_map_camera: np.ndarray, intrinsics: Intrinsics,
           noise: "CameraNoiseConfig | None" = None, rng: np.random.Generator | None = None,
           depth_min_m: float = 0.15, depth_max_m: float = 4.0, stamp: float = 0.0) -> RGBDFrame:
    """Render one RGB-D frame of ``scene`` seen from ``T_map_camera`` (4x4, map <- camera optical).

    ``noise`` None renders an ideal frame; otherwise depth gets Gaussian noise of RMS
    ``depth_k_per_m * z**2``, readings at grazing incidence (``|cos| < grazing_cos_min``) are
    dropped, and colour gets Gaussian noise of ``color_sigma`` levels. Readings outside
    ``[depth_min_m, depth_max_m]`` are 0. Pixels without a hit show the background colour.
    Noise samples are random windows of a fixed bank (``_std_normal``), offsets drawn from ``rng``.
    """
    import open3d as o3d

    T = np.asarray(T_map_camera, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError("T_map_camera must be a finite 4x4 transform")
    if noise is not None and rng is None:
        rng = np.random.default_rng()
    K = intrinsics
    H, W = K.height, K.width
    d_cam = _camera_rays(float(K.fx), float(K.fy), float(K.cx), float(K.cy), int(W), int(H))
    d_map = rotate_points(T[:3, :3], d_cam)
    rays = np.empty((H * W, 6), dtype=np.float32)
    rays[:, :3] = T[:3, 3].astype(np.float32)
    rays[:, 3:] = d_map
    ans = scene.raycaster.cast_rays(o3d.core.Tensor(rays))
    t_hit = ans["t_hit"].numpy()                     # along d_map, whose camera z is 1 -> t_hit = depth z
    gids = ans["geometry_ids"].numpy()
    normals = ans["primitive_normals"].numpy()

    # Every ray is processed alike (no fancy indexing): misses get t = 0, the background
    # colour and no depth.
    hit = np.isfinite(t_hit)
    all_hit = bool(hit.all())
    z = t_hit if all_hit else np.where(hit, t_hit, np.float32(0.0))
    pts = rays[:, :3] + d_map * z[:, None]
    color = scene.shade(pts, normals, gids)
    if not all_hit:
        color[~hit] = scene.background_rgb
    if noise is not None:
        n, d = normals, d_map
        dot = n[:, 0] * d[:, 0] + n[:, 1] * d[:, 1] + n[:, 2] * d[:, 2]
        norm2 = d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2
        grazing = dot * dot < np.float32(noise.grazing_cos_min ** 2) * norm2
        if noise.depth_k_per_m > 0:
            depth = z + np.float32(noise.depth_k_per_m) * z * z * _std_normal(rng, z.size)
        else:
            depth = z.copy()
        depth[grazing] = 0.0
    else:
        depth = z.copy()
    depth[~hit] = 0.0
    depth[(depth < depth_min_m) | (depth > depth_max_m)] = 0.0

    color *= np.float32(255.0)
    if noise is not None and noise.color_sigma > 0:
        color += _std_normal(rng, color.size).reshape(color.shape) * np.float32(noise.color_sigma)
    color += np.float32(0.5)
    np.clip(color, 0, 255, out=color)
    color_u8 = color.astype(np.uint8)
    return RGBDFrame(color=color_u8.reshape(H, W, 3), depth=depth.reshape(H, W), intrinsics=K, stamp=stamp,
                     meta={"source": "sim"})


class SimCamera:
    """The simulated wrist camera (CameraClient): renders the world from its TRUE camera pose.

    The scene is built on first use (open3d is imported lazily). The sensor-noise RNG is
    the world's camera stream (seeded), so a run is reproducible for a given world seed.
    ``last_render_s`` is the wall time of the last render.
    """

    def __init__(self, world: "SimWorld", scene: "Scene | None" = None):
        self._world = world
        self._scene = scene
        self._lock = threading.Lock()       # one render at a time (the noise RNG is not thread-safe)
        self.last_render_s: float = 0.0

    @property
    def scene(self) -> "Scene":
        if self._scene is None:
            self._scene = self._world.scene()
        return self._scene

    def is_alive(self) -> bool:
        return True

    def capture(self) -> RGBDFrame:
        cam = self._world.config.camera
        T_map_camera, stamp = self._world.camera_pose_and_time()
        scene = self.scene
        with self._lock:
            t0 = time.perf_counter()
            frame = render(scene, T_map_camera, cam.intrinsics(), cam.noise, self._world.camera_rng,
                           depth_min_m=cam.depth_min_m, depth_max_m=cam.depth_max_m, stamp=stamp)
            self.last_render_s = time.perf_counter() - t0
        frame.meta.update({"robot_id": self._world.config.robot_id})
        return frame
