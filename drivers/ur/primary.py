"""The UR controller's primary / secondary client interface: its robot-state message and the
kinematics-info sub-package, which carries the arm's own calibrated DH parameters.

Written from the layout the Universal Robots client library reads (Universal_Robots_Client_Library:
``primary_parser.h``, ``package_header.h``, ``robot_state/kinematics_info.{h,cpp}``); every number
is big-endian (network order):

- a package: ``int32 length`` (bytes of the whole package, these 5 header bytes included),
  ``uint8 type``; type 16 is a robot-state message, others (20 robot message, 25 program state,
  ...) are skipped whole;
- a robot-state message's body is a sequence of sub-packages, each ``uint32 length`` (header
  included), ``uint8 type``, then its fields; type 5 is kinematics info;
- kinematics info: ``uint32 checksum[6]``, ``float64 dh_theta[6]``, ``dh_a[6]``, ``dh_d[6]``,
  ``dh_alpha[6]``, ``uint32 calibration_status``: 220 bytes of fields, a sub-package length of 225.

The DH values are the calibrated ones (the nominal model plus the controller's correction
deltas): link i is ``Rz(q_i + dh_theta_i) Tz(dh_d_i) Tx(dh_a_i) Rx(dh_alpha_i)`` (metres, radians),
as ur_calibration builds its chain from them. On a calibrated arm the parameters of the parallel
shoulder / elbow / wrist-1 axes may be far from nominal (d2, d3, d4 of hundreds of metres with
theta offsets of about a radian that cancel), so they are checked for being finite and bounded,
not for being near nominal; :mod:`drivers.ur.calibration` checks the model against the controller's
own forward kinematics instead.

Strict (a wrong model must never pass silently): a package longer than :data:`MAX_PACKAGE_BYTES` or
shorter than its header, a sub-package whose length runs past its message or below its header, a
kinematics-info sub-package of another length (a newer controller software that appends fields is
refused, not guessed), two of them in one message, a non-finite or absurd value: each is a
:class:`KinematicsInfoError` / :class:`PrimaryProtocolError` naming the field and offset. A refused
connection, a timeout, or a stream that closes before any kinematics info is a
:class:`PrimaryConnectionError`.
"""

from __future__ import annotations

import hashlib
import math
import socket
import struct
import time
from dataclasses import dataclass

from mmpa_bt.errors import DriverFault

__all__ = [
    "KINEMATICS_INFO_BYTES",
    "KINEMATICS_INFO_TYPE",
    "MAX_PACKAGE_BYTES",
    "PRIMARY_PORT",
    "ROBOT_STATE_TYPE",
    "SECONDARY_PORT",
    "KinematicsInfo",
    "KinematicsInfoError",
    "PrimaryConnectionError",
    "PrimaryInterfaceError",
    "PrimaryProtocolError",
    "parse_kinematics_info",
    "parse_robot_state",
    "read_kinematics_info",
    "split_package",
]

PRIMARY_PORT = 30001
SECONDARY_PORT = 30002
#: package type of a robot-state message; sub-package type of kinematics info
ROBOT_STATE_TYPE = 16
KINEMATICS_INFO_TYPE = 5
_PACKAGE_HEADER = struct.Struct(">iB")
_SUB_HEADER = struct.Struct(">IB")
_KINEMATICS_FIELDS = struct.Struct(">6I24dI")
#: bytes of a kinematics-info sub-package, header included
KINEMATICS_INFO_BYTES = _SUB_HEADER.size + _KINEMATICS_FIELDS.size
#: a robot-state message of an e-Series controller is about 1.5 kB; anything beyond this is corrupt
MAX_PACKAGE_BYTES = 1 << 16
#: a DH length (m) or angle (rad) beyond this is not a robot's (real calibrations reach ~600 m, ~2 rad)
_MAX_LENGTH_M = 1e4
_MAX_ANGLE_RAD = 4 * math.pi


class PrimaryInterfaceError(DriverFault, RuntimeError):
    """The controller's kinematic calibration could not be read."""


