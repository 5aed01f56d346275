"""The state of one run as the runner's stream describes it, and the messages that change it.

The runner (mmpa_bt.app.run_stream) and every monitor (mmpa_bt.app.monitor) keep the same
:class:`RunState`: the runner applies each message it publishes to its own copy, so that its
snapshot is exactly what a monitor has after applying the same messages.

Messages (JSON objects, ``"v": 1``; ``t`` is seconds since the run started, monotonic):

- ``snapshot`` (``mmpa/<robot>/runner/snapshot``): the whole state (:meth:`RunState.to_dict`):
  ``run_id``, ``seq``, robot, task, task file, the tree (nested ``{id, path, type, kind, name,
  params, children}``; ids are child indices from the root, ``"0"``, ``"0.1"``, ...), every
  node's status by id, ``outcome``: the last SUCCESS or FAILURE each node ended with (py_trees
  resets a finished branch to INVALID when a selector moves on; the page still shows how it
  ended), the blackboard's declared keys, IPE records, the latest events, the final
  status. ``seq`` is that of the last message it includes.
- on ``mmpa/<robot>/runner/status``, one sequence ``seq = 1, 2, ...`` per run:
  ``delta`` (``nodes: [{id, path, status}]``, ``root``: the root's status), ``event``
  (``event``: a progress event ``{type, ...}``; an ``ipe_iteration`` with ``translation_m`` is
  also an IPE record: ``k, dT_C [x, y, z, roll, pitch, yaw] (m, deg), translation_m,
  rotation_deg, alpha, fitness, register_s, converged``) and ``final`` (``status``
  success/failure, ``root``, ``reason``, ``message``, ``done: true``).

A message of another run, or one that skips a ``seq``, cannot be applied: :meth:`RunState.apply`
returns False and the monitor asks for a snapshot. Older messages (``seq`` at or below the
state's) are ignored.
"""

from __future__ import annotations

from collections import deque
from typing import Any

from drivers.bus.messages import SCHEMA_VERSION, ProtocolError

#: node statuses (py_trees.common.Status names)
STATUSES = ("INVALID", "RUNNING", "SUCCESS", "FAILURE")
#: events kept in the state (and so in every snapshot); older ones are dropped
MAX_EVENTS = 300
#: IPE records kept (beta bounds them far below this)
MAX_IPE_RECORDS = 1000
MESSAGE_TYPES = ("snapshot", "delta", "event", "final")


def is_ipe_record(event: dict[str, Any]) -> bool:
    """True for an ``ipe_iteration`` event that produced an estimate (what report.json's
    ``ipe.iterations`` records; a failed registration is an event, not a record)."""
    return event.get("type") == "ipe_iteration" and "translation_m" in event


