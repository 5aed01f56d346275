"""drivers.bus.messages: the TeachableArmClient messages (ik, move_linear, set_freedrive,
start_recording, stop_recording) round-trip and reject malformed fields."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.bus import messages as protocol
from drivers.bus.messages import ProtocolError
from mmpa_bt.kinematics import UR5E
from mmpa_bt.path import TaughtPath
from mmpa_bt.reasons import ErrorCode


def _wire(fields: dict) -> dict:
    return protocol.decode_request(protocol.encode_request(fields))


def test_ik_messages_round_trip():
    T = UR5E.fk(np.array([0.1, -1.2, 1.3, -1.5, -1.5, 0.2]))
    T_back, seed = protocol.parse_ik_request(_wire(protocol.ik_request(T, np.arange(6.0))))
    np.testing.assert_allclose(T_back, T)
    np.testing.assert_allclose(seed, np.arange(6.0))
    assert protocol.ik_from_reply(_wire(protocol.ik_reply(None))) is None
    np.testing.assert_allclose(protocol.ik_from_reply(_wire(protocol.ik_reply(np.ones(6)))), np.ones(6))
    with pytest.raises(ProtocolError, match="q_seed"):
        protocol.ik_request(T, np.ones(5))
    with pytest.raises(ProtocolError, match="'q'"):
        protocol.ik_from_reply({})


def test_move_linear_messages():
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, :3, 3] = [0.1, 0, 0]
    T_back, speed, acc, blend = protocol.parse_move_linear_request(_wire(protocol.move_linear_request(T, 0.2, 1.0, 0.01)))
    np.testing.assert_allclose(T_back, T)
    assert (speed, acc, blend) == (0.2, 1.0, 0.01)
    bad = T.copy()
    bad[1, 3, 3] = 2.0
    with pytest.raises(ProtocolError, match=r"'T_base_tcp_waypoints'\[1\]: not a rigid"):
        protocol.move_linear_request(bad, 0.2, 1.0, 0.0)
    with pytest.raises(ProtocolError, match="blend"):
        protocol.parse_move_linear_request({"T_base_tcp_waypoints": T.tolist(), "speed": 0.2, "acc": 1.0})


def test_freedrive_and_recording_messages():
    assert protocol.parse_freedrive_request({"on": True}) == (True,)
    with pytest.raises(ProtocolError):
        protocol.parse_freedrive_request({"on": "yes"})
    assert protocol.parse_start_recording_request(_wire(protocol.start_recording_request(None))) == (None,)
    assert protocol.parse_start_recording_request({}) == (None,)
    assert protocol.parse_start_recording_request({"rate_hz": 25}) == (25.0,)
    with pytest.raises(ProtocolError, match="> 0"):
        protocol.start_recording_request(0.0)


def test_recorded_path_messages():
    q = np.array([[0.0, -1.5, 1.5, -1.5, -1.5, 0.0], [0.1, -1.5, 1.5, -1.5, -1.5, 0.0]])
    path = TaughtPath(t=[0.0, 0.05], T_base_tcp=np.stack([UR5E.fk(x) for x in q]), q=q)
    back = protocol.taught_path_from_msg(_wire(protocol.taught_path_to_msg(path)))
    assert isinstance(back, TaughtPath)
    np.testing.assert_allclose(back.t, path.t)
    np.testing.assert_allclose(back.T_base_tcp, path.T_base_tcp)
    np.testing.assert_allclose(back.q, path.q)
    msg = protocol.taught_path_to_msg(path)
    msg["t"] = [0.05, 0.0]
    with pytest.raises(ProtocolError, match="increase strictly"):
        protocol.taught_path_from_msg(msg)
    ragged = type("Recorded", (), {"t": [0.0], "T_base_tcp": path.T_base_tcp, "q": q})()
    with pytest.raises(ProtocolError, match="1 times, 2 poses"):
        protocol.taught_path_to_msg(ragged)
    with pytest.raises(ProtocolError, match="recorded path"):
        protocol.taught_path_to_msg(object())


def test_arm_methods_list_the_teachable_ones():
    assert set(protocol.METHODS["arm"]) >= {"state", "move_joints", "motion_status", "stop", "ik", "move_linear",
                                            "set_freedrive", "start_recording", "stop_recording"}
    assert ErrorCode.NOT_SUPPORTED == "NOT_SUPPORTED"
