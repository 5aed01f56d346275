"""Fakes of ur_rtde's RTDEControlInterface and RTDEReceiveInterface (ur-rtde 1.6.5).

Both talk to one :class:`FakeURController` (the robot): same method names, argument
order and return conventions as ur_rtde (``bool`` from commands, ``None`` from stopJ /
stopL, an empty list from a failed getInverseKinematics, an ``AsyncOperationStatus``-like
object with the real bit layout from getAsyncOperationProgressEx, lists for vectors).
Every call through either interface is logged in ``controller.calls`` as
``(interface, method, args)`` (with its time and calling thread in ``call_times`` /
``call_threads``) so a test can assert that no motion command was sent.

Fault injection (all thread-safe):

- ``controller.returns[name] = value``: the method returns ``value`` (e.g. False) and does nothing;
  ``controller.raises[name] = exc``: the method raises ``exc`` (ur_rtde raises RuntimeError);
- ``controller.holds[name] = threading.Event()``: a call of ``name`` waits until the event is set
  before anything reaches the controller (a stalled driver thread); ``controller.delays[name] = s``:
  the call takes ``s`` seconds more (a slow controller answer, e.g. isJointsWithinSafetyLimits);
- ``protective_stop()`` / ``emergency_stop()``: the arm halts, safety mode changes;
- ``drop_connection()``: both interfaces report ``isConnected() == False``, the data freeze,
  commands return False until each interface's ``reconnect()`` (``controller.reconnect_ok``
  decides; the control interface's reconnect re-uploads the control script, as ur_rtde's does);
- ``freeze_timestamp()``: the receive timestamp stops advancing (connection stays up);
- ``set_mode(robot_mode=..., safety_mode=..., program_running=...)``.

Kinematics: ``controller.kin`` is the robot's TRUE model (default nominal UR5E; pass a
``CalibratedURKinematics`` for a calibrated arm): getActualTCPPose, getForwardKinematics(q,
tcp_offset) and getInverseKinematics answer from it. ``controller.fk_model`` (default: ``kin``)
answers getForwardKinematics alone, so a test can make the controller's FK disagree with the
model the driver read. Payload: setPayload(mass, cog) / getPayload / getPayloadCog
(``controller.payload_kg``, ``controller.payload_cog_m``).

The controller's RTDE watchdog (what ur_rtde's ``setWatchdog(f)`` installs: the control script
runs ``rtde_set_watchdog("input_int_register_0", f, "stop")``): while armed, every command packet
of the control interface is an input update of input_int_register_0 and feeds it (ur_rtde writes
the command number there in every recipe, kickWatchdog's too); when no packet arrives for
``1 / f`` s the controller halts the arm and stops the control script, which removes the
watchdog; commands then fail until ``reuploadScript()`` or the control interface's
``reconnect()``. Evaluated lazily at every call (and by ``check_watchdog()``), at the time it
fired. Recorded: ``watchdog_armings`` (time, f), ``watchdog_feeds``, ``watchdog_trips`` (times).
``kickWatchdog()`` is emulated as ur_rtde 1.6.5 does it: command 99 is sent as a "continuous"
command (no clear command follows) but the control script treats 99 as a regular command and
reports "done with command"; the NEXT command's wait for "ready" times out (ur_rtde: 3 s, here at
once), ur_rtde sends a clear command and that command returns False without being sent.
Command packets are the methods that go through ``_command``; local reads of ur_rtde
(isConnected, isProgramRunning, getRobotStatus, getAsyncOperationProgress(Ex)) send nothing.

Motion model (real time, ``time.monotonic``): servoJ puts the arm at the target at once
(joint speed from the last two targets); moveL paths move the flange along straight lines
at the requested speed (joints by nominal IK), with progress = the waypoint being executed;
stopJ / stopL / servoStop halt the arm where it is.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from drivers.ur.poses import T_from_ur_pose, ur_pose_from_T
from mmpa_bt.kinematics import UR5E

#: commands that make the arm move (none may be sent after a failed check)
MOTION_COMMANDS = frozenset({"moveJ", "moveL", "movePath", "moveJ_IK", "moveL_FK", "servoJ", "servoL", "servoC",
                             "speedJ", "speedL", "jogStart", "moveUntilContact", "forceMode"})
STOP_COMMANDS = frozenset({"stopJ", "stopL", "servoStop", "speedStop"})
#: ur_rtde 1.6.5's step time of an e-Series controller (getStepTime, s)
STEP_TIME_S = 0.002

ROBOT_MODE_RUNNING = 7
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
SAFETY_MODE_ROBOT_EMERGENCY_STOP = 7


class FakeAsyncOperationStatus:
    """rtde_control.AsyncOperationStatus: bit 15 running, bits 0-14 progress,
    bits 16-23 change count, bits 24-30 operation id."""

    def __init__(self, value: int):
        self._value = int(value) & 0xFFFFFFFF

    def value(self) -> int:
        return self._value

    def isAsyncOperationRunning(self) -> bool:
        return bool(self._value & 0x8000)

    def operationId(self) -> int:
        return (self._value >> 24) & 0x7F

    def changeCount(self) -> int:
        return (self._value >> 16) & 0xFF

    def progress(self) -> int:
        return (self._value & 0x7FFF) if self.isAsyncOperationRunning() else -1

    def equals(self, other: FakeAsyncOperationStatus) -> bool:
        return self._value == other.value()


class _LinearPath:
    def __init__(self, t0: float, points: np.ndarray, rotations: list[np.ndarray], speeds: np.ndarray):
        self.t0 = t0
        self.points = points            # (N+1, 3) start + waypoints
        self.rotations = rotations      # N+1 rotation matrices
        self.seg_len = np.linalg.norm(np.diff(points, axis=0), axis=1)
        self.seg_t = np.where(self.seg_len > 0, self.seg_len / speeds, 0.0)
        self.cum_t = np.concatenate([[0.0], np.cumsum(self.seg_t)])
        self.halted_at: float | None = None

    def at(self, now: float) -> tuple[np.ndarray, int, bool]:
        """(T_base_tcp, segment index, finished)."""
        end = now if self.halted_at is None else min(now, self.halted_at)
        tau = end - self.t0
        if tau >= self.cum_t[-1]:
            T = np.eye(4)
            T[:3, :3] = self.rotations[-1]
            T[:3, 3] = self.points[-1]
            return T, len(self.seg_t) - 1, True
        k = int(np.searchsorted(self.cum_t, tau, side="right") - 1)
        k = max(0, min(k, len(self.seg_t) - 1))
        s = 0.0 if self.seg_t[k] == 0 else (tau - self.cum_t[k]) / self.seg_t[k]
        T = np.eye(4)
        T[:3, :3] = self.rotations[k + 1] if s > 0.5 else self.rotations[k]
        T[:3, 3] = self.points[k] + s * (self.points[k + 1] - self.points[k])
        return T, k, False


class FakeURController:
    """The simulated UR controller shared by a FakeRTDEControl and a FakeRTDEReceive."""

    def __init__(self, q: np.ndarray | None = None, kinematics=UR5E):
        self.kin = kinematics
        self.fk_model = None               # getForwardKinematics' model when not None (else kin)
        self.payload_kg = 0.0
        self.payload_cog_m = [0.0, 0.0, 0.0]
        self.lock = threading.RLock()
        self.calls: list[tuple[str, str, tuple]] = []
        self.call_times: list[float] = []         # time.monotonic() of each entry of calls
        self.call_threads: list[str] = []         # the calling thread's name, likewise
        self.returns: dict[str, Any] = {}
        self.raises: dict[str, BaseException] = {}
        self.q = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]) if q is None else np.asarray(q, float).copy()
        self.qd = np.zeros(6)
        self.tcp_offset = [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]    # the pendant's TCP until setTcp
        self.robot_mode = ROBOT_MODE_RUNNING
        self.safety_mode = SAFETY_MODE_NORMAL
        self.protective_stopped = False
        self.emergency_stopped = False
        self.program_running = True
        self.teach_mode = False
        self.connected = True
        self.reconnect_ok = True
        self.refuse_connections = False
        self.reconnects = 0
        self._t_origin = time.monotonic()
        self._ts_offset = 1000.0
        self._frozen_ts: float | None = None
        self._last_servo: tuple[float, np.ndarray] | None = None
        self._path: _LinearPath | None = None
        self._op_id = 0
        self._op_changes = 0
        self.unsafe_joint_check = None     # callable(q) -> bool: isJointsWithinSafetyLimits answer
        self.unsafe_pose_check = None      # callable(pose) -> bool
        self.holds: dict[str, threading.Event] = {}
        self.delays: dict[str, float] = {}
        self.interfaces: list[_FakeInterface] = []
        # the RTDE watchdog on input_int_register_0 (see the module docstring)
        self.watchdog_min_frequency: float | None = None     # armed while not None
        self.watchdog_armings: list[tuple[float, float]] = []
        self.watchdog_feeds = 0
        self.watchdog_trips: list[float] = []
        self.script_uploads = 0
        self._last_feed = 0.0
        self._kick_pending = False          # kickWatchdog() left the script "done with command"

    # ------------------------------------------------------------ bookkeeping
    def log(self, iface: str, name: str, args: tuple) -> Any:
        """Record a call (after any hold); returns the injected outcome marker or None."""
        hold = self.holds.get(name)
        if hold is not None:
            hold.wait()
        with self.lock:
            self._check_watchdog(time.monotonic())
            self.calls.append((iface, name, args))
            self.call_times.append(time.monotonic())
            self.call_threads.append(threading.current_thread().name)
            exc = self.raises.get(name)
            out = ("override", self.returns[name]) if name in self.returns else None
        delay = self.delays.get(name, 0.0)
        if delay > 0:
            time.sleep(delay)
        if exc is not None:
            raise exc
        return out

    def call_names(self, iface: str | None = None) -> list[str]:
        with self.lock:
            return [n for i, n, _ in self.calls if iface is None or i == iface]

    def motion_calls(self) -> list[tuple[str, str, tuple]]:
        with self.lock:
            return [c for c in self.calls if c[1] in MOTION_COMMANDS]

    def stop_calls(self) -> list[str]:
        with self.lock:
            return [c[1] for c in self.calls if c[1] in STOP_COMMANDS]

    def clear_calls(self) -> None:
        with self.lock:
            self.calls.clear()
            self.call_times.clear()
            self.call_threads.clear()

    def timed_calls(self, name: str) -> list[tuple[float, str, tuple]]:
        """``(time, thread name, args)`` of every call of ``name``, oldest first."""
        with self.lock:
            return [(t, th, a) for (_i, n, a), t, th in zip(self.calls, self.call_times, self.call_threads)
                    if n == name]

    def calls_of(self, name: str) -> list[tuple]:
        """The arguments of every call of ``name``, oldest first."""
        with self.lock:
            return [a for _i, n, a in self.calls if n == name]

    # ------------------------------------------------------------ RTDE watchdog
    def arm_watchdog(self, min_frequency: float) -> None:
        """The control script ran rtde_set_watchdog("input_int_register_0", min_frequency, "stop")."""
        if not min_frequency > 0:
            raise ValueError(f"rtde_set_watchdog min_frequency {min_frequency!r}: only > 0 is documented")
        with self.lock:
            now = time.monotonic()
            self.watchdog_min_frequency = float(min_frequency)
            self.watchdog_armings.append((now, float(min_frequency)))
            self._last_feed = now

    def feed_watchdog(self) -> None:
        """An RTDE input package with input_int_register_0 reached the controller."""
        with self.lock:
            now = time.monotonic()
            self._check_watchdog(now)
            if self.watchdog_min_frequency is not None:
                self._last_feed = now
                self.watchdog_feeds += 1

    def check_watchdog(self) -> bool:
        """Evaluate the watchdog now; True when it has ever stopped the control script."""
        with self.lock:
            self._check_watchdog(time.monotonic())
            return bool(self.watchdog_trips)

    @property
    def watchdog_armed(self) -> bool:
        with self.lock:
            self._check_watchdog(time.monotonic())
            return self.watchdog_min_frequency is not None

    def last_feed_age(self) -> float:
        """Seconds since the watchdog's last input update."""
        with self.lock:
            return time.monotonic() - self._last_feed

    def _check_watchdog(self, now: float) -> None:
        f = self.watchdog_min_frequency
        if f is None or now - self._last_feed <= 1.0 / f:
            return
        t_fire = self._last_feed + 1.0 / f
        self.watchdog_min_frequency = None          # watchdogs are removed when the program stops
        self.watchdog_trips.append(t_fire)
        if self._path is not None and self._path.halted_at is None:
            self._path.halted_at = t_fire           # the arm halted when it fired, not when it is looked at
        self.halt()
        self.program_running = False

    def stop_script(self) -> None:
        """The control script ended (stopScript, or the watchdog): no more commands, no watchdog."""
        with self.lock:
            self.halt()
            self.program_running = False
            self.watchdog_min_frequency = None

    def start_script(self) -> None:
        """ur_rtde (re)uploaded its control script: running, ready for commands, no watchdog."""
        with self.lock:
            self.program_running = True
            self.watchdog_min_frequency = None
            self._kick_pending = False
            self.script_uploads += 1

    # --------------------------------------------------------------- state
    def timestamp(self) -> float:
        with self.lock:
            if self._frozen_ts is not None:
                return self._frozen_ts
            return self._ts_offset + (time.monotonic() - self._t_origin)

    def freeze_timestamp(self) -> None:
        with self.lock:
            self._frozen_ts = self.timestamp()

    def unfreeze_timestamp(self) -> None:
        with self.lock:
            self._frozen_ts = None

    def _update(self) -> None:
        """Advance the linear-path motion to now (called with the lock held)."""
        self._check_watchdog(time.monotonic())
        p = self._path
        if p is not None:
            T, _k, done = p.at(time.monotonic())
            q = self.kin.ik_nearest(T, self.q)
            if q is not None:
                self.q = q
            if done or p.halted_at is not None:
                self._path = None
                self._op_changes += 1
        if self._last_servo is not None and time.monotonic() - self._last_servo[0] > 0.05:
            self.qd = np.zeros(6)

    def current_q(self) -> np.ndarray:
        with self.lock:
            self._update()
            return self.q.copy()

    def halt(self) -> None:
        with self.lock:
            self._update()
            if self._path is not None:
                self._path.halted_at = time.monotonic()
                self._update()
            self.qd = np.zeros(6)
            self._last_servo = None

    def protective_stop(self) -> None:
        with self.lock:
            self.halt()
            self.protective_stopped = True
            self.safety_mode = SAFETY_MODE_PROTECTIVE_STOP

    def emergency_stop(self) -> None:
        with self.lock:
            self.halt()
            self.emergency_stopped = True
            self.safety_mode = SAFETY_MODE_ROBOT_EMERGENCY_STOP

    def drop_connection(self) -> None:
        with self.lock:
            self.halt()             # the controller stops the arm when its script loses the client
            self.freeze_timestamp()
            self.connected = False
            for iface in self.interfaces:
                iface.linked = False   # each interface is down until its own reconnect()

    def set_mode(self, robot_mode: int | None = None, safety_mode: int | None = None,
                 program_running: bool | None = None) -> None:
        with self.lock:
            if robot_mode is not None:
                self.robot_mode = robot_mode
            if safety_mode is not None:
                self.safety_mode = safety_mode
            if program_running is not None:
                self.program_running = program_running

    def tcp_pose(self) -> list[float]:
        with self.lock:
            self._update()
            return ur_pose_from_T(self.kin.fk(self.q))

    def op_status(self) -> int:
        with self.lock:
            self._update()
            value = (self._op_id & 0x7F) << 24 | (self._op_changes & 0xFF) << 16
            if self._path is not None:
                _T, k, _done = self._path.at(time.monotonic())
                value |= 0x8000 | (k & 0x7FFF)
            return value

    def start_linear_path(self, rows: list[list[float]]) -> None:
        with self.lock:
            self._update()
            T_now = self.kin.fk(self.q)
            Ts = [T_from_ur_pose(r[:6]) for r in rows]
            pts = np.vstack([T_now[:3, 3]] + [T[:3, 3] for T in Ts])
            rots = [T_now[:3, :3]] + [T[:3, :3] for T in Ts]
            speeds = np.array([float(r[6]) for r in rows])
            self._op_id += 1
            self._op_changes += 1
            self._path = _LinearPath(time.monotonic(), pts, rots, speeds)

    def servo_to(self, q: np.ndarray) -> None:
        with self.lock:
            now = time.monotonic()
            if self._last_servo is not None and now > self._last_servo[0]:
                self.qd = (q - self.q) / (now - self._last_servo[0])
            self.q = q.copy()
            self._last_servo = (now, q.copy())


