"""Scenes as Open3D triangle meshes with procedural colours: ``SceneObject`` and ``Scene``.

All geometry is in the map frame (z up, metres). ``Scene`` holds an Open3D
``RaycastingScene`` and, per geometry id, the object's name and colour function
(drivers.sim.textures): albedo at a hit point from a texture generated once with a
fixed seed, so the world looks the same in every run, whatever the world's seed.

Shading is Lambertian under a fixed light in the map frame (view independent), so
a surface point's colour does not change with the viewpoint.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.textures import ColorFn

if TYPE_CHECKING:
    import open3d as o3d

__all__ = ["TEXTURE_SEED", "Scene", "SceneObject"]

#: Textures are generated from this seed (independent of the world seed).
TEXTURE_SEED = 20240607

_AMBIENT = 0.6
_DIFFUSE = 0.4
_LIGHT_DIR_MAP = np.array([-0.35, 0.25, 1.0]) / np.linalg.norm([-0.35, 0.25, 1.0])
_BACKGROUND_RGB = np.array([0.25, 0.25, 0.27], dtype=np.float32)


@dataclass
class SceneObject:
    """One object: its name, its mesh in the map frame, and its colour function."""

    name: str
    mesh: o3d.geometry.TriangleMesh
    color_fn: ColorFn


@dataclass
class Scene:
    """A ray-castable scene: geometry id -> (name, colour function)."""

    raycaster: o3d.t.geometry.RaycastingScene
    color_fns: dict[int, ColorFn]
    names: dict[int, str]
    objects: list[SceneObject] = field(default_factory=list)
    light_dir_map: np.ndarray = field(default_factory=lambda: _LIGHT_DIR_MAP.copy())
    background_rgb: np.ndarray = field(default_factory=lambda: _BACKGROUND_RGB.copy())

    @classmethod
    def from_objects(cls, objects: list[SceneObject]) -> Scene:
        import open3d as o3d

        rc = o3d.t.geometry.RaycastingScene()
        color_fns: dict[int, ColorFn] = {}
        names: dict[int, str] = {}
        for obj in objects:
            gid = int(rc.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(obj.mesh)))
            color_fns[gid] = obj.color_fn
            names[gid] = obj.name
        return cls(raycaster=rc, color_fns=color_fns, names=names, objects=list(objects))

    def ids_of(self, prefix: str) -> list[int]:
        """Geometry ids of the objects whose name starts with ``prefix``."""
        return [gid for gid, n in self.names.items() if n.startswith(prefix)]

    @property
    def uses_primitives(self) -> bool:
        """True when a colour function needs the hit triangle and its barycentric uv (mesh scenes)."""
        return any(getattr(fn, "uses_primitives", False) for fn in self.color_fns.values())

    def shade(self, points_map: np.ndarray, normals_map: np.ndarray, geometry_ids: np.ndarray,
              primitive_ids: np.ndarray | None = None, primitive_uvs: np.ndarray | None = None) -> np.ndarray:
        """RGB in [0, 1] (N, 3) of hit points: albedo of each object times Lambertian light.

        A colour function with ``uses_primitives = True`` is called as
        ``fn(points, normals, primitive_ids, primitive_uvs)`` (the hit triangle and its
        barycentric coordinates from the ray cast); the others as ``fn(points, normals)``.
        """
        if points_map.shape[0] == 0:
            return np.empty((0, 3), dtype=np.float32)
        # uint8 ids sort by radix; a miss (INVALID_ID = 2**32 - 1) becomes 255, which has no colour fn
        ids = geometry_ids.astype(np.uint8) if len(self.names) < 255 else geometry_ids
        order = np.argsort(ids, kind="stable")          # radix sort for uint8
        sorted_ids = ids[order]
        P, N = points_map[order], normals_map[order]
        albedo = np.empty((P.shape[0], 3), dtype=np.float32)
        starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
        ends = np.r_[starts[1:], sorted_ids.size]
        for a, b in zip(starts, ends):
            fn = self.color_fns.get(int(sorted_ids[a]))
            if fn is None:
                albedo[a:b] = self.background_rgb
            elif getattr(fn, "uses_primitives", False):
                sel = order[a:b]
                albedo[a:b] = fn(P[a:b], N[a:b], primitive_ids[sel], primitive_uvs[sel])
            else:
                albedo[a:b] = fn(P[a:b], N[a:b])
        out = np.empty_like(albedo)
        out[order] = albedo
        L = self.light_dir_map.astype(np.float32)
        lam = normals_map[:, 0] * L[0] + normals_map[:, 1] * L[1] + normals_map[:, 2] * L[2]
        np.clip(lam, 0.0, 1.0, out=lam)
        return out * (_AMBIENT + _DIFFUSE * lam)[:, None]
