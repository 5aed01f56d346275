"""The run stream inside a real run: a stream that cannot be declared costs the run nothing; one
that can is seen by a monitor session listening where `mmpa run --monitor-connect` points."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from drivers.bus.session import BusConfig, free_tcp_port, open_session
from mmpa_bt.app.connection import SimOptions
from mmpa_bt.app.monitor.feed import RobotFeed
from mmpa_bt.app.progress import ProgressPrinter
from mmpa_bt.app.runner import run_task
from mmpa_bt.robot_config import load_robot_config
from tests.paths import EXAMPLE_TASK

pytestmark = pytest.mark.slow


@pytest.fixture
def short_task(tmp_path: Path) -> Path:
    """The example bundle with a tree that ends at once: move_named stow, then fail (EXECUTION_FAULT,
    "fail node reached without a recorded reason")."""
    task = tmp_path / "short.yaml"
    task.write_text(f"version: 1\ntask: short\nbundle: {EXAMPLE_TASK.parent / 'open_valve.bundle'}\n"
                    "tree:\n  sequence:\n    children:\n      - move_named: {pose: stow}\n      - fail: {}\n")
    return task


def test_a_stream_that_cannot_be_declared_costs_the_run_nothing(short_task: Path, monkeypatch, capsys) -> None:
    import mmpa_bt.app.run_stream as run_stream

    def refuse(self):
        raise RuntimeError("no publisher for you")

    monkeypatch.setattr(run_stream.RunStream, "start", refuse)
    outcome = run_task(short_task, load_robot_config(), out_dir=None, sim_options=SimOptions(seed=0))
    assert outcome.status == "failure" and outcome.reason == "EXECUTION_FAULT"          # what the fail node records
    assert outcome.report["reason_message"] == "fail node reached without a recorded reason"
    assert "not publishing the run for monitors" in capsys.readouterr().out


def test_a_monitor_listening_on_the_endpoint_sees_the_run(short_task: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with open_session(BusConfig(mode="peer", listen=[endpoint], connect=[], scouting_delay_ms=0)) as monitor:
        feed = RobotFeed(monitor, "sim")
        try:
            outcome = run_task(short_task, load_robot_config(), out_dir=None, printer=ProgressPrinter(quiet=True),
                               sim_options=SimOptions(seed=0, monitor_connect=(endpoint,)))
            deadline = time.monotonic() + 5
            while feed.presence != "finished":
                assert time.monotonic() < deadline, feed.view()
                time.sleep(0.01)
            final = feed.state.final
            assert final is not None and final["status"] == "failure" and final["reason"] == outcome.reason == "EXECUTION_FAULT"
            assert feed.state.node_count() == 3 and feed.state.status["0.1"] == "FAILURE"
            assert feed.state.outcome["0.0"] == "SUCCESS"
        finally:
            feed.close()
