"""NavigateToPose action messages in CDR: the bytes rosbags writes for our action types
equal CDR written by hand from the ROS 2 definitions (encapsulation header, alignment,
strings, UUIDs), round trips, and garbage is refused."""

from __future__ import annotations

import struct
import uuid

import numpy as np
import pytest

from drivers.nav2.messages import CDR_LE_HEADER, CdrError, Feedback, Nav2Messages
from mmpa_bt.geometry import T_from_xyzrpy, xyz_quat_from_T

GOAL_ID = uuid.UUID("12345678-9abc-def0-1234-56789abcdef0").bytes


def cdr_string(s: str) -> bytes:
    raw = s.encode() + b"\x00"
    return struct.pack("<I", len(raw)) + raw


def pad(buf: bytes, align: int) -> bytes:
    """Pad ``buf`` (which includes the 4-byte header) so the body offset is aligned."""
    body = len(buf) - 4
    return buf + b"\x00" * ((-body) % align)


@pytest.fixture(scope="module")
def jazzy() -> Nav2Messages:
    return Nav2Messages("jazzy")


@pytest.fixture(scope="module")
def humble() -> Nav2Messages:
    return Nav2Messages("humble")


def test_send_goal_request_bytes(jazzy):
    T = T_from_xyzrpy([1.5, -2.0, 0.0, 0.0, 0.0, 90.0])
    data = jazzy.send_goal_request(GOAL_ID, T, "map", 3.25, "bt.xml")
    xyz, q = xyz_quat_from_T(T)
    b = CDR_LE_HEADER + GOAL_ID                               # unique_identifier_msgs/UUID: uint8[16]
    b += struct.pack("<iI", 3, 250_000_000) + cdr_string("map")   # header: stamp, frame_id
    b = pad(b, 8) + struct.pack("<3d", *xyz) + struct.pack("<4d", *q)   # Pose: float64s
    b += cdr_string("bt.xml")                                 # behavior_tree
    assert data == b
    goal_id, T2, frame, bt = jazzy.parse_send_goal_request(data)
    assert goal_id == GOAL_ID and np.allclose(T2, T, atol=1e-12) and frame == "map" and bt == "bt.xml"


def test_send_goal_response_bytes(jazzy):
    data = jazzy.send_goal_response(True, 1.5)
    assert data == CDR_LE_HEADER + b"\x01\x00\x00\x00" + struct.pack("<iI", 1, 500_000_000)
    assert jazzy.parse_send_goal_response(data) is True
    assert jazzy.parse_send_goal_response(CDR_LE_HEADER + b"\x00\x00\x00\x00" + bytes(8)) is False


def test_get_result_response_bytes_jazzy_and_humble(jazzy, humble):
    data = jazzy.get_result_response(6, 913, "no path")
    assert data == CDR_LE_HEADER + b"\x06\x00" + struct.pack("<H", 913) + cdr_string("no path")
    r = jazzy.parse_get_result_response(data)
    assert (r.status, r.error_code, r.error_msg, r.status_name) == (6, 913, "no path", "ABORTED")
    # Humble: int8 status + std_msgs/Empty (one uint8 placeholder)
    assert humble.get_result_response(4) == CDR_LE_HEADER + b"\x04\x00"
    r = humble.parse_get_result_response(CDR_LE_HEADER + b"\x05\x00")
    assert (r.status, r.error_code) == (5, None)


