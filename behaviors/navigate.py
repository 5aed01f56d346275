"""``navigate``: drive the mobile base to the bundle's taught parking pose (map frame)."""

from __future__ import annotations

from typing import Any

from py_trees.common import Status

from behaviors.async_request import AsyncRequest, RequestOutcome
from behaviors.context import RobotContext
from behaviors.robot_behaviour import RobotBehaviour, _describe_error, log, reason_for_code
from drivers.interfaces import DriverError
from mmpa_bt.geometry import xyzrpy_from_T
from mmpa_bt.reasons import Reason
from mmpa_bt.task.nodes import NavigateParams, NodeKind, NodeType


class Navigate(RobotBehaviour):
    """Start ``base.navigate(bundle.T_map_mobile)``, poll it, cancel it when preempted.

    FAILURE reasons: ``NAV_FAILED`` (the base reports FAILED or the navigation was
    cancelled outside this behaviour), ``TIMEOUT`` (``params.timeout_s``; the navigation
    is cancelled), ``DRIVER_LOST``, or a mapped driver error code.
    """

    NODE = NodeType("navigate", NodeKind.LEAF, NavigateParams)
    params: NavigateParams

    def __init__(self, name: str, ctx: RobotContext, params: NavigateParams):
        super().__init__(name, ctx, params)
        self.navigation = self._base_request()

    def _base_request(self) -> AsyncRequest:
        """A request for one navigation: polled with ``navigation_status``, cancelled with ``cancel``."""
        return AsyncRequest(status=lambda nav_id: self.ctx.base.navigation_status(nav_id),
                            cancel=lambda nav_id: self.ctx.base.cancel(nav_id),
                            alive=lambda: self.ctx.base.is_alive(), clock=lambda: self.ctx.clock())

    @property
    def nav_id(self) -> str | None:
        """The id of the navigation this behaviour started, while it is believed to run."""
        return self.navigation.request_id

    def initialise(self) -> None:
        self.begin(self.params.timeout_s)
        self.navigation = self._base_request()
        base = self.ctx.base
        if not base.is_alive():
            self.pending = self.fail(Reason.DRIVER_LOST, "base driver is not alive")
            return
        goal = self.ctx.bundle.T_map_mobile
        try:
            nav_id = self.navigation.start(lambda: base.navigate(goal), deadline=self.deadline)
        except DriverError as err:
            self.pending = self.fail_driver(err, "base", "navigate")
            return
        self.emit("navigate", state="started", id=nav_id, goal_xyzrpy=xyzrpy_from_T(goal).tolist())

    def update(self) -> Status:
        if self.pending is not None:
            return self.pending
        polled = self.navigation.poll()
        outcome, status = polled.outcome, polled.status
        if outcome is RequestOutcome.LOST:
            return self.fail(Reason.DRIVER_LOST, "base driver lost during navigation")
        if outcome is RequestOutcome.ERROR:
            self.cancel()
            return self.fail_driver(polled.error, "base", "navigation status")
        if outcome is RequestOutcome.TIMED_OUT:
            self.cancel()
            return self.fail_timeout("navigation")
        if outcome is RequestOutcome.RUNNING:
            self.feedback_message = f"navigating ({status.progress:.0%})"
            return Status.RUNNING
        nav_id = polled.request_id
        if outcome is RequestOutcome.SUCCEEDED:
            event: dict[str, Any] = {"state": "succeeded", "id": nav_id}
            try:
                event["pose_xyzrpy"] = xyzrpy_from_T(self.ctx.base.get_pose()).tolist()
            except DriverError as err:  # the pose is only reported, not needed
                log.warning("%s: reading the base pose failed: %s", self.name, err)
            self.emit("navigate", **event)
            return Status.SUCCESS
        self.emit("navigate", state=status.state.value, id=nav_id)
        if outcome is RequestOutcome.FAILED:
            reason = reason_for_code(status.error_code, "base")
            return self.fail(reason, f"navigation failed: {_describe_error(status.error_code, status.error_message)}")
        return self.fail(Reason.NAV_FAILED, "navigation was cancelled outside this behaviour")

    def cancel(self) -> None:
        """Cancel the navigation this behaviour started, if it is (believed) running."""
        nav_id = self.navigation.request_id
        try:
            if self.navigation.cancel() is None:
                return
        except DriverError as err:
            log.warning("%s: cancelling navigation %s failed: %s", self.name, nav_id, err)
            return
        self.emit("navigate", state="cancel_requested", id=nav_id)

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            self.cancel()
