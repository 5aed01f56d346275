"""The kinematics a planner should use for a robot: the arm driver's calibrated model when it
publishes one (drivers.ur: ``state.extra["kinematics"]`` with ``source: controller`` and its DH),
else the nominal model of the robot config's ``arm_model``.

Frames as mmpa_bt.kinematics: base = the controller's base frame, tcp = flange; m, rad.
"""

from __future__ import annotations

from typing import Any

from mmpa_bt.errors import DriverFault
from mmpa_bt.kinematics import CalibratedDH, CalibratedURKinematics, URKinematics, kinematics_for

__all__ = ["ArmKinematicsError", "kinematics_from_state_extra", "robot_kinematics"]


class ArmKinematicsError(DriverFault, ValueError):
    """The arm driver announced a calibrated model that cannot be used (missing or malformed DH)."""


def kinematics_from_state_extra(extra: dict[str, Any] | None, arm_model: str) -> URKinematics:
    """The model an arm state's ``extra`` announces: :class:`CalibratedURKinematics` for
    ``kinematics.source == "controller"`` (DH lists ``theta``, ``d``, ``a``, ``alpha``), the nominal
    ``arm_model`` otherwise (a driver that announces nothing, e.g. the simulator's, uses nominal)."""
    nominal = kinematics_for(arm_model)
    announced = (extra or {}).get("kinematics")
    if not isinstance(announced, dict) or announced.get("source") != "controller":
        return nominal
    dh = announced.get("dh")
    try:
        cal = CalibratedDH(theta=tuple(dh["theta"]), d=tuple(dh["d"]), a=tuple(dh["a"]), alpha=tuple(dh["alpha"]))
    except (TypeError, KeyError, ValueError) as exc:
        raise ArmKinematicsError(f"arm state: kinematics.dh is not 4 lists of 6 finite numbers: {exc}") from None
    return CalibratedURKinematics(nominal.dh, cal, joint_limits=nominal.joint_limits,
                                  source=str(announced.get("where", "controller")))


def robot_kinematics(arm: Any, arm_model: str) -> URKinematics:
    """:func:`kinematics_from_state_extra` of ``arm.get_state()`` (an ArmClient, e.g. the zenoh client)."""
    return kinematics_from_state_extra(arm.get_state().extra, arm_model)
