"""drivers.ur.driver.URArm on fakes of ur_rtde (tests/fakes/fake_rtde.py): state, checks
before every motion (no motion command after any failed one), servoJ streaming, linear
paths, faults during a motion (protective stop, dropped connection, frozen timestamp,
False returns), no re-send after a reconnect, IK, freedrive, recording, close."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from drivers.interfaces import ArmClient, DriverError, MotionState, TeachableArmClient
from drivers.ur.config import URConfig, URConfigError
from drivers.ur.driver import CONNECTION_LOST_MESSAGE, URArm, URConnectionError
from drivers.ur.poses import T_from_ur_pose, ur_pose_from_T
from mmpa_bt.kinematics import UR5E, default_ur_joint_limits
from mmpa_bt.path import TaughtPath
from mmpa_bt.planning import JointLimits, plan_transfer
from mmpa_bt.robot_config import CONFIGS, load_robot_config
from tests.fakes.clock import wait_until
from tests.fakes.fake_rtde import FakeRTDE, FakeURController

CFG = URConfig(host="ur-fake", frequency_hz=250.0, freshness_s=0.05,
               workspace={"min_xyz_m": [-0.9, -0.6, 0.0], "max_xyz_m": [0.4, 0.6, 1.0]},
               max_joint_speed_rad_s=3.0, max_joint_acc_rad_s2=20.0, max_tcp_speed_m_s=0.5,
               max_tcp_acc_m_s2=2.0, max_blend_m=0.02, recording_rate_hz=50.0, settle_timeout_s=0.5,
               watchdog_min_frequency_hz=1.0)   # a 1 s window: robust on a loaded test machine (default 10 Hz)
FAST = JointLimits(position=default_ur_joint_limits(), velocity=np.full(6, 3.0), acceleration=np.full(6, 20.0))
SLOW = JointLimits(position=default_ur_joint_limits(), velocity=np.full(6, 1.0), acceleration=np.full(6, 2.0))
Q_HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


class Rig:
    def __init__(self, config: URConfig = CFG):
        self.fake = FakeRTDE(FakeURController(q=Q_HOME))
        self.c = self.fake.controller
        self.arm = URArm(config, UR5E, control_factory=self.fake.control_factory,
                         receive_factory=self.fake.receive_factory)

    def plan(self, dq, limits: JointLimits = FAST):
        q0 = self.arm.get_state().q
        p = plan_transfer(q0, q0 + np.asarray(dq, dtype=float), limits, 1.0)
        assert p.ok
        return p.q, p.t

    def wait_done(self, motion_id: str, timeout_s: float = 5.0):
        assert wait_until(lambda: self.arm.motion_status(motion_id).done, timeout_s)
        return self.arm.motion_status(motion_id)

    def servo_targets(self) -> list[list[float]]:
        return [args[0] for _i, name, args in self.c.calls if name == "servoJ"]


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.arm.close()


def _refused(rig: Rig, fn, *args, match: str) -> DriverError:
    rig.c.clear_calls()
    with pytest.raises(DriverError, match=match) as exc:
        fn(*args)
    assert exc.value.code == "EXECUTION_FAULT"
    assert rig.c.motion_calls() == [], "a motion command was sent after a failed check"
    return exc.value


# ------------------------------------------------------------------ connect, state

def test_satisfies_the_arm_protocols_and_makes_the_tcp_the_flange(rig):
    assert isinstance(rig.arm, ArmClient) and isinstance(rig.arm, TeachableArmClient)
    assert ("control", "setTcp", ([0.0] * 6,)) in rig.c.calls
    assert rig.fake.control.hostname == "ur-fake" and rig.fake.control.frequency == 250.0
    assert rig.arm.is_alive()


def test_connection_refused_or_tcp_not_settable_is_a_connection_error():
    fake = FakeRTDE()
    fake.controller.refuse_connections = True
    with pytest.raises(URConnectionError, match="ur-fake"):
        URArm(CFG, UR5E, control_factory=fake.control_factory, receive_factory=fake.receive_factory)
    fake = FakeRTDE()
    fake.controller.returns["setTcp"] = False
    with pytest.raises(URConnectionError, match="setTcp"):
        URArm(CFG, UR5E, control_factory=fake.control_factory, receive_factory=fake.receive_factory)
    assert fake.controller.call_names().count("disconnect") == 2


def test_state_reports_joints_pose_modes_and_an_advancing_stamp(rig):
    s1 = rig.arm.get_state()
    s2 = rig.arm.get_state()
    np.testing.assert_allclose(s1.q, Q_HOME)
    np.testing.assert_allclose(s1.T_base_tcp, UR5E.fk(Q_HOME), atol=1e-9)
    assert s2.stamp > s1.stamp and not s1.moving
    ex = s1.extra
    assert (ex["robot_mode"], ex["robot_mode_name"], ex["safety_mode"], ex["safety_mode_name"]) == \
        (7, "RUNNING", 1, "NORMAL")
    assert ex["protective_stopped"] is False and ex["emergency_stopped"] is False
    assert ex["program_running"] is True and ex["motion_id"] is None and ex["freedrive"] is False
    assert 0.0 <= ex["data_age_s"] < CFG.freshness_s


def test_state_with_frozen_timestamp_or_lost_controller_is_an_error(rig):
    rig.c.freeze_timestamp()
    with pytest.raises(DriverError, match="stale") as exc:
        rig.arm.get_state()
    assert exc.value.code == "EXECUTION_FAULT"
    rig.c.unfreeze_timestamp()
    rig.c.drop_connection()
    rig.c.reconnect_ok = False
    with pytest.raises(DriverError, match="not connected") as exc:
        rig.arm.get_state()
    assert exc.value.code == "DRIVER_LOST"
    assert "reconnect" in rig.c.call_names()
    rig.c.reconnect_ok = True
    assert rig.arm.get_state().stamp > 0     # reconnected on the next request


# ---------------------------------------------------------------- joint motion

def test_move_joints_streams_servoj_from_the_current_joints_and_succeeds(rig):
    q, t = rig.plan([0.3, -0.2, 0.1, 0.0, 0.0, 0.2])
    t0 = time.monotonic()
    mid = rig.arm.move_joints(q, t)
    assert rig.arm.get_state().moving
    st = rig.wait_done(mid)
    elapsed = time.monotonic() - t0
    assert st.state == MotionState.SUCCEEDED and st.progress == 1.0 and st.error_code is None
    assert elapsed >= t[-1] - 1e-3               # the timing is kept, not compressed
    targets = np.asarray(rig.servo_targets())
    assert len(targets) >= int(t[-1] * CFG.frequency_hz)
    assert np.max(np.abs(targets[0] - Q_HOME)) < 0.05    # no jump at the start
    np.testing.assert_allclose(targets[-1], q[-1], atol=1e-12)
    np.testing.assert_allclose(rig.arm.get_state().q, q[-1], atol=1e-9)
    assert rig.c.stop_calls() == ["servoStop"]
    assert not rig.arm.get_state().moving


def _q_outside_envelope(rig):
    q = Q_HOME.copy()
    q[1] = -0.3          # shoulder turned down: flange below the deck (z < 0)
    return q


REFUSALS = {
    "robot idle": (lambda c: c.set_mode(robot_mode=5), "robot mode is IDLE"),
    "reduced mode": (lambda c: c.set_mode(safety_mode=2), "safety mode is REDUCED"),
    "protective stop": (lambda c: c.protective_stop(), "protective stop"),
    "emergency stop": (lambda c: c.emergency_stop(), "emergency stop"),
    "script stopped": (lambda c: c.set_mode(program_running=False), "control script is not running"),
    "frozen timestamp": (lambda c: c.freeze_timestamp(), "stale"),
    "isConnected False": (lambda c: c.returns.__setitem__("isConnected", False), "connection"),
    "getRobotMode raises": (lambda c: c.raises.__setitem__("getRobotMode", RuntimeError("socket closed")),
                            "getRobotMode"),
    "unsafe per controller": (lambda c: setattr(c, "unsafe_joint_check", lambda q: q[0] < 0.1),
                              "isJointsWithinSafetyLimits returned False"),
    "safety check raises": (lambda c: c.raises.__setitem__("isJointsWithinSafetyLimits", RuntimeError("x")),
                            "isJointsWithinSafetyLimits"),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_no_motion_command_after_a_failed_robot_check(rig, case):
    q, t = rig.plan([0.3, 0, 0, 0, 0, 0])
    inject, match = REFUSALS[case]
    inject(rig.c)
    _refused(rig, rig.arm.move_joints, q, t, match=match)


def test_no_motion_command_after_a_failed_request_check(rig):
    q, t = rig.plan([0.3, 0, 0, 0, 0, 0])
    far = q.copy()
    far[:, 0] += 0.2
    _refused(rig, rig.arm.move_joints, far, t, match="first waypoint differs")
    _refused(rig, rig.arm.move_joints, q[:, :5], t, match="shape")
    bad_t = t.copy()
    bad_t[3] = bad_t[2]
    _refused(rig, rig.arm.move_joints, q, bad_t, match="increase strictly")
    nan = q.copy()
    nan[2, 2] = np.nan
    _refused(rig, rig.arm.move_joints, nan, t, match="NaN")
    over = q.copy()
    over[-1, 2] = 3.5
    _refused(rig, rig.arm.move_joints, over, t, match="outside its limits")
    _refused(rig, rig.arm.move_joints, q, t * 0.3, match="speed .* exceeds the cap")
    fast_acc = np.vstack([Q_HOME, Q_HOME + [0.02, 0, 0, 0, 0, 0]])
    _refused(rig, rig.arm.move_joints, fast_acc, np.array([0.0, 0.01]), match="acceleration .* exceeds the cap")
    q_out = _q_outside_envelope(rig)
    _refused(rig, rig.arm.move_joints, np.vstack([Q_HOME, q_out]), np.array([0.0, 3.0]),
             match="outside the workspace envelope")


def test_busy_and_freedrive_refuse_a_new_motion(rig):
    q, t = rig.plan([0.8, 0, 0, 0, 0, 0], SLOW)
    mid = rig.arm.move_joints(q, t)
    assert wait_until(lambda: rig.arm.motion_status(mid).progress > 0.05)
    with pytest.raises(DriverError, match="busy") as exc:
        rig.arm.move_joints(q, t)
    assert exc.value.code == "EXECUTION_FAULT"
    rig.arm.stop()
    assert rig.arm.motion_status(mid).state == MotionState.STOPPED
    rig.arm.set_freedrive(True)
    q2, t2 = rig.plan([0.1, 0, 0, 0, 0, 0])
    _refused(rig, rig.arm.move_joints, q2, t2, match="freedrive is on")


def test_stop_mid_motion_sends_servostop_and_nothing_after(rig):
    q, t = rig.plan([0.8, 0, 0, 0, 0, 0], SLOW)
    mid = rig.arm.move_joints(q, t)
    assert wait_until(lambda: rig.arm.motion_status(mid).progress > 0.1)
    rig.arm.stop()
    n = len(rig.servo_targets())
    st = rig.arm.motion_status(mid)
    assert st.state == MotionState.STOPPED and 0.1 < st.progress < 1.0
    assert rig.c.stop_calls() == ["servoStop"]
    time.sleep(0.05)   # give a straggling servo cycle the chance to misbehave
    assert len(rig.servo_targets()) == n
    rig.arm.stop()     # idempotent, and the arm is still: nothing more is sent
    assert rig.c.stop_calls() == ["servoStop"]


def test_stop_of_an_arm_moved_by_someone_else_sends_stopj(rig):
    rig.c.qd = np.array([0.2, 0, 0, 0, 0, 0])
    assert rig.arm.get_state().moving
    rig.arm.stop()
    assert rig.c.stop_calls() == ["stopJ"]


FAULTS = {
    "protective stop": (lambda c: c.protective_stop(), "protective stop"),
    "emergency stop": (lambda c: c.emergency_stop(), "emergency stop"),
    "frozen timestamp": (lambda c: c.freeze_timestamp(), "stale"),
    "servoJ returns False": (lambda c: c.returns.__setitem__("servoJ", False), "servoJ returned False"),
    "servoJ raises": (lambda c: c.raises.__setitem__("servoJ", RuntimeError("RTDE control script is not running!")),
                      "servoJ.*RuntimeError"),
    "safety mode violation": (lambda c: c.set_mode(safety_mode=8), "VIOLATION"),
}


@pytest.mark.parametrize("case", sorted(FAULTS))
def test_fault_mid_motion_stops_the_arm_and_fails_the_motion(rig, case):
    q, t = rig.plan([0.8, 0, 0, 0, 0, 0], SLOW)
    mid = rig.arm.move_joints(q, t)
    assert wait_until(lambda: rig.arm.motion_status(mid).progress > 0.1)
    inject, match = FAULTS[case]
    inject(rig.c)
    st = rig.wait_done(mid, 2.0)
    assert st.state == MotionState.FAILED and st.error_code == "EXECUTION_FAULT"
    assert 0.0 < st.progress < 1.0
    assert st.error_message is not None and re.search(match, st.error_message)
    assert rig.c.stop_calls()[:1] in (["servoStop"], [])   # stopped (when it could still be told)
    n = len(rig.servo_targets())
    time.sleep(0.05)
    assert len(rig.servo_targets()) == n, "servoJ was sent after the fault"


def test_dropped_connection_fails_the_motion_and_it_is_never_resent(rig):
    q, t = rig.plan([0.8, 0, 0, 0, 0, 0], SLOW)
    mid = rig.arm.move_joints(q, t)
    assert wait_until(lambda: rig.arm.motion_status(mid).progress > 0.2)
    rig.c.drop_connection()
    st = rig.wait_done(mid, 2.0)
    assert (st.state, st.error_code, st.error_message) == (MotionState.FAILED, "EXECUTION_FAULT",
                                                           CONNECTION_LOST_MESSAGE)
    q_at_drop = rig.c.current_q()
    # the next motion request finds the connection down: it reconnects, but refuses the request
    _refused(rig, rig.arm.move_joints, q, t, match="send a new request")
    assert rig.c.reconnects >= 1
    time.sleep(0.05)
    assert rig.servo_targets() == [] and rig.arm.motion_status(mid).state == MotionState.FAILED
    # a new request from where the arm is now runs; the old motion is not resumed
    q2, t2 = rig.plan([0.05, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(q2[0], q_at_drop, atol=1e-9)
    mid2 = rig.arm.move_joints(q2, t2)
    assert mid2 != mid and rig.wait_done(mid2).state == MotionState.SUCCEEDED
    np.testing.assert_allclose(rig.arm.get_state().q, q2[-1], atol=1e-9)
    assert rig.arm.motion_status(mid).state == MotionState.FAILED


def test_motion_that_does_not_settle_fails(rig):
    q, t = rig.plan([0.2, 0, 0, 0, 0, 0])
    mid = rig.arm.move_joints(q, t)
    rig.c.returns["getActualQ"] = list(Q_HOME)   # the arm never gets anywhere
    st = rig.wait_done(mid, 3.0)
    assert st.state == MotionState.FAILED and "did not reach the last waypoint" in st.error_message


# --------------------------------------------------------------- linear motion

def _linear_targets(rig, dz=0.05, dx=-0.05):
    T0 = UR5E.fk(rig.arm.get_state().q)
    T1 = T0.copy()
    T1[2, 3] += dz
    T2 = T1.copy()
    T2[0, 3] += dx
    return np.stack([T1, T2])


def test_move_linear_sends_a_blended_async_path_and_succeeds(rig):
    T = _linear_targets(rig)
    mid = rig.arm.move_linear(T, 0.4, 1.0, 0.01)
    moves = rig.c.motion_calls()
    assert len(moves) == 1 and moves[0][1] == "moveL"
    rows, asynchronous = moves[0][2]
    assert asynchronous is True and len(rows) == 2
    np.testing.assert_allclose(rows[0][:6], ur_pose_from_T(T[0]), atol=1e-12)
    assert rows[0][6:] == [0.4, 1.0, 0.01] and rows[1][6:] == [0.4, 1.0, 0.0]   # last blend 0
    seen = []
    assert wait_until(lambda: seen.append(rig.arm.motion_status(mid).progress) or rig.arm.motion_status(mid).done)
    assert rig.arm.motion_status(mid).state == MotionState.SUCCEEDED
    assert any(0 < p < 1 for p in seen)
    np.testing.assert_allclose(rig.arm.get_state().T_base_tcp[:3, 3], T[-1][:3, 3], atol=1e-6)


def test_move_linear_checks_before_sending(rig):
    T = _linear_targets(rig)
    _refused(rig, rig.arm.move_linear, T, 0.6, 1.0, 0.0, match="speed 0.6 outside")
    _refused(rig, rig.arm.move_linear, T, 0.2, 3.0, 0.0, match="acc 3.0 outside")
    _refused(rig, rig.arm.move_linear, T, 0.2, 1.0, 0.03, match="blend 0.03 m outside")
    short = _linear_targets(rig, dz=0.01, dx=-0.05)
    _refused(rig, rig.arm.move_linear, short, 0.2, 1.0, 0.02, match="overlaps")
    high = _linear_targets(rig, dz=0.6)
    _refused(rig, rig.arm.move_linear, high, 0.2, 1.0, 0.0, match="outside the workspace envelope")
    rig.c.unsafe_pose_check = lambda pose: False
    _refused(rig, rig.arm.move_linear, T, 0.2, 1.0, 0.0, match="isPoseWithinSafetyLimits returned False")
    rig.c.unsafe_pose_check = None
    bad = T.copy()
    bad[0, :3, :3] *= 2
    _refused(rig, rig.arm.move_linear, bad, 0.2, 1.0, 0.0, match="not a finite rigid transform")
    rig.c.protective_stop()
    _refused(rig, rig.arm.move_linear, T, 0.2, 1.0, 0.0, match="protective stop")


def test_move_linear_refused_by_the_controller_raises(rig):
    rig.c.returns["moveL"] = False
    with pytest.raises(DriverError, match="moveL path returned False") as exc:
        rig.arm.move_linear(_linear_targets(rig), 0.2, 1.0, 0.0)
    assert exc.value.code == "EXECUTION_FAULT"
    assert not rig.arm.get_state().moving


def test_protective_stop_during_a_linear_path_fails_it(rig):
    mid = rig.arm.move_linear(_linear_targets(rig, dz=-0.15, dx=-0.1), 0.2, 1.0, 0.0)
    assert wait_until(lambda: rig.arm.motion_status(mid).progress > 0.0)
    rig.c.protective_stop()
    st = rig.wait_done(mid, 2.0)
    assert st.state == MotionState.FAILED and "protective stop" in st.error_message
    assert "stopL" in rig.c.stop_calls()


# ------------------------------------------------------------------------ IK

def test_ik_uses_the_controller_and_checks_the_answer(rig):
    q_goal = Q_HOME + np.array([0.2, 0.1, -0.1, 0.1, 0.05, 0.3])
    q = rig.arm.ik(UR5E.fk(q_goal), Q_HOME)
    np.testing.assert_allclose(q, q_goal, atol=1e-9)
    assert "getInverseKinematics" in rig.c.call_names("control")
    far = np.eye(4)
    far[:3, 3] = [3.0, 0.0, 0.0]
    assert rig.arm.ik(far, Q_HOME) is None
    rig.c.returns["getInverseKinematics"] = []          # ur_rtde's failure value
    assert rig.arm.ik(UR5E.fk(q_goal), Q_HOME) is None
    del rig.c.returns["getInverseKinematics"]
    rig.c.unsafe_joint_check = lambda q: False
    assert rig.arm.ik(UR5E.fk(q_goal), Q_HOME) is None
    rig.c.unsafe_joint_check = None
    rig.c.raises["getInverseKinematicsHasSolution"] = RuntimeError("timeout")
    with pytest.raises(DriverError, match="inverse kinematics") as exc:
        rig.arm.ik(UR5E.fk(q_goal), Q_HOME)
    assert exc.value.code == "EXECUTION_FAULT"
    with pytest.raises(DriverError, match="4x4"):
        rig.arm.ik(np.eye(3), Q_HOME)


# --------------------------------------------------------- freedrive, recording

def test_freedrive_checks_every_return(rig):
    rig.arm.set_freedrive(True)
    assert rig.c.teach_mode and rig.arm.get_state().extra["freedrive"] is True
    rig.arm.set_freedrive(False)
    assert not rig.c.teach_mode
    rig.c.returns["teachMode"] = False
    with pytest.raises(DriverError, match="teachMode\\(\\) returned False"):
        rig.arm.set_freedrive(True)
    del rig.c.returns["teachMode"]
    rig.arm.set_freedrive(True)
    rig.c.returns["endTeachMode"] = False
    with pytest.raises(DriverError, match="endTeachMode\\(\\) returned False"):
        rig.arm.set_freedrive(False)
    assert rig.arm.get_state().extra["freedrive"] is True    # still on: motions stay refused
    del rig.c.returns["endTeachMode"]
    rig.c.protective_stop()
    rig.arm.set_freedrive(False)
    with pytest.raises(DriverError, match="cannot enter freedrive: protective stop"):
        rig.arm.set_freedrive(True)


def test_recording_samples_the_moving_arm(rig):
    rig.arm.start_recording(100.0)
    q, t = rig.plan([0.3, 0, 0, 0, 0, 0])
    rig.wait_done(rig.arm.move_joints(q, t))
    path = rig.arm.stop_recording()
    assert isinstance(path, TaughtPath) and path.t[0] == 0.0 and np.all(np.diff(path.t) > 0)
    assert len(path) >= 0.5 * 100.0 * t[-1]
    assert path.q[-1][0] == pytest.approx(q[-1][0], abs=0.01) and path.q[0][0] < 0.1
    for qi, Ti in zip(path.q[::7], path.T_base_tcp[::7]):
        np.testing.assert_allclose(Ti, UR5E.fk(qi), atol=1e-6)
    assert np.mean(np.diff(path.t)) == pytest.approx(0.01, rel=0.5)


def test_recording_errors(rig):
    with pytest.raises(DriverError, match="not recording"):
        rig.arm.stop_recording()
    with pytest.raises(DriverError, match="outside"):
        rig.arm.start_recording(1000.0)          # above frequency_hz
    rig.arm.start_recording(None)                # the configured rate
    with pytest.raises(DriverError, match="already recording"):
        rig.arm.start_recording(None)
    assert wait_until(lambda: rig.arm.get_state().extra["recording"])
    rig.c.freeze_timestamp()
    time.sleep(CFG.freshness_s * 3)
    with pytest.raises(DriverError, match="stale while recording.*record the path again"):
        rig.arm.stop_recording()
    rig.c.unfreeze_timestamp()
    rig.arm.start_recording(50.0)
    rig.c.drop_connection()
    assert wait_until(lambda: rig.c.call_names().count("isConnected") > 0)
    time.sleep(0.05)
    with pytest.raises(DriverError, match="connection .* lost while recording"):
        rig.arm.stop_recording()


# --------------------------------------------------------------------- close

def test_close_stops_leaves_freedrive_and_disconnects():
    r = Rig()
    r.arm.set_freedrive(True)
    r.arm.close()
    names = r.c.call_names()
    assert names[-3:] == ["stopScript", "disconnect", "disconnect"]
    assert "endTeachMode" in names and not r.c.teach_mode
    r.arm.close()   # idempotent
    with pytest.raises(DriverError) as exc:
        r.arm.get_state()
    assert exc.value.code == "DRIVER_LOST"


def test_close_mid_motion_stops_it():
    r = Rig()
    q, t = r.plan([0.8, 0, 0, 0, 0, 0], SLOW)
    mid = r.arm.move_joints(q, t)
    assert wait_until(lambda: r.arm.motion_status(mid).progress > 0.05)
    r.arm.close()
    assert r.arm.motion_status(mid).state == MotionState.STOPPED and "servoStop" in r.c.stop_calls()


# ------------------------------------------------------------ from robot config

def test_from_robot_config_with_the_example_robot():
    cfg = load_robot_config(CONFIGS / "robots" / "ur5e_d435_nav2.yaml")
    # nominal: no primary interface here (the calibrated path: tests/unit/drivers/test_ur_calibrated.py)
    cfg = cfg.model_copy(update={"ur": {**cfg.ur, "kinematics": "nominal"}})
    fake = FakeRTDE()
    arm = URArm.from_robot_config(cfg, control_factory=fake.control_factory, receive_factory=fake.receive_factory)
    try:
        assert fake.control.hostname == cfg.ur["host"] and fake.control.frequency == cfg.ur["frequency_hz"]
        assert arm.config.workspace.max_xyz_m == cfg.ur["workspace"]["max_xyz_m"]
    finally:
        arm.close()
    bad = cfg.model_copy(update={"ur": {**cfg.ur, "max_joint_speed_rad_s": -1}})
    with pytest.raises(URConfigError, match=r"ur5e_d435_nav2.yaml: ur.max_joint_speed_rad_s: "):
        URArm.from_robot_config(bad, control_factory=fake.control_factory, receive_factory=fake.receive_factory)


def test_ur_pose_round_trip():
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, size=(20, 6)):
        T = UR5E.fk(q)
        pose = ur_pose_from_T(T)
        assert len(pose) == 6 and np.linalg.norm(pose[3:]) <= np.pi + 1e-12
        np.testing.assert_allclose(T_from_ur_pose(pose), T, atol=1e-12)
    with pytest.raises(ValueError):
        T_from_ur_pose([0, 0, 0, np.nan, 0, 0])


# ---------------------------------------------------------------- liveliness

def test_is_alive_is_false_while_rtde_is_disconnected_and_after_close():
    r = Rig()
    assert r.arm.is_alive()
    r.c.drop_connection()
    assert not r.arm.is_alive()
    r.arm.get_state()                         # a request reconnects both interfaces
    assert r.arm.is_alive()
    r.c.returns["isConnected"] = False        # one interface down is enough
    assert not r.arm.is_alive()
    del r.c.returns["isConnected"]
    r.arm.close()
    assert not r.arm.is_alive()