class RunState:
    """One run: tree, statuses, IPE records, events, final status; built from messages."""

    def __init__(self) -> None:
        self.run_id: str | None = None
        self.seq = 0
        self.t = 0.0
        self.info: dict[str, Any] = {}             # robot, task, task_file, started_unix
        self.tree: dict[str, Any] | None = None
        self.status: dict[str, str] = {}
        self.outcome: dict[str, str] = {}           # node id -> the last SUCCESS / FAILURE it ended with
        self.root_status = "INVALID"
        self.blackboard_keys: list[str] = []
        self.ipe: list[dict[str, Any]] = []
        self.events: deque[dict[str, Any]] = deque(maxlen=MAX_EVENTS)
        self.final: dict[str, Any] | None = None

    # ------------------------------------------------------------------ reading

    def to_dict(self) -> dict[str, Any]:
        """The snapshot message of this state."""
        return {"v": SCHEMA_VERSION, "type": "snapshot", "run_id": self.run_id, "seq": self.seq, "t": self.t,
                **self.info, "tree": self.tree, "status": dict(self.status), "outcome": dict(self.outcome), "root": self.root_status,
                "blackboard_keys": list(self.blackboard_keys), "ipe": list(self.ipe), "events": list(self.events),
                "final": self.final}

    def node_count(self) -> int:
        """Nodes in the tree (0 before a snapshot)."""
        def count(node: dict[str, Any]) -> int:
            return 1 + sum(count(c) for c in node.get("children") or [])

        return count(self.tree) if self.tree else 0

    # ------------------------------------------------------------------ writing

    def apply(self, msg: dict[str, Any]) -> bool:
        """Apply one message; False when it cannot be (another run, a gap in ``seq``: ask for a
        snapshot). Raises ProtocolError for a malformed message."""
        kind = msg.get("type")
        if kind not in MESSAGE_TYPES:
            raise ProtocolError(f"type {kind!r}: expected one of {', '.join(MESSAGE_TYPES)}")
        run_id, seq = msg.get("run_id"), msg.get("seq")
        if not isinstance(run_id, str) or not run_id:
            raise ProtocolError("run_id: expected a non-empty string")
        if type(seq) is not int or seq < 0:
            raise ProtocolError(f"seq {seq!r}: expected an integer >= 0")
        if kind == "snapshot":
            if run_id == self.run_id and seq < self.seq:
                return True                                   # older than what is known
            self._load_snapshot(msg)
            return True
        if run_id != self.run_id:
            return False
        if seq <= self.seq:
            return True
        if seq != self.seq + 1:
            return False
        getattr(self, f"_apply_{kind}")(msg)
        self.seq = seq
        self.t = _number(msg.get("t", self.t), "t")
        return True

    def _load_snapshot(self, msg: dict[str, Any]) -> None:
        tree = msg.get("tree")
        status = msg.get("status")
        if not isinstance(tree, dict) or not isinstance(status, dict):
            raise ProtocolError("snapshot: tree and status must be objects")
        for value in status.values():
            _check_status(value)
        self.run_id = msg["run_id"]
        self.seq = msg["seq"]
        self.t = _number(msg.get("t", 0.0), "t")
        self.info = {k: msg.get(k) for k in ("robot", "task", "task_file", "started_unix")}
        self.tree = tree
        self.status = {str(k): str(v) for k, v in status.items()}
        outcome = msg.get("outcome") or {}
        if not isinstance(outcome, dict):
            raise ProtocolError("snapshot: outcome must be an object")
        self.outcome = {str(k): _check_status(v) for k, v in outcome.items()}
        self.root_status = _check_status(msg.get("root", "INVALID"))
        self.blackboard_keys = [str(k) for k in msg.get("blackboard_keys") or []]
        self.ipe = [r for r in msg.get("ipe") or [] if isinstance(r, dict)][-MAX_IPE_RECORDS:]
        self.events = deque((e for e in msg.get("events") or [] if isinstance(e, dict)), maxlen=MAX_EVENTS)
        final = msg.get("final")
        self.final = final if isinstance(final, dict) else None

    def _apply_delta(self, msg: dict[str, Any]) -> None:
        nodes = msg.get("nodes")
        if not isinstance(nodes, list):
            raise ProtocolError("delta: nodes must be a list")
        for node in nodes:
            if not isinstance(node, dict) or not isinstance(node.get("id"), str):
                raise ProtocolError("delta: every node needs an id")
            status = self.status[node["id"]] = _check_status(node.get("status"))
            if status in ("SUCCESS", "FAILURE"):
                self.outcome[node["id"]] = status
        self.root_status = _check_status(msg.get("root", self.root_status))

    def _apply_event(self, msg: dict[str, Any]) -> None:
        event = msg.get("event")
        if not isinstance(event, dict) or not isinstance(event.get("type"), str):
            raise ProtocolError("event: expected an object with a type")
        event = {**event, "seq": msg["seq"], "t": msg.get("t")}
        self.events.append(event)
        if is_ipe_record(event) and len(self.ipe) < MAX_IPE_RECORDS:
            self.ipe.append(event)

    def _apply_final(self, msg: dict[str, Any]) -> None:
        status = msg.get("status")
        if status not in ("success", "failure"):
            raise ProtocolError(f"final: status {status!r}: expected success or failure")
        self.final = {"status": status, "reason": msg.get("reason"), "message": msg.get("message"),
                      "seconds": msg.get("seconds")}
        self.root_status = _check_status(msg.get("root", self.root_status))


def _check_status(value: Any) -> str:
    if value not in STATUSES:
        raise ProtocolError(f"status {value!r}: expected one of {', '.join(STATUSES)}")
    return str(value)


def _number(value: Any, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"{name}: expected a number, got {value!r}")
    return float(value)
