"""AsyncRequest (behaviors.async_request): start, poll to the end, failure, timeout, cancel."""

from __future__ import annotations

import numpy as np
import pytest

from behaviors.async_request import AsyncRequest, RequestOutcome
from drivers.interfaces import DriverError, MotionState
from tests.fakes.clock import ManualClock
from tests.fakes.fake_arm import HOME_Q, FakeArm
from tests.fakes.fake_base import FakeBase

GOAL = np.eye(4)


def _navigation(base: FakeBase, clock: ManualClock | None = None) -> AsyncRequest:
    return AsyncRequest(status=base.navigation_status, cancel=base.cancel, alive=base.is_alive,
                        clock=clock or ManualClock())


def _arm_motion(arm: FakeArm, clock: ManualClock | None = None) -> AsyncRequest:
    return AsyncRequest(status=arm.motion_status, cancel=lambda _motion_id: arm.stop(), alive=arm.is_alive,
                        clock=clock or ManualClock())


def _move(arm: FakeArm):
    q = np.stack([HOME_Q, HOME_Q + 0.1])
    return lambda: arm.move_joints(q, np.array([0.0, 1.0]))


def test_start_then_poll_until_it_succeeds() -> None:
    base = FakeBase(polls_to_finish=3)
    nav = _navigation(base)
    assert not nav.active and nav.request_id is None
    nav_id = nav.start(lambda: base.navigate(GOAL))
    assert nav_id == "nav-1" and nav.active and nav.request_id == nav_id
    outcomes = [nav.poll() for _ in range(3)]
    assert [p.outcome for p in outcomes] == [RequestOutcome.RUNNING, RequestOutcome.RUNNING,
                                            RequestOutcome.SUCCEEDED]
    assert all(p.request_id == nav_id for p in outcomes)
    assert outcomes[-1].status.state == MotionState.SUCCEEDED and outcomes[-1].error is None
    assert not nav.active                          # an ended request is forgotten
    assert nav.cancel() is None and base.cancel_calls == []
    with pytest.raises(RuntimeError, match="without a running request"):
        nav.poll()


def test_a_failed_request_ends_failed_with_the_driver_code() -> None:
    base = FakeBase(polls_to_finish=1, fail_code="NAV_FAILED", fail_message="no path to the goal")
    nav = _navigation(base)
    nav.start(lambda: base.navigate(GOAL))
    polled = nav.poll()
    assert polled.outcome is RequestOutcome.FAILED
    assert (polled.status.error_code, polled.status.error_message) == ("NAV_FAILED", "no path to the goal")
    assert not nav.active


def test_a_request_stopped_elsewhere_ends_stopped() -> None:
    arm = FakeArm(polls_to_finish=None)
    motion = _arm_motion(arm)
    motion.start(_move(arm))
    arm.stop()                                      # someone else stops the arm
    assert motion.poll().outcome is RequestOutcome.STOPPED and not motion.active


def test_a_refused_start_leaves_nothing_running() -> None:
    base = FakeBase()
    base.refuse_next("REFUSED", "goal rejected")
    nav = _navigation(base)
    with pytest.raises(DriverError, match="goal rejected"):
        nav.start(lambda: base.navigate(GOAL))
    assert not nav.active and nav.cancel() is None


def test_one_request_at_a_time() -> None:
    base = FakeBase(polls_to_finish=None)
    nav = _navigation(base)
    nav.start(lambda: base.navigate(GOAL))
    with pytest.raises(RuntimeError, match="still running"):
        nav.start(lambda: base.navigate(GOAL))
    assert len(base.navigate_calls) == 1


def test_timeout_after_the_deadline_leaves_the_cancel_to_the_caller() -> None:
    clock = ManualClock()
    base = FakeBase(polls_to_finish=None)
    nav = _navigation(base, clock)
    nav_id = nav.start(lambda: base.navigate(GOAL), deadline=clock() + 5.0)
    assert nav.poll().outcome is RequestOutcome.RUNNING and not nav.expired()
    clock.advance(5.0)
    assert nav.poll().outcome is RequestOutcome.RUNNING          # the deadline itself is still in time
    clock.advance(0.001)
    polled = nav.poll()
    assert polled.outcome is RequestOutcome.TIMED_OUT and polled.status.state == MotionState.RUNNING
    assert nav.expired() and nav.active and base.cancel_calls == []
    assert nav.cancel() == nav_id and base.cancel_calls == [nav_id] and not nav.active


def test_no_deadline_never_times_out() -> None:
    clock = ManualClock()
    base = FakeBase(polls_to_finish=None)
    nav = _navigation(base, clock)
    nav.start(lambda: base.navigate(GOAL))
    clock.advance(1e9)
    assert nav.poll().outcome is RequestOutcome.RUNNING and not nav.expired()


def test_cancel_on_terminate_stops_what_was_started_once() -> None:
    arm = FakeArm(polls_to_finish=None)
    motion = _arm_motion(arm)
    motion_id = motion.start(_move(arm))
    assert motion.poll().outcome is RequestOutcome.RUNNING
    assert motion.cancel() == motion_id                          # e.g. from a behaviour's terminate(INVALID)
    assert arm.stop_calls == [motion_id] and arm.motions[motion_id].state == MotionState.STOPPED
    assert motion.cancel() is None and arm.stop_calls == [motion_id]   # nothing more to cancel


def test_a_refused_cancel_is_passed_on_and_not_retried() -> None:
    base = FakeBase(polls_to_finish=None)
    nav = _navigation(base)
    nav.start(lambda: base.navigate(GOAL))
    base.drop()
    with pytest.raises(DriverError, match="DRIVER_LOST"):
        nav.cancel()
    assert not nav.active and nav.cancel() is None


def test_a_lost_driver_is_reported_and_forgotten() -> None:
    arm = FakeArm(polls_to_finish=None)
    motion = _arm_motion(arm)
    motion.start(_move(arm))
    arm.drop()
    polled = motion.poll()
    assert polled.outcome is RequestOutcome.LOST and polled.status is None
    assert not motion.active and motion.cancel() is None and arm.stop_calls == []


def test_a_status_error_is_reported_and_the_request_kept() -> None:
    base = FakeBase(polls_to_finish=None)
    nav = AsyncRequest(status=base.navigation_status, cancel=base.cancel, clock=ManualClock())   # no alive()
    nav_id = nav.start(lambda: "nav-unknown")
    polled = nav.poll()
    assert polled.outcome is RequestOutcome.ERROR and polled.error.code == "UNKNOWN_NAVIGATION"
    assert polled.status is None and nav.active and nav.request_id == nav_id


def test_wait_polls_until_the_end() -> None:
    arm = FakeArm(polls_to_finish=4)
    motion = _arm_motion(arm)
    motion_id = motion.start(_move(arm))
    sleeps: list[float] = []
    polled = motion.wait(period_s=0.25, sleep=sleeps.append)
    assert polled.outcome is RequestOutcome.SUCCEEDED and polled.request_id == motion_id
    assert sleeps == [0.25] * 3 and not motion.active


def test_wait_returns_a_timeout_with_the_request_still_running() -> None:
    clock = ManualClock()
    arm = FakeArm(polls_to_finish=None)
    motion = _arm_motion(arm, clock)
    motion.start(_move(arm), deadline=clock() + 1.0)
    polled = motion.wait(period_s=0.3, sleep=clock.advance)
    assert polled.outcome is RequestOutcome.TIMED_OUT and clock() > motion.deadline
    assert motion.active and arm.moving
