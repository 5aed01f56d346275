"""The UR5e's published dynamics parameters: link masses and centres of mass.

Universal Robots, "Parameters for calculations of kinematics and dynamics" (universal-robots.com
FAQ 45257, e-Series 5.1.0), UR5e rows. Link i (1..6) is the body that joint i moves; its centre
of mass is given in DH frame i (metres), its mass in kg. Used by the simulator's gravity models
(drivers.sim.compliance, drivers.sim.base_sway) and by the hand-eye's arm-flex refinement
(mmpa_bt.calibration.arm_flex), so that both read one table.
"""

from __future__ import annotations

__all__ = ["UR5E_LINK_MASS_KG", "UR5E_LINK_COM_M"]

#: UR5e link masses (kg), links 1..6
UR5E_LINK_MASS_KG: tuple[float, ...] = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)

#: UR5e centres of mass (m) of links 1..6, each in its own DH frame (1..6)
UR5E_LINK_COM_M: tuple[tuple[float, float, float], ...] = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