class _FakeInterface:
    iface = ""

    def __init__(self, controller: FakeURController, hostname: str, frequency: float = -1.0):
        self.c = controller
        self.hostname = hostname
        self.frequency = frequency
        self.linked = True
        self._disconnected_by_user = False
        controller.log(self.iface, "__init__", (hostname, frequency))
        if controller.refuse_connections:
            raise RuntimeError(f"Failed to connect to the robot at {hostname} (fake)")
        controller.interfaces.append(self)

    def _enter(self, name: str, *args: Any) -> tuple[bool, Any]:
        out = self.c.log(self.iface, name, args)
        if out is not None:
            return True, out[1]
        return False, None

    def _up(self) -> bool:
        return self.c.connected and self.linked and not self._disconnected_by_user

    def isConnected(self) -> bool:
        hit, v = self._enter("isConnected")
        return v if hit else self._up()

    def reconnect(self) -> bool:
        hit, v = self._enter("reconnect")
        if hit:
            return v
        with self.c.lock:
            if not self.c.reconnect_ok:
                return False
            self.c.connected = True
            self.linked = True
            self._disconnected_by_user = False
            self.c.reconnects += 1
            self.c.unfreeze_timestamp()
            return True

    def disconnect(self) -> None:
        self._enter("disconnect")
        self._disconnected_by_user = True


