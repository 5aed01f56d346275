"""A fake UR controller primary interface: a real TCP server on 127.0.0.1 (a free port) that
sends what the test built, in the layout of drivers.ur.primary (big-endian packages, robot-state
messages of sub-packages, the kinematics-info sub-package).

Builders: :func:`kinematics_info_sub` (any field may be corrupted: ``length`` overrides the header's
length, ``pad`` appends bytes), :func:`robot_state` (a type-16 message of sub-packages),
:func:`robot_message` (a type-20 package the reader must skip), :func:`other_sub` (a
sub-package of another type). :class:`FakeURPrimary` serves a list of byte strings to every
connection (``close_after``: close the connection after them, else keep it open and silent until
the server stops), counts ``connections``; :func:`refused_port` is a loopback port nobody listens on.
"""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Sequence

from drivers.ur.primary import KINEMATICS_INFO_TYPE, ROBOT_STATE_TYPE
from mmpa_bt.kinematics import CalibratedDH


def kinematics_info_sub(dh: CalibratedDH, checksum: Sequence[int] = (11, 22, 33, 44, 55, 66), status: int = 2,
                        length: int | None = None, pad: bytes = b"", kind: int = KINEMATICS_INFO_TYPE) -> bytes:
    """A kinematics-info sub-package of ``dh`` (theta, a, d, alpha order on the wire)."""
    fields = struct.pack(">6I", *checksum) + struct.pack(">24d", *dh.theta, *dh.a, *dh.d, *dh.alpha) \
        + struct.pack(">I", status) + pad
    n = 5 + len(fields) if length is None else length
    return struct.pack(">IB", n, kind) + fields


def other_sub(kind: int = 0, payload: bytes = b"\x00" * 42) -> bytes:
    """A sub-package of another type (e.g. 0, robot mode data), skipped by the reader."""
    return struct.pack(">IB", 5 + len(payload), kind) + payload


def robot_state(*subs: bytes, length: int | None = None) -> bytes:
    """A robot-state message (type 16) of the given sub-packages."""
    body = b"".join(subs)
    return struct.pack(">iB", 5 + len(body) if length is None else length, ROBOT_STATE_TYPE) + body


def robot_message(text: bytes = b"hello") -> bytes:
    """A robot message package (type 20: version, text, ...), which the reader skips."""
    body = struct.pack(">QbB", 123456, -2, 0) + text
    return struct.pack(">iB", 5 + len(body), 20) + body


def refused_port() -> int:
    """A loopback port with no listener (bound once to find it free, then closed)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeURPrimary:
    """Serve ``chunks`` (bytes, in order) to every connection on 127.0.0.1:``port``; a context manager."""

    def __init__(self, chunks: Sequence[bytes], close_after: bool = False):
        self.chunks = list(chunks)
        self.close_after = close_after
        self.connections = 0
        self._stop = threading.Event()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(4)
        self._sock.settimeout(0.05)
        self.host, self.port = self._sock.getsockname()
        self._clients: list[socket.socket] = []
        self._thread = threading.Thread(target=self._serve, daemon=True, name="fake-ur-primary")
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (TimeoutError, OSError):
                continue
            self.connections += 1
            self._clients.append(conn)
            try:
                for chunk in self.chunks:
                    conn.sendall(chunk)
            except OSError:
                pass
            if self.close_after:
                conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for c in self._clients:
            c.close()
        self._sock.close()

    def __enter__(self) -> FakeURPrimary:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
