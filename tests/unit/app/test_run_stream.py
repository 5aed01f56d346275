"""RunStream over real loopback zenoh sessions: the snapshot's content, sequence numbers, deltas
and events, the final status, a late subscriber's full picture, images, and the tick's cost."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from py_trees.common import Status

from behaviors.blackboard import KEYS
from drivers.bus import messages as protocol
from mmpa_bt.app.monitor.feed import RobotFeed
from mmpa_bt.app.run_images import MAX_MESSAGE_BYTES, CaptureTap
from mmpa_bt.app.run_state import RunState
from mmpa_bt.app.run_stream import RunStream, encode
from mmpa_bt.app.tree import render_ascii
from mmpa_bt.rgbd import Intrinsics, RGBDFrame
from tests.fakes.scripted_tree import scripted_tree

ROBOT = "r1"


class Inbox:
    """Every message received on a key, decoded; wait_for(pred) with a deadline."""

    def __init__(self, session, key: str):
        self.msgs: list[dict] = []
        self.cond = threading.Condition()
        self.sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        with self.cond:
            self.msgs.append(json.loads(sample.payload.to_bytes()))
            self.cond.notify_all()

    def wait_for(self, pred, timeout_s: float = 5.0) -> list[dict]:
        with self.cond:
            assert self.cond.wait_for(lambda: pred(self.msgs), timeout=timeout_s), self.msgs[-3:]
            return list(self.msgs)

    def close(self) -> None:
        self.sub.undeclare()


def tick(root) -> None:
    root.tick_once()


def wait_matched(session, key: str, timeout_s: float = 5.0) -> None:
    """Until a subscription on ``key`` has reached ``session`` (what a publisher there would match)."""
    probe = session.declare_publisher(key)
    try:
        deadline = time.monotonic() + timeout_s
        while not probe.matching_status.matching:
            assert time.monotonic() < deadline, f"no subscriber of {key} reached the session"
            time.sleep(0.005)
    finally:
        probe.undeclare()


@pytest.fixture
def tree():
    return scripted_tree()


def test_snapshot_describes_the_whole_tree(sessions, tree) -> None:
    server, client = sessions
    spec, root, _ = tree
    snaps = Inbox(client, protocol.runner_snapshot_key(ROBOT))
    wait_matched(server, protocol.runner_snapshot_key(ROBOT))
    with RunStream(server, ROBOT, spec, root, blackboard_keys=list(KEYS)) as stream:
        msgs = snaps.wait_for(lambda m: len(m) >= 1)
    snaps.close()
    snap = msgs[0]
    assert snap["type"] == "snapshot" and snap["run_id"] == stream.run_id and snap["seq"] == 0
    assert snap["robot"] == ROBOT and snap["task"] == "open_valve" and snap["blackboard_keys"] == sorted(KEYS)
    nodes = []

    def walk(n):
        nodes.append(n)
        for c in n["children"]:
            walk(c)

    walk(snap["tree"])
    assert len(nodes) == len(render_ascii(spec).splitlines()) == 11     # what `mmpa show` prints
    assert [n["type"] for n in nodes] == [s.type for s in spec.nodes()]
    by_type = {n["type"]: n for n in nodes}
    assert by_type["ipe"]["id"] == "0.0.1.0" and by_type["ipe"]["path"] == "do_or_recover/open_valve/retry/ipe"
    assert by_type["ipe"]["params"]["alpha"] == {"translation_m": 0.002, "rotation_deg": 0.5}
    assert by_type["retry"]["params"]["attempts"] == 5 and by_type["retry"]["kind"] == "decorator"
    assert set(snap["status"]) == {n["id"] for n in nodes} and set(snap["status"].values()) == {"INVALID"}


def test_deltas_events_and_final_in_one_sequence(sessions, tree) -> None:
    server, client = sessions
    spec, root, leaves = tree
    status = Inbox(client, protocol.runner_status_key(ROBOT))
    snaps = Inbox(client, protocol.runner_snapshot_key(ROBOT))
    wait_matched(server, protocol.runner_status_key(ROBOT))
    wait_matched(server, protocol.runner_snapshot_key(ROBOT))
    with RunStream(server, ROBOT, spec, root, snapshot_period_s=0.2) as stream:
        tick(root)
        stream.post_tick()
        stream.event({"type": "navigate", "state": "started"})
        leaves["navigate"].next = Status.SUCCESS
        tick(root)
        stream.post_tick()
        stream.post_tick()                        # nothing changed: no message
        stream.event({"type": "ipe_iteration", "k": 1, "translation_m": 0.001, "rotation_deg": 0.1, "converged": True,
                      "dT_C": np.array([0.001, 0, 0, 0, 0, 0.1]), "fitness": np.float64(0.9)})
        assert stream.finish("success", None, None, seconds=1.5)
        msgs = status.wait_for(lambda m: any(x["type"] == "final" for x in m))
    status.close()
    assert [m["seq"] for m in msgs] == list(range(1, len(msgs) + 1))
    assert [m["type"] for m in msgs] == ["delta", "event", "delta", "event", "final"]
    first = msgs[0]
    assert first["run_id"] == stream.run_id
    assert {n["id"]: n["status"] for n in first["nodes"]} == {"0": "RUNNING", "0.0": "RUNNING", "0.0.0": "RUNNING"}
    assert all(n["path"].startswith("do_or_recover") for n in first["nodes"]) and first["root"] == "RUNNING"
    second = msgs[2]
    assert {n["id"]: n["status"] for n in second["nodes"]} == {"0.0.0": "SUCCESS", "0.0.1": "RUNNING", "0.0.1.0": "RUNNING"}
    assert msgs[3]["event"]["dT_C"] == [0.001, 0, 0, 0, 0, 0.1]
    assert msgs[-1] | {"t": 0} == {"v": 1, "type": "final", "run_id": stream.run_id, "seq": 5, "t": 0, "status": "success",
                                   "root": "SUCCESS", "reason": None, "message": None, "seconds": 1.5, "done": True}
    # a monitor that applied the first snapshot and every message after it has the stream's own state
    first_snapshot = snaps.wait_for(lambda m: len(m) >= 1)[0]
    snaps.close()
    assert first_snapshot["seq"] == 0
    mirror = RunState()
    mirror.apply(first_snapshot)
    for m in msgs:
        assert mirror.apply(m)
    assert mirror.status == stream.state.status and mirror.final == stream.state.final
    assert [r["k"] for r in mirror.ipe] == [1]


def test_a_late_subscriber_gets_the_whole_picture(sessions, tree) -> None:
    """A monitor that starts after navigate finished queries the snapshot and shows every status."""
    server, client = sessions
    spec, root, leaves = tree
    with RunStream(server, ROBOT, spec, root) as stream:
        leaves["navigate"].next = Status.SUCCESS
        tick(root)
        stream.post_tick()
        stream.event({"type": "navigate", "state": "succeeded"})
        deadline = time.monotonic() + 5
        while stream.state.seq < 2:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        feed = RobotFeed(client, ROBOT)           # no runner token here: the feed queries at once
        try:
            deadline = time.monotonic() + 5
            while feed.state.seq < 2:
                assert time.monotonic() < deadline, feed.view()
                time.sleep(0.01)
            view = feed.view()
            assert view["node_count"] == 11 and view["run"]["run_id"] == stream.run_id
            assert view["run"]["status"] == stream.state.status
            assert view["run"]["status"]["0.0.0"] == "SUCCESS" and view["run"]["status"]["0.0.1.0"] == "RUNNING"
            assert [e["type"] for e in view["run"]["events"]] == ["navigate"]
            # a message that skips a seq makes the feed ask again, and it catches up
            feed._apply(encode({"v": 1, "type": "delta", "run_id": stream.run_id, "seq": 9, "t": 1.0,
                                "nodes": [{"id": "0", "status": "FAILURE"}], "root": "FAILURE"}))
            stream.event({"type": "motion", "state": "started", "id": "arm-1", "purpose": "ipe"})
            deadline = time.monotonic() + 5
            while feed.state.seq < 3:
                assert time.monotonic() < deadline, feed.view()
                time.sleep(0.01)
            assert feed.state.status["0"] == "RUNNING"       # the skipping message was never applied
            feed._apply(b"{not json")
            assert feed.bad_messages == 1
        finally:
            feed.close()


def _frame(seed: int = 0) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    K = Intrinsics(fx=300.0, fy=300.0, cx=159.5, cy=119.5, width=320, height=240)
    return RGBDFrame(color=rng.integers(0, 256, (240, 320, 3), dtype=np.uint8),
                     depth=np.full((240, 320), 0.5, dtype=np.float32), intrinsics=K)


class _Bundle:
    def __init__(self, frame: RGBDFrame):
        self.reference_frame = frame
        self.reference = None


class _Camera:
    def __init__(self):
        self.frame = _frame(1)

    def capture(self) -> RGBDFrame:
        return self.frame

    def is_alive(self) -> bool:
        return True


@pytest.mark.parametrize("subscribed", [True, False])
def test_images_published_to_a_subscriber_or_rendered_on_query(sessions, tree, subscribed: bool) -> None:
    server, client = sessions
    spec, root, _ = tree
    tap = CaptureTap(_Camera())
    images = Inbox(client, protocol.runner_images_key(ROBOT)) if subscribed else None
    if subscribed:
        wait_matched(server, protocol.runner_images_key(ROBOT))
    with RunStream(server, ROBOT, spec, root, capture_tap=tap, bundle=_Bundle(_frame(0))) as stream:
        tap.capture()
        stream.event({"type": "ipe_iteration", "k": 2, "translation_m": 0.0, "rotation_deg": 0.0, "converged": True,
                      "dT_C": [0, 0, 0, 0, 0, 0]})
        if subscribed:
            msg = images.wait_for(lambda m: len(m) >= 1)[0]
            images.close()
        else:
            from drivers.bus.session import query

            deadline = time.monotonic() + 5
            while stream.state.seq < 1:
                assert time.monotonic() < deadline
                time.sleep(0.01)
            data = query(client, protocol.runner_images_key(ROBOT), b"", 5.0)
            assert len(data) < MAX_MESSAGE_BYTES
            msg = json.loads(data)
    assert msg["type"] == "images" and msg["k"] == 2 and msg["run_id"] == stream.run_id and msg["seq"] == 1
    assert msg["capture"] and msg["taught"] and msg["overlay"] and msg["overlay_points"] > 1000


def test_post_tick_is_cheap(tree) -> None:
    """The tick thread only compares statuses and queues: microseconds on 11 nodes."""

    class NoSession:
        def declare_publisher(self, key):
            return type("P", (), {"put": lambda self, d: None, "undeclare": lambda self: None,
                                  "matching_status": type("M", (), {"matching": False})()})()

        def declare_queryable(self, key, cb):
            return type("Q", (), {"undeclare": lambda self: None})()

    spec, root, leaves = tree
    with RunStream(NoSession(), ROBOT, spec, root) as stream:
        costs = []
        for i in range(400):
            leaves["navigate"].next = Status.SUCCESS if i % 2 else Status.RUNNING
            tick(root)
            t0 = time.perf_counter()
            stream.post_tick()
            costs.append(time.perf_counter() - t0)
    # measured 4-8 us median (2 shared cores, 11 nodes); about twice that
    assert float(np.median(costs)) < 16e-6, f"post_tick median {np.median(costs) * 1e6:.1f} us"
