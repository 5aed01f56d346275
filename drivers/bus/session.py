"""Zenoh sessions with safe defaults, request/reply with timeouts, liveliness.

Defaults (DESIGN.md §7): peer mode, multicast and gossip scouting OFF, and no listener
unless one is named: a session only talks to the endpoints written in its
:class:`BusConfig` (or its zenoh json5 file). The documented two-process default is
``configs/zenoh/loopback.json5`` (driver side: listen on ``tcp/127.0.0.1:7447``) and
``configs/zenoh/loopback-connect.json5`` (runner side: connect to it).

Request/reply: :func:`request` sends a JSON request (``drivers.bus.messages``) to a queryable
and returns the success reply's fields; an error reply raises
``DriverError(code, message)`` and no reply within ``timeout_s`` raises
``DriverError(ErrorCode.TIMEOUT, ...)``. :func:`request_bytes` is the same for binary replies
(camera capture).

A query goes to every matching queryable (``QueryTarget.ALL``, no consolidation) and
:func:`query` waits for all of them (zenoh ends the query as soon as every queryable has
answered, so a single driver costs no extra wait): more than one reply, or a reply from
another zenoh session than ``replier`` (the driver the client bound to, drivers.bus.client),
is ``DriverError(ErrorCode.DRIVER_CONFLICT)`` naming the repliers, and no reply is returned.
:func:`query_all` returns every reply (robot-wide broadcasts such as ``mmpa/<robot>/stop``).

Listen policy (DESIGN.md §7): :func:`check_listen_endpoints` refuses a listener beyond
loopback outside the secure profile; :func:`open_raw` applies it to every session it opens
(``BusConfig.secure`` / ``BusConfig.insecure_listen``).

Liveliness: :class:`AliveToken` declares a token, :class:`LivelinessWatcher` tracks
whether a token matching a key is present, :class:`RunnerPresence` is the runner's token.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import BaseModel, ConfigDict, Field, field_validator

from drivers.bus import messages as protocol
from drivers.interfaces import DriverError
from mmpa_bt.errors import ConfigurationError, DriverFault
from mmpa_bt.reasons import ErrorCode

log = logging.getLogger(__name__)

_ENDPOINT_RE = re.compile(r"^[a-z][a-z0-9\-]*/\S+$")

#: zenoh transport lease (ms) and keep-alives per lease of sessions opened without a file
#: (zenoh's own default lease is 10 s: a hung peer would keep its tokens that long)
DEFAULT_LEASE_MS = 1000
DEFAULT_KEEP_ALIVE = 4
#: how long closing a session may take before it is abandoned (s)
CLOSE_TIMEOUT_S = 2.0


class BusError(DriverFault, RuntimeError):
    """The zenoh session could not be opened (e.g. the listen port is taken)."""


class BusConfigError(ConfigurationError, ValueError):
    """A zenoh config file is missing or zenoh refuses the config; the text names it."""


class ListenRefused(BusConfigError):
    """A session would listen beyond loopback outside the secure profile; the text names the
    endpoint and how to deploy (secure profile) or override (``--insecure-listen``)."""


class BusConfig(BaseModel):
    """How to open a zenoh session.

    ``listen`` / ``connect``: zenoh endpoints such as ``tcp/127.0.0.1:7447``. ``None``
    means "as in ``config_file``"; without a file (or when the file sets none) the
    session listens nowhere and connects nowhere. Scouting flags always apply on top of
    the file, so a file cannot switch multicast or gossip scouting on by omission.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["peer", "client", "router"] | None = None   # None: the file's, else peer
    listen: list[str] | None = None
    connect: list[str] | None = None
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    #: How long ``open`` waits for the first connections (zenoh ``scouting/delay``,
    #: default 500 ms); 0 returns at once (then use :func:`wait_connected`).
    scouting_delay_ms: int | None = Field(default=None, ge=0)
    #: zenoh transport lease (ms) and keep-alives per lease: a peer that goes silent (hung,
    #: partitioned) is dropped, and its liveliness tokens with it, after ``lease_ms``.
    #: ``None``: as in ``config_file`` (the shipped files set 1000 ms), else 1000 ms.
    lease_ms: int | None = Field(default=None, ge=100)
    keep_alive: int | None = Field(default=None, ge=1)
    config_file: Path | None = None
    #: zenoh config keys set last (``path -> JSON value``), e.g. the secure profile's
    #: ``transport/link/tls`` and ``access_control`` (drivers.bus.secure)
    settings: dict[str, Any] | None = None
    #: True for the secure profile (mutual TLS, a router's access control): only then may a
    #: driver listen beyond loopback without ``--insecure-listen``
    secure: bool = False
    #: the operator's explicit ``--insecure-listen``: listen beyond loopback without the secure
    #: profile (anyone on that network may then reach the drivers). :func:`open_raw` refuses
    #: such a listener otherwise (:func:`check_listen_endpoints`).
    insecure_listen: bool = False

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, v: list[str] | None) -> list[str] | None:
        for ep in v or []:
            if not _ENDPOINT_RE.match(ep):
                raise ValueError(f"endpoint {ep!r}: expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447")
        return v

    @classmethod
    def from_file(cls, path: str | Path, **overrides: Any) -> BusConfig:
        """A config that loads a zenoh json5 file (overrides as keyword fields)."""
        p = Path(path)
        if not p.is_file():
            raise BusConfigError(f"zenoh config {p}: no such file")
        return cls(config_file=p, **overrides)

    def to_zenoh(self) -> zenoh.Config:
        """The ``zenoh.Config``; raises BusConfigError (a ValueError) naming the problem."""
        try:
            if self.config_file is not None:
                cfg = zenoh.Config.from_file(str(self.config_file))
            else:
                cfg = zenoh.Config()
            if self.mode is not None or self.config_file is None:
                cfg.insert_json5("mode", _json(self.mode or "peer"))
            if self.listen is not None:
                cfg.insert_json5("listen/endpoints", _json(self.listen))
            elif not isinstance(_get_json(cfg, "listen/endpoints"), list):
                # zenoh's own default listens on every interface: never by accident
                cfg.insert_json5("listen/endpoints", "[]")
            if self.connect is not None:
                cfg.insert_json5("connect/endpoints", _json(self.connect))
            cfg.insert_json5("scouting/multicast/enabled", _json(self.multicast_scouting))
            cfg.insert_json5("scouting/gossip/enabled", _json(self.gossip_scouting))
            if self.scouting_delay_ms is not None:
                cfg.insert_json5("scouting/delay", _json(self.scouting_delay_ms))
            lease = self.lease_ms if self.lease_ms is not None else (None if self.config_file else DEFAULT_LEASE_MS)
            if lease is not None:
                cfg.insert_json5("transport/link/tx/lease", _json(lease))
            keep_alive = self.keep_alive if self.keep_alive is not None else (None if self.config_file else DEFAULT_KEEP_ALIVE)
            if keep_alive is not None:
                cfg.insert_json5("transport/link/tx/keep_alive", _json(keep_alive))
            for path, value in (self.settings or {}).items():
                cfg.insert_json5(path, _json(value))
        except zenoh.ZError as exc:
            where = f" ({self.config_file})" if self.config_file else ""
            raise BusConfigError(f"zenoh config{where}: {exc}") from None
        return cfg


    def listen_endpoints(self) -> list[str]:
        """The endpoints a session opened from this config listens on (file and overrides)."""
        listen = _get_json(self.to_zenoh(), "listen/endpoints")
        if isinstance(listen, dict):    # zenoh's per-mode form {router: [...], peer: [...], client: [...]}
            return [ep for eps in listen.values() for ep in (eps or [])]
        return list(listen or [])


