"""A fake Nav2 ``NavigateToPose`` action server: a real zenoh peer speaking the keys and
CDR bytes that zenoh-bridge-ros2dds (or rmw_zenoh) would carry for a real Nav2 stack.

It declares queryables for ``send_goal``, ``get_result`` (answered when the goal ends,
like a real action server's long-poll) and ``cancel_goal``, publishes ``feedback``,
``status`` and the robot pose (``amcl_pose``, or ``tf`` map->odom->base_link), and
answers queries on the pose key with the latest pose (as a bridge's cache of a
transient-local topic does). Messages are built with :mod:`drivers.nav2.messages`
(the rosbags typestore), which tests check against hand-written CDR bytes.

With the ``rmw_zenoh`` flavour it declares the concrete keys
``<domain>/<name>/<type>/<RIHS01 hash>`` and ignores requests without a valid rmw_zenoh
attachment (rmw_zenoh drops them), recording the attachments it saw.

Scripts (:class:`Nav2Script`): accept or reject, N feedbacks then succeed / abort (with a
Nav2 error code and message) / hang until cancelled, honour or refuse a cancel, stay
silent on send_goal, answer the first get_result queries with error replies.
"""

from __future__ import annotations

import hashlib
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import zenoh

from drivers.nav2.config import Nav2Config
from drivers.nav2.messages import (
    CANCEL_ERROR_GOAL_TERMINATED,
    CANCEL_ERROR_NONE,
    CANCEL_ERROR_REJECTED,
    CANCEL_ERROR_UNKNOWN_GOAL_ID,
    STATUS_ABORTED,
    STATUS_CANCELED,
    STATUS_CANCELING,
    STATUS_EXECUTING,
    STATUS_SUCCEEDED,
    STATUS_UNKNOWN,
    TERMINAL_STATUSES,
    Feedback,
    Nav2Messages,
)
from mmpa_bt.geometry import T_from_xyzrpy

_RMW_TYPES = {
    "send_goal": "nav2_msgs::action::dds_::NavigateToPose_SendGoal_",
    "get_result": "nav2_msgs::action::dds_::NavigateToPose_GetResult_",
    "cancel_goal": "action_msgs::srv::dds_::CancelGoal_",
    "feedback": "nav2_msgs::action::dds_::NavigateToPose_FeedbackMessage_",
    "status": "action_msgs::msg::dds_::GoalStatusArray_",
    "pose": "geometry_msgs::msg::dds_::PoseWithCovarianceStamped_",
    "tf": "tf2_msgs::msg::dds_::TFMessage_",
}


@dataclass
class Nav2Script:
    accept: bool = True
    feedbacks: int = 3
    feedback_period_s: float = 0.02
    outcome: Literal["succeed", "abort", "hang"] = "succeed"
    error_code: int = 913
    error_msg: str = "no valid path found"
    honour_cancel: bool = True
    start_distance_m: float = 4.0
    answer_send_goal: bool = True
    result_error_replies: int = 0


@dataclass
class FakeGoal:
    goal_id: bytes
    T_goal: np.ndarray
    frame_id: str
    behavior_tree: str
    status: int = STATUS_EXECUTING
    done: threading.Event = field(default_factory=threading.Event)
    cancel: threading.Event = field(default_factory=threading.Event)
    feedbacks_sent: int = 0


