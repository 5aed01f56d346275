"""RunState: a snapshot, then deltas, events and the final status in sequence; gaps, other runs
and malformed messages."""

from __future__ import annotations

import pytest

from drivers.bus.messages import ProtocolError
from mmpa_bt.app.run_state import MAX_EVENTS, RunState, is_ipe_record

TREE = {"id": "0", "path": "root", "type": "sequence", "kind": "composite", "name": "root", "params": {},
        "children": [{"id": "0.0", "path": "root/ipe", "type": "ipe", "kind": "leaf", "name": "ipe", "params": {},
                      "children": []}]}


def snapshot(run_id: str = "run1", seq: int = 0, **over) -> dict:
    msg = {"v": 1, "type": "snapshot", "run_id": run_id, "seq": seq, "t": 0.0, "robot": "sim", "task": "t",
           "tree": TREE, "status": {"0": "INVALID", "0.0": "INVALID"}, "root": "INVALID",
           "blackboard_keys": ["dT_B"], "ipe": [], "events": [], "final": None}
    msg.update(over)
    return msg


def delta(seq: int, status: str = "RUNNING", run_id: str = "run1") -> dict:
    return {"v": 1, "type": "delta", "run_id": run_id, "seq": seq, "t": 0.1 * seq,
            "nodes": [{"id": "0.0", "path": "root/ipe", "status": status}], "root": status}


def event(seq: int, ev: dict) -> dict:
    return {"v": 1, "type": "event", "run_id": "run1", "seq": seq, "t": 0.1 * seq, "event": ev}


RECORD = {"type": "ipe_iteration", "k": 1, "translation_m": 0.003, "rotation_deg": 0.2, "converged": False,
          "alpha": {"translation_m": 0.002, "rotation_deg": 0.5}, "fitness": 0.9, "register_s": 0.3,
          "dT_C": [0.003, 0, 0, 0, 0, 0.2]}


def test_snapshot_then_messages_in_sequence() -> None:
    s = RunState()
    assert s.apply(snapshot()) and s.node_count() == 2 and s.seq == 0
    assert s.apply(delta(1))
    assert s.status["0.0"] == "RUNNING" and s.root_status == "RUNNING"
    assert s.apply(event(2, RECORD))
    assert s.apply(event(3, {"type": "ipe_iteration", "k": 2, "failure": "no overlap", "converged": False}))
    assert s.apply({"v": 1, "type": "final", "run_id": "run1", "seq": 4, "t": 1.0, "status": "failure",
                    "root": "FAILURE", "reason": "IPE_NOT_CONVERGED", "message": "above alpha"})
    assert s.outcome == {}
    assert s.apply(delta(5, "FAILURE")) and s.apply(delta(6, "INVALID"))    # a selector moved on: reset
    assert s.status["0.0"] == "INVALID" and s.outcome == {"0.0": "FAILURE"}  # ... but how it ended is kept
    assert s.seq == 6 and [e["seq"] for e in s.events] == [2, 3]
    assert [r["k"] for r in s.ipe] == [1]          # a failed registration is an event, not a record
    assert s.final == {"status": "failure", "reason": "IPE_NOT_CONVERGED", "message": "above alpha", "seconds": None}
    again = RunState()
    assert again.apply(s.to_dict())                # a snapshot of the state is the same state
    assert again.to_dict() == s.to_dict()


def test_gap_and_other_run_ask_for_a_snapshot_old_messages_are_ignored() -> None:
    s = RunState()
    assert not s.apply(delta(1))                   # nothing known yet: needs a snapshot
    s.apply(snapshot(seq=5))
    assert s.apply(delta(3)) and s.status["0.0"] == "INVALID"   # older than the snapshot: ignored
    assert not s.apply(delta(7))                   # seq 6 missing
    assert not s.apply(delta(6, run_id="run2"))    # another run
    assert s.seq == 5
    assert s.apply(delta(6, "SUCCESS")) and s.status["0.0"] == "SUCCESS"
    assert s.apply(snapshot(seq=2)) and s.seq == 6              # an older snapshot of this run: ignored
    assert s.apply(snapshot(run_id="run2", seq=0)) and s.run_id == "run2" and s.status["0.0"] == "INVALID"


@pytest.mark.parametrize("bad, match", [
    ({"type": "nonsense"}, "type"),
    ({"run_id": ""}, "run_id"),
    ({"seq": -1}, "seq"),
    ({"seq": 1.5}, "seq"),
    ({"nodes": [{"id": "0.0", "status": "DONE"}]}, "status"),
    ({"nodes": [{"status": "RUNNING"}]}, "id"),
    ({"nodes": "0.0"}, "nodes"),
    ({"t": "soon"}, "t"),
])
def test_malformed_delta_is_refused(bad: dict, match: str) -> None:
    s = RunState()
    s.apply(snapshot())
    with pytest.raises(ProtocolError, match=match):
        s.apply({**delta(1), **bad})


def test_malformed_snapshot_event_and_final_are_refused() -> None:
    s = RunState()
    with pytest.raises(ProtocolError, match="tree"):
        s.apply(snapshot(tree=None))
    with pytest.raises(ProtocolError, match="status"):
        s.apply(snapshot(status={"0": "BUSY"}))
    with pytest.raises(ProtocolError, match="outcome"):
        s.apply(snapshot(outcome=["0"]))
    s.apply(snapshot())
    with pytest.raises(ProtocolError, match="event"):
        s.apply(event(1, {"k": 1}))
    with pytest.raises(ProtocolError, match="final"):
        s.apply({"v": 1, "type": "final", "run_id": "run1", "seq": 1, "status": "maybe"})


def test_events_are_bounded_records_kept() -> None:
    s = RunState()
    s.apply(snapshot())
    for seq in range(1, MAX_EVENTS + 11):
        s.apply(event(seq, {"type": "motion", "state": "started"} if seq > 1 else RECORD))
    assert len(s.events) == MAX_EVENTS and s.events[0]["seq"] == 11
    assert len(s.ipe) == 1 and is_ipe_record(s.ipe[0])