def _json(v: Any) -> str:
    return json.dumps(v)


def _get_json(cfg: zenoh.Config, key: str) -> Any:
    return json.loads(cfg.get_json(key))


# ----------------------------------------------------------------- listen policy

#: zenoh link protocols that never leave the host
_HOST_LOCAL_PROTOCOLS = frozenset({"unixsock-stream", "unixpipe"})
#: zenoh link protocols over IP (the address is HOST:PORT, IPv6 in brackets)
_IP_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
#: the IP protocols that authenticate both ends in the secure profile (mutual TLS)
_TLS_PROTOCOLS = frozenset({"tls", "quic"})


def _endpoint_host(endpoint: str) -> tuple[str, str | None]:
    """``(protocol, host)`` of a zenoh endpoint ``proto/address[?metadata][#config]``; host is
    None when the address is not ``HOST:PORT`` (or ``[IPv6]:PORT``)."""
    proto, _, rest = endpoint.strip().partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if address.startswith("["):
        end = address.find("]")
        return proto, (address[1:end] if end > 1 and address[end + 1:end + 2] == ":" else None)
    host, sep, _port = address.rpartition(":")
    if not sep or not host or ":" in host:     # no port, or a bare IPv6 address: ambiguous, not loopback
        return proto, None
    return proto, host


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when a zenoh endpoint only accepts connections from this host: an IP link on
    127.0.0.0/8, ::1 (also as ::ffff:127.x.y.z) or ``localhost``, or a Unix socket / pipe.
    Anything else (0.0.0.0, [::], an interface address, a host name, serial, an address
    that does not parse) is not."""
    proto, host = _endpoint_host(endpoint)
    if proto in _HOST_LOCAL_PROTOCOLS:
        return True
    if proto not in _IP_PROTOCOLS or host is None:
        return False
    if host.lower() == "localhost":
        return True
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        return False
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def check_listen_endpoints(endpoints: Iterable[str], *, secure: bool, insecure_listen: bool) -> None:
    """Refuse (:class:`ListenRefused`, a ConfigurationError) a listen endpoint beyond loopback
    (:func:`is_loopback_endpoint`) unless ``secure`` (the secure profile: then a listener
    beyond loopback must be ``tls/`` or ``quic/``) or ``insecure_listen`` (the operator's
    explicit override). The message names every refused endpoint and both ways out."""
    if insecure_listen:
        return
    outside = [ep for ep in endpoints if not is_loopback_endpoint(ep)]
    if not outside:
        return
    names = ", ".join(outside)
    if secure:
        plain = [ep for ep in outside if _endpoint_host(ep)[0] not in _TLS_PROTOCOLS]
        if plain:
            raise ListenRefused(
                f"refusing to listen on {', '.join(plain)}: the secure profile listens beyond loopback only "
                f"on tls/ (or quic/) endpoints with mutual TLS; plain links are not authenticated")
        return
    raise ListenRefused(
        f"refusing to listen on {names}: outside the secure profile a driver listens on loopback only "
        f"(127.0.0.0/8, ::1, localhost), so that nobody else on the network can command the robot. "
        f"To serve other hosts, deploy the secure profile (`mmpa certs init`, bus.profile: secure in the "
        f"robot config: a router with mutual TLS and access control; README \"Deploying on a network\"), "
        f"or pass --insecure-listen to accept any peer on that network without authentication")


def check_listen_policy(cfg: BusConfig) -> None:
    """:func:`check_listen_endpoints` on the endpoints a session of ``cfg`` would listen on
    (its file and overrides), with its ``secure`` and ``insecure_listen``; in the secure
    profile a listener beyond loopback also needs ``transport/link/tls/enable_mtls: true``."""
    endpoints = cfg.listen_endpoints()
    check_listen_endpoints(endpoints, secure=cfg.secure, insecure_listen=cfg.insecure_listen)
    outside = [ep for ep in endpoints if not is_loopback_endpoint(ep)]
    if cfg.secure and outside and not cfg.insecure_listen:
        if _get_json(cfg.to_zenoh(), "transport/link/tls/enable_mtls") is not True:
            raise ListenRefused(f"refusing to listen on {', '.join(outside)}: the secure profile needs mutual "
                                f"TLS (transport/link/tls/enable_mtls: true) to listen beyond loopback")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, release)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def loopback_pair(port: int | None = None) -> tuple[BusConfig, BusConfig]:
    """``(server_cfg, client_cfg)``: the server listens on ``tcp/127.0.0.1:<port>``
    (a free port by default), the client connects to it and listens nowhere. Opening
    does not wait for the connection (``scouting_delay_ms=0``): call
    :func:`wait_connected`, or wait for the drivers' liveliness tokens."""
    port = free_tcp_port() if port is None else port
    endpoint = f"tcp/127.0.0.1:{port}"
    return (BusConfig(mode="peer", listen=[endpoint], connect=[], scouting_delay_ms=0),
            BusConfig(mode="peer", listen=[], connect=[endpoint], scouting_delay_ms=0))


