"""drivers.bus.session: session config, request/reply with timeouts, liveliness (loopback only)."""

from __future__ import annotations

import json
import socket
import threading
import time

import pydantic
import pytest
import zenoh

from drivers.bus import messages as protocol
from drivers.bus.session import (
    AliveToken,
    BusConfig,
    BusError,
    LivelinessWatcher,
    RunnerPresence,
    free_tcp_port,
    live_tokens,
    loopback_pair,
    open_loopback_pair,
    open_session,
    query_all,
    request,
    request_bytes,
)
from drivers.interfaces import DriverError
from tests.fakes.clock import wait_until
from tests.paths import REPO

ROOT = REPO


@pytest.fixture
def pair():
    with open_loopback_pair() as (server, client):
        yield server, client




def serve_ready(server, client, key: str, callback):
    """Declare a queryable then a token; return once the client sees the token (so the
    queryable declaration has reached the client as well)."""
    qa = server.declare_queryable(key, callback)
    token = AliveToken(server, key + "/ready")
    with LivelinessWatcher(client, key + "/ready") as w:
        assert w.wait_alive(5.0)
    return qa, token


def json_reply(fields):
    def cb(q: zenoh.Query) -> None:
        with q:
            req = protocol.decode_request(q.payload.to_bytes())
            q.reply(q.key_expr, protocol.encode_ok({**fields(req)}))
    return cb


# ----------------------------------------------------------------------- config

