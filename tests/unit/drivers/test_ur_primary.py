"""drivers.ur.primary: the kinematics-info package of the UR primary interface, parsed from bytes
and read over TCP from a fake controller (tests/fakes/fake_ur_primary.py): a good package, corrupt
ones (lengths, types, non-finite values, truncation), refused and silent connections."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from drivers.ur.primary import (
    KINEMATICS_INFO_BYTES,
    MAX_PACKAGE_BYTES,
    KinematicsInfoError,
    PrimaryConnectionError,
    PrimaryProtocolError,
    parse_robot_state,
    read_kinematics_info,
    split_package,
)
from mmpa_bt.kinematics import UR5E_DH, CalibratedDH
from tests.fakes.fake_ur_primary import (
    FakeURPrimary,
    kinematics_info_sub,
    other_sub,
    refused_port,
    robot_message,
    robot_state,
)

DH = CalibratedDH(theta=(1e-5, -1.437, 2.025, -0.588, 4e-5, 8e-6), d=(0.1625, 574.24, -507.36, -66.77, 0.0997, 0.0996),
                  a=(2.8e-4, -0.0567, -0.3265, 1.5e-5, 2.2e-7, 0.0), alpha=UR5E_DH.alpha)


def body(message: bytes) -> bytes:
    kind, b = split_package(message)
    assert kind == 16
    return b


def test_good_package_is_parsed_field_by_field() -> None:
    msg = robot_state(other_sub(0), kinematics_info_sub(DH, checksum=(1, 2, 3, 4, 5, 4294967295), status=7),
                      other_sub(8, b"\x01" * 13))
    info = parse_robot_state(body(msg))
    assert info is not None
    assert info.dh_theta == DH.theta and info.dh_a == DH.a and info.dh_d == DH.d and info.dh_alpha == DH.alpha
    assert info.checksum == (1, 2, 3, 4, 5, 4294967295) and info.calibration_status == 7
    assert len(info.fingerprint()) == 12 and info.as_dict()["dh_d"] == list(DH.d)
    assert KINEMATICS_INFO_BYTES == 225


def test_a_message_without_kinematics_info_gives_none() -> None:
    assert parse_robot_state(body(robot_state(other_sub(0), other_sub(3)))) is None


@pytest.mark.parametrize("sub, match", [
    (kinematics_info_sub(DH, pad=b"\x00"), "226 bytes, expected 225"),          # a longer (newer?) package
    (kinematics_info_sub(DH, length=224)[:-1], "224 bytes, expected 225"),      # one byte short, header says so
    (kinematics_info_sub(DH, length=9), "9 bytes, expected 225"),               # header length too small
], ids=["too long", "too short", "header length wrong"])
def test_kinematics_info_of_the_wrong_length_is_refused(sub: bytes, match: str) -> None:
    with pytest.raises(PrimaryProtocolError, match=match):
        parse_robot_state(body(robot_state(sub)))


def test_sub_package_running_past_its_message_is_truncation() -> None:
    good = robot_state(kinematics_info_sub(DH))
    truncated = good[5:5 + 100]                       # the message body cut inside the kinematics info
    with pytest.raises(PrimaryProtocolError, match="says 225 bytes; 100 remain"):
        parse_robot_state(truncated)


@pytest.mark.parametrize("length", [0, 4])
def test_sub_package_length_below_its_header_is_refused(length: int) -> None:
    with pytest.raises(PrimaryProtocolError, match=f"says {length} bytes"):
        parse_robot_state(struct.pack(">IB", length, 0) + b"\x00" * 20)


@pytest.mark.parametrize("field, index, value", [("dh_d", 1, float("nan")), ("dh_theta", 0, float("inf")),
                                                 ("dh_a", 2, 1e6), ("dh_alpha", 3, 20.0)])
def test_non_finite_or_absurd_values_are_refused(field: str, index: int, value: float) -> None:
    names = {"dh_theta": "theta", "dh_d": "d", "dh_a": "a", "dh_alpha": "alpha"}
    values = {n: list(getattr(DH, n)) for n in ("theta", "d", "a", "alpha")}
    values[names[field]][index] = value
    bad = CalibratedDH.__new__(CalibratedDH)       # bypass the model's own check: the wire may carry anything
    for n, v in values.items():
        object.__setattr__(bad, n, tuple(v))
    with pytest.raises(KinematicsInfoError, match=rf"{field}\[{index}\]"):
        parse_robot_state(body(robot_state(kinematics_info_sub(bad))))


def test_two_kinematics_infos_in_one_message_are_refused() -> None:
    with pytest.raises(KinematicsInfoError, match="second kinematics info"):
        parse_robot_state(body(robot_state(kinematics_info_sub(DH), kinematics_info_sub(DH))))


def test_package_length_field_must_match() -> None:
    with pytest.raises(PrimaryProtocolError, match="header says 999 bytes"):
        split_package(robot_state(kinematics_info_sub(DH), length=999))
    with pytest.raises(PrimaryProtocolError, match="shorter than its 5-byte header"):
        split_package(b"\x00\x00")


# ------------------------------------------------------------------ over TCP


def test_reads_the_kinematics_info_after_other_packages() -> None:
    chunks = [robot_message(), robot_state(other_sub(0)), robot_state(other_sub(0), kinematics_info_sub(DH))]
    with FakeURPrimary(chunks) as server:
        info = read_kinematics_info(server.host, server.port, timeout_s=5.0)
    assert info.dh_d == DH.d and server.connections == 1


def test_a_package_split_across_tcp_segments_is_reassembled() -> None:
    msg = robot_state(kinematics_info_sub(DH))
    with FakeURPrimary([msg[:3], msg[3:50], msg[50:]]) as server:
        assert read_kinematics_info(server.host, server.port, 5.0).dh_theta == DH.theta


@pytest.mark.parametrize("length", [-1, 3, MAX_PACKAGE_BYTES + 1])
def test_bad_package_length_on_the_wire_is_a_protocol_error(length: int) -> None:
    with FakeURPrimary([struct.pack(">iB", length, 16) + b"\x00" * 64]) as server:
        with pytest.raises(PrimaryProtocolError, match=f"says {length} bytes"):
            read_kinematics_info(server.host, server.port, 5.0)


def test_corrupt_kinematics_info_on_the_wire_names_the_interface() -> None:
    with FakeURPrimary([robot_state(kinematics_info_sub(DH, pad=b"\x00\x00"))]) as server:
        with pytest.raises(KinematicsInfoError, match=rf"127\.0\.0\.1:{server.port}: .*227 bytes"):
            read_kinematics_info(server.host, server.port, 5.0)


def test_stream_closed_inside_a_package_is_a_connection_error() -> None:
    msg = robot_state(kinematics_info_sub(DH))
    with FakeURPrimary([msg[:120]], close_after=True) as server:
        with pytest.raises(PrimaryConnectionError, match="closed the connection before sending kinematics info"):
            read_kinematics_info(server.host, server.port, 5.0)


def test_no_kinematics_info_within_the_timeout() -> None:
    with FakeURPrimary([robot_state(other_sub(0)), robot_message(), robot_state(kinematics_info_sub(DH))[:40]]) as server:
        t0 = time.monotonic()
        with pytest.raises(PrimaryConnectionError, match="no kinematics info within 0.5 s"):
            read_kinematics_info(server.host, server.port, timeout_s=0.5)
        assert time.monotonic() - t0 < 2.5


def test_connection_refused_is_named() -> None:
    port = refused_port()
    with pytest.raises(PrimaryConnectionError, match=rf"127\.0\.0\.1:{port}: cannot connect"):
        read_kinematics_info("127.0.0.1", port, 2.0)


def test_values_survive_the_round_trip_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    dh = CalibratedDH(theta=tuple(rng.normal(0, 1, 6)), d=tuple(rng.normal(0, 100, 6)), a=tuple(rng.normal(0, 1, 6)),
                      alpha=tuple(rng.normal(0, 1, 6)))
    with FakeURPrimary([robot_state(kinematics_info_sub(dh))]) as server:
        info = read_kinematics_info(server.host, server.port, 5.0)
    assert (info.dh_theta, info.dh_d, info.dh_a, info.dh_alpha) == (dh.theta, dh.d, dh.a, dh.alpha)
