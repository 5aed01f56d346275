"""What behaviours use to reach the robot: the client interfaces (typing Protocols).

Every driver implementation (simulated, real, or a test fake) satisfies the same
Protocol, and so does the zenoh client that reaches a served driver over the bus.
Frames and units: joints in radians, times in seconds, ``T_base_tcp`` in the arm-base
frame, ``T_map_mobile`` in the map frame, metres.

Errors: a request that the driver refuses or cannot carry out raises
``DriverError(code, message)``; a request that gets no reply in time raises
``DriverError("TIMEOUT", ...)``; a driver whose liveliness token is gone reports
``is_alive() == False`` and its requests raise ``DriverError("DRIVER_LOST", ...)``.

``TeachableArmClient`` extends ``ArmClient`` additively (controller IK, linear moves,
freedrive, path recording) for real arms such as drivers.ur; code that needs only an
``ArmClient`` is unaffected.

The zenoh implementations (``ZenohArmClient``, ``ZenohCameraClient``, ``ZenohBaseClient``,
``connect_clients``) are at the end of this module; zenoh is imported only when one is made.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from mmpa_bt.path import TaughtPath
from mmpa_bt.rgbd import RGBDFrame


class DriverError(Exception):
    """A driver refused or failed a request. ``code`` is a reason code (mmpa_bt.reasons)."""

    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class MotionState(str, Enum):
    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    STOPPED = "stopped"   # stopped or cancelled on request


@dataclass
class MotionStatus:
    """Status of an asynchronous arm motion or base navigation."""

    id: str
    state: MotionState
    progress: float = 0.0                 # 0..1
    error_code: str | None = None         # set when state is FAILED
    error_message: str | None = None

    @property
    def done(self) -> bool:
        return self.state != MotionState.RUNNING


@dataclass
class ArmState:
    """Arm state: joints (rad), TCP pose in the arm-base frame, whether a motion runs."""

    q: np.ndarray
    T_base_tcp: np.ndarray
    moving: bool
    stamp: float = 0.0
    extra: dict = field(default_factory=dict)


@runtime_checkable
class ArmClient(Protocol):
    def is_alive(self) -> bool: ...
    def get_state(self) -> ArmState: ...
    def move_joints(self, q_waypoints: np.ndarray, t_s: np.ndarray) -> str:
        """Start a joint-space motion through (N, 6) waypoints (rad) reached at times
        ``t_s`` (N,) seconds from the start (t_s[0] >= 0, strictly increasing; the
        first waypoint may differ from the current joints only if t_s[0] > 0).
        Returns a motion id at once; raises DriverError when refused."""
        ...
    def motion_status(self, motion_id: str) -> MotionStatus: ...
    def stop(self) -> None:
        """Stop any motion now (idempotent)."""
        ...


@runtime_checkable
class TeachableArmClient(ArmClient, Protocol):
    """An arm that also solves IK on its controller, moves linearly, and supports teaching
    by hand (freedrive and path recording). Additive: every ArmClient user works with it;
    served over the bus, a driver without these methods replies ``NOT_SUPPORTED``."""

    def ik(self, T_base_tcp: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        """Joints (6,) rad reaching the flange pose ``T_base_tcp`` nearest ``q_seed``, or
        None when unreachable (or outside the joint / safety limits)."""
        ...
    def move_linear(self, T_base_tcp_waypoints: np.ndarray, speed: float, acc: float, blend: float) -> str:
        """Start a straight-line TCP path through (N, 4, 4) poses at ``speed`` m/s,
        ``acc`` m/s^2, blend radius ``blend`` m at interior waypoints; returns a motion id
        (same status/stop as move_joints)."""
        ...
    def set_freedrive(self, on: bool) -> None:
        """Freedrive (hand guiding, UR teach mode) on or off."""
        ...
    def start_recording(self, rate_hz: float | None = None) -> None:
        """Start recording the arm at ``rate_hz`` (None: the driver's configured rate)."""
        ...
    def stop_recording(self) -> TaughtPath:
        """Stop recording: ``TaughtPath`` with ``t`` (s from the first sample),
        ``T_base_tcp`` (N, 4, 4) and ``q`` (N, 6)."""
        ...


@runtime_checkable
class CameraClient(Protocol):
    def is_alive(self) -> bool: ...
    def capture(self) -> RGBDFrame:
        """One RGB-D frame (may be empty: all depth 0). Raises DriverError on fault."""
        ...


@runtime_checkable
class BaseClient(Protocol):
    def is_alive(self) -> bool: ...
    def navigate(self, T_map_mobile: np.ndarray) -> str:
        """Start navigating to a goal pose of the mobile base in the map; returns an id."""
        ...
    def navigation_status(self, nav_id: str) -> MotionStatus: ...
    def cancel(self, nav_id: str) -> None: ...
    def get_pose(self) -> np.ndarray:
        """Current (localised) ``T_map_mobile``."""
        ...


# --------------------------------------------------------------------------------------
# Zenoh clients: the Protocols above, reached over the bus (drivers.serve on the far side).
# zenoh and the protocol module are imported lazily so that importing the Protocols stays
# light (the CLI's validate path).

class _ZenohDriverClient:
    """Common part: requests to ``mmpa/<robot>/<driver>/<method>`` guarded by the driver's
    liveliness token. Not alive -> ``DriverError("DRIVER_LOST")``; a TIMEOUT while the
    token disappeared is reported as DRIVER_LOST too."""

    driver: str = ""

    def __init__(self, session, robot_id: str, timeout_s: float = 5.0):
        from drivers import bus, protocol

        self._bus = bus
        self._protocol = protocol
        self._session = session
        self.robot_id = robot_id
        self.timeout_s = float(timeout_s)
        self.alive_key = protocol.alive_key(robot_id, self.driver)
        self._watcher = bus.LivelinessWatcher(session, self.alive_key)

    def is_alive(self) -> bool:
        return self._watcher.alive

    def wait_alive(self, timeout_s: float) -> bool:
        """Block until the driver's token is present (True) or ``timeout_s`` passes."""
        return self._watcher.wait_alive(timeout_s)

    def _key(self, method: str) -> str:
        return self._protocol.key(self.robot_id, self.driver, method)

    def _lost(self) -> DriverError:
        return DriverError("DRIVER_LOST", f"{self.driver} driver of robot {self.robot_id!r} is not "
                                          f"alive (no liveliness token at {self.alive_key})")

    def _call(self, method: str, fields: dict | None = None, binary: bool = False):
        if not self._watcher.alive:
            raise self._lost()
        call = self._bus.request_bytes if binary else self._bus.request
        try:
            return call(self._session, self._key(method), fields, self.timeout_s)
        except DriverError as exc:
            if exc.code == "TIMEOUT" and not self._watcher.alive:
                raise self._lost() from exc
            raise

    def _decode(self, fn, reply):
        """Decode reply fields; a malformed reply raises DriverError("BAD_REPLY")."""
        try:
            return fn(reply)
        except self._protocol.ProtocolError as exc:
            raise DriverError("BAD_REPLY", f"{self.driver} reply: {exc}") from None

    def close(self) -> None:
        """Stop watching the driver's token (the session stays open)."""
        self._watcher.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ZenohArmClient(_ZenohDriverClient):
    """``TeachableArmClient`` over the bus (the teaching methods raise
    ``DriverError("NOT_SUPPORTED")`` when the served arm lacks them)."""

    driver = "arm"

    def get_state(self) -> ArmState:
        return self._decode(self._protocol.arm_state_from_msg, self._call("state"))

    def move_joints(self, q_waypoints: np.ndarray, t_s: np.ndarray) -> str:
        try:
            fields = self._protocol.move_joints_request(q_waypoints, t_s)
        except self._protocol.ProtocolError as exc:
            raise DriverError("BAD_REQUEST", f"move_joints: {exc}") from None
        reply = self._call("move_joints", fields)
        return self._decode(lambda r: self._protocol.get_str(r, "motion_id"), reply)

    def motion_status(self, motion_id: str) -> MotionStatus:
        reply = self._call("motion_status", {"motion_id": motion_id})
        return self._decode(lambda r: self._protocol.motion_status_from_msg(r.get("status")), reply)

    def stop(self) -> None:
        self._call("stop")

    def _request(self, method: str, make, *args):
        try:
            return make(*args)
        except self._protocol.ProtocolError as exc:
            raise DriverError("BAD_REQUEST", f"{method}: {exc}") from None

    def ik(self, T_base_tcp: np.ndarray, q_seed: np.ndarray) -> np.ndarray | None:
        fields = self._request("ik", self._protocol.ik_request, T_base_tcp, q_seed)
        return self._decode(self._protocol.ik_from_reply, self._call("ik", fields))

    def move_linear(self, T_base_tcp_waypoints: np.ndarray, speed: float, acc: float, blend: float) -> str:
        fields = self._request("move_linear", self._protocol.move_linear_request, T_base_tcp_waypoints,
                               speed, acc, blend)
        reply = self._call("move_linear", fields)
        return self._decode(lambda r: self._protocol.get_str(r, "motion_id"), reply)

    def set_freedrive(self, on: bool) -> None:
        if not isinstance(on, bool):
            raise DriverError("BAD_REQUEST", f"set_freedrive: on must be true or false, got {on!r}")
        self._call("set_freedrive", {"on": on})

    def start_recording(self, rate_hz: float | None = None) -> None:
        fields = self._request("start_recording", self._protocol.start_recording_request, rate_hz)
        self._call("start_recording", fields)

    def stop_recording(self) -> TaughtPath:
        return self._decode(self._protocol.taught_path_from_msg, self._call("stop_recording"))


class ZenohCameraClient(_ZenohDriverClient):
    """``CameraClient`` over the bus (binary RGB-D frame, drivers.protocol.encode_rgbd)."""

    driver = "camera"

    def capture(self) -> RGBDFrame:
        data = self._call("capture", binary=True)
        try:
            return self._protocol.decode_rgbd(data)
        except ValueError as exc:
            raise DriverError("BAD_REPLY", f"camera capture: {exc}") from None


class ZenohBaseClient(_ZenohDriverClient):
    """``BaseClient`` over the bus."""

    driver = "base"

    def navigate(self, T_map_mobile: np.ndarray) -> str:
        try:
            fields = self._protocol.navigate_request(T_map_mobile)
        except self._protocol.ProtocolError as exc:
            raise DriverError("BAD_REQUEST", f"navigate: {exc}") from None
        reply = self._call("navigate", fields)
        return self._decode(lambda r: self._protocol.get_str(r, "nav_id"), reply)

    def navigation_status(self, nav_id: str) -> MotionStatus:
        reply = self._call("navigation_status", {"nav_id": nav_id})
        return self._decode(lambda r: self._protocol.motion_status_from_msg(r.get("status")), reply)

    def cancel(self, nav_id: str) -> None:
        self._call("cancel", {"nav_id": nav_id})

    def get_pose(self) -> np.ndarray:
        return self._decode(self._protocol.pose_from_msg, self._call("pose"))


@dataclass
class Clients:
    """The zenoh clients of one robot; ``close()`` stops their liveliness watches."""

    arm: ZenohArmClient
    camera: ZenohCameraClient
    base: ZenohBaseClient

    def all_alive(self) -> bool:
        return self.arm.is_alive() and self.camera.is_alive() and self.base.is_alive()

    def wait_alive(self, timeout_s: float) -> list[str]:
        """Wait (shared deadline) for every driver's token; returns the drivers still missing."""
        import time

        deadline = time.monotonic() + timeout_s
        missing = []
        for c in (self.arm, self.camera, self.base):
            if not c.wait_alive(max(0.0, deadline - time.monotonic())):
                missing.append(c.driver)
        return missing

    def close(self) -> None:
        for c in (self.arm, self.camera, self.base):
            c.close()

    def __enter__(self) -> Clients:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def connect_clients(session, robot_id: str, timeout_s: float = 5.0) -> Clients:
    """Zenoh clients for the arm, camera and base of ``robot_id`` (request timeout
    ``timeout_s``). They do not wait for the drivers: see ``Clients.wait_alive``."""
    return Clients(arm=ZenohArmClient(session, robot_id, timeout_s),
                   camera=ZenohCameraClient(session, robot_id, timeout_s),
                   base=ZenohBaseClient(session, robot_id, timeout_s))
