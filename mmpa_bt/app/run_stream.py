"""What the runner publishes for monitors: snapshots, deltas, events, images (DESIGN.md §10).

The tick thread only notes what changed (:meth:`RunStream.post_tick`, :meth:`RunStream.event`:
a comparison of each node's status, a queue put); a background thread numbers the messages,
applies them to the stream's :class:`~mmpa_bt.app.run_state.RunState`, encodes and publishes
them, so the tick loop never waits for JSON or the bus.

Keys (drivers.bus.messages): deltas, events and the final status on ``runner/status`` (one
``seq`` per run; the existing fields ``nodes: [{path, status}]``, ``root``, ``reason`` and
``done`` are kept for older readers), the full snapshot on ``runner/snapshot`` at start and
every ``snapshot_period_s``, and the IPE images on ``runner/images`` (rendered in the
background thread, only while someone subscribes, or on a query). Queryables on
``runner/snapshot`` and ``runner/images`` answer the latest, so a late monitor gets the whole
picture at once (the periodic snapshot covers a monitor that may not query, e.g. the secure
profile's ``monitor`` role).
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
import uuid
from typing import Any

import numpy as np
import py_trees

from drivers.bus import messages as protocol
from mmpa_bt.app.run_state import RunState, is_ipe_record

log = logging.getLogger(__name__)

SNAPSHOT_PERIOD_S = 2.0
#: images are re-published this often (s) for monitors that cannot query
IMAGES_REPUBLISH_S = 6.0
#: how long :meth:`RunStream.finish` waits for the queue to drain (s)
FLUSH_TIMEOUT_S = 2.0


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if hasattr(o, "value"):            # enums (Reason)
        return o.value
    return str(o)


def _finite(o: Any) -> Any:
    if isinstance(o, float):
        return o if np.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def encode(msg: dict[str, Any]) -> bytes:
    """Compact JSON of a stream message (numpy values as numbers, non-finite numbers as null)."""
    try:
        return json.dumps(msg, default=_json_default, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        plain = json.loads(json.dumps(msg, default=_json_default))
        return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False).encode()


def tree_description(spec_root: Any, root: py_trees.behaviour.Behaviour) -> tuple[dict[str, Any], dict[str, Any]]:
    """The snapshot's tree (from the task spec: ids, paths, types, names, parameters) and the map
    node id -> built py_trees behaviour (the spec and the tree have the same shape)."""
    nodes: dict[str, py_trees.behaviour.Behaviour] = {}

    def describe(spec: Any, node: py_trees.behaviour.Behaviour, node_id: str, parent_path: str) -> dict[str, Any]:
        path = f"{parent_path}/{node.name}" if parent_path else node.name
        nodes[node_id] = node
        if len(spec.children) != len(node.children):
            raise ValueError(f"{node_id}: the spec has {len(spec.children)} children, the tree {len(node.children)}")
        return {"id": node_id, "path": path, "type": spec.type, "kind": spec.kind.value, "name": spec.name,
                "params": spec.params.model_dump(mode="json", exclude_none=True),
                "children": [describe(c, n, f"{node_id}.{i}", path)
                             for i, (c, n) in enumerate(zip(spec.children, node.children))]}

    return describe(spec_root, root, "0", ""), nodes


class RunStream:
    """Publishes one run on ``session`` for robot ``robot_id``; use as a context manager.

    ``spec``: the validated TaskSpec; ``root``: the tree built from it. ``capture_tap`` and
    ``bundle`` (optional) give the images. ``blackboard_keys``: the declared keys.
    """

    def __init__(self, session: Any, robot_id: str, spec: Any, root: py_trees.behaviour.Behaviour, *,
                 blackboard_keys: list[str] | tuple[str, ...] = (), capture_tap: Any = None, bundle: Any = None,
                 snapshot_period_s: float = SNAPSHOT_PERIOD_S, run_id: str | None = None):
        self.session = session
        self.robot_id = robot_id
        self.root = root
        self.snapshot_period_s = float(snapshot_period_s)
        self.capture_tap = capture_tap
        self.bundle = bundle
        self.t0 = time.monotonic()
        tree, self._nodes = tree_description(spec.tree, root)
        self._ids = {id(n): i for i, n in self._nodes.items()}
        self.state = RunState()
        self.state.run_id = run_id or uuid.uuid4().hex[:12]
        self.state.info = {"robot": robot_id, "task": spec.task, "task_file": str(spec.path), "started_unix": time.time()}
        self.state.tree = tree
        self.state.status = {i: n.status.name for i, n in self._nodes.items()}
        self.state.root_status = root.status.name
        self.state.blackboard_keys = sorted(blackboard_keys)
        self._last = {id(n): n.status.name for n in self._nodes.values()}
        self._queue: queue.Queue[tuple[str, Any] | None] = queue.Queue()
        self._lock = threading.Lock()            # the state and the images, against the query handlers
        self._images: dict[str, Any] | None = None
        self._pending_images: tuple[Any, ...] | None = None
        self._thread: threading.Thread | None = None
        self._declared: list[Any] = []
        self.published = 0

    @property
    def run_id(self) -> str:
        return str(self.state.run_id)

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> RunStream:
        s, r = self.session, self.robot_id
        self._status_pub = s.declare_publisher(protocol.runner_status_key(r))
        self._snapshot_pub = s.declare_publisher(protocol.runner_snapshot_key(r))
        self._images_pub = s.declare_publisher(protocol.runner_images_key(r))
        self._declared = [self._status_pub, self._snapshot_pub, self._images_pub,
                          s.declare_queryable(protocol.runner_snapshot_key(r), self._answer_snapshot),
                          s.declare_queryable(protocol.runner_images_key(r), self._answer_images)]
        self._thread = threading.Thread(target=self._loop, name=f"run-stream-{r}", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Publish what is queued (bounded), stop the thread, undeclare everything (idempotent)."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(FLUSH_TIMEOUT_S)
            self._thread = None
        for d in self._declared:
            try:
                d.undeclare()
            except Exception:           # the session may be closing: nothing left to undeclare
                pass
        self._declared = []

    def __enter__(self) -> RunStream:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- tick thread

    def post_tick(self, tree: Any = None) -> None:
        """py_trees post-tick handler: queue the nodes whose status changed (cheap)."""
        changed = []
        for node_id, node in self._nodes.items():
            status = node.status.name
            key = id(node)
            if self._last[key] != status:
                self._last[key] = status
                changed.append((node_id, status))
        if changed:
            self._queue.put(("delta", (changed, self.root.status.name, time.monotonic() - self.t0)))

    def event(self, ev: dict[str, Any]) -> None:
        """A progress event (RobotContext.on_event); an IPE iteration also takes the last capture."""
        capture = self.capture_tap.last if (self.capture_tap is not None and ev.get("type") == "ipe_iteration") else None
        self._queue.put(("event", (dict(ev), capture, time.monotonic() - self.t0)))

    def finish(self, status: str, reason: str | None, message: str | None, seconds: float | None = None) -> bool:
        """Queue the final status and wait (at most FLUSH_TIMEOUT_S) until it is published."""
        self.post_tick()
        done = threading.Event()
        self._queue.put(("final", (status, reason, message, seconds, time.monotonic() - self.t0, done)))
        return done.wait(FLUSH_TIMEOUT_S)

    # ---------------------------------------------------------------- background thread

    def _loop(self) -> None:
        self._publish_snapshot()
        next_snapshot = time.monotonic() + self.snapshot_period_s
        next_images = time.monotonic() + IMAGES_REPUBLISH_S
        while True:
            timeout = max(0.0, next_snapshot - time.monotonic())
            try:
                item = self._queue.get(timeout=timeout)
            except queue.Empty:
                item = ("tick", None)
            if item is None:
                self._drain()
                self._publish_snapshot()
                return
            try:
                self._handle(item)
            except Exception:            # never let a bad event stop the stream
                log.exception("run stream: could not publish %s", item[0])
            now = time.monotonic()
            if now >= next_snapshot:
                self._publish_snapshot()
                next_snapshot = now + self.snapshot_period_s
            if now >= next_images:
                next_images = now + IMAGES_REPUBLISH_S
                with self._lock:
                    images = self._images
                if images is not None:
                    self._images_pub.put(encode(images))

    def _drain(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                try:
                    self._handle(item)
                except Exception:
                    log.exception("run stream: could not publish %s", item[0])

    def _envelope(self, kind: str, t: float) -> dict[str, Any]:
        return {"v": protocol.SCHEMA_VERSION, "type": kind, "run_id": self.run_id, "seq": self.state.seq + 1, "t": t}

    def _publish(self, msg: dict[str, Any]) -> None:
        data = encode(msg)
        with self._lock:
            self.state.apply(json.loads(data))
        self._status_pub.put(data)
        self.published += 1

    def _handle(self, item: tuple[str, Any]) -> None:
        kind, payload = item
        if kind == "delta":
            changed, root, t = payload
            msg = self._envelope("delta", t)
            msg["nodes"] = [{"id": i, "path": self.state_path(i), "status": s} for i, s in changed]
            msg["root"] = root
            self._publish(msg)
        elif kind == "event":
            ev, capture, t = payload
            msg = self._envelope("event", t)
            msg["event"] = ev
            self._publish(msg)
            if capture is not None and self.bundle is not None:
                self._images_for(ev, capture, msg["seq"])
        elif kind == "final":
            status, reason, message, seconds, t, done = payload
            msg = self._envelope("final", t)
            msg.update({"status": status, "root": status.upper(), "reason": reason, "message": message,
                        "seconds": seconds, "done": True})
            self._publish(msg)
            self._publish_snapshot()
            done.set()

    def state_path(self, node_id: str) -> str:
        node = self._nodes[node_id]
        names = []
        n: Any = node
        while n is not None:
            names.append(n.name)
            n = n.parent
        return "/".join(reversed(names))

    def _publish_snapshot(self) -> None:
        with self._lock:
            self.state.t = time.monotonic() - self.t0
            data = encode(self.state.to_dict())
        self._snapshot_pub.put(data)

    # ---------------------------------------------------------------- images

    def _images_for(self, ev: dict[str, Any], capture: Any, seq: int) -> None:
        from mmpa_bt.geometry import T_from_xyzrpy

        dT_C = T_from_xyzrpy(ev["dT_C"]) if is_ipe_record(ev) and ev.get("dT_C") is not None else None
        args = (capture, dT_C, int(ev.get("k") or 0), seq)
        if self._images_pub.matching_status.matching:
            self._render(args, publish=True)
        else:
            with self._lock:
                self._pending_images = args         # rendered when someone asks

    def _render(self, args: tuple[Any, ...], publish: bool) -> dict[str, Any]:
        from mmpa_bt.app.run_images import render_images

        capture, dT_C, k, seq = args
        body = render_images(capture, dT_C, self.bundle)
        msg = {"v": protocol.SCHEMA_VERSION, "type": "images", "run_id": self.run_id, "k": k, "seq": seq, **body}
        with self._lock:
            self._images = msg
            self._pending_images = None
        if publish:
            self._images_pub.put(encode(msg))
        return msg

    # ---------------------------------------------------------------- queries (zenoh threads)

    def _answer_snapshot(self, query: Any) -> None:
        try:
            with self._lock:
                data = encode(self.state.to_dict())
            query.reply(query.key_expr, data)
        except Exception as exc:
            log.warning("run stream: snapshot query not answered: %s", exc)

    def _answer_images(self, query: Any) -> None:
        try:
            with self._lock:
                images, pending = self._images, self._pending_images
            if pending is not None:
                images = self._render(pending, publish=False)
            if images is not None:
                query.reply(query.key_expr, encode(images))
        except Exception as exc:
            log.warning("run stream: images query not answered: %s", exc)


class NoStream:
    """What the runner uses when the stream cannot be declared: the same calls, no messages."""

    def post_tick(self, tree: Any = None) -> None:
        pass

    def event(self, ev: dict[str, Any]) -> None:
        pass

    def finish(self, status: str, reason: str | None, message: str | None, seconds: float | None = None) -> bool:
        return True