class FakeRTDEControl(_FakeInterface):
    """rtde_control.RTDEControlInterface over a FakeURController."""

    iface = "control"

    def _command(self, name: str, *args: Any) -> tuple[bool, Any]:
        """Common prologue of a command packet: ``(True, value)`` when the call ends here (an
        injected outcome; False when the interface is down, the control script is not running
        or, after kickWatchdog(), ur_rtde's wait for "ready" times out), else ``(False, None)``.
        Every packet that reaches the controller feeds its watchdog."""
        hit, v = self._enter(name, *args)
        if not self._up():
            return True, (v if hit else False)
        c = self.c
        with c.lock:
            c.feed_watchdog()
            if hit:
                return True, v
            if c._kick_pending:          # ur_rtde 1.6.5: the ready-wait times out, a clear command is sent
                c._kick_pending = False
                return True, False
            if not c.program_running:   # ur_rtde: runtime state STOPPED -> sendCommand returns False
                return True, False
        return False, None

    def _void(self, name: str, *args: Any) -> tuple[bool, Any]:
        """Prologue of a command ur_rtde declares void (stopJ, stopL): None unless injected."""
        hit, v = self._enter(name, *args)
        if hit:
            if self._up():
                self.c.feed_watchdog()
            return True, v
        if not self._up():
            return True, None
        with self.c.lock:
            self.c.feed_watchdog()
            if self.c._kick_pending:
                self.c._kick_pending = False
                return True, None
            if not self.c.program_running:
                return True, None
        return False, None

    def reconnect(self) -> bool:
        """ur_rtde's RTDEControlInterface.reconnect() also (re)uploads its control script."""
        ok = super().reconnect()
        if ok is True:
            self.c.start_script()
        return ok

    def isProgramRunning(self) -> bool:
        hit, v = self._enter("isProgramRunning")
        return v if hit else bool(self.c.program_running and self._up())

    def getRobotStatus(self) -> int:
        hit, v = self._enter("getRobotStatus")
        return v if hit else (1 | (2 if self.c.program_running else 0))

    def setWatchdog(self, min_frequency: float = 10.0) -> bool:
        hit, v = self._command("setWatchdog", min_frequency)
        if hit:
            return v
        self.c.arm_watchdog(min_frequency)
        return True

    def kickWatchdog(self) -> bool:
        hit, v = self._command("kickWatchdog")
        if hit:
            return v
        self.c._kick_pending = True     # the script answers "done with command" to command 99
        return True

    def getStepTime(self) -> float:
        hit, v = self._command("getStepTime")
        if hit:
            return v if v is not False else 0.0   # ur_rtde returns 0 when the command failed
        return STEP_TIME_S

    def reuploadScript(self) -> bool:
        hit, v = self._enter("reuploadScript")
        if hit:
            return v
        if not self._up():
            return False
        if not self.c.program_running:      # ur_rtde: only when no script is running
            self.c.start_script()
        return True

    def setTcp(self, tcp_offset: list[float]) -> bool:
        hit, v = self._command("setTcp", list(tcp_offset))
        if hit:
            return v
        self.c.tcp_offset = [float(x) for x in tcp_offset]
        return True

    def getTCPOffset(self) -> list[float]:
        hit, v = self._command("getTCPOffset")
        if hit:
            return v if v is not False else []
        return list(self.c.tcp_offset)

    def servoJ(self, q: list[float], speed: float, acceleration: float, time_s: float, lookahead_time: float,
               gain: float) -> bool:
        hit, v = self._command("servoJ", list(q), speed, acceleration, time_s, lookahead_time, gain)
        if hit:
            return v
        c = self.c
        with c.lock:
            if c.protective_stopped or c.emergency_stopped or c.teach_mode or not c.program_running:
                return False
            c.servo_to(np.asarray(q, dtype=float))
        return True

    def servoStop(self, a: float = 10.0) -> bool:
        hit, v = self._command("servoStop", a)
        if hit:
            return v
        self.c.halt()
        return True

    def moveJ(self, *args: Any, **kwargs: Any) -> bool:
        hit, v = self._command("moveJ", *args, *kwargs.values())
        if hit:
            return v
        first = args[0] if args else kwargs.get("path", kwargs.get("q"))
        target = first[-1][:6] if first and isinstance(first[0], (list, tuple)) else first
        with self.c.lock:
            self.c.q = np.asarray(target, dtype=float).copy()
        return True

    def moveL(self, *args: Any, **kwargs: Any) -> bool:
        """moveL(path, asynchronous=False) or moveL(pose, speed=0.25, acceleration=1.2, asynchronous=False)."""
        hit, v = self._command("moveL", *args, *kwargs.values())
        if hit:
            return v
        first = args[0] if args else kwargs.get("path", kwargs.get("pose"))
        if first and isinstance(first[0], (list, tuple)):
            rows = [list(map(float, r)) for r in first]
        else:
            speed = args[1] if len(args) > 1 else kwargs.get("speed", 0.25)
            acc = args[2] if len(args) > 2 else kwargs.get("acceleration", 1.2)
            rows = [list(map(float, first)) + [speed, acc, 0.0]]
        c = self.c
        with c.lock:
            if c.protective_stopped or c.emergency_stopped or c.teach_mode or not c.program_running:
                return False
            c.start_linear_path(rows)
        return True

    def stopJ(self, a: float = 2.0, asynchronous: bool = False) -> None:
        hit, v = self._void("stopJ", a, asynchronous)
        if hit:
            return v
        self.c.halt()
        return None

    def stopL(self, a: float = 10.0, asynchronous: bool = False) -> None:
        hit, v = self._void("stopL", a, asynchronous)
        if hit:
            return v
        self.c.halt()
        return None

    def stopScript(self) -> None:
        hit, _ = self._void("stopScript")
        if not hit:
            self.c.stop_script()

    def teachMode(self) -> bool:
        hit, v = self._command("teachMode")
        if hit:
            return v
        with self.c.lock:
            if self.c.protective_stopped or self.c.emergency_stopped:
                return False
            self.c.teach_mode = True
        return True

    def endTeachMode(self) -> bool:
        hit, v = self._command("endTeachMode")
        if hit:
            return v
        self.c.teach_mode = False
        return True

    def getAsyncOperationProgress(self) -> int:
        hit, v = self._enter("getAsyncOperationProgress")
        return v if hit else FakeAsyncOperationStatus(self.c.op_status()).progress()

    def getAsyncOperationProgressEx(self) -> FakeAsyncOperationStatus:
        hit, v = self._enter("getAsyncOperationProgressEx")
        return v if hit else FakeAsyncOperationStatus(self.c.op_status())

    def getInverseKinematicsHasSolution(self, x: list[float], qnear: list[float] = [],  # noqa: B006 (ur_rtde's signature)
                                        max_position_error: float = 1e-10,
                                        max_orientation_error: float = 1e-10) -> bool:
        hit, v = self._command("getInverseKinematicsHasSolution", list(x), list(qnear))
        if hit:
            return v
        seed = np.asarray(qnear, float) if len(qnear) == 6 else self.c.current_q()
        return self.c.kin.ik_nearest(T_from_ur_pose(x), seed) is not None

    def getInverseKinematics(self, x: list[float], qnear: list[float] = [],  # noqa: B006
                             max_position_error: float = 1e-10, max_orientation_error: float = 1e-10) -> list[float]:
        hit, v = self._command("getInverseKinematics", list(x), list(qnear))
        if hit:
            return v if v is not False else []
        seed = np.asarray(qnear, float) if len(qnear) == 6 else self.c.current_q()
        q = self.c.kin.ik_nearest(T_from_ur_pose(x), seed)
        return [] if q is None else [float(v) for v in q]

    def getForwardKinematics(self, q: list[float] = [], tcp_offset: list[float] = []) -> list[float]:  # noqa: B006
        """ur_rtde: the controller's calibrated FK at ``q`` (current joints when empty) with ``tcp_offset``
        (the active TCP when empty); [] when the command fails."""
        hit, v = self._command("getForwardKinematics", list(q), list(tcp_offset))
        if hit:
            return v if v is not False else []
        c = self.c
        qq = np.asarray(q, float) if len(q) == 6 else c.current_q()
        offset = tcp_offset if len(tcp_offset) == 6 else c.tcp_offset
        model = c.fk_model if c.fk_model is not None else c.kin
        return ur_pose_from_T(model.fk(qq) @ T_from_ur_pose(offset))

    def setPayload(self, mass: float, cog: list[float] = []) -> bool:  # noqa: B006
        hit, v = self._command("setPayload", float(mass), list(cog))
        if hit:
            return v
        with self.c.lock:
            self.c.payload_kg = float(mass)
            if len(cog) == 3:
                self.c.payload_cog_m = [float(x) for x in cog]
        return True

    def isJointsWithinSafetyLimits(self, q: list[float]) -> bool:
        hit, v = self._command("isJointsWithinSafetyLimits", list(q))
        if hit:
            return v
        check = self.c.unsafe_joint_check
        return True if check is None else bool(check(np.asarray(q, float)))

    def isPoseWithinSafetyLimits(self, pose: list[float]) -> bool:
        hit, v = self._command("isPoseWithinSafetyLimits", list(pose))
        if hit:
            return v
        check = self.c.unsafe_pose_check
        if check is not None:
            return bool(check(np.asarray(pose, float)))
        return self.c.kin.ik_nearest(T_from_ur_pose(pose), self.c.current_q()) is not None


