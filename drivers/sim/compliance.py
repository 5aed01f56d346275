"""Gravity torques of the UR5e's joints and the joint deflection they cause (``errors.compliance``).

Each joint is a torsional spring between the motor (whose angle the controller reports) and
the link: under the gravity torque ``tau_i(q)`` it yields by ``dq_i = tau_i(q) / k_i``, so the
TRUE joints are ``q + dq(q)``. ``tau`` is the torque gravity exerts about joint i's axis
(the generalised gravity force ``tau = sum_j J_com_j^T (m_j g) = -dV/dq``, V the potential
energy), from the links beyond joint i plus the payload; it is evaluated at the reported
joints (the deflection is small: evaluating it at ``q + dq`` changes it by a second-order
amount).

Frames (DESIGN.md §3): base = DH frame 0; gravity along -z of the arm base frame (the base
is upright to within a few degrees); joint i rotates about z of DH frame i-1; the centre of
mass of link i is given in DH frame i, the payload's in the flange frame (DH frame 6).
Units: kg, m, N m, rad.

Dynamics parameters: Universal Robots, "Parameters for calculations of kinematics and
dynamics" (universal-robots.com FAQ 45257, e-Series 5.1.0), UR5e rows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mmpa_bt.arm_dynamics import UR5E_LINK_COM_M, UR5E_LINK_MASS_KG

__all__ = [
    "GRAVITY_M_S2",
    "UR5E_LINK_COM_M",
    "UR5E_LINK_MASS_KG",
    "GravityCompliance",
    "body_moments",
    "gravity_torques",
    "potential_energy",
    "torques_from_moments",
]

#: Standard gravity (m/s^2), along -z of the arm base frame.
GRAVITY_M_S2 = 9.80665



def body_moments(payload_kg: float = 0.0, payload_com_m: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0)) -> np.ndarray:
    """(6, 4): per DH frame 1..6, the homogeneous first moment of mass ``m_b [c_b, 1]`` (kg m, kg)
    of the bodies fixed to it in that frame: link i, and in frame 6 also the payload."""
    m = np.asarray(UR5E_LINK_MASS_KG, dtype=float)
    h = np.empty((6, 4))
    h[:, :3] = m[:, None] * np.asarray(UR5E_LINK_COM_M, dtype=float)
    h[:, 3] = m
    h[5, :3] += float(payload_kg) * np.asarray(payload_com_m, dtype=float).reshape(3)
    h[5, 3] += float(payload_kg)
    return h


def torques_from_moments(o: np.ndarray, z: np.ndarray, mc: np.ndarray, masses: np.ndarray,
                         g: float = GRAVITY_M_S2) -> np.ndarray:
    """(N, 6) N m: gravity torque about each joint's axis, ``tau_i = z_{i-1} . sum_{b >= i} (c_b - o_{i-1}) x (m_b g)``.

    ``o``, ``z`` (N, 6, 3): origin and z axis of DH frames 0..5 (joint i's axis) in the base
    frame; ``mc`` (N, 6, 3): ``m_b c_b`` of the bodies of frames 1..6 in the base frame;
    ``masses`` (6,): their masses. Equal to ``sum_b J_com_b^T (m_b g)`` (the generalised
    gravity force, ``-dV/dq``); positive = gravity turns the joint in its positive sense.
    """
    S = np.cumsum(mc[:, ::-1], axis=1)[:, ::-1]                    # sum_{b >= i} m_b c_b
    M = np.cumsum(masses[::-1])[::-1]                              # sum_{b >= i} m_b
    r = S - M[None, :, None] * o                                   # first moment about o_{i-1}
    # z . (r x g) with g = (0, 0, -g0): r x g = g0 (-r_y, r_x, 0)
    return g * (z[..., 1] * r[..., 0] - z[..., 0] * r[..., 1])


def gravity_torques(frames: np.ndarray, payload_kg: float = 0.0, payload_com_m: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
                    g: float = GRAVITY_M_S2) -> np.ndarray:
    """(N, 6) N m: the torque gravity exerts about each joint's axis, for ``frames`` (N, 7, 4, 4)
    = ``T_base_frame_i`` of DH frames 0..6 (as ``URKinematics.fk_all``); see :func:`torques_from_moments`."""
    frames = np.asarray(frames, dtype=float)
    h = body_moments(payload_kg, payload_com_m)
    mc = np.einsum("nbik,bk->nbi", frames[:, 1:, :3, :], h)
    return torques_from_moments(frames[:, :6, :3, 3], frames[:, :6, :3, 2], mc, h[:, 3], g)


def potential_energy(frames: np.ndarray, payload_kg: float = 0.0, payload_com_m: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
                     g: float = GRAVITY_M_S2) -> np.ndarray:
    """(N,) J: gravitational potential energy ``sum_b m_b g z_b`` of the links and payload (z up in the base frame)."""
    h = body_moments(payload_kg, payload_com_m)
    mc = np.einsum("nbik,bk->nbi", np.asarray(frames, dtype=float)[:, 1:, :3, :], h)
    return g * mc[..., 2].sum(axis=1)


class GravityCompliance:
    """``dq = tau(q) / k``: joint deflection (rad) of the UR5e under gravity.

    ``stiffness_nm_per_rad`` (6,) > 0; ``payload_kg`` at ``payload_com_m`` (flange frame, m).
    ``moments`` (6, 4): :func:`body_moments` of the links and payload.
    """

    def __init__(self, stiffness_nm_per_rad: Sequence[float] | np.ndarray, payload_kg: float = 0.0,
                 payload_com_m: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0), g: float = GRAVITY_M_S2) -> None:
        k = np.asarray(stiffness_nm_per_rad, dtype=float)
        if k.shape != (6,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise ValueError(f"joint stiffness must be 6 finite values > 0 (N m/rad), got {stiffness_nm_per_rad!r}")
        self.stiffness = k
        self.payload_kg = float(payload_kg)
        self.payload_com_m = np.asarray(payload_com_m, dtype=float).reshape(3)
        self.g = float(g)
        self.moments = body_moments(self.payload_kg, self.payload_com_m)

    def torques(self, frames: np.ndarray) -> np.ndarray:
        """(N, 6) N m: gravity torque per joint for ``frames`` (N, 7, 4, 4), DH frames 0..6."""
        return gravity_torques(frames, self.payload_kg, self.payload_com_m, self.g)

    def deflection(self, frames: np.ndarray) -> np.ndarray:
        """(N, 6) rad: ``dq = tau / k`` for ``frames`` (N, 7, 4, 4), DH frames 0..6."""
        return self.torques(frames) / self.stiffness

    def deflection_from_moments(self, o: np.ndarray, z: np.ndarray, mc: np.ndarray) -> np.ndarray:
        """(N, 6) rad: ``dq = tau / k`` from the arrays of :func:`torques_from_moments` (the FK's fast path)."""
        return torques_from_moments(o, z, mc, self.moments[:, 3], self.g) / self.stiffness
