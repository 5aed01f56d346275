"""Listen policy (issue 12, DESIGN.md §7): outside the secure profile nothing listens beyond
loopback unless the operator says --insecure-listen; the refusal names the endpoint and both
ways out, and it happens before any session is opened."""

from __future__ import annotations

import socket

import pytest

from drivers.bus.session import (
    BusConfig,
    ListenRefused,
    check_listen_endpoints,
    check_listen_policy,
    free_tcp_port,
    is_loopback_endpoint,
    open_raw,
    open_session,
)
from mmpa_bt.errors import ConfigurationError

LOOPBACK = [
    "tcp/127.0.0.1:7447",
    "tcp/127.3.2.1:1",
    "tcp/[::1]:7447",
    "tcp/localhost:7447",
    "tcp/LOCALHOST:7447",
    "udp/127.0.0.1:7447",
    "tls/127.0.0.1:7447",
    "quic/[::1]:7447",
    "ws/127.0.0.1:8000",
    "tcp/[::ffff:127.0.0.1]:7447",
    "tcp/127.0.0.1:7447#iface=lo",
    "tcp/127.0.0.1:7447?prio=1-7",
    "unixsock-stream//tmp/mmpa.sock",
]

BEYOND = [
    "tcp/0.0.0.0:7447",
    "tcp/[::]:7447",
    "tcp/192.168.1.10:7447",
    "tcp/10.0.0.1:0",
    "udp/224.0.0.224:7446",
    "tcp/robot.local:7447",
    "tcp/127.0.0.1",           # no port: not an address we can judge
    "tcp/::1:7447",            # bare IPv6: ambiguous
    "tcp/[::1]",
    "tcp/0177.0.0.1:7447",     # octal spelling: not parsed, not trusted
    "tcp/127.1:7447",
    "serial//dev/ttyUSB0",
    "vsock/-1:7447",
]


@pytest.mark.parametrize("endpoint", LOOPBACK)
def test_loopback_endpoints_are_accepted(endpoint):
    assert is_loopback_endpoint(endpoint)
    check_listen_endpoints([endpoint], secure=False, insecure_listen=False)


@pytest.mark.parametrize("endpoint", BEYOND)
def test_any_other_endpoint_is_refused_naming_it_and_both_ways_out(endpoint):
    assert not is_loopback_endpoint(endpoint)
    with pytest.raises(ListenRefused) as e:
        check_listen_endpoints(["tcp/127.0.0.1:7447", endpoint], secure=False, insecure_listen=False)
    text = str(e.value)
    assert f"refusing to listen on {endpoint}:" in text
    assert "secure profile" in text and "--insecure-listen" in text and "mmpa certs init" in text
    assert isinstance(e.value, ConfigurationError)


def test_every_refused_endpoint_is_named():
    with pytest.raises(ListenRefused, match=r"tcp/0\.0\.0\.0:7447, tcp/\[::\]:7448"):
        check_listen_endpoints(["tcp/0.0.0.0:7447", "tcp/127.0.0.1:1", "tcp/[::]:7448"],
                               secure=False, insecure_listen=False)


def test_the_operators_override_accepts_anything():
    check_listen_endpoints(BEYOND, secure=False, insecure_listen=True)
    check_listen_endpoints(["tcp/0.0.0.0:7447"], secure=True, insecure_listen=True)


def test_the_secure_profile_listens_beyond_loopback_only_over_tls():
    check_listen_endpoints(["tls/0.0.0.0:7447", "quic/[::]:7447", "tcp/127.0.0.1:7448"],
                           secure=True, insecure_listen=False)
    with pytest.raises(ListenRefused, match=r"refusing to listen on tcp/0\.0\.0\.0:7447: the secure profile"):
        check_listen_endpoints(["tls/0.0.0.0:7447", "tcp/0.0.0.0:7447"], secure=True, insecure_listen=False)


def test_the_secure_profile_needs_mutual_tls_to_listen_beyond_loopback():
    with pytest.raises(ListenRefused, match="enable_mtls"):
        check_listen_policy(BusConfig(mode="router", listen=["tls/0.0.0.0:7447"], secure=True))
    check_listen_policy(BusConfig(mode="router", listen=["tls/0.0.0.0:7447"], secure=True,
                                  settings={"transport/link/tls/enable_mtls": True}))
    check_listen_policy(BusConfig(mode="router", listen=["tls/127.0.0.1:7447"], secure=True))


def test_the_policy_reads_the_endpoints_of_a_zenoh_file(tmp_path):
    f = tmp_path / "wide.json5"
    f.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7448"] } }\n')
    with pytest.raises(ListenRefused, match=r"refusing to listen on tcp/0\.0\.0\.0:7448"):
        check_listen_policy(BusConfig.from_file(f))
    check_listen_policy(BusConfig.from_file(f, listen=["tcp/127.0.0.1:7447"]))     # an override wins
    check_listen_policy(BusConfig.from_file(f, insecure_listen=True))
    per_mode = tmp_path / "per_mode.json5"
    per_mode.write_text('{ mode: "router", listen: { endpoints: { router: ["tcp/[::]:7447"], peer: [] } } }\n')
    check_listen_policy(BusConfig.from_file(per_mode))    # zenoh's wildcard default is replaced by no listener


def test_opening_a_wide_listener_is_refused_before_anything_listens():
    port = free_tcp_port()
    with pytest.raises(ListenRefused, match=rf"tcp/0\.0\.0\.0:{port}"):
        open_raw(BusConfig(mode="peer", listen=[f"tcp/0.0.0.0:{port}"], connect=[]))
    with pytest.raises(ListenRefused):
        with open_session(BusConfig(mode="peer", listen=[f"tcp/[::]:{port}"], connect=[])):
            pass
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:   # nobody took the port
        s.bind(("0.0.0.0", port))


def test_the_default_and_loopback_configs_open():
    with open_session(BusConfig()), open_session(BusConfig(mode="peer", listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])):
        pass