class FakeNav2Server:
    """The fake action server on ``session`` (close() undeclares everything)."""

    def __init__(self, session: zenoh.Session, config: Nav2Config, script: Nav2Script | None = None,
                 T_map_mobile: np.ndarray | None = None, publish_pose: bool = True):
        self.session = session
        self.config = config
        self.script = script or Nav2Script()
        self.msgs = Nav2Messages(config.distro)
        self.T_map_mobile = np.eye(4) if T_map_mobile is None else np.array(T_map_mobile, dtype=float)
        self.T_map_odom = T_from_xyzrpy([0.5, -0.2, 0.0, 0.0, 0.0, 10.0])
        self.publish_pose_enabled = publish_pose
        self.keys = {name: self._concrete(name, key) for name, key in config.all_keys().items()}
        self.goals: dict[bytes, FakeGoal] = {}
        self.send_goal_requests: list[bytes] = []      # raw CDR payloads
        self.cancel_requests: list[bytes] = []         # goal ids
        self.get_result_requests = 0
        self.attachments: list[bytes | None] = []
        self.dropped_without_attachment = 0
        self._lock = threading.Lock()
        self._closed = False
        self._threads: list[threading.Thread] = []
        self._result_errors_left = self.script.result_error_replies
        self._decls: list[Any] = []
        self._decls.append(session.declare_queryable(self.keys["send_goal"], self._on_send_goal))
        self._decls.append(session.declare_queryable(self.keys["get_result"], self._on_get_result))
        self._decls.append(session.declare_queryable(self.keys["cancel_goal"], self._on_cancel))
        self._decls.append(session.declare_queryable(self.keys["pose"], self._on_pose_query))
        self._pubs = {name: session.declare_publisher(self.keys[name]) for name in ("feedback", "status", "pose", "tf")}
        self.publish_pose()

    def _concrete(self, name: str, key: str) -> str:
        if self.config.flavour != "rmw_zenoh":
            return key
        if not key.endswith("/*/*"):
            raise ValueError(f"fake rmw_zenoh server: key {key!r} should end with /*/* (type, hash)")
        digest = hashlib.sha256(_RMW_TYPES[name].encode()).hexdigest()
        return f"{key[:-4]}/{_RMW_TYPES[name]}/RIHS01_{digest}"

    # ------------------------------------------------------------ helpers

    def _attachment_ok(self, q: zenoh.Query) -> bool:
        att = q.attachment.to_bytes() if q.attachment is not None else None
        with self._lock:
            self.attachments.append(att)
        if self.config.flavour != "rmw_zenoh":
            return True
        ok = att is not None and decode_rmw_attachment(att, self.config.rmw_zenoh_attachment) is not None
        if not ok:
            with self._lock:
                self.dropped_without_attachment += 1
        return ok

    def _reply(self, q: zenoh.Query, name: str, payload: bytes) -> None:
        try:
            q.reply(self.keys[name], payload)
        except zenoh.ZError:
            pass
        finally:
            try:
                q.drop()
            except zenoh.ZError:
                pass

    def _publish(self, name: str, payload: bytes) -> None:
        if self._closed:
            return
        try:
            self._pubs[name].put(payload)
        except zenoh.ZError:
            pass

    def publish_status(self) -> None:
        with self._lock:
            statuses = [(g.goal_id, g.status) for g in self.goals.values()]
        self._publish("status", self.msgs.status_array(statuses))

    def publish_pose(self) -> None:
        if not self.publish_pose_enabled:
            return
        if self.config.pose_source == "amcl_pose":
            self._publish("pose", self.msgs.pose_with_covariance_stamped(self.T_map_mobile, self.config.frame_id,
                                                                         time.time()))
        else:
            T_odom_base = np.linalg.inv(self.T_map_odom) @ self.T_map_mobile
            self._publish("tf", self.msgs.tf_message([(self.config.frame_id, self.config.odom_frame, self.T_map_odom),
                                                      (self.config.odom_frame, self.config.base_frame, T_odom_base)],
                                                     time.time()))

    # ------------------------------------------------------------ queryables

    def _on_send_goal(self, q: zenoh.Query) -> None:
        if not self._attachment_ok(q):
            return
        data = q.payload.to_bytes() if q.payload is not None else b""
        with self._lock:
            self.send_goal_requests.append(data)
        goal_id, T_goal, frame_id, bt = self.msgs.parse_send_goal_request(data)
        if not self.script.answer_send_goal:
            return
        if not self.script.accept:
            self._reply(q, "send_goal", self.msgs.send_goal_response(False, time.time()))
            return
        goal = FakeGoal(goal_id=goal_id, T_goal=T_goal, frame_id=frame_id, behavior_tree=bt)
        with self._lock:
            self.goals[goal_id] = goal
        self._reply(q, "send_goal", self.msgs.send_goal_response(True, time.time()))
        t = threading.Thread(target=self._execute, args=(goal,), daemon=True)
        self._threads.append(t)
        t.start()

    def _on_get_result(self, q: zenoh.Query) -> None:
        if not self._attachment_ok(q):
            return
        goal_id = self.msgs.parse_get_result_request(q.payload.to_bytes())
        with self._lock:
            self.get_result_requests += 1
            goal = self.goals.get(goal_id)
            error_reply = self._result_errors_left > 0
            if error_reply:
                self._result_errors_left -= 1
        if error_reply:
            try:
                q.reply_err(b"bridge: query on get_result timed out")
            finally:
                q.drop()
            return
        if goal is None:
            self._reply(q, "get_result", self.msgs.get_result_response(STATUS_UNKNOWN))
            return

        def answer() -> None:
            while not goal.done.wait(0.05):
                if self._closed:
                    q.drop()
                    return
            err = (self.script.error_code, self.script.error_msg) if goal.status == STATUS_ABORTED else (0, "")
            self._reply(q, "get_result", self.msgs.get_result_response(goal.status, *err))

        threading.Thread(target=answer, daemon=True).start()

    def _on_cancel(self, q: zenoh.Query) -> None:
        if not self._attachment_ok(q):
            return
        goal_id = self.msgs.parse_cancel_request(q.payload.to_bytes())
        with self._lock:
            self.cancel_requests.append(goal_id)
            goal = self.goals.get(goal_id)
        if goal is None:
            code, canceling = CANCEL_ERROR_UNKNOWN_GOAL_ID, []
        elif goal.status in TERMINAL_STATUSES:
            code, canceling = CANCEL_ERROR_GOAL_TERMINATED, []
        elif not self.script.honour_cancel:
            code, canceling = CANCEL_ERROR_REJECTED, []
        else:
            goal.status = STATUS_CANCELING
            goal.cancel.set()
            code, canceling = CANCEL_ERROR_NONE, [goal_id]
        self._reply(q, "cancel_goal", self.msgs.cancel_response(code, canceling))

    def _on_pose_query(self, q: zenoh.Query) -> None:
        if self.publish_pose_enabled and self.config.pose_source == "amcl_pose":
            self._reply(q, "pose", self.msgs.pose_with_covariance_stamped(self.T_map_mobile, self.config.frame_id,
                                                                          time.time()))
        else:
            q.drop()

    # ------------------------------------------------------------- execution

    def _final_pose(self, goal: FakeGoal) -> np.ndarray:
        """Where a succeeding goal parks the base (subclasses add a parking error)."""
        return goal.T_goal.copy()

    def _move_base(self, T_map_mobile: np.ndarray) -> None:
        """Put the base at ``T_map_mobile`` and publish the pose."""
        self.T_map_mobile = T_map_mobile.copy()
        self.publish_pose()

    def _execute(self, goal: FakeGoal) -> None:
        s = self.script
        T_start = self.T_map_mobile.copy()
        T_final = self._final_pose(goal)
        self.publish_status()
        n = s.feedbacks
        for i in range(n):
            if goal.cancel.wait(s.feedback_period_s) or self._closed:
                break
            frac = (i + 1) / (n + 1)
            T_now = T_start.copy()
            T_now[:3, 3] = T_start[:3, 3] + frac * (T_final[:3, 3] - T_start[:3, 3])
            self._move_base(T_now)
            fb = Feedback(goal_id=goal.goal_id, frame_id=self.config.frame_id, T_current=T_now,
                          navigation_time_s=(i + 1) * s.feedback_period_s, estimated_time_remaining_s=1.0 - frac,
                          number_of_recoveries=0, distance_remaining_m=s.start_distance_m * (1.0 - frac))
            self._publish("feedback", self.msgs.feedback_message(fb, time.time()))
            goal.feedbacks_sent += 1
        if goal.cancel.is_set():
            goal.status = STATUS_CANCELED
        elif s.outcome == "succeed":
            self._move_base(T_final)
            goal.status = STATUS_SUCCEEDED
        elif s.outcome == "abort":
            goal.status = STATUS_ABORTED
        else:   # hang until cancelled or closed
            while not goal.cancel.wait(0.05):
                if self._closed:
                    return
            goal.status = STATUS_CANCELED
        self.publish_status()
        goal.done.set()

    def wait_reachable(self, client_session, timeout_s: float = 10.0) -> bool:
        """True once ``client_session`` routes queries to this server's action queryables.

        Zenoh propagates declarations asynchronously: a query sent before the route exists
        gets no reply at once ("no reply ... waited 0.00 s"), so rigs wait for it first."""
        from tests.fakes.clock import wait_until

        queriers = [client_session.declare_querier(self.keys[name]) for name in ("send_goal", "get_result",
                                                                                 "cancel_goal")]
        try:
            return wait_until(lambda: all(q.matching_status.matching for q in queriers), timeout_s)
        finally:
            for q in queriers:
                q.undeclare()

    def close(self) -> None:
        self._closed = True
        for g in list(self.goals.values()):
            g.cancel.set()
        for d in self._decls + list(self._pubs.values()):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        for t in self._threads:
            t.join(2.0)

    def __enter__(self) -> FakeNav2Server:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def decode_rmw_attachment(att: bytes, layout: str = "plain") -> tuple[int, int, bytes] | None:
    """``(sequence_number, source_timestamp_ns, source_gid)`` of an rmw_zenoh attachment, or
    None when it does not follow the layout (zenoh-ext serialisation, parsed by hand)."""
    pos = 0

    def varint() -> int:
        nonlocal pos
        shift = value = 0
        while True:
            if pos >= len(att):
                raise ValueError("truncated")
            b = att[pos]
            pos += 1
            value |= (b & 0x7F) << shift
            if not b & 0x80:
                return value
            shift += 7

    def blob() -> bytes:
        nonlocal pos
        n = varint()
        if pos + n > len(att):
            raise ValueError("truncated")
        out = att[pos:pos + n]
        pos += n
        return out

    def int64() -> int:
        nonlocal pos
        if pos + 8 > len(att):
            raise ValueError("truncated")
        v = int.from_bytes(att[pos:pos + 8], "little", signed=True)
        pos += 8
        return v

    try:
        if layout == "named":
            if blob() != b"sequence_number":
                return None
            seq = int64()
            if blob() != b"source_timestamp":
                return None
            ts = int64()
            if blob() != b"source_gid":
                return None
            gid = blob()
        else:
            seq, ts, gid = int64(), int64(), blob()
    except ValueError:
        return None
    if pos != len(att) or len(gid) != 16 or seq <= 0:
        return None
    return seq, ts, gid