def test_get_result_request_and_cancel_bytes(jazzy):
    assert jazzy.get_result_request(GOAL_ID) == CDR_LE_HEADER + GOAL_ID
    # CancelGoal request: GoalInfo(goal_id UUID, stamp Time 0) -> cancel this goal
    assert jazzy.cancel_request(GOAL_ID) == CDR_LE_HEADER + GOAL_ID + struct.pack("<iI", 0, 0)
    # response: int8 return_code, GoalInfo[] goals_canceling (uint32 length at offset 4)
    data = jazzy.cancel_response(0, [GOAL_ID])
    assert data == CDR_LE_HEADER + b"\x00\x00\x00\x00" + struct.pack("<I", 1) + GOAL_ID + struct.pack("<iI", 0, 0)
    assert jazzy.parse_cancel_response(data) == (0, [GOAL_ID])
    assert jazzy.parse_cancel_response(CDR_LE_HEADER + b"\x01\x00\x00\x00" + struct.pack("<I", 0)) == (1, [])


def test_feedback_message_bytes(jazzy):
    T = T_from_xyzrpy([0.25, 0.5, 0.0, 0.0, 0.0, 0.0])
    fb = Feedback(goal_id=GOAL_ID, frame_id="map", T_current=T, navigation_time_s=2.5,
                  estimated_time_remaining_s=4.0, number_of_recoveries=2, distance_remaining_m=1.75)
    data = jazzy.feedback_message(fb, stamp_s=10.0)
    xyz, q = xyz_quat_from_T(T)
    b = CDR_LE_HEADER + GOAL_ID + struct.pack("<iI", 10, 0) + cdr_string("map")
    b = pad(b, 8) + struct.pack("<7d", *xyz, *q)
    b += struct.pack("<iI", 2, 500_000_000) + struct.pack("<iI", 4, 0)     # navigation_time, eta
    b += struct.pack("<h", 2)                                              # number_of_recoveries
    b = pad(b, 4) + struct.pack("<f", 1.75)                                # distance_remaining
    assert data == b
    back = jazzy.parse_feedback_message(data)
    assert back.goal_id == GOAL_ID and back.distance_remaining_m == 1.75 and back.number_of_recoveries == 2
    assert back.navigation_time_s == 2.5 and np.allclose(back.T_current, T)


def test_status_array_pose_and_tf_round_trip(jazzy):
    other = uuid.uuid4().bytes
    assert jazzy.parse_status_array(jazzy.status_array([(GOAL_ID, 2), (other, 4)])) == [(GOAL_ID, 2), (other, 4)]
    T = T_from_xyzrpy([3.0, 4.0, 0.0, 0.0, 0.0, -30.0])
    frame, stamp, T2 = jazzy.parse_pose_with_covariance_stamped(jazzy.pose_with_covariance_stamped(T, "map", 7.5))
    assert frame == "map" and stamp == 7.5 and np.allclose(T2, T)
    (parent, child, T3), = jazzy.parse_tf_message(jazzy.tf_message([("/map", "odom", T)], 1.0))
    assert (parent, child) == ("map", "odom") and np.allclose(T3, T)


def test_garbage_is_refused(jazzy):
    with pytest.raises(CdrError, match="without a CDR encapsulation header"):
        jazzy.parse_send_goal_response(b"\x01")
    with pytest.raises(CdrError, match="cannot decode"):
        jazzy.parse_feedback_message(CDR_LE_HEADER + b"\x01\x02")
    zero_quat = CDR_LE_HEADER + bytes(8) + cdr_string("map")
    zero_quat = pad(zero_quat, 8) + bytes(7 * 8) + bytes(36 * 8)
    with pytest.raises(CdrError, match="quaternion"):
        jazzy.parse_pose_with_covariance_stamped(zero_quat)


def test_error_code_names_come_from_the_result_definition(jazzy, humble):
    assert jazzy.error_code_names[913] == "NO_VALID_PATH" and jazzy.error_code_names[0] == "NONE"
    assert jazzy.describe_error(901) == "error_code 901 (FAILED_TO_LOAD_BEHAVIOR_TREE)"
    assert jazzy.describe_error(4242) == "error_code 4242"
    assert humble.error_code_names == {} and "Humble" in humble.describe_error(None)
    with pytest.raises(ValueError, match="distro 'iron'"):
        Nav2Messages("iron")  # type: ignore[arg-type]
