"""The Nav2 base driver (BaseClient): a ROS 2 ``NavigateToPose`` action reached over zenoh.

How the action maps onto zenoh (zenoh-bridge-ros2dds and rmw_zenoh alike; keys in
:mod:`drivers.nav2.config`):

- ``send_goal``, ``get_result``, ``cancel_goal`` are ROS 2 services: one zenoh query each
  on the service key, the CDR request (with its 4-byte encapsulation header) as payload,
  the CDR response as the reply. With rmw_zenoh every request also carries the attachment
  rmw_zenoh expects (sequence number, source timestamp, source gid, zenoh-ext serialised).
- ``feedback`` (NavigateToPose_FeedbackMessage) and ``status`` (action_msgs/GoalStatusArray)
  are topics: zenoh subscriptions.
- The robot pose: ``amcl_pose`` (geometry_msgs/PoseWithCovarianceStamped in ``frame_id``)
  or ``tf`` (tf2_msgs/TFMessage; ``frame_id -> odom_frame -> base_frame`` composed).

A navigation: ``navigate(T_map_mobile)`` checks the goal (rigid, planar within
``max_goal_height_m`` / ``max_goal_tilt_deg``) and that no navigation runs, then sends
the goal; a refusal before sending, a rejected goal or an unanswered send_goal raise
``DriverError(ErrorCode.NAV_FAILED, ...)`` (an unanswered goal is also cancelled, in case it was
accepted and only the reply was lost). An accepted goal gets a thread that asks
``get_result`` (again after each ``result_query_timeout_s``) until the result arrives or
``goal_timeout_s`` passes (then the goal is cancelled and FAILED with TIMEOUT).
``navigation_status`` reports RUNNING with progress ``1 - distance_remaining / first
distance_remaining`` from the feedback, SUCCEEDED, STOPPED (cancelled) or FAILED with
``NAV_FAILED`` and the Nav2 error (Jazzy: error_code and error_msg).

The zenoh session is injected (``Nav2Base(config, session)``) and not closed here.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

from drivers.interfaces import DriverError, MotionState, MotionStatus
from drivers.nav2.config import Nav2Config
from drivers.nav2.messages import (
    CANCEL_ERROR_GOAL_TERMINATED,
    CANCEL_ERROR_NONE,
    CANCEL_NAMES,
    STATUS_ABORTED,
    STATUS_CANCELED,
    STATUS_NAMES,
    STATUS_SUCCEEDED,
    TERMINAL_STATUSES,
    CdrError,
    Feedback,
    GoalResult,
    Nav2Messages,
)
from mmpa_bt.errors import DriverFault
from mmpa_bt.geometry import inv_T, is_rigid
from mmpa_bt.reasons import ErrorCode

log = logging.getLogger(__name__)

__all__ = ["Nav2Base"]


class _NoReply(DriverFault):
    """No reply within the timeout (or no queryable answered)."""


class _ErrorReply(DriverFault):
    """The far side answered with an error reply."""


@dataclass
class _Navigation:
    id: str
    goal_id: bytes
    goal: np.ndarray
    t_start: float
    state: MotionState = MotionState.RUNNING
    first_distance: float | None = None
    last_feedback: Feedback | None = None
    feedback_count: int = 0
    topic_status: int | None = None           # last status seen on the status topic
    error_code: str | None = None
    error_message: str | None = None
    cancel_requested: bool = False
    done_event: threading.Event = field(default_factory=threading.Event)

    def progress(self) -> float:
        if self.state == MotionState.SUCCEEDED:
            return 1.0
        fb = self.last_feedback
        if fb is None or not self.first_distance or self.first_distance <= 0:
            return 0.0
        return float(np.clip(1.0 - fb.distance_remaining_m / self.first_distance, 0.0, 1.0))


class Nav2Base:
    """BaseClient of a Nav2 stack over zenoh (thread-safe)."""

    def __init__(self, config: Nav2Config | None, session: zenoh.Session):
        self.config = config or Nav2Config()
        self.session = session
        self.msgs = Nav2Messages(self.config.distro)
        self.keys = self.config.all_keys()
        self._lock = threading.RLock()
        self._navs: dict[str, _Navigation] = {}
        self._by_goal: dict[bytes, _Navigation] = {}
        self._closed = False
        self._sending = False
        self._seq = 0
        self._gid = os.urandom(16)
        self._pose: tuple[np.ndarray, float, float] | None = None   # (T_map_mobile, stamp, host time)
        self._tf: dict[tuple[str, str], tuple[np.ndarray, float]] = {}
        self.goals_sent = 0
        self._subs: list[Any] = []
        self._watch = None
        try:
            self._subs.append(session.declare_subscriber(self.keys["feedback"], self._on_feedback))
            self._subs.append(session.declare_subscriber(self.keys["status"], self._on_status))
            if self.config.pose_source == "amcl_pose":
                self._subs.append(session.declare_subscriber(self.keys["pose"], self._on_pose))
            else:
                self._subs.append(session.declare_subscriber(self.keys["tf"], self._on_tf))
            if self.config.liveliness_key:
                from drivers.bus.session import LivelinessWatcher
                self._watch = LivelinessWatcher(session, self.config.liveliness_key)
            if self.config.pose_query_on_start and self.config.pose_source == "amcl_pose":
                self._query_initial_pose()
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_robot_config(cls, cfg: Any, session: zenoh.Session) -> Nav2Base:
        """The base of ``cfg.nav2`` (a RobotConfig) on ``session``; raises Nav2ConfigError
        (a ValueError naming ``<file>: nav2.<field>``)."""
        config = Nav2Config.from_section(getattr(cfg, "nav2", None), getattr(cfg, "source", None))
        return cls(config, session)

    # ------------------------------------------------------------------ protocol

    def is_alive(self) -> bool:
        """False once closed; with ``liveliness_key`` set, whether its token is present."""
        if self._closed:
            return False
        return self._watch.alive if self._watch is not None else True

    def navigate(self, T_map_mobile: np.ndarray) -> str:
        """Send a NavigateToPose goal; returns the navigation id (the goal UUID as text)."""
        goal = self._check_goal(T_map_mobile)
        with self._lock:
            if self._closed:
                raise DriverError(ErrorCode.NAV_FAILED, "Nav2 driver is closed: no goal sent")
            running = [n.id for n in self._navs.values() if n.state == MotionState.RUNNING]
            if running or self._sending:
                what = f"navigation {running[0]} is running" if running else "a goal is being sent"
                raise DriverError(ErrorCode.NAV_FAILED, f"busy: {what}; no goal sent")
            self._sending = True
        goal_id = uuid.uuid4().bytes
        nav_id = str(uuid.UUID(bytes=goal_id))
        try:
            # no lock held while waiting: zenoh delivers feedback on its own threads
            payload = self.msgs.send_goal_request(goal_id, goal, self.config.frame_id, time.time(),
                                                  self.config.behavior_tree)
            key = self.keys["send_goal"]
            nav = _Navigation(id=nav_id, goal_id=goal_id, goal=goal, t_start=time.monotonic())
            with self._lock:   # feedback may arrive before the reply
                self._by_goal[goal_id] = nav
            self.goals_sent += 1
            try:
                reply = self._query(key, payload, self.config.send_goal_timeout_s)
            except (_NoReply, _ErrorReply) as exc:
                self._cancel_quietly(goal_id)   # the goal may have been accepted and the reply lost
                raise DriverError(
                    ErrorCode.NAV_FAILED,
                    f"send_goal on {key}: {exc} (is the Nav2 bt_navigator up and "
                    f"the zenoh bridge connected?); cancel sent for {nav_id}") from None
            try:
                accepted = self.msgs.parse_send_goal_response(reply)
            except CdrError as exc:
                self._cancel_quietly(goal_id)
                raise DriverError(
                    ErrorCode.NAV_FAILED,
                    f"send_goal on {key}: malformed response: {exc}") from None
            if not accepted:
                raise DriverError(
                    ErrorCode.NAV_FAILED,
                    f"Nav2 rejected the goal {_goal_text(goal)} ({nav_id})")
            with self._lock:
                self._navs[nav_id] = nav
        finally:
            with self._lock:
                self._sending = False
                if nav_id not in self._navs:
                    self._by_goal.pop(goal_id, None)
        threading.Thread(target=self._follow_result, args=(nav,), name=f"nav2-result-{nav_id[:8]}",
                         daemon=True).start()
        log.info("Nav2 goal %s accepted: %s", nav_id, _goal_text(goal))
        return nav_id

    def navigation_status(self, nav_id: str) -> MotionStatus:
        with self._lock:
            nav = self._nav(nav_id)
            return MotionStatus(id=nav.id, state=nav.state, progress=nav.progress(),
                                error_code=nav.error_code, error_message=nav.error_message)

    def cancel(self, nav_id: str) -> None:
        """Cancel a running navigation (it ends STOPPED once Nav2 reports CANCELED);
        no-op when it has ended. Raises NAV_FAILED when Nav2 refuses, TIMEOUT when unanswered."""
        with self._lock:
            nav = self._nav(nav_id)
            if nav.state != MotionState.RUNNING:
                return
            nav.cancel_requested = True
        key = self.keys["cancel_goal"]
        try:
            reply = self._query(key, self.msgs.cancel_request(nav.goal_id), self.config.cancel_timeout_s)
            code, _canceling = self.msgs.parse_cancel_response(reply)
        except _NoReply as exc:
            raise DriverError(ErrorCode.TIMEOUT, f"cancel_goal on {key}: {exc}") from None
        except (_ErrorReply, CdrError) as exc:
            raise DriverError(ErrorCode.NAV_FAILED, f"cancel_goal on {key}: {exc}") from None
        if code in (CANCEL_ERROR_NONE, CANCEL_ERROR_GOAL_TERMINATED):
            return
        raise DriverError(
            ErrorCode.NAV_FAILED,
            f"Nav2 refused to cancel {nav_id}: {CANCEL_NAMES.get(code, code)}")

    def get_pose(self) -> np.ndarray:
        """``T_map_mobile`` from amcl_pose or tf; NAV_FAILED when none (or too old)."""
        cfg = self.config
        with self._lock:
            if cfg.pose_source == "amcl_pose":
                if self._pose is None:
                    raise DriverError(
                        ErrorCode.NAV_FAILED,
                        f"no robot pose received on {self.keys['pose']} yet")
                T, _stamp, received = self._pose
                self._check_age(received, self.keys["pose"])
                return T.copy()
            a = self._tf.get((cfg.frame_id, cfg.odom_frame))
            b = self._tf.get((cfg.odom_frame, cfg.base_frame))
            if a is None or b is None:
                missing = f"{cfg.frame_id}->{cfg.odom_frame}" if a is None else f"{cfg.odom_frame}->{cfg.base_frame}"
                raise DriverError(
                    ErrorCode.NAV_FAILED,
                    f"no transform {missing} received on {self.keys['tf']} yet")
            self._check_age(min(a[1], b[1]), self.keys["tf"])
            return a[0] @ b[0]

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Cancel running navigations (best effort: the robot must not drive on without its
        driver), then undeclare the subscriptions (the session stays open); idempotent."""
        with self._lock:
            if self._closed and not self._subs:
                return
            running = [n for n in self._navs.values() if n.state == MotionState.RUNNING]
        for nav in running:
            nav.cancel_requested = True
            self._cancel_quietly(nav.goal_id)
        with self._lock:
            self._closed = True
            subs, self._subs = self._subs, []
            for nav in self._navs.values():
                nav.done_event.set()
        for s in subs:
            try:
                s.undeclare()
            except zenoh.ZError:
                pass
        if self._watch is not None:
            self._watch.close()

    def __enter__(self) -> Nav2Base:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ checks

    def _check_goal(self, T_map_mobile: Any) -> np.ndarray:
        try:
            T = np.asarray(T_map_mobile, dtype=float)
        except (TypeError, ValueError):
            raise DriverError(ErrorCode.NAV_FAILED, "goal is not a 4x4 numeric array; no goal sent") from None
        if not is_rigid(T, tol=1e-5):
            raise DriverError(
                ErrorCode.NAV_FAILED,
                "goal T_map_mobile is not a finite rigid 4x4 transform; no goal sent")
        cfg = self.config
        tilt = float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))
        if abs(T[2, 3]) > cfg.max_goal_height_m or tilt > cfg.max_goal_tilt_deg:
            raise DriverError(ErrorCode.NAV_FAILED, (
                f"goal is not planar: z {T[2, 3]:.3f} m (max {cfg.max_goal_height_m}), tilt {tilt:.2f} deg "
                f"(max {cfg.max_goal_tilt_deg}); Nav2 plans in the map plane; no goal sent"))
        return T

    def _check_age(self, received: float, key: str) -> None:
        max_age = self.config.pose_max_age_s
        if max_age is not None:
            age = time.monotonic() - received
            if age > max_age:
                raise DriverError(
                    ErrorCode.NAV_FAILED,
                    f"robot pose on {key} is {age:.1f} s old (max {max_age} s)")

    def _nav(self, nav_id: str) -> _Navigation:
        nav = self._navs.get(nav_id)
        if nav is None:
            raise DriverError(ErrorCode.NAV_FAILED, f"unknown navigation id {nav_id!r}")
        return nav

    # ------------------------------------------------------------------ zenoh

    def _attachment(self) -> bytes | None:
        if self.config.flavour != "rmw_zenoh":
            return None
        from zenoh.ext import Int64, z_serialize

        with self._lock:
            self._seq += 1
            seq = self._seq
        stamp_ns = time.time_ns()
        if self.config.rmw_zenoh_attachment == "named":
            parts: tuple = ("sequence_number", Int64(seq), "source_timestamp", Int64(stamp_ns),
                            "source_gid", self._gid)
        else:
            parts = (Int64(seq), Int64(stamp_ns), self._gid)
        return z_serialize(parts).to_bytes()

    def _query(self, key: str, payload: bytes, timeout_s: float) -> bytes:
        """One query; the first success reply's payload. Raises _NoReply / _ErrorReply."""
        attachment = self._attachment()
        kwargs: dict[str, Any] = {"payload": payload, "timeout": float(timeout_s),
                                  "consolidation": zenoh.ConsolidationMode.NONE,
                                  "target": zenoh.QueryTarget.ALL}
        if attachment is not None:
            kwargs["attachment"] = attachment
        t0 = time.monotonic()
        try:
            for reply in self.session.get(key, **kwargs):
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
                text = reply.err.payload.to_bytes().decode("utf-8", errors="replace")
                if text == "Timeout":
                    break
                raise _ErrorReply(f"error reply: {text}")
        except zenoh.ZError as exc:
            raise _NoReply(f"bus error: {exc}") from None
        raise _NoReply(f"no reply within {timeout_s:g} s (waited {time.monotonic() - t0:.2f} s)")

    def _cancel_quietly(self, goal_id: bytes) -> None:
        try:
            self._query(self.keys["cancel_goal"], self.msgs.cancel_request(goal_id), self.config.cancel_timeout_s)
        except (_NoReply, _ErrorReply) as exc:
            log.warning("best-effort cancel of goal %s: %s", uuid.UUID(bytes=goal_id), exc)

    def _query_initial_pose(self) -> None:
        try:
            for reply in self.session.get(self.keys["pose"], timeout=1.0):
                if reply.ok is not None:
                    self._store_pose(reply.ok.payload.to_bytes(), self.keys["pose"])
                    break
        except zenoh.ZError as exc:
            log.debug("initial pose query on %s: %s", self.keys["pose"], exc)

    # ------------------------------------------------------------- subscribers

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        try:
            fb = self.msgs.parse_feedback_message(sample.payload.to_bytes())
        except CdrError as exc:
            log.warning("feedback on %s: %s", sample.key_expr, exc)
            return
        with self._lock:
            nav = self._by_goal.get(fb.goal_id)
            if nav is None:
                return
            if nav.first_distance is None or fb.distance_remaining_m > nav.first_distance:
                nav.first_distance = fb.distance_remaining_m
            nav.last_feedback = fb
            nav.feedback_count += 1

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            statuses = self.msgs.parse_status_array(sample.payload.to_bytes())
        except CdrError as exc:
            log.warning("status on %s: %s", sample.key_expr, exc)
            return
        with self._lock:
            for goal_id, status in statuses:
                nav = self._by_goal.get(goal_id)
                if nav is not None:
                    nav.topic_status = status

    def _on_pose(self, sample: zenoh.Sample) -> None:
        self._store_pose(sample.payload.to_bytes(), str(sample.key_expr))

    def _store_pose(self, data: bytes, key: str) -> None:
        try:
            frame_id, stamp, T = self.msgs.parse_pose_with_covariance_stamped(data)
        except CdrError as exc:
            log.warning("pose on %s: %s", key, exc)
            return
        if frame_id.lstrip("/") != self.config.frame_id:
            log.warning("pose on %s is in frame %r, expected %r: ignored", key, frame_id, self.config.frame_id)
            return
        with self._lock:
            self._pose = (T, stamp, time.monotonic())

    def _on_tf(self, sample: zenoh.Sample) -> None:
        try:
            transforms = self.msgs.parse_tf_message(sample.payload.to_bytes())
        except CdrError as exc:
            log.warning("tf on %s: %s", sample.key_expr, exc)
            return
        now = time.monotonic()
        with self._lock:
            for parent, child, T in transforms:
                self._tf[(parent, child)] = (T, now)
                self._tf[(child, parent)] = (inv_T(T), now)

    # ---------------------------------------------------------------- result

    def _follow_result(self, nav: _Navigation) -> None:
        cfg = self.config
        key = self.keys["get_result"]
        payload = self.msgs.get_result_request(nav.goal_id)
        deadline = nav.t_start + cfg.goal_timeout_s
        last_problem = ""
        terminal_seen = False
        while not self._closed:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._cancel_quietly(nav.goal_id)
                self._finish(nav, MotionState.FAILED, ErrorCode.TIMEOUT,
                             f"no result from Nav2 within goal_timeout_s={cfg.goal_timeout_s:g} s "
                             f"({last_problem or 'still running'}); goal cancelled")
                return
            try:
                data = self._query(key, payload, min(cfg.result_query_timeout_s, remaining))
                result = self.msgs.parse_get_result_response(data)
            except (_NoReply, _ErrorReply, CdrError) as exc:
                last_problem = f"get_result on {key}: {exc}"
                with self._lock:
                    topic_status = nav.topic_status
                if topic_status in TERMINAL_STATUSES:
                    # a terminal goal's result is answered at once: ask once more, then take
                    # the status topic's word (without the Nav2 error, which only get_result has)
                    if terminal_seen:
                        self._apply(nav, GoalResult(status=topic_status, error_code=None,
                                                    error_msg=f"(status topic; {last_problem})"))
                        return
                    terminal_seen = True
                if isinstance(exc, _NoReply):
                    continue
                nav.done_event.wait(0.2)   # an error reply: ask again shortly
                continue
            self._apply(nav, result)
            return

    def _apply(self, nav: _Navigation, result: GoalResult) -> None:
        if result.status == STATUS_SUCCEEDED:
            self._finish(nav, MotionState.SUCCEEDED, None, None)
        elif result.status == STATUS_CANCELED:
            self._finish(nav, MotionState.STOPPED, None,
                         "cancelled" if nav.cancel_requested else "cancelled outside this driver")
        elif result.status == STATUS_ABORTED:
            detail = self.msgs.describe_error(result.error_code)
            msg = f"Nav2 aborted the goal {_goal_text(nav.goal)}: {detail}"
            if result.error_msg:
                msg += f": {result.error_msg}"
            self._finish(nav, MotionState.FAILED, ErrorCode.NAV_FAILED, msg)
        else:
            self._finish(nav, MotionState.FAILED, ErrorCode.NAV_FAILED,
                         f"Nav2 returned status {STATUS_NAMES.get(result.status, result.status)} for the goal "
                         f"(unknown to the action server?)")

    def _finish(self, nav: _Navigation, state: MotionState, code: str | None, message: str | None) -> None:
        with self._lock:
            if nav.state != MotionState.RUNNING:
                return
            nav.state = state
            nav.error_code = code
            nav.error_message = message
            nav.done_event.set()
        log.info("Nav2 goal %s: %s%s", nav.id, state.value, f" ({message})" if message else "")


def _goal_text(T: np.ndarray) -> str:
    yaw = float(np.degrees(np.arctan2(T[1, 0], T[0, 0])))
    return f"(x {T[0, 3]:.3f} m, y {T[1, 3]:.3f} m, yaw {yaw:.1f} deg)"