def open_raw(cfg: BusConfig | None = None) -> zenoh.Session:
    """Open a session (the caller closes it). ``None``: an isolated peer session. Raises
    :class:`ListenRefused` (before opening) for a listener beyond loopback outside the secure
    profile (:func:`check_listen_policy`), BusError when zenoh cannot open it."""
    cfg = cfg or BusConfig()
    check_listen_policy(cfg)
    zcfg = cfg.to_zenoh()
    try:
        return zenoh.open(zcfg)
    except zenoh.ZError as exc:
        raise BusError(f"cannot open zenoh session: {exc}") from None


def close_session(session: zenoh.Session, timeout_s: float = CLOSE_TIMEOUT_S) -> bool:
    """Close ``session``, never raising and never blocking past ``timeout_s``: zenoh's close
    waits for its peers and raises "close operation timed out" when one is hung. Returns
    True when it closed cleanly (False: logged, abandoned to the process exit)."""
    outcome: list[BaseException | None] = []

    def close() -> None:
        try:
            session.close()
            outcome.append(None)
        except BaseException as exc:   # zenoh.ZError, or anything else: never past the caller
            outcome.append(exc)

    worker = threading.Thread(target=close, name="mmpa-session-close", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        log.warning("zenoh session close did not finish within %.1f s: abandoned", timeout_s)
        return False
    if outcome and outcome[0] is not None:
        log.warning("zenoh session close failed: %s", outcome[0])
        return False
    return True


@contextmanager
def open_session(cfg: BusConfig | None = None) -> Iterator[zenoh.Session]:
    """A zenoh session that is always closed on exit (bounded, never raising: :func:`close_session`)."""
    session = open_raw(cfg)
    try:
        yield session
    finally:
        close_session(session)


def wait_connected(session: zenoh.Session, timeout_s: float) -> bool:
    """Poll until the session has at least one peer or router, at most ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        info = session.info
        if info.peers_zid() or info.routers_zid():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.005)


@contextmanager
def open_loopback_pair(connect_timeout_s: float = 10.0) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    """``(server_session, client_session)`` on a free loopback port, connected; both
    closed on exit. Raises BusError when they do not connect within the timeout."""
    server_cfg, client_cfg = loopback_pair()
    with open_session(server_cfg) as server, open_session(client_cfg) as client:
        if not wait_connected(client, connect_timeout_s):
            raise BusError(f"loopback sessions did not connect within {connect_timeout_s} s")
        yield server, client


# ----------------------------------------------------------------- request/reply

def _check_timeout(timeout_s: float) -> float:
    t = float(timeout_s)
    if not (t > 0 and t < float("inf")):
        raise ValueError(f"timeout_s must be a positive finite number, got {timeout_s!r}")
    return t


@dataclass(frozen=True)
class Answer:
    """One reply to a query: ``replier`` the zenoh session id (hex) of the session that sent
    it (None when zenoh gives none, e.g. its own ``Timeout`` error on this session), ``ok``
    False for an error reply, ``payload`` its bytes."""

    replier: str | None
    ok: bool
    payload: bytes

    @property
    def is_zenoh_timeout(self) -> bool:
        """zenoh's own error reply when the query timed out: from this session (no replier) or
        from a session on the route (a router, the queryable's session), which names itself.
        Never an answer: a queryable that sends it is taken as silent, never obeyed."""
        return not self.ok and self.payload == b"Timeout"


def _answer(reply: zenoh.Reply) -> Answer:
    rid = reply.replier_id
    replier = str(rid.zid) if rid is not None else None
    if reply.ok is not None:
        return Answer(replier, True, reply.ok.payload.to_bytes())
    return Answer(replier, False, reply.err.payload.to_bytes())


class _Gathered:
    """The replies of one query, filled from zenoh's callback thread; ``done`` once zenoh
    dropped the handler (every queryable answered, or the query timed out)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.answers: list[Answer] = []
        self.done = False

    def on_reply(self, reply: zenoh.Reply) -> None:
        try:
            answer = _answer(reply)
        except Exception as exc:   # never raise on zenoh's thread
            log.warning("unreadable reply: %s", exc)
            return
        with self.cond:
            self.answers.append(answer)
            self.cond.notify_all()

    def on_drop(self) -> None:
        with self.cond:
            self.done = True
            self.cond.notify_all()


#: how often a waiting query looks at its ``abort`` condition (s); a reply wakes it at once
_ABORT_POLL_S = 0.005
#: how long past its timeout a query may wait for zenoh to end it (s) before giving up
_END_GRACE_S = 1.0


def _gather(session: zenoh.Session, key_expr: str, payload: bytes, timeout_s: float,
            abort: Callable[[], str | None] | None) -> tuple[list[Answer], float]:
    """Send one query to every matching queryable and collect the replies until zenoh ends
    the query (all answered, or ``timeout_s``); ``(answers, waited_s)``. DRIVER_LOST when the
    session is closed or ``abort()`` returns a reason. It never returns early on a conflict:
    when it returns, the real driver has answered (or timed out), so a stop sent after a
    conflicting motion request cannot overtake that motion's start."""
    t0 = time.monotonic()
    got = _Gathered()
    try:
        session.get(key_expr, zenoh.handlers.Callback(got.on_reply, got.on_drop), payload=payload,
                    timeout=timeout_s, target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE, encoding=zenoh.Encoding.APPLICATION_JSON)
    except zenoh.ZError as exc:
        raise DriverError(ErrorCode.DRIVER_LOST, f"bus error on {key_expr}: {exc}") from None
    give_up = t0 + timeout_s + _END_GRACE_S
    with got.cond:
        while not got.done:
            now = time.monotonic()
            if now >= give_up:
                log.warning("query on %s not ended by zenoh %.1f s after its timeout: abandoned", key_expr, _END_GRACE_S)
                break
            got.cond.wait(min(_ABORT_POLL_S, give_up - now) if abort is not None else give_up - now)
            if abort is not None and not got.done:
                why = abort()
                if why:
                    raise DriverError(ErrorCode.DRIVER_LOST,
                                      f"{why} (waited {time.monotonic() - t0:.3f} s for {key_expr})")
        return list(got.answers), time.monotonic() - t0


def _error_from_reply_err(key_expr: str, data: bytes) -> DriverError:
    try:
        protocol.decode_reply(data)
    except DriverError as exc:
        if exc.code != ErrorCode.BAD_REPLY:
            return exc
    text = data.decode("utf-8", errors="replace")
    if text == "Timeout":   # zenoh's own error reply when the query timed out
        return DriverError(ErrorCode.TIMEOUT, f"no reply from {key_expr} in time")
    return DriverError(ErrorCode.DRIVER_ERROR, f"{key_expr}: {text}")


def _who(replier: str | None) -> str:
    return f"zenoh session {replier}" if replier is not None else "a session that gave no zenoh id"


def _conflict(key_expr: str, answers: list[Answer], replier: str | None) -> DriverError | None:
    """DRIVER_CONFLICT when more than one session (or one session twice) answered, or the
    answer is not from ``replier``; None when the answers may be obeyed."""
    if len(answers) > 1:
        names = sorted({_who(a.replier) for a in answers})
        if len(names) == 1:
            what = f"{len(answers)} replies from {names[0]} (two servers of this key in one session)"
        else:
            what = f"{len(answers)} replies, from {' and '.join(names)}"
        bound = f"; the client is bound to {_who(replier)}" if replier is not None else ""
        return DriverError(ErrorCode.DRIVER_CONFLICT,
                           f"{key_expr}: {what}: more than one driver serves this key (an impostor?){bound}; "
                           f"no reply obeyed")
    if replier is not None and answers and answers[0].replier != replier:
        return DriverError(ErrorCode.DRIVER_CONFLICT,
                           f"{key_expr}: reply from {_who(answers[0].replier)}, bound to {_who(replier)}: "
                           f"not the driver this client connected to (an impostor?); not obeyed")
    return None


def query(session: zenoh.Session, key_expr: str, payload: bytes, timeout_s: float,
          abort: Callable[[], str | None] | None = None, replier: str | None = None) -> bytes:
    """Send one query to every queryable of ``key_expr`` and return the payload of the one
    success reply.

    Raises ``DriverError(code, message)`` for an error reply; ``DriverError(ErrorCode.DRIVER_CONFLICT)``
    when more than one reply came (from two sessions, or twice from one) or, with ``replier``
    (a zenoh session id), a reply came from another session: none is obeyed (raised once the
    query ended). ``DriverError(ErrorCode.TIMEOUT)`` when no reply came within ``timeout_s``;
    ``DriverError(ErrorCode.DRIVER_LOST)`` when no queryable answers the key at all (zenoh ends
    the query at once, long before the timeout: nobody serves it), when the session is closed,
    or when ``abort()`` returns a reason while waiting (e.g. the driver's liveliness token went).
    A second queryable that stays silent costs the wait until ``timeout_s``, then the one reply
    is used (logged).
    """
    timeout_s = _check_timeout(timeout_s)
    answers, waited = _gather(session, key_expr, payload, timeout_s, abort)
    real = [a for a in answers if not a.is_zenoh_timeout]
    conflict = _conflict(key_expr, real, replier)
    if conflict is not None:
        log.error("%s", conflict.message)
        raise conflict
    if real:
        if len(real) < len(answers):
            log.warning("query on %s: one reply, and another queryable did not answer within %.3f s", key_expr, timeout_s)
        if real[0].ok:
            return real[0].payload
        raise _error_from_reply_err(key_expr, real[0].payload)
    if waited < 0.5 * timeout_s:
        raise DriverError(ErrorCode.DRIVER_LOST, f"no driver answers {key_expr}: the query ended after "
                                                 f"{waited:.3f} s without a reply (no queryable serves the key)")
    raise DriverError(ErrorCode.TIMEOUT, f"no reply from {key_expr} after {waited:.3f} s (timeout {timeout_s} s)")


def query_all(session: zenoh.Session, key_expr: str, payload: bytes, timeout_s: float) -> list[Answer]:
    """Send one query to every queryable of ``key_expr`` and return every reply (zenoh's own
    timeout excluded), for broadcasts that many servers answer (``mmpa/<robot>/stop``); the
    caller judges them. DRIVER_LOST when the session is closed."""
    answers, _ = _gather(session, key_expr, payload, _check_timeout(timeout_s), None)
    return [a for a in answers if not a.is_zenoh_timeout]


def request(session: zenoh.Session, key_expr: str, payload: dict[str, Any] | None,
            timeout_s: float, abort: Callable[[], str | None] | None = None,
            replier: str | None = None) -> dict[str, Any]:
    """JSON request -> the success reply object (``{"v": 1, "ok": true, ...}``).

    ``payload`` holds the request fields (``v`` is added); ``replier``: accept the reply of
    that zenoh session only. Raises DriverError as :func:`query`, and
    ``DriverError(ErrorCode.BAD_REQUEST)`` when the payload cannot be encoded (NaN,
    unserialisable value) or ``DriverError(ErrorCode.BAD_REPLY)`` for a malformed reply.
    """
    try:
        data = protocol.encode_request(payload)
    except protocol.ProtocolError as exc:
        raise DriverError(ErrorCode.BAD_REQUEST, f"{key_expr}: {exc}") from None
    return protocol.decode_reply(query(session, key_expr, data, timeout_s, abort, replier))


def request_bytes(session: zenoh.Session, key_expr: str, payload: dict[str, Any] | None,
                  timeout_s: float, abort: Callable[[], str | None] | None = None,
                  replier: str | None = None) -> bytes:
    """JSON request -> binary success reply (errors come as JSON error replies)."""
    try:
        data = protocol.encode_request(payload)
    except protocol.ProtocolError as exc:
        raise DriverError(ErrorCode.BAD_REQUEST, f"{key_expr}: {exc}") from None
    return query(session, key_expr, data, timeout_s, abort, replier)


# -------------------------------------------------------------------- liveliness

class AliveToken:
    """A liveliness token on ``key_expr`` held until :meth:`close` (idempotent) or until
    this object is garbage-collected: keep a reference for as long as it should live."""

    def __init__(self, session: zenoh.Session, key_expr: str):
        self.key_expr = key_expr
        self._token = session.liveliness().declare_token(key_expr)
        self._lock = threading.Lock()
        self._closed = False

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._token.undeclare()
        except zenoh.ZError:   # session already closed: the token is gone with it
            pass

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> AliveToken:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def declare_alive(session: zenoh.Session, key_expr: str) -> AliveToken:
    """Declare a liveliness token (close it, or use it as a context manager)."""
    return AliveToken(session, key_expr)


def live_tokens(session: zenoh.Session, key_expr: str, timeout_s: float = 1.0) -> frozenset[str]:
    """The keys of the liveliness tokens matching ``key_expr`` present now (one liveliness
    query; zenoh ends it as soon as every route answered, at most ``timeout_s``)."""
    keys = set()
    try:
        for reply in session.liveliness().get(key_expr, timeout=_check_timeout(timeout_s)):
            if reply.ok is not None:
                keys.add(str(reply.ok.key_expr))
    except zenoh.ZError as exc:
        log.warning("liveliness query on %s failed: %s", key_expr, exc)
    return frozenset(keys)


class RunnerPresence(AliveToken):
    """A runner's token ``mmpa/<robot>/runner/<session id>/alive`` (its own zenoh session's
    id): the drivers it claimed stop its motions when it goes (drivers.bus.control)."""

    def __init__(self, session: zenoh.Session, robot_id: str):
        self.session_id = str(session.zid())
        super().__init__(session, protocol.runner_alive_key(robot_id, self.session_id))
        self.robot_id = robot_id


class LivelinessWatcher:
    """Tracks whether a liveliness token matching ``key_expr`` is present.

    A subscriber with ``history=True`` reports tokens present at declaration and every
    later change; the constructor also queries the present tokens once (at most
    ``seed_timeout_s``) so that :attr:`alive` is right as soon as it returns.
    ``on_change(alive)`` is called on each transition, from a zenoh thread: keep it short.
    """

    def __init__(self, session: zenoh.Session, key_expr: str,
                 on_change: Callable[[bool], None] | None = None, seed_timeout_s: float = 1.0):
        self.key_expr = key_expr
        self._on_change = on_change
        self._cond = threading.Condition()
        self._present: set[str] = set()
        self._deleted: set[str] = set()       # DELETEs seen while seeding
        self._closed = False
        self._transitions = 0
        self._seeded = False
        self._sub = session.liveliness().declare_subscriber(key_expr, self._on_sample, history=True)
        try:
            replies = session.liveliness().get(key_expr, timeout=_check_timeout(seed_timeout_s))
            for reply in replies:
                if reply.ok is not None:
                    k = str(reply.ok.key_expr)
                    with self._cond:
                        if k not in self._deleted:
                            self._set(k, True)
        except zenoh.ZError as exc:
            log.warning("liveliness query on %s failed: %s", key_expr, exc)
        with self._cond:
            self._deleted.clear()
            self._seeded = True

    def _on_sample(self, sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._set(k, True)
            else:
                if not self._seeded:
                    self._deleted.add(k)
                self._set(k, False)

    def _set(self, k: str, present: bool) -> None:
        # called with self._cond held
        was = bool(self._present)
        if present:
            self._present.add(k)
        else:
            self._present.discard(k)
        self._cond.notify_all()      # wait_for: any change of the set
        now = bool(self._present)
        if now != was:
            self._transitions += 1
            self._cond.notify_all()
            if self._on_change is not None and not self._closed:
                try:
                    self._on_change(now)
                except Exception:   # a callback bug must not break liveliness tracking
                    log.exception("liveliness on_change callback for %s failed", self.key_expr)

    @property
    def alive(self) -> bool:
        """True while at least one matching token is present."""
        with self._cond:
            return bool(self._present)

    @property
    def present(self) -> frozenset[str]:
        with self._cond:
            return frozenset(self._present)

    def wait_alive(self, timeout_s: float) -> bool:
        """Block until a token is present (True) or ``timeout_s`` passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: bool(self._present) or self._closed, timeout=timeout_s) \
                and bool(self._present)

    def wait_gone(self, timeout_s: float) -> bool:
        """Block until no token is present (True) or ``timeout_s`` passes (False)."""
        with self._cond:
            return self._cond.wait_for(lambda: not self._present, timeout=timeout_s)

    def wait_for(self, predicate: Callable[[frozenset[str]], bool], timeout_s: float) -> bool:
        """Block until ``predicate(present keys)`` holds (True) or ``timeout_s`` passes or the
        watcher closes (False). Woken by every token that comes or goes."""
        with self._cond:
            return self._cond.wait_for(lambda: self._closed or predicate(frozenset(self._present)),
                                       timeout=timeout_s) and not self._closed

    def close(self) -> None:
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass

    def __enter__(self) -> LivelinessWatcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
