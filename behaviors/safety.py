"""Behaviours of the recover branch: ``stop_arm``, ``move_named``, ``fail``.

Failures here never overwrite the run's first ``reason`` (see behaviors.blackboard).
"""

from __future__ import annotations

import numpy as np
import py_trees
from py_trees.common import Status

from behaviors import blackboard
from behaviors.context import RobotContext
from behaviors.robot_behaviour import RobotBehaviour
from drivers.interfaces import DriverError, MotionStatus
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import FailParams, MoveNamedParams, NodeKind, NodeType, StopArmParams

#: joint distance (rad, max-abs) below which the arm is already at the named pose
AT_POSE_RAD = 1e-6


class StopArm(RobotBehaviour):
    """Stop any arm motion; SUCCESS once the arm reports ``moving == False`` (``timeout_s``)."""

    NODE = NodeType("stop_arm", NodeKind.LEAF, StopArmParams)
    params: StopArmParams

    def initialise(self) -> None:
        self.begin(self.params.timeout_s)
        if (failure := self.check_arm_alive()) is not None:
            self.pending = failure
            return
        try:
            self.ctx.arm.stop()
        except DriverError as err:
            self.pending = self.fail_driver(err, "arm", "stop")
            return
        self.emit("stop_arm", state="requested")

    def update(self) -> Status:
        if self.pending is not None:
            return self.pending
        if (failure := self.check_arm_alive()) is not None:
            return failure
        try:
            moving = self.ctx.arm.get_state().moving
        except DriverError as err:
            return self.fail_driver(err, "arm", "get_state")
        if not moving:
            self.emit("stop_arm", state="stopped")
            self.feedback_message = "arm at standstill"
            return Status.SUCCESS
        if self.expired():
            return self.fail_timeout("stopping the arm")
        self.feedback_message = "waiting for standstill"
        return Status.RUNNING


class MoveNamed(RobotBehaviour):
    """Joint move to ``ctx.named_poses[params.pose]`` (``speed_scale``, ``timeout_s``).

    An unknown pose name is a configuration error: ValueError at construction. SUCCESS
    without a motion when the arm is already at the pose.
    """

    NODE = NodeType("move_named", NodeKind.LEAF, MoveNamedParams)
    params: MoveNamedParams

    def __init__(self, name: str, ctx: RobotContext, params: MoveNamedParams):
        super().__init__(name, ctx, params)
        if params.pose not in ctx.named_poses:
            raise ValueError(f"move_named {name!r}: unknown named pose {params.pose!r}; "
                             f"the robot configuration has {sorted(ctx.named_poses)}")
        self.q_target = np.asarray(ctx.named_poses[params.pose], dtype=float).reshape(6)

    def initialise(self) -> None:
        from mmpa_bt.planning import plan_transfer

        self.begin(self.params.timeout_s)
        if (failure := self.check_arm_alive()) is not None:
            self.pending = failure
            return
        try:
            q_now = self.current_joints()
        except DriverError as err:
            self.pending = self.fail_driver(err, "arm", "get_state")
            return
        if float(np.max(np.abs(self.q_target - q_now))) <= AT_POSE_RAD:
            self.pending = Status.SUCCESS
            return
        plan = plan_transfer(q_now, self.q_target, self.ctx.limits, self.params.speed_scale)
        if not plan.ok:
            self.pending = self.fail(plan.reason or Reason.EXECUTION_FAULT,
                                     f"no joint move to {self.params.pose!r}: {plan.message}")
            return
        try:
            self.start_motion(plan.q, plan.t, "move_named", pose=self.params.pose)
        except DriverError as err:
            self.pending = self.fail_driver(err, "arm", f"move_joints ({self.params.pose})")

    def update(self) -> Status:
        if self.pending is not None:
            return self.pending
        polled = self.poll_motion()
        if not isinstance(polled, MotionStatus):
            return polled
        self.feedback_message = f"moving to {self.params.pose} ({polled.progress:.0%})"
        return Status.RUNNING


class Fail(py_trees.behaviour.Behaviour):
    """Always FAILURE, keeping the recorded ``reason``.

    Reached with no reason recorded (the tree author routed here deliberately), it
    records ``EXECUTION_FAULT`` "fail node reached without a recorded reason".
    """

    NODE = NodeType("fail", NodeKind.LEAF, FailParams)

    def __init__(self, name: str, ctx: RobotContext | None = None, params: FailParams | None = None):
        super().__init__(name=name)
        self.ctx = ctx
        self.bb = blackboard.make_client(name, read=("reason",), write=("reason_message", "last_failure"))

    def update(self) -> Status:
        reason = self.bb.reason
        if reason is None:
            message = "fail node reached without a recorded reason"
            blackboard.fail_with(Reason.EXECUTION_FAULT, message, node=self.name)
            reason = Reason.EXECUTION_FAULT.value
        if self.ctx is not None:
            self.ctx.emit({"type": "fail", "node": self.name, "reason": reason})
        self.feedback_message = f"task failed: {reason}"
        return Status.FAILURE