class FakeRTDEReceive(_FakeInterface):
    """rtde_receive.RTDEReceiveInterface over a FakeURController (vectors as lists)."""

    iface = "receive"

    def getActualQ(self) -> list[float]:
        hit, v = self._enter("getActualQ")
        return v if hit else [float(x) for x in self.c.current_q()]

    def getActualQd(self) -> list[float]:
        hit, v = self._enter("getActualQd")
        if hit:
            return v
        with self.c.lock:
            self.c._update()
            return [float(x) for x in self.c.qd]

    def getActualTCPPose(self) -> list[float]:
        hit, v = self._enter("getActualTCPPose")
        return v if hit else self.c.tcp_pose()

    def getPayload(self) -> float:
        hit, v = self._enter("getPayload")
        return v if hit else self.c.payload_kg

    def getPayloadCog(self) -> list[float]:
        hit, v = self._enter("getPayloadCog")
        return v if hit else list(self.c.payload_cog_m)

    def getRobotMode(self) -> int:
        hit, v = self._enter("getRobotMode")
        return v if hit else self.c.robot_mode

    def getSafetyMode(self) -> int:
        hit, v = self._enter("getSafetyMode")
        return v if hit else self.c.safety_mode

    def getSafetyStatusBits(self) -> int:
        hit, v = self._enter("getSafetyStatusBits")
        if hit:
            return v
        c = self.c
        bits = (1 if c.safety_mode == SAFETY_MODE_NORMAL else 0) | (4 if c.protective_stopped else 0)
        return bits | (0x80 if c.emergency_stopped else 0)

    def isProtectiveStopped(self) -> bool:
        hit, v = self._enter("isProtectiveStopped")
        return v if hit else self.c.protective_stopped

    def isEmergencyStopped(self) -> bool:
        hit, v = self._enter("isEmergencyStopped")
        return v if hit else self.c.emergency_stopped

    def getTimestamp(self) -> float:
        hit, v = self._enter("getTimestamp")
        return v if hit else self.c.timestamp()

    def getRuntimeState(self) -> int:
        hit, v = self._enter("getRuntimeState")
        return v if hit else (2 if self.c.program_running else 1)

    def getRobotStatus(self) -> int:
        hit, v = self._enter("getRobotStatus")
        return v if hit else (1 | (2 if self.c.program_running else 0))


class FakeRTDE:
    """Factories for URArm: ``URArm(cfg, kin, control_factory=fake.control_factory,
    receive_factory=fake.receive_factory)``; ``fake.control`` / ``fake.receive`` are the
    last interfaces made."""

    def __init__(self, controller: FakeURController | None = None):
        self.controller = controller or FakeURController()
        self.control: FakeRTDEControl | None = None
        self.receive: FakeRTDEReceive | None = None

    def control_factory(self, hostname: str, frequency: float) -> FakeRTDEControl:
        self.control = FakeRTDEControl(self.controller, hostname, frequency)
        return self.control

    def receive_factory(self, hostname: str, frequency: float) -> FakeRTDEReceive:
        self.receive = FakeRTDEReceive(self.controller, hostname, frequency)
        return self.receive
