"""The monitor's server over a real bus: /api/snapshot before and during a run, unknown robots,
images, the WebSocket's pushes, the page's assets, and the runner's presence (lost / finished)."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient
from py_trees.common import Status

from drivers.bus.session import RunnerPresence
from mmpa_bt.app.monitor.feed import RobotFeed
from mmpa_bt.app.monitor.server import MonitorHub, create_app
from mmpa_bt.app.run_stream import RunStream
from tests.fakes.scripted_tree import scripted_tree

ROBOT = "r1"


def wait_until(pred, timeout_s: float = 5.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


@pytest.fixture
def monitor(sessions):
    """(runner session, feed, TestClient) with the feed on the other session of a loopback pair."""
    server, client = sessions
    feed = RobotFeed(client, ROBOT)
    try:
        with TestClient(create_app(MonitorHub({ROBOT: feed}))) as http:
            yield server, feed, http
    finally:
        feed.close()


def test_snapshot_before_any_run_and_unknown_robots(monitor) -> None:
    _, _, http = monitor
    r = http.get("/api/snapshot")
    assert r.status_code == 200
    assert r.json() == {"v": 1, "robots": {ROBOT: {"robot": ROBOT, "presence": "waiting", "run": None, "images": None,
                                                   "node_count": 0}}}
    assert http.get("/api/snapshot", params={"robot": "nobody"}).status_code == 404
    assert http.get("/api/images", params={"robot": ROBOT}).status_code == 404
    assert http.get("/api/images", params={"robot": "nobody"}).status_code == 404


def test_page_and_assets_are_served_from_the_package(monitor) -> None:
    _, _, http = monitor
    page = http.get("/")
    assert page.status_code == 200 and 'id="tree"' in page.text and "/static/app.js" in page.text
    assert "http" not in page.text.replace("http://www.w3.org", "")     # no CDN
    for asset in ("app.js", "style.css"):
        assert http.get(f"/static/{asset}").status_code == 200
    assert http.get("/static/nothing.js").status_code == 404


def test_a_run_seen_through_the_api_and_the_websocket(monitor) -> None:
    server, feed, http = monitor
    spec, root, leaves = scripted_tree()
    with RunnerPresence(server, ROBOT), RunStream(server, ROBOT, spec, root) as stream:
        wait_until(lambda: feed.presence == "alive", what="the runner's token")
        leaves["navigate"].next = Status.SUCCESS
        root.tick_once()
        stream.post_tick()
        wait_until(lambda: feed.state.seq >= 1 and feed.state.run_id == stream.run_id, what=str(feed.view()))
        view = http.get("/api/snapshot", params={"robot": ROBOT}).json()
        assert view["presence"] == "alive" and view["node_count"] == 11
        assert view["run"]["status"]["0.0.0"] == "SUCCESS" and view["run"]["status"]["0.0.1.0"] == "RUNNING"
        with http.websocket_connect("/ws") as ws:
            assert ws.receive_json() == {"kind": "hello", "robots": [ROBOT]}
            first = ws.receive_json()
            assert first["kind"] == "view" and first["view"]["run"]["seq"] == 1
            leaves["ipe"].next = Status.SUCCESS
            root.tick_once()
            stream.post_tick()
            pushed = ws.receive_json()                     # pushed, not polled
            assert pushed["kind"] == "view" and pushed["view"]["run"]["status"]["0.0.1.0"] == "SUCCESS"
        assert stream.finish("success", None, None)
        wait_until(lambda: feed.state.final is not None)
    wait_until(lambda: feed.presence == "finished", what=feed.presence)


def test_runner_lost_when_its_token_goes_before_the_final_status(monitor) -> None:
    server, feed, http = monitor
    spec, root, _ = scripted_tree()
    presence = RunnerPresence(server, ROBOT)
    with RunStream(server, ROBOT, spec, root):
        wait_until(lambda: feed.presence == "alive" and feed.state.run_id is not None)
        presence.close()
        wait_until(lambda: feed.presence == "lost", what=feed.presence)
    assert http.get("/api/snapshot").json()["robots"][ROBOT]["presence"] == "lost"
