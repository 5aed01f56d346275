"""The arm's own calibrated kinematics: from the controller's kinematics info (drivers.ur.primary)
to a :class:`mmpa_bt.kinematics.CalibratedURKinematics`, and its check against the controller.

The check (at driver start, :func:`cross_check`): at the current joints and at
:data:`CHECK_JOINTS`, the model's flange pose must equal ur_rtde's ``getForwardKinematics(q,
[0]*6)`` (the controller's calibrated FK, flange TCP) within ``tolerance_m`` in position and
``tolerance_deg`` in rotation, or :class:`KinematicsMismatchError` names the joints and the
deviation. A model read wrongly (or a controller whose calibration changed under a stale model)
is off by millimetres; a right one agrees to about 1e-9 m.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from drivers.ur.poses import T_from_ur_pose
from drivers.ur.primary import KinematicsInfo
from mmpa_bt.errors import DriverFault
from mmpa_bt.geometry import rotation_angle_deg
from mmpa_bt.kinematics import CalibratedDH, CalibratedURKinematics, DHParams

__all__ = ["CHECK_JOINTS", "KinematicsCheck", "KinematicsMismatchError", "calibrated_kinematics", "cross_check"]

#: joint sets (rad) checked besides the current joints: spread over the UR workspace, no singularity
CHECK_JOINTS = np.array([
    [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0],
    [0.8, -1.1, 1.9, -2.3, -1.2, 0.6],
    [-1.4, -2.1, 1.1, -0.6, 1.3, -2.0],
    [2.6, -0.7, -1.6, 0.9, 0.7, 2.9],
])


class KinematicsMismatchError(DriverFault, RuntimeError):
    """The calibrated model disagrees with the controller's forward kinematics beyond tolerance."""


@dataclass(frozen=True)
class KinematicsCheck:
    """The outcome of :func:`cross_check`: the largest deviations over ``n_joint_sets`` (mm, deg)."""

    max_error_mm: float
    max_error_deg: float
    n_joint_sets: int
    tolerance_mm: float
    tolerance_deg: float

    def as_dict(self) -> dict[str, float | int]:
        return {"max_error_mm": self.max_error_mm, "max_error_deg": self.max_error_deg,
                "n_joint_sets": self.n_joint_sets, "tolerance_mm": self.tolerance_mm,
                "tolerance_deg": self.tolerance_deg}


def calibrated_kinematics(info: KinematicsInfo, nominal: DHParams, source: str,
                          joint_limits: np.ndarray | None = None) -> CalibratedURKinematics:
    """The kinematics of ``info``'s calibrated DH; ``nominal`` (the arm model's) seeds the IK."""
    dh = CalibratedDH(theta=info.dh_theta, d=info.dh_d, a=info.dh_a, alpha=info.dh_alpha)
    return CalibratedURKinematics(nominal, dh, joint_limits=joint_limits, source=source)


def cross_check(kin: CalibratedURKinematics, controller_fk: Callable[[list[float]], object],
                q_now: np.ndarray, tolerance_m: float = 1e-4, tolerance_deg: float = 0.01,
                extra_joints: Sequence[Sequence[float]] | np.ndarray = CHECK_JOINTS) -> KinematicsCheck:
    """Compare ``kin.fk(q)`` with ``controller_fk(q)`` (a UR pose ``[x, y, z, rx, ry, rz]`` of the
    flange: getForwardKinematics(q, [0]*6)) at ``q_now`` and ``extra_joints``. Raises
    :class:`KinematicsMismatchError` naming the worst joint set when a deviation exceeds a
    tolerance, or when the controller's answer is not a pose."""
    Q = np.vstack([np.asarray(q_now, dtype=float).reshape(1, 6), np.asarray(extra_joints, dtype=float).reshape(-1, 6)])
    worst_mm, worst_deg, worst_q = 0.0, 0.0, Q[0]
    for q in Q:
        answer = controller_fk([float(v) for v in q])
        try:
            T_ctrl = T_from_ur_pose(answer)
        except (TypeError, ValueError) as exc:
            raise KinematicsMismatchError(f"getForwardKinematics({np.round(q, 4).tolist()}) returned {answer!r}: {exc}") from None
        T_model = kin.fk(q)
        e_mm = float(np.linalg.norm(T_model[:3, 3] - T_ctrl[:3, 3]) * 1000.0)
        e_deg = float(rotation_angle_deg(T_model[:3, :3].T @ T_ctrl[:3, :3]))
        if e_mm > worst_mm or e_deg > worst_deg:
            worst_q = q
        worst_mm, worst_deg = max(worst_mm, e_mm), max(worst_deg, e_deg)
    check = KinematicsCheck(worst_mm, worst_deg, len(Q), tolerance_m * 1000.0, tolerance_deg)
    if worst_mm > check.tolerance_mm or worst_deg > tolerance_deg:
        raise KinematicsMismatchError(
            f"the calibrated kinematics ({kin.source}) disagree with the controller's getForwardKinematics by "
            f"{worst_mm:.4f} mm / {worst_deg:.5f} deg (tolerance {check.tolerance_mm:g} mm / {tolerance_deg:g} deg; "
            f"worst at q = {np.round(worst_q, 4).tolist()} rad): the kinematics info was read wrongly or the "
            f"controller's calibration changed; restart the driver, or set ur.kinematics: nominal to run uncalibrated")
    return check
