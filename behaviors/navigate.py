"""``navigate``: drive the mobile base to the bundle's taught parking pose (map frame)."""

from __future__ import annotations

from typing import Any

from py_trees.common import Status

from behaviors.context import RobotContext
from behaviors.robot_behaviour import RobotBehaviour, _describe_error, log, reason_for_code
from drivers.interfaces import DriverError, MotionState
from mmpa_bt.geometry import xyzrpy_from_T
from mmpa_bt.reasons import Reason


class Navigate(RobotBehaviour):
    """Start ``base.navigate(bundle.T_map_mobile)``, poll it, cancel it when preempted.

    FAILURE reasons: ``NAV_FAILED`` (the base reports FAILED or the navigation was
    cancelled outside this behaviour), ``TIMEOUT`` (``params.timeout_s``; the navigation
    is cancelled), ``DRIVER_LOST``, or a mapped driver error code.
    """

    def __init__(self, name: str, ctx: RobotContext, params: Any):
        super().__init__(name, ctx, params)
        self.nav_id: str | None = None

    def initialise(self) -> None:
        self.begin(self.params.timeout_s)
        self.nav_id = None
        base = self.ctx.base
        if not base.is_alive():
            self.pending = self.fail(Reason.DRIVER_LOST, "base driver is not alive")
            return
        goal = self.ctx.bundle.T_map_mobile
        try:
            self.nav_id = base.navigate(goal)
        except DriverError as err:
            self.pending = self.fail_driver(err, "base", "navigate")
            return
        self.emit("navigate", state="started", id=self.nav_id, goal_xyzrpy=xyzrpy_from_T(goal).tolist())

    def update(self) -> Status:
        if self.pending is not None:
            return self.pending
        base = self.ctx.base
        if not base.is_alive():
            self.nav_id = None
            return self.fail(Reason.DRIVER_LOST, "base driver lost during navigation")
        try:
            status = base.navigation_status(self.nav_id)
        except DriverError as err:
            self.cancel()
            return self.fail_driver(err, "base", "navigation status")
        if status.state == MotionState.RUNNING:
            if self.expired():
                self.cancel()
                return self.fail_timeout("navigation")
            self.feedback_message = f"navigating ({status.progress:.0%})"
            return Status.RUNNING
        nav_id, self.nav_id = self.nav_id, None
        if status.state == MotionState.SUCCEEDED:
            event: dict[str, Any] = {"state": "succeeded", "id": nav_id}
            try:
                event["pose_xyzrpy"] = xyzrpy_from_T(base.get_pose()).tolist()
            except DriverError as err:  # the pose is only reported, not needed
                log.warning("%s: reading the base pose failed: %s", self.name, err)
            self.emit("navigate", **event)
            return Status.SUCCESS
        self.emit("navigate", state=status.state.value, id=nav_id)
        if status.state == MotionState.FAILED:
            reason = reason_for_code(status.error_code, "base")
            return self.fail(reason, f"navigation failed: {_describe_error(status.error_code, status.error_message)}")
        return self.fail(Reason.NAV_FAILED, "navigation was cancelled outside this behaviour")

    def cancel(self) -> None:
        """Cancel the navigation this behaviour started, if it is (believed) running."""
        if self.nav_id is None:
            return
        nav_id, self.nav_id = self.nav_id, None
        try:
            self.ctx.base.cancel(nav_id)
            self.emit("navigate", state="cancel_requested", id=nav_id)
        except DriverError as err:
            log.warning("%s: cancelling navigation %s failed: %s", self.name, nav_id, err)

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            self.cancel()
