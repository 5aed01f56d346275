"""ReasonAwareRetry: retries only retryable reasons, bounded by attempts; with real IPE iterations."""

from __future__ import annotations

import py_trees
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from behaviors.ipe import IPEIteration
from behaviors.retry import ReasonAwareRetry
from mmpa_bt.geometry import T_from_xyzrpy
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import IPEParams
from tests.fakes.harness import fresh_blackboard_fixture, make_world, tick_until_done

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)


class Scripted(py_trees.behaviour.Behaviour):
    """Each run ends with the next scripted outcome: SUCCESS, RUNNING-forever (None) or a Reason."""

    def __init__(self, name: str, outcomes: list):
        super().__init__(name)
        self.outcomes = list(outcomes)
        self.runs = 0
        self.terminated: list[Status] = []
        self.current = None

    def initialise(self) -> None:
        self.runs += 1
        self.current = self.outcomes.pop(0)

    def update(self) -> Status:
        if self.current is None:
            return Status.RUNNING
        if self.current == Status.SUCCESS:
            return Status.SUCCESS
        if self.current == "silent":
            return Status.FAILURE
        return bb.fail_with(self.current, f"scripted {self.current.value}", node=self.name)

    def terminate(self, new_status: Status) -> None:
        self.terminated.append(new_status)


def test_retryable_failure_is_retried_and_its_reason_cleared():
    child = Scripted("child", [Reason.IPE_NOT_CONVERGED, Reason.IPE_NOT_CONVERGED, Status.SUCCESS])
    events: list[dict] = []
    retry = ReasonAwareRetry("retry", child, attempts=5, on_event=events.append)
    assert tick_until_done(retry) == Status.SUCCESS
    assert child.runs == 3 and retry.runs == 3
    assert bb.get("reason") is None and bb.get("reason_message") is None
    assert [e["run"] for e in events if e["type"] == "retry"] == [1, 2]


def test_attempts_exhausted_keeps_the_reason():
    child = Scripted("child", [Reason.IPE_NOT_CONVERGED] * 3)
    retry = ReasonAwareRetry("retry", child, attempts=3)
    assert tick_until_done(retry) == Status.FAILURE
    assert child.runs == 3
    assert bb.get("reason") == "IPE_NOT_CONVERGED"
    assert bb.get("reason_message") == "scripted IPE_NOT_CONVERGED"


@pytest.mark.parametrize("reason", [Reason.IPE_UNREACHABLE, Reason.IPE_DEGENERATE, Reason.IPE_REGISTRATION_FAILED,
                                    Reason.SENSOR_FAULT, Reason.DRIVER_LOST, Reason.TIMEOUT])
def test_fatal_reason_ends_the_retry_at_once(reason):
    child = Scripted("child", [reason, Status.SUCCESS])
    retry = ReasonAwareRetry("retry", child, attempts=5)
    assert tick_until_done(retry) == Status.FAILURE
    assert child.runs == 1
    assert bb.get("reason") == reason.value


def test_failure_without_a_recorded_reason_is_not_retried():
    bb.fail_with(Reason.IPE_NOT_CONVERGED, "stale failure from before the retry")
    child = Scripted("child", ["silent", Status.SUCCESS])
    retry = ReasonAwareRetry("retry", child, attempts=5)
    assert tick_until_done(retry) == Status.FAILURE
    assert child.runs == 1


def test_retry_restores_an_earlier_reason_rather_than_clearing_it():
    bb.fail_with(Reason.NAV_FAILED, "an earlier failure")
    child = Scripted("child", [Reason.IPE_NOT_CONVERGED, Status.SUCCESS])
    retry = ReasonAwareRetry("retry", child, attempts=2)
    assert tick_until_done(retry) == Status.SUCCESS
    assert bb.get("reason") == "NAV_FAILED" and bb.get("reason_message") == "an earlier failure"