class PrimaryConnectionError(PrimaryInterfaceError):
    """The primary interface could not be reached (refused, timed out, closed early)."""


class PrimaryProtocolError(PrimaryInterfaceError, ValueError):
    """The primary interface sent bytes that are not a well-formed package."""


class KinematicsInfoError(PrimaryProtocolError):
    """A kinematics-info sub-package is malformed (length, non-finite or absurd values)."""


@dataclass(frozen=True)
class KinematicsInfo:
    """The calibrated DH of a UR arm as its controller reports it.

    ``dh_theta`` (rad, added to the joint angle), ``dh_a`` (m), ``dh_d`` (m), ``dh_alpha`` (rad): 6 each,
    joint 1 first. ``checksum``: the controller's 6 per-joint calibration checksums;
    ``calibration_status``: as sent (UR does not document its values; reported, never judged)."""

    checksum: tuple[int, ...]
    dh_theta: tuple[float, ...]
    dh_a: tuple[float, ...]
    dh_d: tuple[float, ...]
    dh_alpha: tuple[float, ...]
    calibration_status: int

    def fingerprint(self) -> str:
        """A short hash of the DH values (12 hex digits): tells two calibrations apart."""
        text = ",".join(repr(float(v)) for v in (*self.dh_theta, *self.dh_a, *self.dh_d, *self.dh_alpha))
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def as_dict(self) -> dict[str, object]:
        """JSON-ready: the DH lists, the checksums, the status and the fingerprint."""
        return {"dh_theta": list(self.dh_theta), "dh_a": list(self.dh_a), "dh_d": list(self.dh_d),
                "dh_alpha": list(self.dh_alpha), "checksum": list(self.checksum),
                "calibration_status": self.calibration_status, "fingerprint": self.fingerprint()}


def parse_kinematics_info(sub: bytes, offset: int = 0) -> KinematicsInfo:
    """A whole kinematics-info sub-package (header included) -> :class:`KinematicsInfo`.
    ``offset``: where it starts in its message (for the error text only)."""
    if len(sub) != KINEMATICS_INFO_BYTES:
        raise KinematicsInfoError(f"kinematics info at byte {offset}: {len(sub)} bytes, expected "
                                  f"{KINEMATICS_INFO_BYTES} (5 header + 24 checksum + 192 DH + 4 status)")
    length, kind = _SUB_HEADER.unpack_from(sub, 0)
    if length != KINEMATICS_INFO_BYTES or kind != KINEMATICS_INFO_TYPE:
        raise KinematicsInfoError(f"kinematics info at byte {offset}: header says length {length}, type {kind}; "
                                  f"expected {KINEMATICS_INFO_BYTES}, {KINEMATICS_INFO_TYPE}")
    values = _KINEMATICS_FIELDS.unpack_from(sub, _SUB_HEADER.size)
    checksum, dh, status = values[:6], values[6:30], values[30]
    names = ("dh_theta", "dh_a", "dh_d", "dh_alpha")
    groups = [tuple(float(v) for v in dh[6 * k:6 * k + 6]) for k in range(4)]
    for name, group in zip(names, groups):
        bound = _MAX_ANGLE_RAD if name in ("dh_theta", "dh_alpha") else _MAX_LENGTH_M
        for j, v in enumerate(group):
            if not math.isfinite(v):
                raise KinematicsInfoError(f"kinematics info at byte {offset}: {name}[{j}] is {v} (not finite)")
            if abs(v) > bound:
                raise KinematicsInfoError(f"kinematics info at byte {offset}: {name}[{j}] = {v:g} is beyond "
                                          f"+-{bound:g} {'rad' if bound == _MAX_ANGLE_RAD else 'm'}")
    return KinematicsInfo(checksum=tuple(int(c) for c in checksum), dh_theta=groups[0], dh_a=groups[1],
                          dh_d=groups[2], dh_alpha=groups[3], calibration_status=int(status))


