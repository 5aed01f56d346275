"""The mobile base on its suspension: tilt with the arm's gravity moment, random settling.

Frames: ``T_mobile_sway`` is a small rigid motion of the mobile base about its own frame
(origin at the floor under the base centre, z up), applied between the base's pose in the
map and the arm's mounting: ``T_map_base = T_map_mobile @ T_mobile_sway @ T_mobile_base``.
Angles in degrees, lengths in metres, moments in N m.

The deterministic part tilts the base by ``tilt_deg_per_nm`` per N m of the gravity moment
of the arm and payload about the base's x and y axes, relative to the moment in the stowed
pose (where the suspension was levelled): a load at +x pitches the base down at +x (positive
pitch about y), a load at +y rolls it down at +y (negative roll about x). The link masses
of the UR5e (Universal Robots, "Parameters for calculations of kinematics and dynamics")
sit at the middle of each link's DH segment of the arm's TRUE rigid geometry
(``TrueArmKinematics.frames_many``), the payload at the flange.
``settle_draw`` gives the random settling after an arm motion (drivers.sim.error_budget).
"""

from __future__ import annotations

import numpy as np

from drivers.sim.arm_model import TrueArmKinematics
from drivers.sim.error_budget import BaseMotionErrorConfig
from mmpa_bt.arm_dynamics import UR5E_LINK_MASS_KG
from mmpa_bt.geometry import T_from_xyzrpy

__all__ = ["UR5E_LINK_MASSES_KG", "BaseSway", "gravity_moment_nm"]

#: UR5e link masses (kg), links 1-6 (Universal Robots' published dynamics parameters).
UR5E_LINK_MASSES_KG = UR5E_LINK_MASS_KG
_G = 9.81


def gravity_moment_nm(kin: TrueArmKinematics, Q: np.ndarray, T_mobile_base: np.ndarray, payload_kg: float) -> np.ndarray:
    """(N, 2) gravity moment [about x, about y] (N m) of the arm's links and payload about the
    mobile frame's origin, for joints ``Q`` (N, 6) rad. Sign: a load at +y gives a negative
    moment about x, a load at +x a positive one about y (the side that goes down)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    origins = kin.frames_many(Q)[:, :, :3, 3]                          # DH frames 0..6, arm base frame
    R, t = T_mobile_base[:3, :3], T_mobile_base[:3, 3]
    o_mobile = origins @ R.T + t                                      # (N, 7, 3) mobile frame
    com = 0.5 * (o_mobile[:, :-1] + o_mobile[:, 1:])                  # (N, 6, 3) link midpoints
    m = np.asarray(UR5E_LINK_MASSES_KG)
    x = (com[:, :, 0] * m).sum(axis=1) + payload_kg * o_mobile[:, -1, 0]
    y = (com[:, :, 1] * m).sum(axis=1) + payload_kg * o_mobile[:, -1, 1]
    return np.stack([-_G * y, _G * x], axis=1)


class BaseSway:
    """``T_mobile_sway(Q)`` of the deterministic tilt, and the random settling draw."""

    def __init__(self, cfg: BaseMotionErrorConfig, kin: TrueArmKinematics, T_mobile_base: np.ndarray,
                 q_level: np.ndarray, payload_kg: float = 0.5):
        self.cfg = cfg
        self.kin = kin
        self.T_mobile_base = np.asarray(T_mobile_base, dtype=float)
        self.payload_kg = float(payload_kg)
        self.moment_level = gravity_moment_nm(kin, np.asarray(q_level, dtype=float).reshape(1, 6),
                                              self.T_mobile_base, self.payload_kg)[0]

    def tilt_deg(self, Q: np.ndarray, uneven: bool = False) -> np.ndarray:
        """(N, 2) [roll, pitch] (deg) of the base for joints ``Q`` (N, 6); x ``uneven_factor`` on
        uneven ground (a base rocking on a bump's ridge is softer than on four wheels)."""
        M = gravity_moment_nm(self.kin, Q, self.T_mobile_base, self.payload_kg) - self.moment_level
        return self.cfg.tilt_deg_per_nm * (self.cfg.uneven_factor if uneven else 1.0) * M

    def T_mobile_sway(self, Q: np.ndarray, T_settle: np.ndarray | None = None, uneven: bool = False) -> np.ndarray:
        """(N, 4, 4) sway of the base for joints ``Q`` (N, 6), times the settling ``T_settle``."""
        tilt = self.tilt_deg(Q, uneven)
        out = np.stack([T_from_xyzrpy([0.0, 0.0, 0.0, r, p, 0.0]) for r, p in tilt])
        return out if T_settle is None else out @ T_settle

    def settle_draw(self, rng: np.random.Generator, uneven: bool) -> np.ndarray:
        """A random settling (4x4): tilt N(0, settle_tilt_std_deg) about x and y, shift
        N(0, settle_shift_std_m) in x and y; both x ``uneven_factor`` on uneven ground."""
        f = self.cfg.uneven_factor if uneven else 1.0
        dx, dy = rng.normal(0.0, self.cfg.settle_shift_std_m * f, 2)
        dr, dp = rng.normal(0.0, self.cfg.settle_tilt_std_deg * f, 2)
        return T_from_xyzrpy([dx, dy, 0.0, dr, dp, 0.0])
