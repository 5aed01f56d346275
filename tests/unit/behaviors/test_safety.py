"""Recover-branch behaviours: StopArm, MoveNamed, Fail."""

from __future__ import annotations

import numpy as np
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from behaviors.safety import Fail, MoveNamed, StopArm
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import FailParams, MoveNamedParams, StopArmParams
from tests.fakes.harness import HOME_Q, STOW_Q, fresh_blackboard_fixture, make_world, tick_until_done

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)


def _start_some_motion(arm):
    q = np.stack([arm.q, arm.q + 0.1])
    return arm.move_joints(q, np.array([0.0, 1.0]))


def test_stop_arm_stops_and_waits_for_standstill():
    w = make_world(arm_polls=None)
    motion_id = _start_some_motion(w.arm)
    w.arm.stop_settle_polls = 3
    node = StopArm("stop_arm", w.ctx, StopArmParams())
    node.tick_once()
    assert node.status == Status.RUNNING          # still settling
    assert tick_until_done(node) == Status.SUCCESS
    assert w.arm.stop_calls == [motion_id]
    assert [e["state"] for e in w.events_of("stop_arm")] == ["requested", "stopped"]


def test_stop_arm_when_idle_succeeds_at_once():
    w = make_world()
    node = StopArm("stop_arm", w.ctx, StopArmParams())
    node.tick_once()
    assert node.status == Status.SUCCESS and w.arm.stop_calls == [None]


def test_stop_arm_times_out():
    w = make_world(arm_polls=None, fake_clock=True)
    _start_some_motion(w.arm)
    w.arm.stop_settle_polls = 10_000
    node = StopArm("stop_arm", w.ctx, StopArmParams(timeout_s=5.0))
    node.tick_once()
    w.clock.advance(6.0)
    node.tick_once()
    assert node.status == Status.FAILURE and bb.get("reason") == "TIMEOUT"


def test_stop_arm_with_a_lost_arm():
    w = make_world()
    w.arm.drop()
    node = StopArm("stop_arm", w.ctx, StopArmParams())
    node.tick_once()
    assert node.status == Status.FAILURE and bb.get("reason") == "DRIVER_LOST"


def test_move_named_goes_to_the_pose():
    w = make_world()
    node = MoveNamed("move_named", w.ctx, MoveNamedParams(pose="stow"))
    assert tick_until_done(node) == Status.SUCCESS
    np.testing.assert_allclose(w.arm.q, STOW_Q)
    (motion,) = bb.get("motions")
    assert motion["purpose"] == "move_named" and motion["pose"] == "stow"
    np.testing.assert_allclose(motion["q_final"], STOW_Q)


def test_move_named_already_there_does_not_move():
    w = make_world(q0=HOME_Q)
    node = MoveNamed("move_named", w.ctx, MoveNamedParams(pose="home"))
    assert tick_until_done(node) == Status.SUCCESS
    assert w.arm.move_calls == []


def test_move_named_unknown_pose_is_a_configuration_error():
    w = make_world()
    with pytest.raises(ValueError, match="unknown named pose 'parking'"):
        MoveNamed("move_named", w.ctx, MoveNamedParams(pose="parking"))


def test_move_named_preempted_stops_the_arm():
    w = make_world(arm_polls=None)
    node = MoveNamed("move_named", w.ctx, MoveNamedParams(pose="stow"))
    node.tick_once()
    node.stop(Status.INVALID)
    assert w.arm.stop_calls == [w.arm.accepted_moves[0].id]


def test_move_named_failure_does_not_overwrite_the_first_reason():
    w = make_world()
    bb.fail_with(Reason.IPE_UNREACHABLE, "the first failure")
    w.arm.fail_motion(0, "PROTECTIVE_STOP", "collision")
    node = MoveNamed("move_named", w.ctx, MoveNamedParams(pose="stow"))
    assert tick_until_done(node) == Status.FAILURE
    assert bb.get("reason") == "IPE_UNREACHABLE"
    assert bb.get("last_failure")["reason"] == "EXECUTION_FAULT"


def test_fail_keeps_the_recorded_reason():
    w = make_world()
    bb.fail_with(Reason.NAV_FAILED, "no path")
    node = Fail("fail", w.ctx, FailParams())
    node.tick_once()
    assert node.status == Status.FAILURE
    assert bb.get("reason") == "NAV_FAILED" and bb.get("reason_message") == "no path"


def test_fail_without_a_reason_records_one():
    w = make_world()
    node = Fail("fail", w.ctx, FailParams())
    node.tick_once()
    assert node.status == Status.FAILURE
    assert bb.get("reason") == "EXECUTION_FAULT"
    assert bb.get("reason_message") == "fail node reached without a recorded reason"
