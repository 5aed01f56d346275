"""Expose any driver implementation on the bus (DESIGN.md §7-8).

:func:`serve_drivers` declares, for each driver object given (anything implementing
``ArmClient`` / ``CameraClient`` / ``BaseClient`` of :mod:`drivers.interfaces`), one
queryable per method at ``mmpa/<robot>/<driver>/<method>`` (see :mod:`drivers.bus.messages`
for the messages), then the driver's liveliness token ``mmpa/<robot>/<driver>/alive``
(declared last, so a client that sees the token can reach every method). An arm also
gets the ``TeachableArmClient`` methods (ik, move_linear, set_freedrive, start_recording,
stop_recording); a driver object that lacks one replies ``NOT_SUPPORTED`` to it.

Threading: each driver has one worker thread that answers its queries in arrival
order; every call into any driver of one server holds one shared lock, so drivers that
share state (the simulated world) need no locking of their own. A slow call (a camera
capture) therefore delays the others of the same server; serve drivers from separate
processes when that matters.

Safety: the server watches the runner's token ``mmpa/<robot>/runner/alive``. When it
disappears after having been present, the arm is stopped if it is moving (or its state
cannot be read) and every navigation started through this server that is still running
is cancelled.

Errors never crash a queryable: a malformed request gets ``BAD_REQUEST`` and the driver
is not called; ``DriverError(code, msg)`` from the driver is replied with that code;
any other exception (or a malformed return value) is logged and replied as
``DRIVER_ERROR`` with its message.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from drivers.bus import messages as protocol
from drivers.bus.session import AliveToken, LivelinessWatcher
from drivers.interfaces import ArmClient, BaseClient, CameraClient, DriverError
from mmpa_bt.reasons import ErrorCode

log = logging.getLogger(__name__)

_JSON = zenoh.Encoding.APPLICATION_JSON
_BINARY = zenoh.Encoding.APPLICATION_OCTET_STREAM


@dataclass(frozen=True)
class _Method:
    """One served method: parse the request, call the driver, encode the reply."""

    parse: Callable[[dict[str, Any]], tuple[Any, ...]]   # ProtocolError -> BAD_REQUEST
    call: Callable[..., Any]                             # DriverError -> its code
    encode: Callable[[Any], bytes]                       # failure -> DRIVER_ERROR
    binary: bool = False


def _late(obj: Any, name: str) -> Callable[..., Any]:
    """Call ``obj.<name>`` looked up at call time (a driver may replace its methods)."""
    return lambda *args: getattr(obj, name)(*args)


def _optional(obj: Any, name: str, driver: str) -> Callable[..., Any]:
    """Like :func:`_late` for a method the driver may lack: NOT_SUPPORTED when it does."""
    def call(*args: Any) -> Any:
        fn = getattr(obj, name, None)
        if not callable(fn):
            raise DriverError(ErrorCode.NOT_SUPPORTED, f"the {driver} driver ({type(obj).__name__}) "
                                                       f"does not support {name}()")
        return fn(*args)
    return call


def _no_args(_req: dict[str, Any]) -> tuple[()]:
    return ()


def _ok_empty(_result: Any) -> bytes:
    return protocol.encode_ok()


def _id_reply(field: str) -> Callable[[Any], bytes]:
    def encode(value: Any) -> bytes:
        if not isinstance(value, str) or not value:
            raise protocol.ProtocolError(f"driver returned {field} {value!r}: expected a non-empty string")
        return protocol.encode_ok({field: value})
    return encode


def _str_arg(field: str) -> Callable[[dict[str, Any]], tuple[str]]:
    return lambda req: (protocol.get_str(req, field),)


class _Worker:
    """A thread answering the queries of one driver in arrival order."""

    def __init__(self, name: str, handle: Callable[[str, _Method, zenoh.Query], None]):
        self.name = name
        self._handle = handle
        self._queue: queue.Queue[tuple[str, _Method, zenoh.Query] | None] = queue.Queue()
        self._thread = threading.Thread(target=self._run, name=f"mmpa-serve-{name}", daemon=True)
        self._thread.start()

    def submit(self, key_expr: str, method: _Method, q: zenoh.Query) -> None:
        self._queue.put((key_expr, method, q))

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                break
            self._handle(*item)
        while True:   # answer what arrived after close, so no client waits for its timeout
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if item is not None:
                _reply_error(item[0], item[2], ErrorCode.DRIVER_LOST, f"{self.name} server closed")

    def stop(self, join_timeout_s: float = 5.0) -> None:
        self._queue.put(None)
        self._thread.join(join_timeout_s)
        if self._thread.is_alive():
            log.warning("serve worker %s still busy in a driver call after %.1f s", self.name, join_timeout_s)


def _reply_error(key_expr: str, q: zenoh.Query, code: str, message: str) -> None:
    try:
        q.reply_err(protocol.encode_error(code, message), encoding=_JSON)
    except zenoh.ZError as exc:   # query timed out or session closed
        log.debug("cannot send error reply on %s: %s", key_expr, exc)
    finally:
        _drop(q)


def _drop(q: zenoh.Query) -> None:
    try:
        q.drop()
    except zenoh.ZError:
        pass


class DriverServer:
    """The queryables, tokens and runner watch of :func:`serve_drivers`; close() ends them."""

    def __init__(self, session: zenoh.Session, robot_id: str, arm: ArmClient | None = None,
                 camera: CameraClient | None = None, base: BaseClient | None = None,
                 extra: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] | None = None,
                 watch_runner: bool = True):
        for obj, proto, name in ((arm, ArmClient, "arm"), (camera, CameraClient, "camera"),
                                 (base, BaseClient, "base")):
            if obj is not None and not isinstance(obj, proto):
                raise TypeError(f"{name}: {type(obj).__name__} does not implement {proto.__name__}")
        self.robot_id = robot_id
        self.arm, self.camera, self.base = arm, camera, base
        self._session = session
        self._lock = threading.RLock()              # serialises every driver call
        self._workers: list[_Worker] = []
        self._queryables: list[Any] = []
        self._tokens: list[AliveToken] = []
        self._runner_watch: LivelinessWatcher | None = None
        self._runner_seen = False
        self._active_navs: set[str] = set()
        self._state_lock = threading.Lock()
        self._safety_stops = 0
        self._closed = False
        self.keys: list[str] = []
        try:
            self._declare_all(extra or {})
            if watch_runner and (arm is not None or base is not None):
                self._runner_watch = LivelinessWatcher(session, protocol.runner_alive_key(robot_id),
                                                       on_change=self._on_runner_change)
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------- declaring

    def _declare_all(self, extra: dict[str, Callable[[dict[str, Any]], dict[str, Any]]]) -> None:
        r = self.robot_id
        if self.arm is not None:
            arm = self.arm
            self._serve("arm", {
                protocol.key(r, "arm", "state"): _Method(
                    _no_args, _late(arm, "get_state"), lambda s: protocol.encode_ok(protocol.arm_state_to_msg(s))),
                protocol.key(r, "arm", "move_joints"): _Method(
                    protocol.parse_move_joints_request, _late(arm, "move_joints"), _id_reply("motion_id")),
                protocol.key(r, "arm", "motion_status"): _Method(
                    _str_arg("motion_id"), _late(arm, "motion_status"),
                    lambda s: protocol.encode_ok({"status": protocol.motion_status_to_msg(s)})),
                protocol.key(r, "arm", "stop"): _Method(_no_args, _late(arm, "stop"), _ok_empty),
                # TeachableArmClient (optional: NOT_SUPPORTED when the driver lacks the method)
                protocol.key(r, "arm", "ik"): _Method(
                    protocol.parse_ik_request, _optional(arm, "ik", "arm"),
                    lambda q: protocol.encode_ok(protocol.ik_reply(q))),
                protocol.key(r, "arm", "move_linear"): _Method(
                    protocol.parse_move_linear_request, _optional(arm, "move_linear", "arm"), _id_reply("motion_id")),
                protocol.key(r, "arm", "set_freedrive"): _Method(
                    protocol.parse_freedrive_request, _optional(arm, "set_freedrive", "arm"), _ok_empty),
                protocol.key(r, "arm", "start_recording"): _Method(
                    protocol.parse_start_recording_request, _optional(arm, "start_recording", "arm"), _ok_empty),
                protocol.key(r, "arm", "stop_recording"): _Method(
                    _no_args, _optional(arm, "stop_recording", "arm"),
                    lambda p: protocol.encode_ok(protocol.taught_path_to_msg(p))),
            })
        if self.camera is not None:
            self._serve("camera", {
                protocol.key(r, "camera", "capture"): _Method(
                    _no_args, _late(self.camera, "capture"), protocol.encode_rgbd, binary=True),
            })
        if self.base is not None:
            base = self.base
            self._serve("base", {
                protocol.key(r, "base", "navigate"): _Method(
                    lambda req: (protocol.parse_navigate_request(req),), self._navigate, _id_reply("nav_id")),
                protocol.key(r, "base", "navigation_status"): _Method(
                    _str_arg("nav_id"), _late(base, "navigation_status"),
                    lambda s: protocol.encode_ok({"status": protocol.motion_status_to_msg(s)})),
                protocol.key(r, "base", "cancel"): _Method(_str_arg("nav_id"), _late(base, "cancel"), _ok_empty),
                protocol.key(r, "base", "pose"): _Method(
                    _no_args, _late(base, "get_pose"), lambda T: protocol.encode_ok(protocol.pose_to_msg(T))),
            })
        for name, fn in extra.items():
            self._serve(name, {protocol.extra_key(r, name): _Method(
                lambda req: ({k: v for k, v in req.items() if k != "v"},), fn, _encode_extra)},
                token=False)

    def _serve(self, driver: str, methods: dict[str, _Method], token: bool = True) -> None:
        worker = _Worker(f"{self.robot_id}/{driver}", self._handle)
        self._workers.append(worker)
        for key_expr, method in methods.items():
            def on_query(q: zenoh.Query, key_expr: str = key_expr, method: _Method = method) -> None:
                worker.submit(key_expr, method, q)
            self._queryables.append(self._session.declare_queryable(key_expr, on_query))
            self.keys.append(key_expr)
        if token:
            self._tokens.append(AliveToken(self._session, protocol.alive_key(self.robot_id, driver)))

    # ---------------------------------------------------------------- answering

    def _handle(self, key_expr: str, method: _Method, q: zenoh.Query) -> None:
        try:
            payload = q.payload.to_bytes() if q.payload is not None else None
            try:
                args = method.parse(protocol.decode_request(payload))
            except Exception as exc:   # ProtocolError, or any other surprise in the payload
                log.info("bad request on %s: %s", key_expr, exc)
                return _reply_error(key_expr, q, ErrorCode.BAD_REQUEST, f"{key_expr}: {exc}")
            try:
                with self._lock:
                    result = method.call(*args)
            except DriverError as exc:
                return _reply_error(key_expr, q, exc.code, exc.message)
            except protocol.ProtocolError as exc:
                return _reply_error(key_expr, q, ErrorCode.BAD_REQUEST, f"{key_expr}: {exc}")
            except Exception as exc:
                log.exception("driver call %s failed", key_expr)
                return _reply_error(key_expr, q, ErrorCode.DRIVER_ERROR, f"{type(exc).__name__}: {exc}")
            try:
                data = method.encode(result)
            except Exception as exc:
                log.error("driver reply on %s is malformed: %s", key_expr, exc)
                return _reply_error(
                    key_expr, q, ErrorCode.DRIVER_ERROR,
                    f"driver returned a malformed reply: {exc}")
            try:
                q.reply(key_expr, data, encoding=_BINARY if method.binary else _JSON)
            except zenoh.ZError as exc:
                log.debug("cannot reply on %s: %s", key_expr, exc)
            _drop(q)
        except Exception as exc:   # never let a worker thread die
            log.exception("unexpected failure answering %s", key_expr)
            _reply_error(key_expr, q, ErrorCode.DRIVER_ERROR, f"{type(exc).__name__}: {exc}")

    def _navigate(self, T_map_mobile: Any) -> str:
        nav_id = self.base.navigate(T_map_mobile)   # type: ignore[union-attr]
        if isinstance(nav_id, str):
            with self._state_lock:
                self._active_navs.add(nav_id)
        return nav_id

    # ------------------------------------------------------------------- safety

    def _on_runner_change(self, alive: bool) -> None:
        if alive:
            self._runner_seen = True
            return
        if not self._runner_seen or self._closed:
            return
        log.warning("runner of %s lost: stopping motions", self.robot_id)
        threading.Thread(target=self._safety_stop, name=f"mmpa-safety-{self.robot_id}", daemon=True).start()

    def _safety_stop(self) -> None:
        with self._lock:
            if self.arm is not None:
                try:
                    moving = bool(self.arm.get_state().moving)
                except Exception as exc:
                    log.warning("arm state unreadable after runner loss (%s): stopping anyway", exc)
                    moving = True
                if moving:
                    try:
                        self.arm.stop()
                    except Exception:
                        log.exception("arm.stop() after runner loss failed")
            if self.base is not None:
                with self._state_lock:
                    navs = sorted(self._active_navs)
                for nav_id in navs:
                    try:
                        running = not self.base.navigation_status(nav_id).done
                        if running:
                            self.base.cancel(nav_id)
                    except Exception:
                        log.exception("cancel of navigation %s after runner loss failed", nav_id)
                        running = False
                    if not running:
                        with self._state_lock:
                            self._active_navs.discard(nav_id)
            with self._state_lock:
                self._safety_stops += 1

    @property
    def safety_stops(self) -> int:
        """How many times a runner loss has been handled (arm stop / nav cancel checks)."""
        with self._state_lock:
            return self._safety_stops

    @property
    def runner_alive(self) -> bool:
        return self._runner_watch is not None and self._runner_watch.alive

    # -------------------------------------------------------------------- close

    def close(self) -> None:
        """Withdraw tokens first (clients see the driver go), then the queryables."""
        if self._closed:
            return
        self._closed = True
        for token in self._tokens:
            token.close()
        if self._runner_watch is not None:
            self._runner_watch.close()
        for qa in self._queryables:
            try:
                qa.undeclare()
            except zenoh.ZError:
                pass
        for worker in self._workers:
            worker.stop()

    def __enter__(self) -> DriverServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _encode_extra(result: Any) -> bytes:
    if not isinstance(result, dict):
        raise protocol.ProtocolError(f"service returned {type(result).__name__}, expected a dict")
    return protocol.encode_ok({k: v for k, v in result.items() if k not in ("v", "ok")})


def serve_drivers(session: zenoh.Session, robot_id: str, arm: ArmClient | None = None,
                  camera: CameraClient | None = None, base: BaseClient | None = None,
                  extra: dict[str, Callable[[dict[str, Any]], dict[str, Any]]] | None = None,
                  watch_runner: bool = True) -> DriverServer:
    """Serve the given drivers of ``robot_id`` on ``session`` until ``close()``.

    ``extra`` maps a service name (e.g. ``"sim/truth"``) to a function from the request
    fields (dict, without ``v``) to the reply fields (dict; numpy arrays allowed), served
    as JSON at ``mmpa/<robot>/<name>`` (no liveliness token). Use as a context manager.
    """
    return DriverServer(session, robot_id, arm=arm, camera=camera, base=base, extra=extra,
                        watch_runner=watch_runner)
