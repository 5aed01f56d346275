"""Teaching's arm moves (mmpa_bt.app.teach._run_motion) through the shared AsyncRequest."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.interfaces import DriverError, MotionState
from mmpa_bt.app.teach import TeachError, _run_motion
from tests.fakes.fake_arm import HOME_Q, FakeArm

Q = np.stack([HOME_Q, HOME_Q + 0.1])
T = np.array([0.0, 1.0])


def test_a_move_runs_to_its_end() -> None:
    arm = FakeArm(polls_to_finish=3)
    _run_motion(arm, Q, T, timeout_s=10.0)
    assert len(arm.accepted_moves) == 1 and np.allclose(arm.q, Q[-1]) and arm.stop_calls == []


def test_a_failed_move_is_a_teach_error() -> None:
    arm = FakeArm(polls_to_finish=1)
    arm.fail_motion(0, "PROTECTIVE_STOP", "protective stop")
    with pytest.raises(TeachError, match="arm motion arm-1 ended failed: PROTECTIVE_STOP protective stop"):
        _run_motion(arm, Q, T, timeout_s=10.0)


def test_a_move_past_its_timeout_is_stopped() -> None:
    arm = FakeArm(polls_to_finish=None)
    with pytest.raises(TeachError, match="arm motion arm-1 did not finish within 0 s"):
        _run_motion(arm, Q, T, timeout_s=0.05)
    assert arm.stop_calls == ["arm-1"] and arm.motions["arm-1"].state == MotionState.STOPPED


def test_a_refused_move_and_a_lost_status_pass_the_driver_error_on() -> None:
    arm = FakeArm()
    arm.refuse_next_move("BUSY", "a motion is already running")
    with pytest.raises(DriverError, match="BUSY"):
        _run_motion(arm, Q, T, timeout_s=10.0)

    class LosesStatus(FakeArm):
        def motion_status(self, motion_id: str):
            raise DriverError("TIMEOUT", "no reply")

    arm = LosesStatus(polls_to_finish=None)
    with pytest.raises(DriverError, match="no reply"):
        _run_motion(arm, Q, T, timeout_s=10.0)
    assert arm.stop_calls == []           # as before: a status error is passed on, no stop here
