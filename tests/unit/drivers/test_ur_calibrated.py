"""URArm.from_robot_config with the arm's calibrated kinematics: read from a fake primary interface
(a TCP server on 127.0.0.1, tests/fakes/fake_ur_primary.py), checked against the fake controller's
getForwardKinematics (tests/fakes/fake_rtde.py, whose TRUE model is the calibrated one), used for the
driver's FK and published in the state; every failure is a named error and no driver."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from drivers.ur.calibration import KinematicsMismatchError
from drivers.ur.driver import URArm
from drivers.ur.primary import KinematicsInfoError, PrimaryConnectionError
from mmpa_bt.kinematics import UR5E_DH, CalibratedDH, CalibratedURKinematics, URKinematics
from tests.fakes.fake_rtde import FakeRTDE, FakeURController
from tests.fakes.fake_ur_primary import FakeURPrimary, kinematics_info_sub, refused_port, robot_state

Q_HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
UR = {"host": "127.0.0.1", "frequency_hz": 250.0, "freshness_s": 0.05, "watchdog_min_frequency_hz": 1.0,
      "workspace": {"min_xyz_m": [-0.9, -0.6, 0.0], "max_xyz_m": [0.4, 0.6, 1.0]},
      "max_joint_speed_rad_s": 3.0, "max_joint_acc_rad_s2": 20.0, "max_tcp_speed_m_s": 0.5, "max_tcp_acc_m_s2": 2.0,
      "primary_timeout_s": 2.0}


def calibration(seed: int, std: float = 1e-3) -> CalibratedDH:
    rng = np.random.default_rng(seed)
    return CalibratedDH(theta=tuple(rng.normal(0, std, 6)), d=tuple(np.asarray(UR5E_DH.d) + rng.normal(0, std, 6)),
                        a=tuple(np.asarray(UR5E_DH.a) + rng.normal(0, std, 6)),
                        alpha=tuple(np.asarray(UR5E_DH.alpha) + rng.normal(0, std, 6)))


TRUE = calibration(1)


def robot_cfg(**ur) -> SimpleNamespace:
    return SimpleNamespace(ur={**UR, **ur}, arm_model="ur5e", source="robot.yaml")


def controller(true: CalibratedDH = TRUE) -> FakeRTDE:
    return FakeRTDE(FakeURController(q=Q_HOME, kinematics=CalibratedURKinematics(UR5E_DH, true)))


@pytest.fixture
def primary():
    with FakeURPrimary([robot_state(kinematics_info_sub(TRUE, status=3))]) as server:
        yield server


def start(fake: FakeRTDE, **ur) -> URArm:
    return URArm.from_robot_config(robot_cfg(**ur), control_factory=fake.control_factory,
                                   receive_factory=fake.receive_factory)


def test_the_controllers_calibration_is_read_checked_and_published(primary: FakeURPrimary) -> None:
    fake = controller()
    with start(fake, primary_port=primary.port) as arm:
        assert isinstance(arm.kin, CalibratedURKinematics) and arm.kin.calibrated == TRUE
        check = arm.kinematics_check
        assert check.n_joint_sets == 5 and check.max_error_mm < 1e-6 and check.max_error_deg < 1e-5
        fk_calls = fake.controller.calls_of("getForwardKinematics")
        assert len(fk_calls) == 5 and all(args[1] == [0.0] * 6 for args in fk_calls)   # flange TCP
        state = arm.get_state()
        kin = state.extra["kinematics"]
        assert kin["source"] == "controller" and kin["dh"]["d"] == list(TRUE.d)
        assert kin["calibration_status"] == 3 and kin["checksum"] == [11, 22, 33, 44, 55, 66]
        assert kin["check"]["max_error_mm"] < 1e-6 and kin["where"] == f"controller 127.0.0.1:{primary.port}"
        # the driver's model is the arm's: its FK is the controller's TCP pose, to the nanometre
        assert np.linalg.norm(arm.kin.fk(state.q)[:3, 3] - state.T_base_tcp[:3, 3]) < 1e-9
        assert np.linalg.norm(URKinematics(UR5E_DH).fk(state.q)[:3, 3] - state.T_base_tcp[:3, 3]) > 5e-4


def test_disagreement_with_get_forward_kinematics_is_a_named_error_and_no_driver(primary: FakeURPrimary) -> None:
    fake = controller()
    off = calibration(1)
    off = CalibratedDH(theta=off.theta, d=off.d[:3] + (off.d[3] + 2e-4,) + off.d[4:], a=off.a, alpha=off.alpha)
    fake.controller.fk_model = CalibratedURKinematics(UR5E_DH, off)   # the controller computes with d4 0.2 mm longer
    with pytest.raises(KinematicsMismatchError, match=r"disagree with the controller's getForwardKinematics by "
                                                      r"0\.2\d* mm .*tolerance 0\.1 mm / 0\.01 deg"):
        start(fake, primary_port=primary.port)
    assert not fake.control.isConnected() and not fake.receive.isConnected()     # closed again


def test_a_wider_tolerance_accepts_the_same_disagreement(primary: FakeURPrimary) -> None:
    fake = controller()
    off = CalibratedDH(theta=TRUE.theta, d=TRUE.d[:3] + (TRUE.d[3] + 2e-4,) + TRUE.d[4:], a=TRUE.a, alpha=TRUE.alpha)
    fake.controller.fk_model = CalibratedURKinematics(UR5E_DH, off)
    with start(fake, primary_port=primary.port, kinematics_tolerance_m=5e-4) as arm:
        assert 0.15 < arm.kinematics_check.max_error_mm < 0.25


def test_rotation_disagreement_alone_fails(primary: FakeURPrimary) -> None:
    fake = controller()
    off = CalibratedDH(theta=TRUE.theta[:5] + (TRUE.theta[5] + np.radians(0.05),), d=TRUE.d, a=TRUE.a, alpha=TRUE.alpha)
    fake.controller.fk_model = CalibratedURKinematics(UR5E_DH, off)     # joint 6 turned: rotation, (almost) no flange shift
    with pytest.raises(KinematicsMismatchError, match=r"by 0\.000\d mm / 0\.050\d* deg"):
        start(fake, primary_port=primary.port)


def test_a_failing_get_forward_kinematics_is_a_named_error(primary: FakeURPrimary) -> None:
    fake = controller()
    fake.controller.returns["getForwardKinematics"] = []
    with pytest.raises(KinematicsMismatchError, match=r"getForwardKinematics\(.*\) returned \[\]"):
        start(fake, primary_port=primary.port)


def test_a_wrong_calibration_on_the_wire_is_caught_by_the_check() -> None:
    """A kinematics info that parses but is not this arm's (e.g. another robot's) never passes."""
    with FakeURPrimary([robot_state(kinematics_info_sub(calibration(2)))]) as other:
        with pytest.raises(KinematicsMismatchError):
            start(controller(), primary_port=other.port)


def test_corrupt_kinematics_info_stops_the_driver_before_rtde_connects() -> None:
    fake = controller()
    with FakeURPrimary([robot_state(kinematics_info_sub(TRUE, pad=b"\x00"))]) as server:
        with pytest.raises(KinematicsInfoError, match="226 bytes"):
            start(fake, primary_port=server.port)
    assert fake.control is None and fake.receive is None


def test_unreachable_primary_interface_is_named_and_never_falls_back_to_nominal() -> None:
    fake = controller()
    port = refused_port()
    with pytest.raises(PrimaryConnectionError, match=f"127.0.0.1:{port}: cannot connect"):
        start(fake, primary_port=port)
    assert fake.control is None


def test_silent_primary_interface_times_out() -> None:
    with FakeURPrimary([]) as silent:
        with pytest.raises(PrimaryConnectionError, match="no kinematics info within 0.3 s"):
            start(controller(), primary_port=silent.port, primary_timeout_s=0.3)


def test_nominal_kinematics_read_nothing_from_the_primary_interface() -> None:
    fake = FakeRTDE(FakeURController(q=Q_HOME))
    with FakeURPrimary([robot_state(kinematics_info_sub(TRUE))]) as server:
        with start(fake, primary_port=server.port, kinematics="nominal") as arm:
            assert type(arm.kin) is URKinematics and arm.get_state().extra["kinematics"] == {"source": "nominal"}
        assert server.connections == 0
    assert not fake.controller.calls_of("getForwardKinematics")


def test_configured_payload_is_set_at_connect_and_reported(primary: FakeURPrimary) -> None:
    fake = controller()
    with start(fake, primary_port=primary.port, payload_kg=1.2, payload_cog_m=[0.0, 0.01, 0.05]) as arm:
        assert fake.controller.calls_of("setPayload") == [(1.2, [0.0, 0.01, 0.05])]
        extra = arm.get_state().extra
        assert extra["payload_kg"] == 1.2 and extra["payload_cog_m"] == [0.0, 0.01, 0.05]
        assert extra["tcp_offset"] == [0.0] * 6 and extra["remote_control"] is True and extra["host_time_s"] > 0


def test_the_example_robot_uses_the_controllers_calibration_by_default() -> None:
    from drivers.ur.config import ur_config_from_robot_config
    from mmpa_bt.robot_config import CONFIGS, load_robot_config

    ur = ur_config_from_robot_config(load_robot_config(CONFIGS / "robots" / "ur5e_d435_nav2.yaml"))
    assert ur.kinematics == "controller" and ur.primary_port == 30001 and ur.kinematics_tolerance_m == 1e-4
