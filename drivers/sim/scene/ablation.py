"""The paper's appendix ablation scenes (Appendix A, "The point clouds from the scenes").

All on one large table top (x 0.55-1.55, y +-0.70, surface z = 0.50) that fills the view of
the sampling camera (default_demo_landmarks: 0.6 m away, 48 deg down), so the camera sees
nothing but the scene:

- A.1: the single plane, one pure colour. A.0: the same (the benchmark drops colour).
- A.2: A.1 with one small red dot (12 mm radius, exact edge).
- A.3: A.1 with three richly printed A4 sheets (paper-thin: colour only).
- B.1: A.1 with more geometry (two boxes, a cylinder, a wedge, a ball), all one pure colour.
  B.0: the same. B.2: B.1 + the red dot. B.3: B.1 + the three sheets.
"""

from __future__ import annotations

import numpy as np

from drivers.sim.scene.base import SceneObject
from drivers.sim.scene.shapes import _box, _cylinder, _Rz, _sphere
from drivers.sim.scene.workbench import floor_object, table_objects
from drivers.sim.textures import Decal, PlaneDecals, UniformColor, printed_sheet_texture
from mmpa_bt.geometry import make_T

__all__ = ["ABLATION_SCENES", "PLANE_RGB", "PLANE_X", "PLANE_Y", "RED_DOT", "SHEETS", "ablation_objects"]

#: The ablation scenes this module builds.
ABLATION_SCENES: tuple[str, ...] = ("A.0", "A.1", "A.2", "A.3", "B.0", "B.1", "B.2", "B.3")

PLANE_X = (0.55, 1.55)
PLANE_Y = (-0.70, 0.70)
#: the pure colour of plane and objects (a light grey-blue board)
PLANE_RGB = (0.62, 0.66, 0.72)
#: (x, y, radius, rgb) of the red dot on the plane (map; plane local = map x, y)
RED_DOT = (1.02, -0.06, 0.012, (0.85, 0.06, 0.06))
#: (centre x, y, yaw deg) of the three A4 sheets (0.297 x 0.210 m)
SHEETS = ((0.92, 0.20, 10.0), (1.08, -0.16, -25.0), (1.22, 0.10, 80.0))
_A4 = (0.297, 0.210)


def _wedge(size, center, yaw_deg: float):
    """A wedge (ramp) of size (x, y, z) rising along local x, base centred at ``center``."""
    import open3d as o3d

    sx, sy, sz = size
    v = np.array([[-sx / 2, -sy / 2, 0], [sx / 2, -sy / 2, 0], [sx / 2, -sy / 2, sz],
                  [-sx / 2, sy / 2, 0], [sx / 2, sy / 2, 0], [sx / 2, sy / 2, sz]], dtype=float)
    tris = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [0, 3, 5], [0, 5, 2]])
    vm = v @ _Rz(yaw_deg).T + np.asarray(center)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vm), o3d.utility.Vector3iVector(tris))
    m.compute_triangle_normals()
    return m


def ablation_objects(scene: str, rng: np.random.Generator) -> list[SceneObject]:
    """The objects of ablation scene ``scene`` (A.0 .. B.3)."""
    if scene not in ABLATION_SCENES:
        raise ValueError(f"not an ablation scene: {scene!r}")
    from drivers.sim.config import PLANE_TOP_Z

    z0 = PLANE_TOP_Z
    variant = scene[2]
    dots = [RED_DOT] if variant == "2" else []
    decals = []
    if variant == "3":
        decals = [Decal(center=(x, y), yaw_deg=yaw, size=_A4, texture=printed_sheet_texture(420, 594, rng, kind=k))
                  for k, (x, y, yaw) in enumerate(SHEETS)]
    plane_fn = PlaneDecals(np.eye(4), PLANE_RGB, dots, decals)     # plane local = map
    objs: list[SceneObject] = [floor_object(rng)]
    objs.extend(table_objects(rng, x=PLANE_X, y=PLANE_Y, top_color_fn=plane_fn))
    if scene[0] == "B":
        pure = UniformColor(PLANE_RGB)
        # kept clear of the demo path (a circle of 5 cm around (0.85, 0.0) just above the plane)
        objs.append(SceneObject("box_big", _box((0.20, 0.14, 0.10), make_T(_Rz(15.0), (1.12, 0.17, z0 + 0.05))), pure))
        objs.append(SceneObject("box_small", _box((0.08, 0.08, 0.05), make_T(_Rz(-30.0), (0.97, 0.15, z0 + 0.025))), pure))
        objs.append(SceneObject("cylinder", _cylinder(0.05, 0.14, make_T(None, (1.16, -0.19, z0 + 0.07))), pure))
        objs.append(SceneObject("wedge", _wedge((0.16, 0.12, 0.08), (0.90, -0.20, z0), 20.0), pure))
        objs.append(SceneObject("ball", _sphere(0.045, make_T(None, (1.22, -0.02, z0 + 0.045))), pure))
    return objs
