"""Navigate behaviour against FakeBase: success, NAV_FAILED, TIMEOUT, DRIVER_LOST, preemption."""

from __future__ import annotations

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from behaviors import blackboard as bb
from behaviors.navigate import Navigate
from mmpa_bt.task.nodes import NavigateParams
from tests.fakes.harness import fresh_blackboard_fixture, make_world, tick_until_done

fresh_blackboard = pytest.fixture(autouse=True)(fresh_blackboard_fixture)


class Flag(py_trees.behaviour.Behaviour):
    """Returns whatever ``status`` is set to (to make a parent preempt a sibling)."""

    def __init__(self, name: str, status: Status):
        super().__init__(name)
        self.result = status

    def update(self) -> Status:
        return self.result


def test_navigates_to_the_taught_parking_pose():
    w = make_world(base_polls=3)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.SUCCESS
    assert len(w.base.navigate_calls) == 1
    np.testing.assert_allclose(w.base.navigate_calls[0], w.ctx.bundle.T_map_mobile)
    assert w.base.cancel_calls == []
    states = [e["state"] for e in w.events_of("navigate")]
    assert states == ["started", "succeeded"]
    assert bb.get("reason") is None


def test_base_failure_is_nav_failed_with_its_message():
    w = make_world()
    w.base.fail_code = "NO_PATH"
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.FAILURE
    assert bb.get("reason") == "NAV_FAILED"
    assert "NO_PATH" in bb.get("reason_message") and "no path to the goal" in bb.get("reason_message")
    assert w.base.cancel_calls == []


def test_refused_goal_maps_unknown_code_to_nav_failed():
    w = make_world()
    w.base.refuse_next("GOAL_REJECTED", "goal in an obstacle")
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.FAILURE
    assert bb.get("reason") == "NAV_FAILED"
    assert "GOAL_REJECTED: goal in an obstacle" in bb.get("reason_message")


def test_refusal_with_a_reason_code_keeps_it():
    w = make_world()
    w.base.refuse_next("TIMEOUT", "no reply within 5 s")
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.FAILURE
    assert bb.get("reason") == "TIMEOUT"


def test_timeout_cancels_the_navigation():
    w = make_world(base_polls=None, fake_clock=True)
    nav = Navigate("navigate", w.ctx, NavigateParams(timeout_s=30.0))
    nav.tick_once()
    assert nav.status == Status.RUNNING
    w.clock.advance(29.0)
    nav.tick_once()
    assert nav.status == Status.RUNNING
    w.clock.advance(2.0)
    nav.tick_once()
    assert nav.status == Status.FAILURE
    assert bb.get("reason") == "TIMEOUT"
    assert w.base.cancel_calls == ["nav-1"]


def test_preemption_cancels_what_it_started():
    w = make_world(base_polls=None)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    nav.tick_once()
    nav.tick_once()
    assert nav.status == Status.RUNNING
    nav.stop(Status.INVALID)
    assert nav.status == Status.INVALID
    assert w.base.cancel_calls == ["nav-1"]
    assert bb.get("reason") is None


def test_parent_preemption_cancels_the_navigation():
    w = make_world(base_polls=None)
    guard = Flag("guard", Status.FAILURE)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    root = py_trees.composites.Selector("root", memory=False, children=[guard, nav])
    root.tick_once()
    assert nav.status == Status.RUNNING
    guard.result = Status.SUCCESS
    root.tick_once()
    assert root.status == Status.SUCCESS
    assert nav.status == Status.INVALID
    assert w.base.cancel_calls == ["nav-1"]


def test_no_cancel_after_success():
    w = make_world(base_polls=1)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.SUCCESS
    nav.stop(Status.INVALID)
    assert w.base.cancel_calls == []


def test_dead_base_at_start_is_driver_lost_without_a_request():
    w = make_world()
    w.base.drop()
    nav = Navigate("navigate", w.ctx, NavigateParams())
    assert tick_until_done(nav) == Status.FAILURE
    assert bb.get("reason") == "DRIVER_LOST"
    assert w.base.navigate_calls == []


def test_base_lost_during_navigation_is_driver_lost():
    w = make_world(base_polls=None)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    nav.tick_once()
    w.base.drop()
    nav.tick_once()
    assert nav.status == Status.FAILURE
    assert bb.get("reason") == "DRIVER_LOST"


def test_navigation_cancelled_elsewhere_is_nav_failed():
    w = make_world(base_polls=None)
    nav = Navigate("navigate", w.ctx, NavigateParams())
    nav.tick_once()
    w.base.cancel("nav-1")
    nav.tick_once()
    assert nav.status == Status.FAILURE
    assert bb.get("reason") == "NAV_FAILED"
    assert "outside" in bb.get("reason_message")