def zget(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


def test_default_config_is_closed():
    cfg = BusConfig().to_zenoh()
    assert zget(cfg, "mode") == "peer"
    assert zget(cfg, "listen/endpoints") == []
    assert zget(cfg, "connect/endpoints") == []
    assert zget(cfg, "scouting/multicast/enabled") is False
    assert zget(cfg, "scouting/gossip/enabled") is False


def test_loopback_pair_configs():
    server, client = loopback_pair(port=7000)
    assert server.listen == ["tcp/127.0.0.1:7000"] and server.connect == []
    assert client.connect == ["tcp/127.0.0.1:7000"] and client.listen == []


def test_documented_loopback_files():
    server = BusConfig.from_file(ROOT / "configs/zenoh/loopback.json5").to_zenoh()
    assert zget(server, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    client = BusConfig.from_file(ROOT / "configs/zenoh/loopback-connect.json5").to_zenoh()
    assert zget(client, "listen/endpoints") == []
    assert zget(client, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    for cfg in (server, client):
        assert zget(cfg, "mode") == "peer"
        assert zget(cfg, "scouting/multicast/enabled") is False
        assert zget(cfg, "scouting/gossip/enabled") is False


def test_file_cannot_enable_scouting_or_wildcard_listen_by_omission(tmp_path):
    f = tmp_path / "z.json5"
    f.write_text('// comment\n{ scouting: { multicast: { enabled: true } },'
                 ' connect: { endpoints: ["tcp/127.0.0.1:9"] } }\n')
    cfg = BusConfig.from_file(f).to_zenoh()
    assert zget(cfg, "scouting/multicast/enabled") is False
    assert zget(cfg, "listen/endpoints") == []          # not zenoh's tcp/[::]:0
    assert zget(cfg, "connect/endpoints") == ["tcp/127.0.0.1:9"]
    cfg = BusConfig.from_file(f, connect=[], multicast_scouting=True).to_zenoh()
    assert zget(cfg, "scouting/multicast/enabled") is True
    assert zget(cfg, "connect/endpoints") == []


def test_bad_configs(tmp_path):
    with pytest.raises(pydantic.ValidationError, match="endpoint"):
        BusConfig(listen=["127.0.0.1:7447"])
    with pytest.raises(pydantic.ValidationError):
        BusConfig(listen_on=["tcp/127.0.0.1:1"])        # unknown key
    with pytest.raises(ValueError, match="no such file"):
        BusConfig.from_file(tmp_path / "missing.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "bogus" }')
    with pytest.raises(ValueError, match="bad.json5"):
        BusConfig.from_file(bad).to_zenoh()


def test_free_tcp_port_is_bindable():
    port = free_tcp_port()
    assert 1024 <= port <= 65535
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def test_listen_port_taken_raises():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(BusError, match="cannot open"):
            with open_session(BusConfig(listen=[f"tcp/127.0.0.1:{port}"])):
                pass


def test_open_session_closes():
    with open_session() as s:
        assert not s.is_closed()
    assert s.is_closed()


# ---------------------------------------------------------------- request/reply

def test_request_reply(pair):
    server, client = pair
    qa, tok = serve_ready(server, client, "t/echo", json_reply(lambda req: {"echo": req["x"]}))
    reply = request(client, "t/echo", {"x": [1, 2.5]}, timeout_s=5.0)
    assert reply == {"v": 1, "ok": True, "echo": [1, 2.5]}


def test_error_reply_raises_driver_error(pair):
    server, client = pair

    def cb(q):
        with q:
            q.reply_err(protocol.encode_error("NAV_FAILED", "path blocked"))
    qa, tok = serve_ready(server, client, "t/err", cb)
    with pytest.raises(DriverError) as e:
        request(client, "t/err", {}, timeout_s=5.0)
    assert (e.value.code, e.value.message) == ("NAV_FAILED", "path blocked")


def test_non_protocol_error_reply(pair):
    server, client = pair

    def cb(q):
        with q:
            q.reply_err("something broke")
    qa, tok = serve_ready(server, client, "t/raw", cb)
    with pytest.raises(DriverError) as e:
        request(client, "t/raw", {}, timeout_s=5.0)
    assert e.value.code == "DRIVER_ERROR" and "something broke" in e.value.message


def test_malformed_reply_is_bad_reply(pair):
    server, client = pair

    def cb(q):
        with q:
            q.reply(q.key_expr, b"not json")
    qa, tok = serve_ready(server, client, "t/garbage", cb)
    with pytest.raises(DriverError) as e:
        request(client, "t/garbage", {}, timeout_s=5.0)
    assert e.value.code == "BAD_REPLY"
    assert request_bytes(client, "t/garbage", {}, timeout_s=5.0) == b"not json"


def test_timeout_when_queryable_never_replies(pair):
    server, client = pair
    held: list[zenoh.Query] = []
    qa, tok = serve_ready(server, client, "t/silent", held.append)
    t0 = time.monotonic()
    with pytest.raises(DriverError) as e:
        request(client, "t/silent", {}, timeout_s=0.5)
    elapsed = time.monotonic() - t0
    assert e.value.code == "TIMEOUT"
    assert 0.45 <= elapsed < 3.0
    assert len(held) == 1
    for q in held:
        q.drop()


def test_no_queryable_is_driver_lost_at_once(pair):
    """Nobody serves the key: zenoh ends the query at once, long before the timeout."""
    _, client = pair
    t0 = time.monotonic()
    with pytest.raises(DriverError) as e:
        request(client, "t/nobody/home", {}, timeout_s=5.0)
    assert e.value.code == "DRIVER_LOST"
    assert "no driver answers t/nobody/home" in e.value.message
    assert time.monotonic() - t0 < 2.5


def test_abort_ends_a_waiting_request_as_driver_lost(pair):
    server, client = pair
    held: list[zenoh.Query] = []
    qa, tok = serve_ready(server, client, "t/slow", held.append)
    try:
        gone = threading.Event()
        threading.Timer(0.2, gone.set).start()
        t0 = time.monotonic()
        with pytest.raises(DriverError) as e:
            request(client, "t/slow", {}, timeout_s=5.0, abort=lambda: "token went" if gone.is_set() else None)
        assert e.value.code == "DRIVER_LOST"
        assert e.value.message.startswith("token went")
        assert time.monotonic() - t0 < 2.5
    finally:
        for q in held:
            q.drop()


def test_request_argument_errors(pair):
    _, client = pair
    with pytest.raises(DriverError) as e:
        request(client, "t/x", {"x": float("nan")}, timeout_s=1.0)
    assert e.value.code == "BAD_REQUEST"
    for bad in (0, -1, float("inf"), float("nan")):
        with pytest.raises(ValueError, match="timeout_s"):
            request(client, "t/x", {}, timeout_s=bad)


def test_a_single_driver_costs_no_wait_for_other_repliers(pair):
    """The query waits for every replier, and zenoh ends it as soon as the one queryable has
    answered: nowhere near the timeout (measured ~0.3 ms a request on loopback)."""
    server, client = pair
    qa, tok = serve_ready(server, client, "t/one", json_reply(lambda req: {}))
    t0 = time.monotonic()
    for _ in range(50):
        request(client, "t/one", {}, timeout_s=5.0)
    assert (time.monotonic() - t0) / 50 < 0.05


def test_query_all_returns_every_reply_with_its_replier(pair):
    server, client = pair
    qa, tok = serve_ready(server, client, "t/all", json_reply(lambda req: {"n": 1}))
    (answer,) = query_all(client, "t/all", protocol.encode_request({}), timeout_s=5.0)
    assert answer.ok and answer.replier == str(server.zid()) and not answer.is_zenoh_timeout
    held: list[zenoh.Query] = []
    qs = server.declare_queryable("t/held", held.append)
    assert wait_until(lambda: (query_all(client, "t/held", b"{}", 0.2), held)[1] != [])
    assert query_all(client, "t/held", b"{}", timeout_s=0.2) == []      # zenoh's own timeout is left out
    held.clear()
    qs.undeclare()


def test_request_on_closed_session():
    with open_session() as s:
        pass
    with pytest.raises(DriverError) as e:
        request(s, "t/x", {}, timeout_s=0.5)
    assert e.value.code == "DRIVER_LOST"


# -------------------------------------------------------------------- liveliness

def test_liveliness_appears_and_disappears(pair):
    server, client = pair
    changes: list[bool] = []
    with LivelinessWatcher(client, "mmpa/r/arm/alive", on_change=changes.append) as w:
        assert not w.alive
        assert not w.wait_alive(0.05)
        token = AliveToken(server, "mmpa/r/arm/alive")
        assert w.wait_alive(5.0)
        assert w.present == {"mmpa/r/arm/alive"}
        token.close()
        token.close()   # idempotent
        assert w.wait_gone(5.0)
        assert not w.alive
        assert wait_until(lambda: changes == [True, False])


def test_watcher_sees_existing_token_at_once(pair):
    server, client = pair
    with AliveToken(server, "mmpa/r/camera/alive"):
        with LivelinessWatcher(client, "mmpa/r/runner/alive") as other:
            # wait (deadline) until the token has reached the client session ...
            assert wait_until(lambda: any(True for r in client.liveliness().get("mmpa/r/camera/alive",
                                                                                timeout=1.0) if r.ok))
            # ... then a new watcher knows it as soon as its constructor returns
            with LivelinessWatcher(client, "mmpa/r/camera/alive") as w:
                assert w.alive
            assert not other.alive


def test_wait_for_and_live_tokens(pair):
    server, client = pair
    with LivelinessWatcher(client, "mmpa/r/arm/alive/*") as w:
        assert not w.wait_for(lambda present: len(present) == 2, 0.05)
        a, b = AliveToken(server, "mmpa/r/arm/alive/a1"), AliveToken(server, "mmpa/r/arm/alive/b2")
        assert w.wait_for(lambda present: present == {"mmpa/r/arm/alive/a1", "mmpa/r/arm/alive/b2"}, 5.0)
        assert live_tokens(client, "mmpa/r/arm/alive/*") == {"mmpa/r/arm/alive/a1", "mmpa/r/arm/alive/b2"}
        a.close()
        assert w.wait_for(lambda present: present == {"mmpa/r/arm/alive/b2"}, 5.0)
        b.close()
    assert not w.wait_for(lambda present: True, 0.01)     # closed: False at once
    assert live_tokens(client, "mmpa/r/nothing/*") == frozenset()


def test_token_gone_when_peer_session_closes():
    server_cfg, client_cfg = loopback_pair()
    with open_session(client_cfg) as client:
        server = zenoh.open(server_cfg.to_zenoh())
        try:
            presence = RunnerPresence(server, "r")   # keep a reference: a dropped token is undeclared
            with LivelinessWatcher(client, protocol.runner_alive_key("r", presence.session_id)) as w:
                assert w.wait_alive(10.0)
                server.close()
                assert w.wait_gone(5.0)
            presence.close()   # after the session closed: harmless
        finally:
            server.close()