def test_running_and_success_pass_through_and_preemption_stops_the_child():
    child = Scripted("child", [None])
    retry = ReasonAwareRetry("retry", child, attempts=3)
    retry.tick_once()
    retry.tick_once()
    assert retry.status == Status.RUNNING and child.status == Status.RUNNING
    retry.stop(Status.INVALID)
    assert child.status == Status.INVALID and child.terminated == [Status.INVALID]


def test_a_new_activation_starts_counting_again():
    child = Scripted("child", [Reason.IPE_NOT_CONVERGED, Reason.IPE_NOT_CONVERGED, Reason.IPE_NOT_CONVERGED, Status.SUCCESS])
    retry = ReasonAwareRetry("retry", child, attempts=2)
    assert tick_until_done(retry) == Status.FAILURE
    assert tick_until_done(retry) == Status.SUCCESS
    assert child.runs == 4 and retry.runs == 2


@pytest.mark.parametrize("attempts", [0, -1, True, 1.5])
def test_attempts_must_be_a_positive_integer(attempts):
    with pytest.raises(ValueError, match="attempts"):
        ReasonAwareRetry("retry", Scripted("child", []), attempts=attempts)


# ----------------------------------------------------------------- with IPEIteration

def test_ipe_converges_in_two_iterations_through_the_retry():
    w = make_world()
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams()), attempts=5)
    assert tick_until_done(retry) == Status.SUCCESS
    assert [it["k"] for it in bb.get("ipe_iterations")] == [1, 2]
    assert bb.get("ipe_converged") is True and bb.get("reason") is None


def test_ipe_not_converged_after_attempts_exhausted():
    w = make_world(default=T_from_xyzrpy([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))   # a view that never gets closer
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams()), attempts=4)
    assert tick_until_done(retry) == Status.FAILURE
    assert bb.get("reason") == "IPE_NOT_CONVERGED"
    assert "iteration 4" in bb.get("reason_message")
    assert len(bb.get("ipe_iterations")) == 4 and len(w.arm.accepted_moves) == 4
    assert bb.get("ipe_converged") is False


@pytest.mark.parametrize("outcome, reason", [("degenerate", "IPE_DEGENERATE"),
                                             ("not_converged", "IPE_REGISTRATION_FAILED")])
def test_fatal_ipe_outcomes_end_the_retry_at_once(outcome, reason):
    w = make_world(script=[outcome])
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams(search_yaw_deg=[])), attempts=5)
    assert tick_until_done(retry) == Status.FAILURE
    assert bb.get("reason") == reason
    assert len(w.registration.calls) == 1 and len(w.arm.accepted_moves) == 1


def test_search_views_take_retry_attempts_and_the_last_one_is_fatal():
    """Taught view and both search views unrecognised: 3 attempts of 5, then IPE_REGISTRATION_FAILED."""
    w = make_world(script=["not_converged"] * 3)
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams()), attempts=5)
    assert tick_until_done(retry) == Status.FAILURE
    assert bb.get("reason") == "IPE_REGISTRATION_FAILED"
    assert "any search view" in bb.get("reason_message")
    assert len(w.registration.calls) == 3 and len(w.arm.accepted_moves) == 3


def test_a_search_view_that_recognises_the_scene_lets_ipe_converge_within_beta():
    w = make_world(script=["not_converged"])
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams()), attempts=5)
    assert tick_until_done(retry) == Status.SUCCESS
    assert bb.get("reason") is None                      # the retried search left no reason behind
    assert [s["yaw_deg"] for s in bb.get("ipe_search")] == [0.0]
    assert [i["k"] for i in bb.get("ipe_iterations")] == [2, 3]


def test_unreachable_after_a_retry_is_the_reported_reason():
    w = make_world(dT_B_true=T_from_xyzrpy([0.95, 0.0, 0.0, 0.0, 0.0, 0.0]))
    retry = ReasonAwareRetry("retry", IPEIteration("ipe", w.ctx, IPEParams()), attempts=5)
    assert tick_until_done(retry) == Status.FAILURE
    assert bb.get("reason") == "IPE_UNREACHABLE"           # the retried IPE_NOT_CONVERGED did not pin it
    assert len(w.arm.move_calls) == 1
