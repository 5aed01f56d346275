"""Test harness for behaviours: a fake robot world, a fake clock, and a deadline tick loop."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors.context import RobotContext
from mmpa_bt.geometry import T_from_xyzrpy
from tests.fakes.clock import ManualClock
from tests.fakes.fake_arm import FakeArm
from tests.fakes.fake_base import FakeBase
from tests.fakes.fake_bundle import T_TCP_CAMERA, make_bundle
from tests.fakes.fake_camera import FakeCamera
from tests.fakes.fake_registration import ScriptedRegistration

#: a realistic parking error of the arm base (x, y, z m; roll, pitch, yaw deg)
PARKING_ERROR_XYZRPY = [0.03, -0.02, 0.004, 0.4, -0.3, 2.0]
STOW_Q = np.array([0.0, -2.2, 2.3, -1.67, -1.5708, 0.0])
HOME_Q = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])


FakeClock = ManualClock


@dataclass
class World:
    arm: FakeArm
    camera: FakeCamera
    base: FakeBase
    registration: ScriptedRegistration
    ctx: RobotContext
    clock: Any
    events: list[dict] = field(default_factory=list)

    def events_of(self, event_type: str) -> list[dict]:
        return [e for e in self.events if e["type"] == event_type]


def make_world(dT_B_true: np.ndarray | None = None, script: Sequence[Any] = (), default: Any = "exact",
               arm_polls: int | None = 2, base_polls: int | None = 2, fake_clock: bool = False,
               camera: FakeCamera | None = None, q0: np.ndarray | None = None) -> World:
    """Fakes wired into a RobotContext; the true base offset defaults to PARKING_ERROR_XYZRPY."""
    from mmpa_bt.kinematics import UR5E
    from mmpa_bt.planning import JointLimits

    dT_B_true = T_from_xyzrpy(PARKING_ERROR_XYZRPY) if dT_B_true is None else dT_B_true
    bundle = make_bundle(UR5E)
    arm = FakeArm(q0=HOME_Q.copy() if q0 is None else q0, polls_to_finish=arm_polls, kinematics=UR5E)
    camera = camera or FakeCamera()
    base = FakeBase(polls_to_finish=base_polls)
    registration = ScriptedRegistration(arm, UR5E, dT_B_true, bundle.T_base_tcp_sampling, T_TCP_CAMERA,
                                        script=script, default=default)
    events: list[dict] = []
    clock = FakeClock() if fake_clock else time.monotonic
    ctx = RobotContext(arm=arm, camera=camera, base=base, kinematics=UR5E, bundle=bundle,
                       T_tcp_camera=T_TCP_CAMERA.copy(), named_poses={"stow": STOW_Q, "home": HOME_Q},
                       limits=JointLimits.ur5e(), registration_config=None, on_event=events.append,
                       register_fn=registration, clock=clock)
    return World(arm=arm, camera=camera, base=base, registration=registration, ctx=ctx, clock=clock, events=events)


def tick_until_done(node: py_trees.behaviour.Behaviour, deadline_s: float = 20.0,
                    between: Callable[[int], None] | None = None) -> Status:
    """Tick ``node`` until it leaves RUNNING (or fail the test after ``deadline_s`` of wall time).

    ``between(n)`` runs after the n-th tick (e.g. to advance a fake clock). Between ticks
    the loop yields the CPU briefly so worker threads progress."""
    deadline = time.monotonic() + deadline_s
    n = 0
    while True:
        node.tick_once()
        n += 1
        if node.status != Status.RUNNING:
            return node.status
        if between is not None:
            between(n)
        if time.monotonic() > deadline:
            raise AssertionError(f"{node.name} still RUNNING after {deadline_s} s ({n} ticks)")
        time.sleep(0.001)


def tick_while(node: py_trees.behaviour.Behaviour, condition: Callable[[], bool], deadline_s: float = 20.0) -> Status:
    """Tick ``node`` while ``condition()`` is False and it is RUNNING; returns its status."""
    deadline = time.monotonic() + deadline_s
    while True:
        node.tick_once()
        if node.status != Status.RUNNING or condition():
            return node.status
        if time.monotonic() > deadline:
            raise AssertionError(f"{node.name}: condition not met within {deadline_s} s")
        time.sleep(0.001)


def fresh_blackboard_fixture():
    """Body of the per-test fixture: an empty py_trees blackboard with the /mmpa keys initialised."""
    from behaviors.blackboard import init_blackboard

    py_trees.blackboard.Blackboard.clear()
    init_blackboard()
    yield
    py_trees.blackboard.Blackboard.clear()
