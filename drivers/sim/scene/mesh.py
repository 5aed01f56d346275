"""A user scene from a mesh file (``scene: mesh``): PLY or OBJ with vertex colours or a texture.

The mesh is read with Open3D (``o3d.io.read_triangle_mesh``), scaled by ``mesh.scale``,
placed by ``mesh.T_map_mesh`` and ray cast like every scene. Its colour at a ray hit comes
from the hit triangle and barycentric coordinates of the ray cast: the texture
(``triangle_uvs`` + ``textures``, per-triangle material ids for several) sampled bilinearly
at the interpolated uv (OBJ convention, v up; Open3D's reader stores the image flipped
vertically, so row = v * height of the stored image), else the
vertex colours interpolated, else ``mesh.default_rgb``. Lighting is the scenes' Lambertian.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.base import SceneObject
from drivers.sim.scene.workbench import floor_object
from drivers.sim.textures import sample_bilinear

if TYPE_CHECKING:
    from drivers.sim.config import MeshSceneConfig

__all__ = ["MeshColor", "load_scene_mesh", "mesh_scene_objects"]


@dataclass
class MeshColor:
    """Colour of a mesh at ray hits from the hit triangle ids and barycentric (u, v).

    Open3D's ray cast reports ``primitive_uvs`` (u, v) with hit = (1 - u - v) p0 + u p1 + v p2.
    """

    triangles: np.ndarray                     # (T, 3) int
    vertex_colors: np.ndarray | None          # (V, 3) float32 in [0, 1]
    triangle_uvs: np.ndarray | None           # (T, 3, 2) float32
    textures: list[np.ndarray | None]         # HxWx3 float32 in [0, 1] per material (None: no image)
    material_ids: np.ndarray | None           # (T,) int
    default_rgb: tuple[float, float, float]
    uses_primitives: bool = True

    def __call__(self, points_map: np.ndarray, normals_map: np.ndarray, primitive_ids: np.ndarray,
                 primitive_uvs: np.ndarray) -> np.ndarray:
        tri = primitive_ids.astype(np.int64)
        b1 = primitive_uvs[:, 0:1].astype(np.float32)
        b2 = primitive_uvs[:, 1:2].astype(np.float32)
        b0 = 1.0 - b1 - b2
        out = np.empty((len(tri), 3), dtype=np.float32)
        out[:] = np.asarray(self.default_rgb, dtype=np.float32)
        if self.triangle_uvs is not None and self.textures:
            uv = self.triangle_uvs[tri]                       # (N, 3, 2)
            u = b0[:, 0] * uv[:, 0, 0] + b1[:, 0] * uv[:, 1, 0] + b2[:, 0] * uv[:, 2, 0]
            v = b0[:, 0] * uv[:, 0, 1] + b1[:, 0] * uv[:, 1, 1] + b2[:, 0] * uv[:, 2, 1]
            mats = self.material_ids[tri] if self.material_ids is not None else np.zeros(len(tri), dtype=np.int64)
            for m, tex in enumerate(self.textures):
                sel = mats == m
                if tex is not None and np.any(sel):
                    H, W = tex.shape[:2]
                    out[sel] = sample_bilinear(tex, u[sel] * W, v[sel] * H, wrap=True)
        elif self.vertex_colors is not None:
            t = self.triangles[tri]
            vc = self.vertex_colors
            out[:] = b0 * vc[t[:, 0]] + b1 * vc[t[:, 1]] + b2 * vc[t[:, 2]]
        return out


def load_scene_mesh(cfg: MeshSceneConfig) -> tuple[object, MeshColor]:
    """(legacy Open3D TriangleMesh in the map frame, its colour function). Raises
    ``FileNotFoundError`` / ``ValueError`` naming the file for a missing, unreadable or empty mesh."""
    import open3d as o3d

    path = Path(cfg.path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh.path: {path} does not exist")
    if path.suffix.lower() not in (".ply", ".obj"):
        raise ValueError(f"mesh.path: {path}: expected a .ply or .obj file")
    mesh = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    if len(mesh.triangles) == 0:
        raise ValueError(f"mesh.path: {path}: no triangles could be read")
    mesh.scale(cfg.scale, center=(0.0, 0.0, 0.0))
    mesh.transform(cfg.T_map_mesh_T())
    tris = np.asarray(mesh.triangles).astype(np.int64)
    vcol = np.asarray(mesh.vertex_colors, dtype=np.float32) if mesh.has_vertex_colors() else None
    uvs, textures, mats = None, [], None
    if mesh.has_triangle_uvs() and len(mesh.textures) > 0:
        uvs = np.asarray(mesh.triangle_uvs, dtype=np.float32).reshape(-1, 3, 2)
        # keep the list's indices: triangle_material_ids index into it (Open3D's OBJ reader
        # may put an empty image first for the default material)
        for img in mesh.textures:
            if img.is_empty():
                textures.append(None)
                continue
            a = np.asarray(img)
            a = a.astype(np.float32) / (255.0 if a.dtype == np.uint8 else (65535.0 if a.dtype == np.uint16 else 1.0))
            if a.ndim == 2:
                a = np.repeat(a[..., None], 3, axis=2)
            textures.append(np.ascontiguousarray(a[..., :3]))
        if mesh.has_triangle_material_ids():
            mats = np.asarray(mesh.triangle_material_ids).astype(np.int64)
        else:
            first = next(i for i, t in enumerate(textures + [0]) if t is not None)
            mats = np.full(len(tris), first, dtype=np.int64)
        if all(t is None for t in textures):
            uvs, textures, mats = None, [], None
    color = MeshColor(triangles=tris, vertex_colors=vcol, triangle_uvs=uvs, textures=textures, material_ids=mats,
                      default_rgb=tuple(cfg.default_rgb))
    mesh.compute_triangle_normals()
    return mesh, color


def mesh_scene_objects(cfg: MeshSceneConfig, rng: np.random.Generator) -> list[SceneObject]:
    """The user's mesh (and the floor when ``add_floor``)."""
    mesh, color = load_scene_mesh(cfg)
    objs = [floor_object(rng)] if cfg.add_floor else []
    objs.append(SceneObject(f"mesh:{Path(cfg.path).name}", mesh, color))
    return objs