def split_package(package: bytes) -> tuple[int, bytes]:
    """One whole package -> ``(type, body)``; its length field must equal its size."""
    if len(package) < _PACKAGE_HEADER.size:
        raise PrimaryProtocolError(f"package of {len(package)} bytes is shorter than its 5-byte header")
    length, kind = _PACKAGE_HEADER.unpack_from(package, 0)
    if length != len(package):
        raise PrimaryProtocolError(f"package header says {length} bytes, the package has {len(package)}")
    return kind, package[_PACKAGE_HEADER.size:]


def parse_robot_state(body: bytes) -> KinematicsInfo | None:
    """The kinematics info of one robot-state message's body (after the 5-byte package header),
    or None when it carries none. Every sub-package's length is checked; other types are skipped."""
    found: KinematicsInfo | None = None
    pos = 0
    base = _PACKAGE_HEADER.size         # offsets in the error texts count from the package start
    while pos < len(body):
        if len(body) - pos < _SUB_HEADER.size:
            raise PrimaryProtocolError(f"robot state: {len(body) - pos} stray bytes at byte {base + pos} "
                                       f"(a sub-package header needs 5)")
        length, kind = _SUB_HEADER.unpack_from(body, pos)
        if length < _SUB_HEADER.size or length > len(body) - pos:
            raise PrimaryProtocolError(f"robot state: sub-package of type {kind} at byte {base + pos} says {length} "
                                       f"bytes; {len(body) - pos} remain in the message (at least 5 needed)")
        if kind == KINEMATICS_INFO_TYPE:
            if found is not None:
                raise KinematicsInfoError(f"robot state: a second kinematics info at byte {base + pos}")
            found = parse_kinematics_info(body[pos:pos + length], base + pos)
        pos += length
    return found


class _Stream:
    """Exact reads from a socket against one deadline (time.monotonic)."""

    def __init__(self, sock: socket.socket, deadline: float, where: str):
        self.sock, self.deadline, self.where = sock, deadline, where

    def read(self, n: int) -> bytes:
        chunks, got = [], 0
        while got < n:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError
            self.sock.settimeout(left)
            chunk = self.sock.recv(min(n - got, 65536))
            if not chunk:
                raise PrimaryConnectionError(f"{self.where}: the controller closed the connection "
                                             f"before sending kinematics info")
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)


def read_kinematics_info(host: str, port: int = PRIMARY_PORT, timeout_s: float = 5.0) -> KinematicsInfo:
    """Connect to the controller's primary (30001) or secondary (30002) interface and return the
    kinematics info of the first robot-state message that carries one, within ``timeout_s`` in all.
    Raises :class:`PrimaryConnectionError` (refused, unreachable, timeout, closed) or
    :class:`PrimaryProtocolError` / :class:`KinematicsInfoError` (corrupt or truncated traffic)."""
    where = f"UR primary interface {host}:{port}"
    deadline = time.monotonic() + timeout_s
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except TimeoutError:
        raise PrimaryConnectionError(f"{where}: no connection within {timeout_s:g} s") from None
    except OSError as exc:
        raise PrimaryConnectionError(f"{where}: cannot connect: {exc.strerror or exc}") from None
    with sock:
        stream = _Stream(sock, deadline, where)
        try:
            while True:
                header = stream.read(_PACKAGE_HEADER.size)
                length, kind = _PACKAGE_HEADER.unpack(header)
                if length < _PACKAGE_HEADER.size or length > MAX_PACKAGE_BYTES:
                    raise PrimaryProtocolError(f"{where}: package of type {kind} says {length} bytes "
                                               f"(expected 5..{MAX_PACKAGE_BYTES})")
                body = stream.read(length - _PACKAGE_HEADER.size)
                if kind != ROBOT_STATE_TYPE:
                    continue
                try:
                    info = parse_robot_state(body)
                except PrimaryProtocolError as exc:
                    raise type(exc)(f"{where}: {exc}") from None
                if info is not None:
                    return info
        except TimeoutError:
            raise PrimaryConnectionError(f"{where}: no kinematics info within {timeout_s:g} s") from None
        except OSError as exc:
            raise PrimaryConnectionError(f"{where}: {exc.strerror or exc}") from None
