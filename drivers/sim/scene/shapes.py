"""Mesh primitives of the scenes (map frame, metres) and textured objects made of them."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.base import SceneObject
from drivers.sim.textures import CylindricalMap, TriplanarMap
from mmpa_bt.geometry import inv_T, make_T

if TYPE_CHECKING:
    import open3d as o3d


def _z_to(axis: np.ndarray) -> np.ndarray:
    """A rotation taking local +z to ``axis`` (unit)."""
    z = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _Rz(yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _box(size, T_map_obj: np.ndarray) -> o3d.geometry.TriangleMesh:
    """A box of ``size`` (m) centred on its local origin, placed by ``T_map_obj``."""
    import open3d as o3d

    sx, sy, sz = size
    m = o3d.geometry.TriangleMesh.create_box(sx, sy, sz)
    m.translate((-sx / 2, -sy / 2, -sz / 2))
    m.transform(T_map_obj)
    return m


def _cylinder(radius: float, height: float, T_map_obj: np.ndarray, resolution: int = 48) -> o3d.geometry.TriangleMesh:
    """A closed cylinder along local z, centred on its local origin."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_cylinder(radius=radius, height=height, resolution=resolution, split=1)
    m.transform(T_map_obj)
    return m


def _torus(radius: float, tube: float, T_map_obj: np.ndarray) -> o3d.geometry.TriangleMesh:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_torus(torus_radius=radius, tube_radius=tube,
                                               radial_resolution=48, tubular_resolution=12)
    m.transform(T_map_obj)
    return m


def _sphere(radius: float, T_map_obj: np.ndarray) -> o3d.geometry.TriangleMesh:
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_sphere(radius=radius, resolution=24)
    m.transform(T_map_obj)
    return m


def _cyl_obj(name: str, radius: float, height: float, center, tex: np.ndarray, texel_m: float,
             cap_tex: np.ndarray | None = None, axis=(0.0, 0.0, 1.0)) -> SceneObject:
    T = make_T(_z_to(np.asarray(axis)), center)
    return SceneObject(name, _cylinder(radius, height, T),
                       CylindricalMap(inv_T(T), radius, height / 2, tex, texel_m, cap_tex))


def _box_obj(name: str, size, center, tex: np.ndarray, texel_m: float, yaw_deg: float = 0.0) -> SceneObject:
    T = make_T(_Rz(yaw_deg), center)
    return SceneObject(name, _box(size, T), TriplanarMap(inv_T(T), tex, texel_m))


def _side_px(radius: float, texel_m: float) -> int:
    return int(round(2 * np.pi * radius / texel_m))
