"""`mmpa monitor`, `mmpa run --monitor-connect` and the logging options: refused inputs exit 2,
a port that is taken exits 1, each with a line that names the problem."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from typer.testing import CliRunner

from drivers.bus.session import free_tcp_port
from mmpa_bt.app.cli import app
from tests.paths import EXAMPLE_TASK

runner = CliRunner(env={"COLUMNS": "400"})


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "example.org"])
def test_monitor_binds_loopback_only(host: str) -> None:
    result = runner.invoke(app, ["monitor", "--host", host, "--bus-listen", f"tcp/127.0.0.1:{free_tcp_port()}"])
    assert result.exit_code == 2 and f"refusing to serve the monitor on {host}" in result.output


def test_monitor_bus_endpoint_must_be_loopback() -> None:
    result = runner.invoke(app, ["monitor", "--bus-listen", "tcp/0.0.0.0:7448"])
    assert result.exit_code == 2 and "--bus-listen" in result.output and "expected a loopback endpoint" in result.output


def test_monitor_with_a_bad_robot_list(tmp_path: Path) -> None:
    listing = tmp_path / "site.yaml"
    listing.write_text("robots: []\n")
    result = runner.invoke(app, ["monitor", "--robot", str(listing), "--bus-listen", f"tcp/127.0.0.1:{free_tcp_port()}"])
    assert result.exit_code == 2 and "robots: expected a non-empty list" in result.output


def test_monitor_on_a_taken_http_port_exits_1() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = runner.invoke(app, ["monitor", "--port", str(port), "--bus-listen", f"tcp/127.0.0.1:{free_tcp_port()}"])
    assert result.exit_code == 1 and f"could not start on 127.0.0.1:{port}" in result.output


@pytest.mark.parametrize("endpoint", ["tcp/10.0.0.1:7448", "udp/127.0.0.1:7448", "nonsense"])
def test_run_connects_to_loopback_monitors_only(endpoint: str) -> None:
    result = runner.invoke(app, ["run", str(EXAMPLE_TASK), "--monitor-connect", endpoint])
    assert result.exit_code == 2 and "expected a loopback endpoint" in result.output


def test_unknown_log_level_is_a_usage_error() -> None:
    result = runner.invoke(app, ["--log-level", "LOUD", "validate", str(EXAMPLE_TASK)])
    assert result.exit_code == 2 and "log level 'LOUD'" in result.output
