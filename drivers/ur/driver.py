"""The UR arm driver: ``TeachableArmClient`` (drivers.interfaces) on ur_rtde.

Frames and units: joints rad, ``T_base_tcp`` 4x4 in the UR controller's base frame with
tcp = the tool flange (the driver sets the controller's TCP offset to zero at connect, so
ur_rtde's "TCP" poses are flange poses, as in mmpa_bt.kinematics), times s, metres.

Joint motions (``move_joints``) are streamed with servoJ at ``frequency_hz`` from a
thread, the waypoints linearly interpolated at their times. Why servoJ and not a blended
moveJ path: the behaviours send timed trajectories the planner has already made
continuous and within limits (e.g. 141 samples over 14 s), and the paper measures path
error; servoJ keeps that timing and passes through every sample, whereas a moveJ path has
no per-waypoint time (only the leading axis' speed), rounds every waypoint by its blend
radius, refuses overlapping blends at run time, and makes ur_rtde re-upload its control
script for every path. The streaming thread also checks the robot at every setpoint and
stops within one period. Linear motions (``move_linear``) use ur_rtde's blended moveL
path, asynchronously, with progress from getAsyncOperationProgressEx.

Before every motion (nothing is sent when one fails; ``DriverError(ErrorCode.EXECUTION_FAULT)``):
request shape and timing; no other motion running; freedrive off; both RTDE interfaces
connected; robot mode RUNNING; safety mode NORMAL; no protective or emergency stop; the
control script running; the receive timestamp advancing within ``freshness_s``; the first
waypoint at the current joints; every waypoint within the joint limits; joint speeds and
accelerations (or TCP speed, acceleration, blend) within the configured caps; the
nominal-FK TCP of every streamed setpoint (or every linear waypoint) inside the workspace
envelope; every waypoint accepted by the controller (isJointsWithinSafetyLimits /
isPoseWithinSafetyLimits). ur_rtde reports many failures by returning False: every
returned value is checked, and an exception from ur_rtde counts as a failure.

During a motion the thread watches for a lost connection, a protective or emergency stop,
a safety or robot mode change, the control script stopping and a frozen timestamp: it
stops the arm and fails the motion with EXECUTION_FAULT naming the cause. A motion is
never resumed or re-sent after a reconnect: it stays FAILED ("connection lost; send a new
request") and a request that finds the connection down is refused even when the
reconnect succeeds.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np

from drivers.interfaces import ArmState, DriverError, MotionState, MotionStatus
from drivers.ur import checks
from drivers.ur.config import URConfig, URConfigError, ur_config_from_robot_config
from drivers.ur.poses import T_from_ur_pose, ur_pose_from_T
from mmpa_bt.errors import DriverFault
from mmpa_bt.kinematics import URKinematics, kinematics_for
from mmpa_bt.path import TaughtPath
from mmpa_bt.reasons import ErrorCode

__all__ = ["RobotMode", "SafetyMode", "URArm", "URConnectionError"]

log = logging.getLogger(__name__)

CONNECTION_LOST_MESSAGE = "connection lost; send a new request"


class RobotMode(IntEnum):
    """ur_rtde getRobotMode()."""
    NO_CONTROLLER = -1
    DISCONNECTED = 0
    CONFIRM_SAFETY = 1
    BOOTING = 2
    POWER_OFF = 3
    POWER_ON = 4
    IDLE = 5
    BACKDRIVE = 6
    RUNNING = 7
    UPDATING_FIRMWARE = 8


class SafetyMode(IntEnum):
    """ur_rtde getSafetyMode() (UR RTDE ``safety_mode``)."""
    NORMAL = 1
    REDUCED = 2
    PROTECTIVE_STOP = 3
    RECOVERY = 4
    SAFEGUARD_STOP = 5
    SYSTEM_EMERGENCY_STOP = 6
    ROBOT_EMERGENCY_STOP = 7
    VIOLATION = 8
    FAULT = 9
    VALIDATE_JOINT_ID = 10
    UNDEFINED_SAFETY_MODE = 11
    AUTOMATIC_MODE_SAFEGUARD_STOP = 12
    SYSTEM_THREE_POSITION_ENABLING_STOP = 13


def _name(enum: type[IntEnum], value: int) -> str:
    try:
        return enum(value).name
    except ValueError:
        return f"UNKNOWN({value})"


class URConnectionError(DriverFault, RuntimeError):
    """The RTDE interfaces could not be created or set up (controller unreachable, remote
    control off, TCP offset refused)."""


class _RTDEFailure(DriverFault):
    """A ur_rtde call raised; the text names the call."""


ControlFactory = Callable[[str, float], Any]
ReceiveFactory = Callable[[str, float], Any]


def _default_control_factory(host: str, frequency: float) -> Any:
    import rtde_control

    return rtde_control.RTDEControlInterface(host, frequency)


def _default_receive_factory(host: str, frequency: float) -> Any:
    import rtde_receive

    return rtde_receive.RTDEReceiveInterface(host, frequency)


@dataclass
class _Motion:
    id: str
    kind: str                      # "joints" (servoJ) or "linear" (moveL path)
    n_steps: int
    state: MotionState = MotionState.RUNNING
    progress: float = 0.0
    error_code: str | None = None
    error_message: str | None = None
    stop_event: threading.Event = field(default_factory=threading.Event)
    thread: threading.Thread | None = None

    def status(self) -> MotionStatus:
        return MotionStatus(id=self.id, state=self.state, progress=float(np.clip(self.progress, 0.0, 1.0)),
                            error_code=self.error_code, error_message=self.error_message)


class _Freshness:
    """Whether the receive timestamp keeps advancing: it must have changed within
    ``limit_s`` of now (monotonic clock)."""

    def __init__(self, limit_s: float, clock: Callable[[], float]):
        self.limit_s = limit_s
        self.clock = clock
        self.last_value: float | None = None
        self.last_change: float = -np.inf

    def observe(self, value: float) -> None:
        """A reading of the timestamp; a new value counts as advancing now."""
        if self.last_value is not None and value != self.last_value:
            self.last_change = self.clock()
        self.last_value = value

    def age(self) -> float:
        return self.clock() - self.last_change

    def stale(self) -> bool:
        return self.age() > self.limit_s


@dataclass
class _Recording:
    rate_hz: float
    max_samples: int
    stop_event: threading.Event = field(default_factory=threading.Event)
    t: list[float] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    T: list[np.ndarray] = field(default_factory=list)
    fault: str | None = None
    thread: threading.Thread | None = None


class URArm:
    """A UR arm through ur_rtde: ArmClient plus ik, move_linear, freedrive and recording.

    ``control_factory(host, frequency_hz)`` / ``receive_factory(host, frequency_hz)`` make
    the RTDE interfaces (default: rtde_control.RTDEControlInterface /
    rtde_receive.RTDEReceiveInterface; tests pass fakes). Raises URConnectionError when
    they cannot be made or the TCP offset cannot be set to the flange.
    """

    def __init__(self, config: URConfig, kinematics: URKinematics, *,
                 control_factory: ControlFactory | None = None, receive_factory: ReceiveFactory | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self.kin = kinematics
        limits = np.asarray(config.joint_limits_rad, dtype=float) if config.joint_limits_rad is not None \
            else kinematics.joint_limits
        self.joint_limits = np.column_stack([np.maximum(limits[:, 0], kinematics.joint_limits[:, 0]),
                                             np.minimum(limits[:, 1], kinematics.joint_limits[:, 1])])
        self._clock = clock
        self._period = 1.0 / config.frequency_hz
        self._lock = threading.RLock()
        self._fresh = _Freshness(config.freshness_s, clock)
        self._motions: dict[str, _Motion] = {}
        self._active: _Motion | None = None
        self._ids = itertools.count(1)
        self._freedrive = False
        self._recording: _Recording | None = None
        self._closed = False
        self.connection_losses = 0
        make_c = control_factory or _default_control_factory
        make_r = receive_factory or _default_receive_factory
        self._rtde_r = None
        self._rtde_c = None
        try:
            self._rtde_r = make_r(config.host, config.frequency_hz)
            self._rtde_c = make_c(config.host, config.frequency_hz)
        except Exception as exc:   # ur_rtde raises RuntimeError when the controller is unreachable
            self._disconnect_quietly()
            raise URConnectionError(f"cannot connect to the UR controller at {config.host}: {exc}") from None
        try:
            self._set_flange_tcp()
        except URConnectionError:
            self._disconnect_quietly()
            raise

    @classmethod
    def from_robot_config(cls, cfg: Any, *, control_factory: ControlFactory | None = None,
                          receive_factory: ReceiveFactory | None = None) -> URArm:
        """The driver of ``cfg`` (a RobotConfig with a ``ur`` section; its ``arm_model``
        gives the nominal kinematics). Raises URConfigError (a ValueError naming
        ``<file>: ur.<field>``) for a bad section, URConnectionError when the controller
        cannot be reached."""
        config = ur_config_from_robot_config(cfg)
        try:
            kin = kinematics_for(cfg.arm_model)
        except ValueError as exc:
            raise URConfigError(f"{getattr(cfg, 'source', '<robot config>')}: arm_model: {exc}") from None
        return cls(config, kin, control_factory=control_factory, receive_factory=receive_factory)

    # ------------------------------------------------------------------ rtde calls

    def _c(self, name: str, *args: Any) -> Any:
        return self._call(self._rtde_c, "control", name, *args)

    def _r(self, name: str, *args: Any) -> Any:
        return self._call(self._rtde_r, "receive", name, *args)

    @staticmethod
    def _call(iface: Any, which: str, name: str, *args: Any) -> Any:
        try:
            return getattr(iface, name)(*args)
        except Exception as exc:
            raise _RTDEFailure(f"{which} {name}() raised {type(exc).__name__}: {exc}") from None

    def _set_flange_tcp(self) -> None:
        try:
            ok = self._c("setTcp", [0.0] * 6)
            offset = self._c("getTCPOffset")
        except _RTDEFailure as exc:
            raise URConnectionError(f"UR controller at {self.config.host}: {exc}") from None
        if ok is not True:
            raise URConnectionError(f"UR controller at {self.config.host}: setTcp([0]*6) returned {ok!r}: "
                                    f"cannot make the TCP the tool flange")
        if offset is None or len(offset) != 6 or np.max(np.abs(np.asarray(offset, float))) > 1e-9:
            raise URConnectionError(f"UR controller at {self.config.host}: TCP offset is {offset!r} after "
                                    f"setTcp([0]*6); expected the flange")

    def _disconnect_quietly(self) -> None:
        for iface in (self._rtde_c, self._rtde_r):
            if iface is not None:
                try:
                    iface.disconnect()
                except Exception:
                    pass

    # ------------------------------------------------------------ status reading

    def _connected(self) -> bool:
        try:
            return self._c("isConnected") is True and self._r("isConnected") is True
        except _RTDEFailure:
            return False

    def _ensure_connection(self) -> bool:
        """True when both interfaces are connected; otherwise fail the running motion,
        reconnect the interfaces that are down and return False (a motion request that
        finds the connection down is refused even when the reconnect works)."""
        if self._connected():
            return True
        self._connection_lost()
        for which, iface in (("receive", self._rtde_r), ("control", self._rtde_c)):
            try:
                if self._call(iface, which, "isConnected") is not True:
                    ok = self._call(iface, which, "reconnect")
                    if ok is not True:
                        log.warning("UR %s reconnect returned %r", which, ok)
            except _RTDEFailure as exc:
                log.warning("UR reconnect failed: %s", exc)
        if self._connected():
            try:
                self._set_flange_tcp()
            except URConnectionError as exc:
                log.error("after reconnect: %s", exc)
        return False

    def _connection_lost(self) -> None:
        self.connection_losses += 1
        m = self._active
        if m is not None and m.state == MotionState.RUNNING:
            m.stop_event.set()
            self._finish(m, MotionState.FAILED, ErrorCode.EXECUTION_FAULT, CONNECTION_LOST_MESSAGE)

    def _robot_problem(self) -> str | None:
        """Why the arm may not move now (None: it may). Reads the receive interface and
        the control script state; updates the freshness tracker."""
        if not self._connected():
            return "not connected to the UR controller"
        try:
            mode = self._r("getRobotMode")
            safety = self._r("getSafetyMode")
            protective = self._r("isProtectiveStopped")
            emergency = self._r("isEmergencyStopped")
            running = self._c("isProgramRunning")
            stamp = self._r("getTimestamp")
        except _RTDEFailure as exc:
            return str(exc)
        if emergency is not False:
            return "emergency stop is active"
        if protective is not False:
            return "protective stop is active"
        if mode != RobotMode.RUNNING:
            return f"robot mode is {_name(RobotMode, mode)}, not RUNNING"
        if safety != SafetyMode.NORMAL:
            return f"safety mode is {_name(SafetyMode, safety)}, not NORMAL"
        if running is not True:
            return "the ur_rtde control script is not running on the controller"
        self._fresh.observe(float(stamp))
        return None

    def _wait_fresh(self) -> str | None:
        """Wait (at most freshness_s) until the receive timestamp has advanced; None when
        it has, else the problem."""
        deadline = self._clock() + self.config.freshness_s
        try:
            first = float(self._r("getTimestamp"))
            self._fresh.observe(first)
            while True:
                now_value = float(self._r("getTimestamp"))
                if now_value != first:
                    self._fresh.observe(now_value)
                    return None
                if self._clock() >= deadline:
                    return (f"robot data are stale: the controller timestamp did not advance within "
                            f"{self.config.freshness_s} s")
                time.sleep(min(0.001, self._period / 4))
        except _RTDEFailure as exc:
            return str(exc)

    def _read_vector(self, name: str, n: int = 6) -> np.ndarray:
        v = self._r(name)
        arr = np.asarray(v, dtype=float) if v is not None else np.empty(0)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            raise _RTDEFailure(f"receive {name}() returned {v!r}: expected {n} finite numbers")
        return arr

    # --------------------------------------------------------------- ArmClient

    def is_alive(self) -> bool:
        with self._lock:
            return not self._closed and self._connected()

    def get_state(self) -> ArmState:
        """Joints, flange pose (controller's calibrated kinematics), moving, controller
        timestamp (s); ``extra``: robot/safety mode (number and name), protective and
        emergency stop, program running, runtime state, safety status bits, data age,
        motion id, freedrive and recording flags. DRIVER_LOST when the controller cannot
        be reached, EXECUTION_FAULT for stale or malformed data."""
        with self._lock:
            self._check_open()
            if not self._ensure_connection() and not self._connected():
                raise DriverError(
                    ErrorCode.DRIVER_LOST,
                    f"UR controller at {self.config.host} is not connected (reconnect failed)")
            stale = self._wait_fresh()
            if stale is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, stale)
            try:
                q = self._read_vector("getActualQ")
                qd = self._read_vector("getActualQd")
                T = T_from_ur_pose(self._read_vector("getActualTCPPose"))
                stamp = float(self._r("getTimestamp"))
                mode = int(self._r("getRobotMode"))
                safety = int(self._r("getSafetyMode"))
                extra = {
                    "robot_mode": mode, "robot_mode_name": _name(RobotMode, mode),
                    "safety_mode": safety, "safety_mode_name": _name(SafetyMode, safety),
                    "safety_status_bits": int(self._r("getSafetyStatusBits")),
                    "protective_stopped": bool(self._r("isProtectiveStopped")),
                    "emergency_stopped": bool(self._r("isEmergencyStopped")),
                    "program_running": bool(self._c("isProgramRunning")),
                    "runtime_state": int(self._r("getRuntimeState")),
                }
            except (_RTDEFailure, ValueError, TypeError) as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"cannot read the arm state: {exc}") from None
            self._fresh.observe(stamp)
            m = self._active
            running = m is not None and m.state == MotionState.RUNNING
            extra.update({"data_age_s": float(max(0.0, self._fresh.age())),
                          "motion_id": m.id if running else None,
                          "freedrive": self._freedrive, "recording": self._recording is not None})
            moving = running or float(np.max(np.abs(qd))) > self.config.moving_speed_rad_s
            return ArmState(q=q, T_base_tcp=T, moving=bool(moving), stamp=stamp, extra=extra)

    def _check_open(self) -> None:
        if self._closed:
            raise DriverError(ErrorCode.DRIVER_LOST, "the UR driver is closed")

    def _preflight(self) -> np.ndarray:
        """Checks common to every motion; returns the current joints. Sends nothing."""
        self._check_open()
        m = self._active
        if m is not None and m.state == MotionState.RUNNING:
            raise DriverError(ErrorCode.EXECUTION_FAULT, f"busy: motion {m.id} is running")
        if self._freedrive:
            raise DriverError(ErrorCode.EXECUTION_FAULT, "freedrive is on: switch it off before a motion")
        if not self._ensure_connection():
            raise DriverError(
                ErrorCode.EXECUTION_FAULT,
                "the connection to the UR controller was down: "
                f"{'reconnected' if self._connected() else 'reconnect failed'}; "
                "re-read the state and send a new request")
        problem = self._robot_problem() or self._wait_fresh()
        if problem is not None:
            raise DriverError(ErrorCode.EXECUTION_FAULT, problem)
        try:
            return self._read_vector("getActualQ")
        except _RTDEFailure as exc:
            raise DriverError(ErrorCode.EXECUTION_FAULT, str(exc)) from None

    def _safety_limits_joints(self, Q: np.ndarray) -> None:
        for i, q in enumerate(Q):
            try:
                ok = self._c("isJointsWithinSafetyLimits", [float(v) for v in q])
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"waypoint {i}: {exc}") from None
            if ok is not True:
                raise DriverError(
                    ErrorCode.EXECUTION_FAULT,
                    f"waypoint {i} is outside the controller's safety limits "
                    f"(isJointsWithinSafetyLimits returned {ok!r})")

    def move_joints(self, q_waypoints: np.ndarray, t_s: np.ndarray) -> str:
        """Stream a timed joint trajectory with servoJ (see module doc); returns its id.
        Every check runs before the first command; a failed one raises EXECUTION_FAULT."""
        cfg = self.config
        Q, t = checks.joint_request(q_waypoints, t_s)
        with self._lock:
            q_now = self._preflight()
            t_k, q_k = checks.joint_knots(Q, t, q_now, cfg.start_tolerance_rad)
            checks.check_joint_limits(Q, self.joint_limits)
            checks.check_joint_caps(q_k, t_k, cfg.max_joint_speed_rad_s, cfg.max_joint_acc_rad_s2)
            ts, qs = checks.servo_setpoints(t_k, q_k, self._period)
            checks.check_envelope_joints(qs, self.kin, cfg.workspace)
            self._safety_limits_joints(Q)
            problem = self._robot_problem()   # the safety checks took time: look once more
            if problem is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, problem)
            m = self._new_motion("joints", len(ts))
            m.thread = threading.Thread(target=self._stream_joints, args=(m, ts, qs), daemon=True,
                                        name=f"ur-servo-{m.id}")
            m.thread.start()
            return m.id

    def motion_status(self, motion_id: str) -> MotionStatus:
        with self._lock:
            m = self._motions.get(motion_id)
            if m is None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"unknown motion id {motion_id!r}")
            return m.status()

    def stop(self) -> None:
        """Stop now: the running motion ends STOPPED (servoStop for a streamed motion,
        stopL for a linear one); an arm that moves without a motion of this driver gets
        stopJ. Idempotent; freedrive is left as it is."""
        with self._lock:
            m = self._active
            if m is not None and m.state == MotionState.RUNNING:
                m.stop_event.set()
                self._send_stop(m.kind)
                self._finish(m, MotionState.STOPPED)
                return
            try:
                qd = self._read_vector("getActualQd")
            except _RTDEFailure:
                qd = np.full(6, np.inf)          # unknown: stop anyway
            if float(np.max(np.abs(qd))) > self.config.moving_speed_rad_s and not self._freedrive:
                self._send_stop("joints_direct")

    def _send_stop(self, kind: str) -> None:
        cfg = self.config
        try:
            if kind == "joints":
                ok = self._c("servoStop", cfg.stop_tool_acc_m_s2)
                if ok is not True:
                    log.warning("servoStop returned %r: sending stopJ", ok)
                    self._c("stopJ", cfg.stop_joint_acc_rad_s2, False)
            elif kind == "linear":
                self._c("stopL", cfg.stop_tool_acc_m_s2, False)
            else:
                self._c("stopJ", cfg.stop_joint_acc_rad_s2, False)
        except _RTDEFailure as exc:
            log.error("stop command failed: %s", exc)

    # ------------------------------------------------------------- motion threads

    def _new_motion(self, kind: str, n_steps: int) -> _Motion:
        m = _Motion(id=f"ur{next(self._ids)}", kind=kind, n_steps=n_steps)
        self._motions[m.id] = m
        self._active = m
        return m

    def _finish(self, m: _Motion, state: MotionState, code: str | None = None, message: str | None = None) -> None:
        if m.state != MotionState.RUNNING:
            return
        m.state = state
        if state == MotionState.SUCCEEDED:
            m.progress = 1.0
        m.error_code, m.error_message = code, message
        if message:
            log.log(logging.WARNING if state == MotionState.FAILED else logging.INFO,
                    "motion %s %s: %s", m.id, state.value, message)

    def _motion_fault(self) -> str | None:
        """Why a running motion must stop now (None: it may go on). Lock held."""
        if not self._connected():
            self._connection_lost()
            return CONNECTION_LOST_MESSAGE
        problem = self._robot_problem()
        if problem is not None:
            return problem
        if self._fresh.stale():
            return (f"robot data are stale: the controller timestamp has not advanced for "
                    f"{self._fresh.age():.3f} s (> {self.config.freshness_s} s)")
        return None

    def _abort(self, m: _Motion, message: str) -> None:
        """Stop the arm and fail the motion (lock held)."""
        if m.state == MotionState.RUNNING:
            self._send_stop(m.kind)
        self._finish(m, MotionState.FAILED, ErrorCode.EXECUTION_FAULT, message)

    def _motion_must_end(self, m: _Motion) -> bool:
        """(lock held) True when ``m`` ends now: stopped or finished elsewhere, or a fault
        (stop, mode, connection, frozen data) that this call turns into an abort."""
        if m.stop_event.is_set() or m.state != MotionState.RUNNING:
            return True
        fault = self._motion_fault()
        if fault is not None:
            self._abort(m, fault)
            return True
        return False

    def _stream_joints(self, m: _Motion, ts: np.ndarray, qs: np.ndarray) -> None:
        cfg = self.config
        t0 = self._clock()
        try:
            for i in range(len(ts)):
                if m.stop_event.wait(max(0.0, t0 + float(ts[i]) - self._clock())):
                    return
                with self._lock:
                    if self._motion_must_end(m):
                        return
                    ok = self._c("servoJ", [float(v) for v in qs[i]], 0.0, 0.0, self._period,
                                 cfg.servo_lookahead_s, cfg.servo_gain)
                    if ok is not True:
                        return self._abort(m, f"servoJ returned {ok!r} at setpoint {i} of {len(ts)}")
                    m.progress = (i + 1) / len(ts) * 0.999
            # settle on the last setpoint
            q_goal = qs[-1]
            deadline = self._clock() + cfg.settle_timeout_s
            while True:
                with self._lock:
                    if self._motion_must_end(m):
                        return
                    err = float(np.max(np.abs(self._read_vector("getActualQ") - q_goal)))
                    if err <= cfg.goal_tolerance_rad:
                        ok = self._c("servoStop", cfg.stop_tool_acc_m_s2)
                        if ok is not True:
                            return self._finish(
                                m, MotionState.FAILED, ErrorCode.EXECUTION_FAULT,
                                f"servoStop returned {ok!r} at the goal")
                        return self._finish(m, MotionState.SUCCEEDED)
                    if self._clock() > deadline:
                        return self._abort(m, f"the arm did not reach the last waypoint within "
                                              f"{cfg.settle_timeout_s} s (off by {err:.4f} rad)")
                    ok = self._c("servoJ", [float(v) for v in q_goal], 0.0, 0.0, self._period,
                                 cfg.servo_lookahead_s, cfg.servo_gain)
                    if ok is not True:
                        return self._abort(m, f"servoJ returned {ok!r} while settling")
                if m.stop_event.wait(self._period):
                    return
        except _RTDEFailure as exc:
            with self._lock:
                self._abort(m, str(exc))
        except Exception as exc:   # never leave a motion RUNNING after a bug
            log.exception("servo thread of %s failed", m.id)
            with self._lock:
                self._abort(m, f"{type(exc).__name__}: {exc}")

    # ------------------------------------------------------------- linear motion

    def move_linear(self, T_base_tcp_waypoints: np.ndarray, speed: float, acc: float, blend: float) -> str:
        """Start a blended linear path (moveL path, asynchronous) through (N, 4, 4) flange
        poses at ``speed`` m/s and ``acc`` m/s^2, blend radius ``blend`` m at every interior
        waypoint (0 at the last). Returns its id; every check runs first (EXECUTION_FAULT)."""
        cfg = self.config
        T = checks.linear_request(T_base_tcp_waypoints)
        with self._lock:
            self._preflight()
            try:
                p_now = self._read_vector("getActualTCPPose")[:3]
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, str(exc)) from None
            blends = checks.check_linear_motion(T, p_now, float(speed), float(acc), float(blend),
                                                cfg.max_tcp_speed_m_s, cfg.max_tcp_acc_m_s2, cfg.max_blend_m,
                                                cfg.workspace)
            poses = [ur_pose_from_T(Ti) for Ti in T]
            for i, pose in enumerate(poses):
                try:
                    ok = self._c("isPoseWithinSafetyLimits", pose)
                except _RTDEFailure as exc:
                    raise DriverError(ErrorCode.EXECUTION_FAULT, f"waypoint {i}: {exc}") from None
                if ok is not True:
                    raise DriverError(
                        ErrorCode.EXECUTION_FAULT,
                        f"waypoint {i} is outside the controller's safety limits or out of "
                        f"reach (isPoseWithinSafetyLimits returned {ok!r})")
            problem = self._robot_problem()
            if problem is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, problem)
            try:
                before = self._c("getAsyncOperationProgressEx")
                op_before = int(before.operationId())
                rows = [pose + [float(speed), float(acc), float(b)] for pose, b in zip(poses, blends)]
                ok = self._c("moveL", rows, True)
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"moveL path: {exc}") from None
            if ok is not True:
                raise DriverError(
                    ErrorCode.EXECUTION_FAULT,
                    f"moveL path returned {ok!r}: the controller refused the motion")
            length = float(np.sum(np.linalg.norm(np.diff(np.vstack([p_now, T[:, :3, 3]]), axis=0), axis=1)))
            budget = 2.0 * (length / float(speed) + len(T) * float(speed) / float(acc)) + cfg.settle_timeout_s + 1.0
            m = self._new_motion("linear", len(T))
            m.thread = threading.Thread(target=self._watch_linear, args=(m, op_before, T[-1], budget),
                                        daemon=True, name=f"ur-linear-{m.id}")
            m.thread.start()
            return m.id

    def _watch_linear(self, m: _Motion, op_before: int, T_goal: np.ndarray, budget_s: float) -> None:
        cfg = self.config
        t0 = self._clock()
        seen_running = False
        try:
            while True:
                if m.stop_event.wait(self._period):
                    return
                with self._lock:
                    if self._motion_must_end(m):
                        return
                    st = self._c("getAsyncOperationProgressEx")
                    if st.isAsyncOperationRunning():
                        seen_running = True
                        m.progress = max(m.progress, min(0.999, float(st.progress()) / m.n_steps))
                    elif seen_running or int(st.operationId()) != op_before:
                        T_now = T_from_ur_pose(self._read_vector("getActualTCPPose"))
                        err = float(np.linalg.norm(T_now[:3, 3] - T_goal[:3, 3]))
                        if err <= cfg.goal_tolerance_m:
                            return self._finish(m, MotionState.SUCCEEDED)
                        return self._abort(m, f"the linear path ended {err:.4f} m from its last waypoint")
                    elif self._clock() - t0 > cfg.settle_timeout_s:
                        return self._abort(m, "the controller did not start the linear path")
                    if self._clock() - t0 > budget_s:
                        return self._abort(m, f"the linear path did not finish within {budget_s:.1f} s")
        except _RTDEFailure as exc:
            with self._lock:
                self._abort(m, str(exc))
        except Exception as exc:
            log.exception("linear watch of %s failed", m.id)
            with self._lock:
                self._abort(m, f"{type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ IK

    def ik(self, T_base_tcp: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """Joints (6,) rad reaching the flange pose ``T_base_tcp`` nearest ``q_seed``, from
        the controller's calibrated kinematics (getInverseKinematics), within the joint
        limits and the controller's safety limits; None when there is no such solution."""
        T = np.asarray(T_base_tcp, dtype=float)
        if T.shape != (4, 4):
            raise DriverError(ErrorCode.EXECUTION_FAULT, f"T_base_tcp must be 4x4, got shape {T.shape}")
        T = checks.linear_request(T[None])[0]
        seed = np.asarray(q_seed, dtype=float)
        if seed.shape != (6,) or not np.all(np.isfinite(seed)):
            raise DriverError(
                ErrorCode.EXECUTION_FAULT,
                f"q_seed must be 6 finite joint angles, got shape {seed.shape}")
        pose = ur_pose_from_T(T)
        with self._lock:
            self._check_open()
            if not self._connected():
                self._ensure_connection()
                raise DriverError(ErrorCode.EXECUTION_FAULT, "not connected to the UR controller")
            seed_list = [float(v) for v in seed]
            try:
                if self._c("getInverseKinematicsHasSolution", pose, seed_list) is not True:
                    return None
                q = self._c("getInverseKinematics", pose, seed_list)
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"inverse kinematics: {exc}") from None
            arr = np.asarray(q if q is not None else [], dtype=float)
            if arr.shape != (6,) or not np.all(np.isfinite(arr)):
                return None          # ur_rtde returns an empty list when it fails
            lo, hi = self.joint_limits[:, 0], self.joint_limits[:, 1]
            if np.any(arr < lo - 1e-9) or np.any(arr > hi + 1e-9):
                return None
            try:
                if self._c("isJointsWithinSafetyLimits", [float(v) for v in arr]) is not True:
                    return None
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"isJointsWithinSafetyLimits: {exc}") from None
            return arr

    # ------------------------------------------------------------- freedrive

    def set_freedrive(self, on: bool) -> None:
        """Freedrive (teach mode) on or off. On: refused while a motion runs or the robot
        is not ready (as before a motion); teachMode() must return True. Off:
        endTeachMode() must return True."""
        with self._lock:
            self._check_open()
            if on:
                m = self._active
                if m is not None and m.state == MotionState.RUNNING:
                    raise DriverError(ErrorCode.EXECUTION_FAULT, f"busy: motion {m.id} is running")
                if not self._ensure_connection():
                    raise DriverError(
                        ErrorCode.EXECUTION_FAULT,
                        "the connection to the UR controller was down; try again")
                problem = self._robot_problem()
                if problem is not None:
                    raise DriverError(ErrorCode.EXECUTION_FAULT, f"cannot enter freedrive: {problem}")
                name = "teachMode"
            else:
                if not self._connected():
                    self._ensure_connection()
                    raise DriverError(
                        ErrorCode.EXECUTION_FAULT,
                        "not connected to the UR controller: freedrive state unknown")
                name = "endTeachMode"
            try:
                ok = self._c(name)
            except _RTDEFailure as exc:
                raise DriverError(ErrorCode.EXECUTION_FAULT, str(exc)) from None
            if ok is not True:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"{name}() returned {ok!r}")
            self._freedrive = bool(on)

    # -------------------------------------------------------------- recording

    def start_recording(self, rate_hz: float | None = None) -> None:
        """Record (controller time, joints, flange pose) at ``rate_hz`` (default: the
        configured ``recording_rate_hz``; at most ``frequency_hz``) until stop_recording."""
        cfg = self.config
        rate = cfg.recording_rate_hz if rate_hz is None else float(rate_hz)
        if not np.isfinite(rate) or rate <= 0 or rate > cfg.frequency_hz:
            raise DriverError(
                ErrorCode.EXECUTION_FAULT,
                f"recording rate {rate_hz!r} Hz outside (0, {cfg.frequency_hz}] Hz")
        with self._lock:
            self._check_open()
            if self._recording is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, "already recording")
            if not self._connected():
                self._ensure_connection()
                raise DriverError(ErrorCode.EXECUTION_FAULT, "not connected to the UR controller")
            stale = self._wait_fresh()
            if stale is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, stale)
            rec = _Recording(rate_hz=rate, max_samples=int(np.ceil(cfg.max_recording_s * rate)))
            rec.thread = threading.Thread(target=self._record, args=(rec,), daemon=True, name="ur-recording")
            self._recording = rec
            rec.thread.start()

    def _record(self, rec: _Recording) -> None:
        period = 1.0 / rec.rate_hz
        t0 = self._clock()
        k = 0
        last_advance = self._clock()
        while not rec.stop_event.is_set():
            with self._lock:
                try:
                    if not self._connected():
                        rec.fault = "connection to the UR controller lost while recording"
                        return
                    stamp = float(self._r("getTimestamp"))
                    if not rec.t or stamp > rec.t[-1]:
                        last_advance = self._clock()
                        if len(rec.t) >= rec.max_samples:
                            rec.fault = f"recording longer than max_recording_s = {self.config.max_recording_s} s"
                            return
                        rec.t.append(stamp)
                        rec.q.append(self._read_vector("getActualQ"))
                        rec.T.append(T_from_ur_pose(self._read_vector("getActualTCPPose")))
                    elif self._clock() - last_advance > max(self.config.freshness_s, 2 * period):
                        rec.fault = (f"robot data stale while recording: the controller timestamp stopped "
                                     f"advancing for {self._clock() - last_advance:.3f} s")
                        return
                except (_RTDEFailure, ValueError) as exc:
                    rec.fault = f"recording failed: {exc}"
                    return
            k += 1
            rec.stop_event.wait(max(0.0, t0 + k * period - self._clock()))

    def stop_recording(self) -> TaughtPath:
        """End the recording: ``TaughtPath`` with ``t`` (s from the first sample, the
        controller's clock), ``T_base_tcp`` (N, 4, 4) flange poses and ``q`` (N, 6).
        EXECUTION_FAULT when not recording, or when the recording was interrupted
        (connection lost, stale data, too long): record again."""
        with self._lock:
            rec = self._recording
            if rec is None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, "not recording")
            rec.stop_event.set()
        if rec.thread is not None:
            rec.thread.join(5.0)
        with self._lock:
            self._recording = None
            if rec.fault is not None:
                raise DriverError(ErrorCode.EXECUTION_FAULT, f"{rec.fault}: record the path again")
            if not rec.t:
                raise DriverError(ErrorCode.EXECUTION_FAULT, "the recording has no samples")
            t = np.asarray(rec.t) - rec.t[0]
            return TaughtPath(t=t, T_base_tcp=np.stack(rec.T), q=np.stack(rec.q))

    # ------------------------------------------------------------------ close

    def close(self) -> None:
        """Stop any motion and recording, leave freedrive, stop the control script and
        disconnect both interfaces. Idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                self.stop()
            except Exception:
                log.exception("stop at close failed")
            rec = self._recording
            if rec is not None:
                rec.stop_event.set()
            if self._freedrive:
                try:
                    self._c("endTeachMode")
                except _RTDEFailure as exc:
                    log.error("endTeachMode at close: %s", exc)
                self._freedrive = False
            self._closed = True
            threads = [m.thread for m in self._motions.values() if m.thread is not None]
            if rec is not None and rec.thread is not None:
                threads.append(rec.thread)
        for th in threads:
            th.join(2.0)
        with self._lock:
            try:
                self._c("stopScript")
            except _RTDEFailure as exc:
                log.debug("stopScript at close: %s", exc)
            self._disconnect_quietly()

    def __enter__(self) -> URArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
