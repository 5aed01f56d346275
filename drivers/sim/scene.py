"""The simulator's scenes as Open3D triangle meshes with procedural colours.

``build_scene(config)`` builds the scene named by ``config.scene``: the demo workbench
(LAYOUT.md, here), the paper's sites (drivers.sim.scenes_sites), its ablation scenes
(drivers.sim.scenes_ablation) or a user mesh (drivers.sim.scene_mesh).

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

from drivers.sim.textures import (
    ColorFn,
    CylindricalMap,
    PlanarMap,
    TriplanarMap,
    checker_texture,
    dots_texture,
    label_texture,
    lettering_texture,
    noise_texture,
    pegboard_panel_texture,
    stripes_texture,
    wood_texture,
)
from mmpa_bt.geometry import inv_T, make_T

if TYPE_CHECKING:
    import open3d as o3d

    from drivers.sim.config import ValveLandmark, WorldConfig

__all__ = [
    "TEXTURE_SEED",
    "Scene",
    "SceneObject",
    "build_scene",
    "build_workbench_scene",
    "floor_object",
    "speed_bump_object",
    "table_objects",
    "workbench_objects",
]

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


# ----------------------------------------------------------------------------- mesh helpers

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


# ----------------------------------------------------------------------------- the workbench

TABLE_TOP_Z = 0.50
TABLE_X = (0.65, 1.45)
TABLE_Y = (-0.70, 0.70)
TABLE_THICKNESS = 0.04
PANEL_X = (1.45, 1.47)
PANEL_Y = (-0.80, 0.80)
PANEL_Z = (0.50, 1.50)
CONTAINER_XY = (0.95, 0.15)
CONTAINER_R = 0.12
CONTAINER_H = 0.30


def _valve_objects(valve: ValveLandmark, rng: np.random.Generator) -> list[SceneObject]:
    """Handwheel (rim torus, three spokes, hub) and stem toward -axis into the container."""
    c = np.asarray(valve.center)
    a = np.asarray(valve.axis)
    r = valve.radius
    R = _z_to(a)
    red = noise_texture(64, 64, rng, base=(0.80, 0.08, 0.06), amp=0.12, cell_px=8)
    steel = noise_texture(64, 64, rng, base=(0.62, 0.63, 0.66), amp=0.10, cell_px=6)
    objs = []
    T_rim = make_T(R, c)
    objs.append(SceneObject("valve_rim", _torus(r, 0.0065, T_rim), TriplanarMap(inv_T(T_rim), red, 0.002)))
    for k in range(3):
        ang = k * np.pi / 3
        d = R @ np.array([np.cos(ang), np.sin(ang), 0.0])       # spoke direction in the wheel plane
        T_sp = make_T(_z_to(d), c)
        objs.append(SceneObject(f"valve_spoke{k}", _cylinder(0.004, 2 * r, T_sp, resolution=12),
                                TriplanarMap(inv_T(T_sp), red, 0.002)))
    T_hub = make_T(R, c)
    objs.append(SceneObject("valve_hub", _cylinder(0.013, 0.022, T_hub, resolution=24),
                            TriplanarMap(inv_T(T_hub), steel, 0.002)))
    stem_len = 0.07
    T_stem = make_T(R, c - a * (stem_len / 2))
    objs.append(SceneObject("valve_stem", _cylinder(0.008, stem_len, T_stem, resolution=16),
                            TriplanarMap(inv_T(T_stem), steel, 0.002)))
    return objs


def floor_object(rng: np.random.Generator) -> SceneObject:
    """Floor: z = 0 top, +-4 m, grey with faint blobs and faint 0.5 m tile seams (5 mm texels)."""
    floor_tex = noise_texture(512, 512, rng, base=(0.52, 0.52, 0.50), amp=0.05, cell_px=30, seams_px=100)
    return _box_obj("floor", (8.0, 8.0, 0.05), (0.0, 0.0, -0.025), floor_tex, 0.005)


def table_objects(rng: np.random.Generator, x=TABLE_X, y=TABLE_Y, top_tex: np.ndarray | None = None,
                  top_texel_m: float = 0.001, top_color_fn: ColorFn | None = None) -> list[SceneObject]:
    """A table: top (surface at TABLE_TOP_Z; wood by default) and four legs."""
    z0 = TABLE_TOP_Z
    cx, cy = sum(x) / 2, sum(y) / 2
    size = (x[1] - x[0], y[1] - y[0], TABLE_THICKNESS)
    center = (cx, cy, z0 - TABLE_THICKNESS / 2)
    if top_color_fn is not None:
        top = SceneObject("table_top", _box(size, make_T(None, center)), top_color_fn)
    else:
        top = _box_obj("table_top", size, center, top_tex if top_tex is not None else wood_texture(700, 1000, rng),
                       top_texel_m)
    objs = [top]
    leg_tex = noise_texture(64, 64, rng, base=(0.35, 0.36, 0.38), amp=0.08, cell_px=8)
    leg_h = z0 - TABLE_THICKNESS
    for i, (lx, ly) in enumerate([(x[0] + 0.04, y[0] + 0.04), (x[0] + 0.04, y[1] - 0.04),
                                  (x[1] - 0.04, y[0] + 0.04), (x[1] - 0.04, y[1] - 0.04)]):
        objs.append(_box_obj(f"table_leg{i}", (0.05, 0.05, leg_h), (lx, ly, leg_h / 2), leg_tex, 0.004))
    return objs


def build_workbench_scene(config: WorldConfig | None = None) -> Scene:
    """The LAYOUT.md workbench: floor, table (top + legs), back panel, container with valve,
    cups, bottles, a box, a tray, a ball, a sticker and coloured tape strips."""
    from drivers.sim.config import WorldConfig

    cfg = config if config is not None else WorldConfig()
    return Scene.from_objects(workbench_objects(cfg, np.random.default_rng(TEXTURE_SEED)))


def workbench_objects(cfg: WorldConfig, rng: np.random.Generator) -> list[SceneObject]:
    """The objects of the LAYOUT.md workbench (textures drawn from ``rng``)."""
    z0 = TABLE_TOP_Z
    objs: list[SceneObject] = [floor_object(rng)]
    # Table top (wood, 1 mm texels) and four legs.
    objs.extend(table_objects(rng))

    # Back panel: local x = -y(map) from its left edge seen from the robot, local y = down from its top,
    # local z = +x(map) into the panel. 2 mm texels: 800 x 500 px for 1.6 x 1.0 m.
    R_panel = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_map_panel = make_T(R_panel, (PANEL_X[0], PANEL_Y[1], PANEL_Z[1]))
    panel_size = (PANEL_Y[1] - PANEL_Y[0], PANEL_Z[1] - PANEL_Z[0], PANEL_X[1] - PANEL_X[0])
    import open3d as o3d

    panel_mesh = o3d.geometry.TriangleMesh.create_box(*panel_size)
    panel_mesh.transform(T_map_panel)
    panel_tex = pegboard_panel_texture(500, 800, rng)
    objs.append(SceneObject("back_panel", panel_mesh,
                            PlanarMap(inv_T(T_map_panel), panel_tex, 0.002, axes=(0, 1), wrap=False)))

    # The big liquid container with a labelled body, a lid, and its valve.
    texel = 0.002
    objs.append(_cyl_obj("container", CONTAINER_R, CONTAINER_H, (*CONTAINER_XY, z0 + CONTAINER_H / 2),
                         label_texture(int(CONTAINER_H / texel), _side_px(CONTAINER_R, texel), rng),
                         texel, cap_tex=noise_texture(128, 128, rng, base=(0.15, 0.35, 0.75), amp=0.1, cell_px=12)))
    objs.append(_cyl_obj("container_lid", 0.05, 0.03, (*CONTAINER_XY, z0 + CONTAINER_H + 0.015),
                         stripes_texture(15, _side_px(0.05, texel), (0.95, 0.95, 0.95), (0.6, 0.6, 0.6), 6, 90),
                         texel, cap_tex=dots_texture(64, 64, (0.95, 0.95, 0.95), (0.3, 0.3, 0.3), 10, 2.5)))
    objs.extend(_valve_objects(cfg.demo.valve, rng))

    # Cups (with handles).
    cups = [("cup0", (0.85, -0.25), dots_texture(50, _side_px(0.04, texel), (0.95, 0.92, 0.85), (0.85, 0.2, 0.3), 12, 3.5, rng, 2.0)),
            ("cup1", (1.12, -0.42), stripes_texture(50, _side_px(0.04, texel), (0.2, 0.5, 0.85), (0.95, 0.95, 0.95), 8, 20))]
    for name, (x, y), tex in cups:
        objs.append(_cyl_obj(name, 0.04, 0.10, (x, y, z0 + 0.05), tex, texel,
                             cap_tex=noise_texture(64, 64, rng, base=(0.35, 0.2, 0.1), amp=0.1, cell_px=8)))
        T_h = make_T(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), (x - 0.055, y, z0 + 0.055))
        objs.append(SceneObject(f"{name}_handle", _torus(0.025, 0.006, T_h),
                                TriplanarMap(inv_T(T_h), tex, texel)))

    # Small bottles: body, neck, cap.
    bottles = [("bottle0", (1.22, 0.45), (0.65, 0.35, 0.08)), ("bottle1", (1.30, 0.34), (0.15, 0.55, 0.25)),
               ("bottle2", (0.78, 0.50), (0.55, 0.75, 0.90))]
    for name, (x, y), col in bottles:
        body = noise_texture(70, _side_px(0.03, texel), rng, base=col, amp=0.15, cell_px=6)
        body[25:50] = lettering_texture(25, body.shape[1], rng, glyph_px=2, margin_px=2)
        objs.append(_cyl_obj(name, 0.03, 0.14, (x, y, z0 + 0.07), body, texel))
        objs.append(_cyl_obj(f"{name}_neck", 0.012, 0.04, (x, y, z0 + 0.16),
                             noise_texture(20, _side_px(0.012, texel), rng, base=col, amp=0.15, cell_px=4), texel))
        objs.append(_cyl_obj(f"{name}_cap", 0.015, 0.02, (x, y, z0 + 0.19),
                             checker_texture(10, _side_px(0.015, texel), [(0.9, 0.9, 0.1), (0.1, 0.1, 0.1)], 4), texel))

    # A printed box, a tray, a ball.
    box_tex = checker_texture(256, 256, [(0.9, 0.5, 0.1), (0.95, 0.95, 0.9), (0.2, 0.3, 0.7)], 32)
    box_tex[96:160] = lettering_texture(64, 256, rng, bg=(0.95, 0.95, 0.9), ink=(0.1, 0.1, 0.1), glyph_px=3)
    objs.append(_box_obj("box", (0.18, 0.12, 0.10), (1.15, -0.12, z0 + 0.05), box_tex, 0.001, yaw_deg=20.0))
    objs.append(_box_obj("tray", (0.22, 0.16, 0.03), (1.25, 0.12, z0 + 0.015),
                         noise_texture(128, 128, rng, base=(0.2, 0.6, 0.55), amp=0.2, cell_px=10), 0.002, yaw_deg=-8.0))
    T_ball = make_T(None, (1.33, -0.45, z0 + 0.045))
    objs.append(SceneObject("ball", _sphere(0.045, T_ball),
                            TriplanarMap(inv_T(T_ball), checker_texture(64, 64, [(0.9, 0.2, 0.2), (0.95, 0.95, 0.95)], 16), 0.002)))

    # Tape strips (2 mm thin boxes on the table top) and a sticker.
    tape_h = 0.002
    zt = z0 + tape_h / 2
    objs.append(_box_obj("tape_hazard", (0.045, 0.60, tape_h), (1.41, -0.30, zt),
                         stripes_texture(256, 256, (0.95, 0.8, 0.05), (0.08, 0.08, 0.08), 12, 45), 0.001))
    objs.append(_box_obj("tape_letters", (0.26, 0.045, tape_h), (0.93, -0.08, zt),
                         lettering_texture(256, 256, rng, bg=(0.97, 0.97, 0.97), ink=(0.05, 0.05, 0.05), glyph_px=4), 0.001,
                         yaw_deg=30.0))
    objs.append(_box_obj("tape_green", (0.30, 0.04, tape_h), (1.00, 0.33, zt),
                         stripes_texture(256, 256, (0.1, 0.65, 0.2), (0.85, 0.95, 0.85), 20, 90), 0.001))
    objs.append(_box_obj("tape_red", (0.035, 0.25, tape_h), (0.90, -0.50, zt),
                         lettering_texture(256, 256, rng, bg=(0.8, 0.1, 0.1), ink=(1.0, 1.0, 1.0), glyph_px=3), 0.001,
                         yaw_deg=-15.0))
    objs.append(_box_obj("sticker", (0.10, 0.10, tape_h), (0.76, -0.48, zt),
                         checker_texture(100, 100, [(0.1, 0.1, 0.1), (0.95, 0.95, 0.95), (0.95, 0.85, 0.1)], 12), 0.001,
                         yaw_deg=10.0))
    return objs


def speed_bump_object(config: WorldConfig) -> SceneObject | None:
    """The terrain's speed bump (rubber: black with yellow stripes), or None."""
    from drivers.sim.terrain import speed_bump_mesh

    b = config.terrain.speed_bump
    if b is None:
        return None
    T = make_T(_Rz(b.yaw_deg), (b.center_xy[0], b.center_xy[1], 0.0))
    tex = stripes_texture(64, 256, (0.1, 0.1, 0.1), (0.9, 0.75, 0.1), 24, 90)
    return SceneObject("speed_bump", speed_bump_mesh(b), TriplanarMap(inv_T(T), tex, 0.004))


def build_scene(config: WorldConfig | None = None) -> Scene:
    """The scene named by ``config.scene`` (drivers.sim.config.SCENE_NAMES), plus the terrain's
    speed bump when there is one. Textures come from ``TEXTURE_SEED``, not the world's seed."""
    from drivers.sim.config import WorldConfig

    cfg = config if config is not None else WorldConfig()
    rng = np.random.default_rng(TEXTURE_SEED)
    if cfg.scene == "workbench":
        objs = workbench_objects(cfg, rng)
    elif cfg.scene in ("site1", "site2"):
        from drivers.sim.scenes_sites import site1_objects, site2_objects

        objs = site1_objects(cfg, rng) if cfg.scene == "site1" else site2_objects(cfg, rng)
    elif cfg.scene == "mesh":
        from drivers.sim.scene_mesh import mesh_scene_objects

        objs = mesh_scene_objects(cfg.mesh, rng)
    else:
        from drivers.sim.scenes_ablation import ablation_objects

        objs = ablation_objects(cfg.scene, rng)
    bump = speed_bump_object(cfg)
    if bump is not None:
        objs.append(bump)
    return Scene.from_objects(objs)
