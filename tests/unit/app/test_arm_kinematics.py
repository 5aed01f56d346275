"""mmpa_bt.app.arm_kinematics: the planner's model from what the arm driver announces in its state."""

from __future__ import annotations

import numpy as np
import pytest

from mmpa_bt.app.arm_kinematics import ArmKinematicsError, kinematics_from_state_extra, robot_kinematics
from mmpa_bt.kinematics import UR5E_DH, CalibratedDH, CalibratedURKinematics, URKinematics
from tests.fakes.fake_rtde import FakeRTDE, FakeURController

DH = CalibratedDH(theta=(1e-3, -2e-3, 5e-4, 0.0, 1e-3, -1e-3), d=tuple(np.asarray(UR5E_DH.d) + 1e-3),
                  a=tuple(np.asarray(UR5E_DH.a) - 1e-3), alpha=tuple(np.asarray(UR5E_DH.alpha) + 1e-3))


def test_a_urarm_state_gives_its_calibrated_model() -> None:
    from drivers.ur.config import URConfig
    from drivers.ur.driver import URArm

    true = CalibratedURKinematics(UR5E_DH, DH, source="controller test")
    fake = FakeRTDE(FakeURController(kinematics=true))
    cfg = URConfig(host="ur-fake", frequency_hz=125.0, watchdog_min_frequency_hz=2.0,
                   workspace={"min_xyz_m": [-0.9, -0.6, 0.0], "max_xyz_m": [0.4, 0.6, 1.0]},
                   max_joint_speed_rad_s=3.0, max_joint_acc_rad_s2=20.0, max_tcp_speed_m_s=0.5, max_tcp_acc_m_s2=2.0)
    with URArm(cfg, true, control_factory=fake.control_factory, receive_factory=fake.receive_factory) as arm:
        kin = robot_kinematics(arm, "ur5e")
        state = arm.get_state()
    assert isinstance(kin, CalibratedURKinematics) and kin.calibrated == DH and kin.source == "controller test"
    assert np.linalg.norm(kin.fk(state.q)[:3, 3] - state.T_base_tcp[:3, 3]) < 1e-9


@pytest.mark.parametrize("extra", [None, {}, {"kinematics": {"source": "nominal"}}, {"motion_id": None}])
def test_no_announced_calibration_gives_the_nominal_model(extra) -> None:
    kin = kinematics_from_state_extra(extra, "ur5e")
    assert type(kin) is URKinematics and kin.dh == UR5E_DH


@pytest.mark.parametrize("dh", [None, {"theta": [0] * 6}, {"theta": [0] * 5, "d": [0] * 6, "a": [0] * 6, "alpha": [0] * 6},
                                {"theta": [float("nan")] * 6, "d": [0] * 6, "a": [0] * 6, "alpha": [0] * 6}])
def test_a_malformed_announced_calibration_is_a_named_error(dh) -> None:
    with pytest.raises(ArmKinematicsError, match="kinematics.dh is not 4 lists of 6 finite numbers"):
        kinematics_from_state_extra({"kinematics": {"source": "controller", "dh": dh}}, "ur5e")
