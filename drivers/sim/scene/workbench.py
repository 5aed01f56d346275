"""The demo workbench scene and the furniture the other scenes share (map frame, z up, metres).

Floor, a table (top and four legs), a back panel, a liquid container with a valve, cups,
bottles, a box, a tray, a ball, a sticker and coloured tape strips. The paper's sites
(drivers.sim.scene.sites) stand on the same table; the ablation scenes
(drivers.sim.scene.ablation) use the same floor and table.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.base import TEXTURE_SEED, Scene, SceneObject
from drivers.sim.scene.shapes import _box, _box_obj, _cyl_obj, _cylinder, _side_px, _sphere, _torus, _z_to
from drivers.sim.textures import (
    ColorFn,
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
    from drivers.sim.config import ValveLandmark, WorldConfig

__all__ = [
    "build_workbench_scene",
    "floor_object",
    "table_objects",
    "workbench_objects",
]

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
    """The demo workbench: floor, table (top + legs), back panel, container with valve,
    cups, bottles, a box, a tray, a ball, a sticker and coloured tape strips."""
    from drivers.sim.config import WorldConfig

    cfg = config if config is not None else WorldConfig()
    return Scene.from_objects(workbench_objects(cfg, np.random.default_rng(TEXTURE_SEED)))


def workbench_objects(cfg: WorldConfig, rng: np.random.Generator) -> list[SceneObject]:
    """The objects of the demo workbench (textures drawn from ``rng``)."""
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
