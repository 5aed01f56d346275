"""ROS 2 messages of the Nav2 ``NavigateToPose`` action, in CDR, via rosbags' typestore.

The message types are the ROS 2 definitions: geometry_msgs, action_msgs,
unique_identifier_msgs, tf2_msgs and builtin_interfaces from rosbags' store of the
distro; the action's own types (which the store lacks) are built here from the text of
``nav2_msgs/action/NavigateToPose.action`` and ``action_msgs/srv/CancelGoal.srv`` the way
rosidl expands an action:

=================================== ==================================================
NavigateToPose_SendGoal_Request     unique_identifier_msgs/UUID goal_id, Goal goal
NavigateToPose_SendGoal_Response    bool accepted, builtin_interfaces/Time stamp
NavigateToPose_GetResult_Request    unique_identifier_msgs/UUID goal_id
NavigateToPose_GetResult_Response   int8 status, Result result
NavigateToPose_FeedbackMessage      unique_identifier_msgs/UUID goal_id, Feedback feedback
CancelGoal_Request / _Response      action_msgs/GoalInfo goal_info / int8 return_code,
                                    action_msgs/GoalInfo[] goals_canceling
=================================== ==================================================

Distros: ``jazzy`` (the Result is ``uint16 error_code, string error_msg``, with the error
code constants of nav2_msgs) and ``humble`` (the Result is ``std_msgs/Empty result``:
no error code). Serialisation is CDR little-endian with the 4-byte encapsulation
header ``00 01 00 00`` (what ROS 2 puts on the wire and the zenoh bridges carry).

Poses: ``T_map_mobile`` (4x4, metres) <-> geometry_msgs/Pose (position, quaternion xyzw).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from mmpa_bt.errors import DriverFault
from mmpa_bt.geometry import T_from_xyz_quat, xyz_quat_from_T

Distro = Literal["jazzy", "humble"]

CDR_LE_HEADER = b"\x00\x01\x00\x00"

# action_msgs/msg/GoalStatus
STATUS_UNKNOWN, STATUS_ACCEPTED, STATUS_EXECUTING, STATUS_CANCELING = 0, 1, 2, 3
STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
STATUS_NAMES = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED",
                5: "CANCELED", 6: "ABORTED"}
TERMINAL_STATUSES = frozenset({STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED})

# action_msgs/srv/CancelGoal return codes
CANCEL_ERROR_NONE, CANCEL_ERROR_REJECTED, CANCEL_ERROR_UNKNOWN_GOAL_ID, CANCEL_ERROR_GOAL_TERMINATED = 0, 1, 2, 3
CANCEL_NAMES = {0: "ERROR_NONE", 1: "ERROR_REJECTED", 2: "ERROR_UNKNOWN_GOAL_ID", 3: "ERROR_GOAL_TERMINATED"}

_GOAL = "geometry_msgs/PoseStamped pose\nstring behavior_tree\n"
_RESULT = {
    # nav2_msgs/action/NavigateToPose.action, result part (Jazzy and later)
    "jazzy": ("uint16 NONE=0\nuint16 FAILED_TO_LOAD_BEHAVIOR_TREE=901\nuint16 TF_ERROR=902\n"
              "uint16 POSE_NOT_AVAILABLE=912\nuint16 NO_VALID_PATH=913\nuint16 UNKNOWN=999\n"
              "uint16 error_code\nstring error_msg\n"),
    # Humble: the result is empty
    "humble": "std_msgs/Empty result\n",
}
_FEEDBACK = ("geometry_msgs/PoseStamped current_pose\nbuiltin_interfaces/Duration navigation_time\n"
             "builtin_interfaces/Duration estimated_time_remaining\nint16 number_of_recoveries\n"
             "float32 distance_remaining\n")
_CANCEL_REQUEST = "action_msgs/GoalInfo goal_info\n"
_CANCEL_RESPONSE = ("int8 ERROR_NONE=0\nint8 ERROR_REJECTED=1\nint8 ERROR_UNKNOWN_GOAL_ID=2\n"
                    "int8 ERROR_GOAL_TERMINATED=3\nint8 return_code\naction_msgs/GoalInfo[] goals_canceling\n")

_A = "nav2_msgs/action/NavigateToPose"


class CdrError(DriverFault, ValueError):
    """Bytes that are not a valid CDR message of the expected type."""


@dataclass(frozen=True)
class Feedback:
    """NavigateToPose feedback of one goal (``goal_id`` 16 bytes; pose in ``frame_id``)."""

    goal_id: bytes
    frame_id: str
    T_current: np.ndarray
    navigation_time_s: float
    estimated_time_remaining_s: float
    number_of_recoveries: int
    distance_remaining_m: float


@dataclass(frozen=True)
class GoalResult:
    """GetResult response: status (action_msgs/GoalStatus) and, in Jazzy, the Nav2 error."""

    status: int
    error_code: int | None
    error_msg: str

    @property
    def status_name(self) -> str:
        return STATUS_NAMES.get(self.status, str(self.status))


class Nav2Messages:
    """Encoders/decoders of the NavigateToPose action messages for one distro."""

    def __init__(self, distro: Distro = "jazzy"):
        if distro not in _RESULT:
            raise ValueError(f"distro {distro!r}: expected one of {', '.join(_RESULT)}")
        self.distro = distro
        self.store, self.names = _typestore(distro)
        self.error_code_names: dict[int, str] = {}
        if distro != "humble":
            cls = self.store.types[self.names["result"]]
            self.error_code_names = {int(v): k for k, v in vars(cls).items()
                                     if k.isupper() and isinstance(v, int)}

    # ------------------------------------------------------------ primitives

    def _t(self, key: str) -> Any:
        return self.store.types[self.names.get(key, key)]

    def serialize(self, msg: Any, key: str) -> bytes:
        return bytes(self.store.serialize_cdr(msg, self.names.get(key, key), little_endian=True))

    def deserialize(self, data: bytes, key: str) -> Any:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise CdrError(f"{key}: {len(data)} bytes without a CDR encapsulation header")
        try:
            return self.store.deserialize_cdr(data, self.names.get(key, key))
        except Exception as exc:   # rosbags raises several kinds on truncated / garbage input
            raise CdrError(f"{key}: cannot decode {len(data)} bytes: {exc}") from None

    def uuid(self, goal_id: bytes) -> Any:
        if len(goal_id) != 16:
            raise ValueError(f"goal_id must be 16 bytes, got {len(goal_id)}")
        return self._t("unique_identifier_msgs/msg/UUID")(uuid=np.frombuffer(bytes(goal_id), dtype=np.uint8).copy())

    def time(self, stamp_s: float) -> Any:
        sec = int(np.floor(stamp_s))
        return self._t("builtin_interfaces/msg/Time")(sec=sec, nanosec=int(round((stamp_s - sec) * 1e9)) % 1_000_000_000)

    def duration_s(self, d: Any) -> float:
        return float(d.sec) + float(d.nanosec) * 1e-9

    def duration(self, seconds: float) -> Any:
        sec = int(np.floor(seconds))
        return self._t("builtin_interfaces/msg/Duration")(sec=sec, nanosec=int(round((seconds - sec) * 1e9)) % 1_000_000_000)

    def pose(self, T: np.ndarray) -> Any:
        xyz, q = xyz_quat_from_T(np.asarray(T, dtype=float))
        P, Q = self._t("geometry_msgs/msg/Point"), self._t("geometry_msgs/msg/Quaternion")
        return self._t("geometry_msgs/msg/Pose")(position=P(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                                                 orientation=Q(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                               w=float(q[3])))

    @staticmethod
    def T_from_pose(pose: Any) -> np.ndarray:
        p, o = pose.position, pose.orientation
        q = np.array([o.x, o.y, o.z, o.w], dtype=float)
        n = float(np.linalg.norm(q))
        if not np.isfinite(n) or n < 1e-9:
            raise CdrError("pose orientation is not a valid quaternion")
        return T_from_xyz_quat([p.x, p.y, p.z], q / n)

    def pose_stamped(self, T: np.ndarray, frame_id: str, stamp_s: float) -> Any:
        H = self._t("std_msgs/msg/Header")
        return self._t("geometry_msgs/msg/PoseStamped")(header=H(stamp=self.time(stamp_s), frame_id=frame_id),
                                                        pose=self.pose(T))

    def goal_info(self, goal_id: bytes, stamp_s: float = 0.0) -> Any:
        return self._t("action_msgs/msg/GoalInfo")(goal_id=self.uuid(goal_id), stamp=self.time(stamp_s))

    # ----------------------------------------------------------- send_goal

    def send_goal_request(self, goal_id: bytes, T_map_mobile: np.ndarray, frame_id: str, stamp_s: float,
                          behavior_tree: str = "") -> bytes:
        goal = self._t("goal")(pose=self.pose_stamped(T_map_mobile, frame_id, stamp_s), behavior_tree=behavior_tree)
        return self.serialize(self._t("send_goal_request")(goal_id=self.uuid(goal_id), goal=goal), "send_goal_request")

    def parse_send_goal_request(self, data: bytes) -> tuple[bytes, np.ndarray, str, str]:
        """``(goal_id, T_map_mobile, frame_id, behavior_tree)``."""
        m = self.deserialize(data, "send_goal_request")
        return (bytes(m.goal_id.uuid), self.T_from_pose(m.goal.pose.pose), m.goal.pose.header.frame_id,
                m.goal.behavior_tree)

    def send_goal_response(self, accepted: bool, stamp_s: float) -> bytes:
        return self.serialize(self._t("send_goal_response")(accepted=bool(accepted), stamp=self.time(stamp_s)),
                              "send_goal_response")

    def parse_send_goal_response(self, data: bytes) -> bool:
        return bool(self.deserialize(data, "send_goal_response").accepted)

    # ---------------------------------------------------------- get_result

    def get_result_request(self, goal_id: bytes) -> bytes:
        return self.serialize(self._t("get_result_request")(goal_id=self.uuid(goal_id)), "get_result_request")

    def parse_get_result_request(self, data: bytes) -> bytes:
        return bytes(self.deserialize(data, "get_result_request").goal_id.uuid)

    def get_result_response(self, status: int, error_code: int = 0, error_msg: str = "") -> bytes:
        if self.distro == "humble":
            result = self._t("result")(result=self._t("std_msgs/msg/Empty")(structure_needs_at_least_one_member=0))
        else:
            result = self._t("result")(error_code=int(error_code), error_msg=error_msg)
        return self.serialize(self._t("get_result_response")(status=int(status), result=result), "get_result_response")

    def parse_get_result_response(self, data: bytes) -> GoalResult:
        m = self.deserialize(data, "get_result_response")
        if self.distro == "humble":
            return GoalResult(status=int(m.status), error_code=None, error_msg="")
        return GoalResult(status=int(m.status), error_code=int(m.result.error_code), error_msg=str(m.result.error_msg))

    # --------------------------------------------------------- cancel_goal

    def cancel_request(self, goal_id: bytes) -> bytes:
        return self.serialize(self._t("cancel_request")(goal_info=self.goal_info(goal_id)), "cancel_request")

    def parse_cancel_request(self, data: bytes) -> bytes:
        return bytes(self.deserialize(data, "cancel_request").goal_info.goal_id.uuid)

    def cancel_response(self, return_code: int, goals_canceling: list[bytes]) -> bytes:
        infos = [self.goal_info(g) for g in goals_canceling]
        return self.serialize(self._t("cancel_response")(return_code=int(return_code), goals_canceling=infos),
                              "cancel_response")

    def parse_cancel_response(self, data: bytes) -> tuple[int, list[bytes]]:
        m = self.deserialize(data, "cancel_response")
        return int(m.return_code), [bytes(g.goal_id.uuid) for g in m.goals_canceling]

    # ------------------------------------------------------ feedback/status

    def feedback_message(self, fb: Feedback, stamp_s: float = 0.0) -> bytes:
        feedback = self._t("feedback")(
            current_pose=self.pose_stamped(fb.T_current, fb.frame_id, stamp_s),
            navigation_time=self.duration(fb.navigation_time_s),
            estimated_time_remaining=self.duration(fb.estimated_time_remaining_s),
            number_of_recoveries=int(fb.number_of_recoveries), distance_remaining=float(fb.distance_remaining_m))
        return self.serialize(self._t("feedback_message")(goal_id=self.uuid(fb.goal_id), feedback=feedback),
                              "feedback_message")

    def parse_feedback_message(self, data: bytes) -> Feedback:
        m = self.deserialize(data, "feedback_message")
        f = m.feedback
        return Feedback(goal_id=bytes(m.goal_id.uuid), frame_id=f.current_pose.header.frame_id,
                        T_current=self.T_from_pose(f.current_pose.pose),
                        navigation_time_s=self.duration_s(f.navigation_time),
                        estimated_time_remaining_s=self.duration_s(f.estimated_time_remaining),
                        number_of_recoveries=int(f.number_of_recoveries),
                        distance_remaining_m=float(f.distance_remaining))

    def status_array(self, statuses: list[tuple[bytes, int]]) -> bytes:
        GS = self._t("action_msgs/msg/GoalStatus")
        arr = self._t("action_msgs/msg/GoalStatusArray")(
            status_list=[GS(goal_info=self.goal_info(g), status=int(s)) for g, s in statuses])
        return self.serialize(arr, "action_msgs/msg/GoalStatusArray")

    def parse_status_array(self, data: bytes) -> list[tuple[bytes, int]]:
        m = self.deserialize(data, "action_msgs/msg/GoalStatusArray")
        return [(bytes(s.goal_info.goal_id.uuid), int(s.status)) for s in m.status_list]

    # ---------------------------------------------------------------- pose

    def pose_with_covariance_stamped(self, T: np.ndarray, frame_id: str, stamp_s: float) -> bytes:
        H = self._t("std_msgs/msg/Header")
        pwc = self._t("geometry_msgs/msg/PoseWithCovariance")(pose=self.pose(T), covariance=np.zeros(36))
        msg = self._t("geometry_msgs/msg/PoseWithCovarianceStamped")(
            header=H(stamp=self.time(stamp_s), frame_id=frame_id), pose=pwc)
        return self.serialize(msg, "geometry_msgs/msg/PoseWithCovarianceStamped")

    def parse_pose_with_covariance_stamped(self, data: bytes) -> tuple[str, float, np.ndarray]:
        """``(frame_id, stamp_s, T_frame_robot)``."""
        m = self.deserialize(data, "geometry_msgs/msg/PoseWithCovarianceStamped")
        stamp = float(m.header.stamp.sec) + float(m.header.stamp.nanosec) * 1e-9
        return m.header.frame_id, stamp, self.T_from_pose(m.pose.pose)

    def tf_message(self, transforms: list[tuple[str, str, np.ndarray]], stamp_s: float) -> bytes:
        """``tf2_msgs/TFMessage`` of ``(parent, child, T_parent_child)``."""
        H = self._t("std_msgs/msg/Header")
        V, Q = self._t("geometry_msgs/msg/Vector3"), self._t("geometry_msgs/msg/Quaternion")
        items = []
        for parent, child, T in transforms:
            xyz, q = xyz_quat_from_T(np.asarray(T, dtype=float))
            tr = self._t("geometry_msgs/msg/Transform")(translation=V(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                                                        rotation=Q(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                                   w=float(q[3])))
            items.append(self._t("geometry_msgs/msg/TransformStamped")(
                header=H(stamp=self.time(stamp_s), frame_id=parent), child_frame_id=child, transform=tr))
        return self.serialize(self._t("tf2_msgs/msg/TFMessage")(transforms=items), "tf2_msgs/msg/TFMessage")

    def parse_tf_message(self, data: bytes) -> list[tuple[str, str, np.ndarray]]:
        m = self.deserialize(data, "tf2_msgs/msg/TFMessage")
        out = []
        for ts in m.transforms:
            t, r = ts.transform.translation, ts.transform.rotation
            q = np.array([r.x, r.y, r.z, r.w], dtype=float)
            n = float(np.linalg.norm(q))
            if not np.isfinite(n) or n < 1e-9:
                raise CdrError(f"tf {ts.header.frame_id}->{ts.child_frame_id}: invalid quaternion")
            out.append((ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/"),
                        T_from_xyz_quat([t.x, t.y, t.z], q / n)))
        return out

    def describe_error(self, code: int | None) -> str:
        if code is None:
            return "no error code (Humble results are empty)" if self.distro == "humble" else "no error code"
        name = self.error_code_names.get(code)
        return f"error_code {code}" + (f" ({name})" if name else "")


@functools.lru_cache(maxsize=4)
def _typestore(distro: Distro) -> tuple[Any, dict[str, str]]:
    """rosbags typestore of the distro with the NavigateToPose action types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE if distro == "humble" else Stores.ROS2_JAZZY)
    names: dict[str, str] = {}
    pending: dict[str, Any] = {}

    def define(key: str, text: str, name: str) -> None:
        types = get_types_from_msg(text, name)
        (registered,) = types.keys()   # rosbags may normalise the name (e.g. .../srv/msg/...)
        names[key] = registered
        pending.update(types)

    define("goal", _GOAL, f"{_A}_Goal")
    define("result", _RESULT[distro], f"{_A}_Result")
    define("feedback", _FEEDBACK, f"{_A}_Feedback")
    define("send_goal_request", f"unique_identifier_msgs/UUID goal_id\n{names['goal']} goal\n",
           f"{_A}_SendGoal_Request")
    define("send_goal_response", "bool accepted\nbuiltin_interfaces/Time stamp\n", f"{_A}_SendGoal_Response")
    define("get_result_request", "unique_identifier_msgs/UUID goal_id\n", f"{_A}_GetResult_Request")
    define("get_result_response", f"int8 status\n{names['result']} result\n", f"{_A}_GetResult_Response")
    define("feedback_message", f"unique_identifier_msgs/UUID goal_id\n{names['feedback']} feedback\n",
           f"{_A}_FeedbackMessage")
    define("cancel_request", _CANCEL_REQUEST, "action_msgs/srv/CancelGoal_Request")
    define("cancel_response", _CANCEL_RESPONSE, "action_msgs/srv/CancelGoal_Response")
    store.register(pending)
    return store, names
