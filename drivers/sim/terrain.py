"""The ground under the simulated base: the floor (z = 0) and an optional speed bump.

Model (documented for the benchmark): the base touches the ground at its wheel contact
points (``TerrainConfig.wheel_contacts_xy``, mobile frame, m). Parked at a planar pose
(x, y, yaw) it settles on the *lowest plane that no contact penetrates*, measured under its
centre of mass ``com_xy``: a small linear programme (minimise the plane's height at the
centre of mass subject to plane(contact_i) >= ground(contact_i)); the solution rests on
three contacts (or two, tipping along a diagonal), as a rigid chassis on rigid wheels. The
settled pose: origin on that plane above (x, y), z axis = the plane's normal, x axis = the
heading (cos yaw, sin yaw, 0) projected onto the plane. Contacts are taken at their
nominal map (x, y); the error of that is second order in the tilt (< 0.1 mm here).

The speed bump (the paper's Site 2') is a triangular prism: along its length axis
``|s| <= length/2``, across it ``|w| <= width/2``, height ``height * (1 - |w| / (width/2))``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mmpa_bt.geometry import make_T

if TYPE_CHECKING:
    from drivers.sim.config import SpeedBumpConfig, TerrainConfig

__all__ = ["ground_height", "settle_on_terrain", "speed_bump_mesh"]


def _bump_local(bump: SpeedBumpConfig, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(s along the ridge, w across it) of map points (N, 2)."""
    c, sn = np.cos(np.radians(bump.yaw_deg)), np.sin(np.radians(bump.yaw_deg))
    d = np.asarray(xy, dtype=float) - np.asarray(bump.center_xy)
    return d[:, 0] * c + d[:, 1] * sn, -d[:, 0] * sn + d[:, 1] * c


def ground_height(terrain: TerrainConfig, xy: np.ndarray) -> np.ndarray:
    """Ground height (m) at map points ``xy`` (N, 2): 0 on the floor, the prism on the bump."""
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    h = np.zeros(len(xy))
    b = terrain.speed_bump
    if b is not None:
        s, w = _bump_local(b, xy)
        on = (np.abs(s) <= b.length_m / 2) & (np.abs(w) <= b.width_m / 2)
        h[on] = b.height_m * (1.0 - np.abs(w[on]) / (b.width_m / 2))
    return h


def settle_on_terrain(terrain: TerrainConfig, x: float, y: float, yaw_deg: float) -> np.ndarray:
    """``T_map_mobile`` of the base parked at planar pose (x, y m, yaw deg) on the terrain."""
    from scipy.optimize import linprog

    yaw = np.radians(yaw_deg)
    c, s = np.cos(yaw), np.sin(yaw)
    R2 = np.array([[c, -s], [s, c]])
    contacts = np.asarray(terrain.wheel_contacts_xy) @ R2.T + [x, y]
    com = R2 @ np.asarray(terrain.com_xy) + [x, y]
    h = ground_height(terrain, contacts)
    if np.all(h == 0.0):
        a, bx, by = 0.0, 0.0, 0.0
    else:
        # plane z = a + bx * X + by * Y (map), lowest at the COM with every contact on or above the ground
        A_ub = -np.column_stack([np.ones(len(contacts)), contacts])
        res = linprog(c=[1.0, com[0], com[1]], A_ub=A_ub, b_ub=-h, bounds=[(None, None)] * 3, method="highs")
        if not res.success:
            raise ValueError(f"settle_on_terrain: no resting plane at ({x:.3f}, {y:.3f}, {yaw_deg:.1f} deg): "
                             f"{res.message} (is com_xy inside the wheel contacts?)")
        a, bx, by = (float(v) for v in res.x)
    n = np.array([-bx, -by, 1.0])
    n /= np.linalg.norm(n)
    heading = np.array([c, s, 0.0])
    xa = heading - heading.dot(n) * n
    xa /= np.linalg.norm(xa)
    ya = np.cross(n, xa)
    return make_T(np.column_stack([xa, ya, n]), [x, y, a + bx * x + by * y])


def speed_bump_mesh(bump: SpeedBumpConfig):
    """The bump as a closed Open3D triangle mesh in the map frame (a triangular prism)."""
    import open3d as o3d

    L, W, H = bump.length_m / 2, bump.width_m / 2, bump.height_m
    # local: s along the ridge (x), w across (y), z up
    v = np.array([[-L, -W, 0], [-L, W, 0], [-L, 0, H], [L, -W, 0], [L, W, 0], [L, 0, H]], dtype=float)
    tris = np.array([[0, 2, 1], [3, 4, 5], [0, 3, 5], [0, 5, 2], [1, 2, 5], [1, 5, 4], [0, 1, 4], [0, 4, 3]])
    c, s = np.cos(np.radians(bump.yaw_deg)), np.sin(np.radians(bump.yaw_deg))
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    vm = v @ R.T + [bump.center_xy[0], bump.center_xy[1], 0.0]
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vm), o3d.utility.Vector3iVector(tris))
    m.compute_triangle_normals()
    return m
