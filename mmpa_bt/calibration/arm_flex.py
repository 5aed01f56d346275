"""What gravity does to the arm between the poses of a hand-eye calibration, as nuisance parameters.

Two effects a reported ``T_base_tcp`` does not contain, both driven by gravity and so by the
arm's configuration (they differ from view to view, which a single hand-eye cannot absorb):

- *joint compliance*: joint i yields by ``dq_i = c_i tau_i(q)`` under the gravity torque
  ``tau_i`` about its axis (``c_i`` rad / N m, unknown; the shoulder, elbow and wrist 1 joints:
  their axes are horizontal, so they carry the load);
- *base sway*: a mobile base on its suspension tilts with the gravity moment of the arm about
  its own origin (``T_mobile_base``: the arm's mounting on the mobile base, the mobile frame's
  origin on the floor, z up): a rotation ``[s_x M_x, s_y M_y]`` (rad, ``s`` rad / N m unknown)
  about the mobile frame's x and y axes, ``M`` the moment minus its mean over the poses (a
  constant tilt is part of the board's pose).

The torques and moments come from the UR5e's published link masses and centres of mass
(Universal Robots, "Parameters for calculations of kinematics and dynamics", e-Series) plus a
tool payload, evaluated at the reported joints; the five gains are refined with the hand-eye
(mmpa_bt.calibration.solve ``flex=``). Frames: arm base = DH frame 0 (gravity along its -z);
units kg, m, N m, rad.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from mmpa_bt.arm_dynamics import UR5E_LINK_COM_M, UR5E_LINK_MASS_KG
from mmpa_bt.geometry import inv_T, make_T
from mmpa_bt.kinematics import URKinematics

__all__ = ["FLEX_JOINTS", "UR5E_LINK_COM_M", "UR5E_LINK_MASS_KG", "ArmFlexModel", "gravity_loads"]

GRAVITY_M_S2 = 9.80665
#: the joints (0-based) whose compliance is refined: shoulder, elbow, wrist 1
FLEX_JOINTS: tuple[int, ...] = (1, 2, 3)
#: parameter scales for the refinement: compliance ~1e-5 rad / N m, sway ~3e-5 rad / N m
_C_SCALE = 1e-5
_S_SCALE = 3e-5


def gravity_loads(frames: np.ndarray, T_mobile_base: np.ndarray, payload_kg: float = 0.0,
                  payload_com_m: Sequence[float] = (0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Gravity torques ``tau`` (N, 6) about each joint's axis (N m, positive = gravity turns the joint
    in its positive sense) and the moment ``M`` (N, 2) about the mobile frame's x and y axes (N m,
    of the links and payload), for DH frames ``frames`` (N, 7, 4, 4) = ``T_base_frame_i`` (i = 0..6)."""
    frames = np.asarray(frames, dtype=float)
    m = np.array(UR5E_LINK_MASS_KG + (float(payload_kg),))
    com = np.array(UR5E_LINK_COM_M + (tuple(float(v) for v in payload_com_m),))
    owner = np.array([1, 2, 3, 4, 5, 6, 6])                        # DH frame each body is fixed to
    F = frames[:, owner]                                           # (N, 7, 4, 4)
    c = np.einsum("nbij,bj->nbi", F[:, :, :3, :3], com) + F[:, :, :3, 3]   # (N, 7, 3) base frame
    w = np.array([0.0, 0.0, -GRAVITY_M_S2])
    tau = np.zeros((frames.shape[0], 6))
    for i in range(6):
        o, z = frames[:, i, :3, 3], frames[:, i, :3, 2]
        beyond = owner >= i + 1
        r = c[:, beyond] - o[:, None]
        f = m[beyond][None, :, None] * w
        tau[:, i] = np.einsum("ni,ni->n", z, np.cross(r, f).sum(axis=1))
    R, t = T_mobile_base[:3, :3], T_mobile_base[:3, 3]
    c_mobile = c @ R.T + t
    g_mobile = R @ w
    moment = np.cross(c_mobile, m[None, :, None] * g_mobile).sum(axis=1)
    return tau, moment[:, :2]


@dataclass
class ArmFlexModel:
    """The reported poses with the compliance and sway of gains ``p`` (module doc) applied.

    ``q`` (N, 6) the reported joints (rad), ``kin`` the chain that gave the reported poses."""

    kin: URKinematics
    q: np.ndarray
    T_mobile_base: np.ndarray
    payload_kg: float = 0.0
    payload_com_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    n_params = len(FLEX_JOINTS) + 2

    def __post_init__(self) -> None:
        self.q = np.atleast_2d(np.asarray(self.q, dtype=float))
        if self.q.shape[1] != 6 or len(self.q) < 1:
            raise ValueError(f"ArmFlexModel: joints must be (N, 6), got {self.q.shape}")
        frames = np.stack([self.kin.fk_all(qi) for qi in self.q])
        self.tau, M = gravity_loads(frames, np.asarray(self.T_mobile_base, dtype=float), self.payload_kg,
                                    self.payload_com_m)
        self.moment = M - M.mean(axis=0)
        self.scale = np.array([_C_SCALE] * len(FLEX_JOINTS) + [_S_SCALE, _S_SCALE])

    def poses(self, p: np.ndarray) -> list[np.ndarray]:
        """``T_base_tcp`` of every pose (4x4 each) with gains ``p`` = [c_shoulder, c_elbow, c_wrist1,
        s_x, s_y] (rad / N m) applied; ``p = 0`` gives the poses of the reported joints."""
        p = np.asarray(p, dtype=float)
        Tmb = np.asarray(self.T_mobile_base, dtype=float)
        iTmb = inv_T(Tmb)
        out = []
        for k, qk in enumerate(self.q):
            dq = np.zeros(6)
            dq[list(FLEX_JOINTS)] = p[:len(FLEX_JOINTS)] * self.tau[k, list(FLEX_JOINTS)]
            tilt = np.array([p[3] * self.moment[k, 0], p[4] * self.moment[k, 1], 0.0])
            S = make_T(Rotation.from_rotvec(tilt).as_matrix(), None)
            out.append(iTmb @ S @ Tmb @ self.kin.fk(qk + dq))
        return out

    def subset(self, keep: Sequence[int]) -> ArmFlexModel:
        """The model of the poses ``keep`` (indices into ``q``), e.g. without the outliers."""
        return ArmFlexModel(self.kin, self.q[list(keep)], self.T_mobile_base, self.payload_kg, self.payload_com_m)
