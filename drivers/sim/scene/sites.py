"""The paper's experiment sites as scenes (map frame, z up, metres; the workbench's table).

- Site 1 (plant extract workshop): the workbench (container with a valve, cups, small
  bottles, box, tapes with lettering) plus a second liquid container with its own valve and
  a logo sticker. Its demo valve is the workbench's.
- Site 2 (quality inspection centre): reagent bottles (glass and plastic, labelled),
  droppers, a waste container with a drain valve (the demo valve), test tubes in a stand,
  lettering tapes and a logo, in front of a tiled lab wall with signs.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from drivers.sim.scene.base import SceneObject
from drivers.sim.scene.shapes import _box_obj, _cyl_obj, _cylinder, _side_px, _sphere
from drivers.sim.scene.workbench import (
    PANEL_X,
    PANEL_Y,
    PANEL_Z,
    TABLE_TOP_Z,
    _valve_objects,
    floor_object,
    table_objects,
    workbench_objects,
)
from drivers.sim.textures import (
    PlanarMap,
    TriplanarMap,
    _blobs,
    _paste,
    checker_texture,
    dots_texture,
    label_texture,
    lettering_texture,
    noise_texture,
    stripes_texture,
)
from mmpa_bt.geometry import inv_T, make_T

if TYPE_CHECKING:
    from drivers.sim.config import WorldConfig

__all__ = ["site1_objects", "site2_objects"]


def site1_objects(cfg: WorldConfig, rng: np.random.Generator) -> list[SceneObject]:
    """Site 1: the workbench plus a second container with a valve and a logo sticker."""
    from drivers.sim.config import ValveLandmark

    objs = workbench_objects(cfg, rng)
    z0 = TABLE_TOP_Z
    texel = 0.002
    r, h, xy = 0.09, 0.22, (1.30, -0.27)
    objs.append(_cyl_obj("container2", r, h, (*xy, z0 + h / 2),
                         label_texture(int(h / texel), _side_px(r, texel), rng, body=(0.85, 0.45, 0.1)), texel,
                         cap_tex=noise_texture(96, 96, rng, base=(0.9, 0.5, 0.15), amp=0.1, cell_px=10)))
    valve2 = ValveLandmark(center=[xy[0] - r - 0.05, xy[1], 0.62], axis=[-1.0, 0.0, 0.0], radius=0.04)
    for o in _valve_objects(valve2, rng):
        o.name = o.name.replace("valve", "valve2")
        objs.append(o)
    logo = np.ones((80, 80, 3), dtype=np.float32)
    _paste(logo, _blobs(70, 70, rng, 8), 5, 5)
    objs.append(_box_obj("logo_tape", (0.08, 0.08, 0.002), (0.86, 0.0, z0 + 0.001), logo, 0.001, yaw_deg=15.0))
    return objs


def _lab_wall_texture(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """White 10 cm tiles with grout, safety signs, a lettered notice and a poster (2 mm texels)."""
    img = noise_texture(h, w, rng, base=(0.90, 0.91, 0.92), amp=0.04, cell_px=40)
    yy, xx = np.mgrid[0:h, 0:w]
    img[((yy % 50) < 1) | ((xx % 50) < 1)] *= 0.8
    _paste(img, lettering_texture(70, 260, rng, bg=(0.95, 0.95, 0.8), ink=(0.1, 0.1, 0.1), glyph_px=2), 330, 80)
    _paste(img, stripes_texture(60, 60, (0.95, 0.8, 0.05), (0.1, 0.1, 0.1), 10, 45), 330, 380)
    _paste(img, lettering_texture(40, 200, rng, bg=(0.7, 0.1, 0.1), ink=(1.0, 1.0, 1.0), glyph_px=3), 420, 380)
    _paste(img, _blobs(120, 140, rng, 12), 340, 620)
    _paste(img, checker_texture(60, 90, [(0.1, 0.4, 0.8), (0.95, 0.95, 0.95), (0.1, 0.7, 0.3)], 15), 410, 220)
    _paste(img, _blobs(150, 120, rng, 12), 60, 100)
    _paste(img, lettering_texture(50, 300, rng, bg=(0.1, 0.3, 0.6), ink=(1.0, 1.0, 1.0), glyph_px=4), 220, 300)
    return np.clip(img, 0, 1).astype(np.float32)


def site2_objects(cfg: WorldConfig, rng: np.random.Generator) -> list[SceneObject]:
    """Site 2: reagent bottles, droppers, waste container with drain valve, test tube stand."""
    import open3d as o3d

    z0 = TABLE_TOP_Z
    texel = 0.002
    objs: list[SceneObject] = [floor_object(rng)]
    objs.extend(table_objects(rng, top_tex=noise_texture(700, 1000, rng, base=(0.85, 0.86, 0.84), amp=0.06,
                                                         cell_px=40), top_texel_m=0.001))
    # Lab wall behind the table (same place as the workbench's panel).
    R_panel = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_map_panel = make_T(R_panel, (PANEL_X[0], PANEL_Y[1], PANEL_Z[1]))
    panel = o3d.geometry.TriangleMesh.create_box(PANEL_Y[1] - PANEL_Y[0], PANEL_Z[1] - PANEL_Z[0], PANEL_X[1] - PANEL_X[0])
    panel.transform(T_map_panel)
    objs.append(SceneObject("lab_wall", panel, PlanarMap(inv_T(T_map_panel), _lab_wall_texture(500, 800, rng),
                                                         0.002, axes=(0, 1), wrap=False)))

    # Waste container (a jerrycan) with a hazard label and a drain valve facing the robot.
    valve = cfg.demo.valve
    wc_size = (0.18, 0.24, 0.23)
    wc_center = (valve.center[0] + 0.045 + wc_size[0] / 2, valve.center[1], z0 + wc_size[2] / 2)
    wc_tex = noise_texture(256, 256, rng, base=(0.95, 0.75, 0.1), amp=0.1, cell_px=20)
    _paste(wc_tex, lettering_texture(60, 180, rng, bg=(0.97, 0.97, 0.97), ink=(0.6, 0.0, 0.0), glyph_px=3), 40, 30)
    _paste(wc_tex, stripes_texture(40, 180, (0.1, 0.1, 0.1), (0.95, 0.8, 0.05), 10, 45), 110, 30)
    objs.append(_box_obj("waste_container", wc_size, wc_center, wc_tex, 0.0015))
    objs.append(_cyl_obj("waste_cap", 0.03, 0.03, (wc_center[0], wc_center[1] + 0.08, z0 + wc_size[2] + 0.015),
                         noise_texture(20, _side_px(0.03, texel), rng, base=(0.1, 0.3, 0.8), amp=0.1, cell_px=4),
                         texel, cap_tex=dots_texture(40, 40, (0.1, 0.3, 0.8), (0.9, 0.9, 0.9), 8, 2)))
    objs.extend(_valve_objects(valve, rng))

    # Reagent bottles: glass (amber / clear-blue tint) and plastic (white), each with a label.
    bottles = [("bottle_naoh", (0.88, 0.28), 0.035, 0.15, (0.92, 0.92, 0.9)),
               ("bottle_hcl", (1.00, 0.42), 0.035, 0.16, (0.55, 0.32, 0.12)),
               ("bottle_phenolphthalein", (1.12, 0.26), 0.03, 0.13, (0.70, 0.82, 0.88)),
               ("bottle_ferrum", (1.28, 0.44), 0.04, 0.12, (0.45, 0.28, 0.10))]
    for name, (x, y), r, h, col in bottles:
        body = noise_texture(int(h / texel), _side_px(r, texel), rng, base=col, amp=0.08, cell_px=6)
        lab0 = int(0.3 * body.shape[0])
        body[lab0:lab0 + 25] = lettering_texture(25, body.shape[1], rng, glyph_px=2, margin_px=2)
        objs.append(_cyl_obj(name, r, h, (x, y, z0 + h / 2), body, texel))
        objs.append(_cyl_obj(f"{name}_neck", 0.013, 0.03, (x, y, z0 + h + 0.015),
                             noise_texture(15, _side_px(0.013, texel), rng, base=col, amp=0.1, cell_px=4), texel))
        objs.append(_cyl_obj(f"{name}_cap", 0.017, 0.02, (x, y, z0 + h + 0.04),
                             checker_texture(10, _side_px(0.017, texel), [(0.8, 0.1, 0.1), (0.95, 0.95, 0.95)], 3),
                             texel))

    # Droppers lying on a small tray: glass tube + rubber bulb.
    tray_c = (1.05, 0.08)
    objs.append(_box_obj("dropper_tray", (0.16, 0.10, 0.01), (*tray_c, z0 + 0.005),
                         noise_texture(64, 64, rng, base=(0.2, 0.55, 0.7), amp=0.1, cell_px=8), 0.002, yaw_deg=5.0))
    glass = noise_texture(16, 16, rng, base=(0.8, 0.88, 0.9), amp=0.05, cell_px=4)
    rubber = noise_texture(32, 32, rng, base=(0.75, 0.15, 0.1), amp=0.1, cell_px=4)
    for k, dy in enumerate((-0.025, 0.025)):
        c = (tray_c[0] - 0.01, tray_c[1] + dy, z0 + 0.016)
        T = make_T(np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]), c)        # along map x
        objs.append(SceneObject(f"dropper{k}_tube", _cylinder(0.005, 0.10, T, resolution=12),
                                TriplanarMap(inv_T(T), glass, 0.001)))
        Tb = make_T(None, (c[0] + 0.06, c[1], c[2]))
        objs.append(SceneObject(f"dropper{k}_bulb", _sphere(0.011, Tb), TriplanarMap(inv_T(Tb), rubber, 0.001)))

    # Test tube stand: base plate, two posts, a top plate, six tubes with coloured liquids.
    st = (1.22, -0.30)
    wood = noise_texture(64, 128, rng, base=(0.7, 0.55, 0.35), amp=0.12, cell_px=10)
    objs.append(_box_obj("tube_stand_base", (0.26, 0.08, 0.012), (*st, z0 + 0.006), wood, 0.002))
    objs.append(_box_obj("tube_stand_top", (0.26, 0.08, 0.01), (*st, z0 + 0.085), wood, 0.002))
    for k, dx in enumerate((-0.12, 0.12)):
        objs.append(_box_obj(f"tube_stand_post{k}", (0.012, 0.012, 0.075), (st[0] + dx, st[1], z0 + 0.045), wood, 0.002))
    liquids = [(0.85, 0.1, 0.5), (0.95, 0.85, 0.9), (0.2, 0.4, 0.85), (0.9, 0.6, 0.1), (0.3, 0.75, 0.3), (0.6, 0.2, 0.1)]
    for k, col in enumerate(liquids):
        x = st[0] - 0.09 + k * 0.036
        tex = np.empty((75, _side_px(0.008, 0.002), 3), dtype=np.float32)
        tex[:] = (0.85, 0.9, 0.92)                     # glass above
        tex[35:] = col                                  # liquid in the lower half
        objs.append(_cyl_obj(f"test_tube{k}", 0.008, 0.15, (x, st[1], z0 + 0.01 + 0.075), tex, 0.002))

    # Tapes with lettering and a logo.
    tape_h = 0.002
    zt = z0 + tape_h / 2
    objs.append(_box_obj("tape_letters", (0.30, 0.045, tape_h), (0.92, 0.02, zt),
                         lettering_texture(256, 256, rng, bg=(0.97, 0.97, 0.97), ink=(0.05, 0.05, 0.4), glyph_px=4),
                         0.001, yaw_deg=-20.0))
    objs.append(_box_obj("tape_hazard", (0.045, 0.50, tape_h), (1.40, 0.0, zt),
                         stripes_texture(256, 256, (0.95, 0.8, 0.05), (0.08, 0.08, 0.08), 12, 45), 0.001))
    logo = np.ones((90, 90, 3), dtype=np.float32)
    _paste(logo, _blobs(80, 80, rng, 9), 5, 5)
    objs.append(_box_obj("logo_tape", (0.09, 0.09, tape_h), (1.02, -0.42, zt), logo, 0.001, yaw_deg=-10.0))
    objs.append(_box_obj("tape_red", (0.035, 0.22, tape_h), (0.85, -0.45, zt),
                         lettering_texture(256, 256, rng, bg=(0.8, 0.1, 0.1), ink=(1.0, 1.0, 1.0), glyph_px=3), 0.001,
                         yaw_deg=12.0))
    return objs
