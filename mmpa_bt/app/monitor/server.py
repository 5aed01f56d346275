"""The monitor's web server: one page, ``/api/snapshot``, ``/api/images``, a WebSocket ``/ws``.

``GET /`` the page (``static/index.html``, its script and style under ``/static/``).
``GET /api/snapshot`` ``{"v": 1, "robots": {robot_id: view}}`` (views: :meth:`RobotFeed.view`),
``?robot=ID`` that robot's view alone (404 for an unknown robot).
``GET /api/images?robot=ID`` the robot's last images message (404 when none yet).
``/ws`` pushes ``{"kind": "hello", "robots": [...]}``, then ``{"kind": "view", "view": ...}``
per robot whenever it changed (coalesced, at most every :data:`PUSH_PERIOD_S`) and
``{"kind": "images", "robot": ..., "images": ...}`` when new images came.

Bus callbacks come from zenoh threads; :class:`MonitorHub` hands them to the server's event
loop (``call_soon_threadsafe``), where one task pushes to every connected page.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import AsyncIterator, Iterator
from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, Response
from fastapi.staticfiles import StaticFiles

from mmpa_bt.app.monitor.feed import RobotFeed

log = logging.getLogger(__name__)

STATIC_DIR = Path(str(files("mmpa_bt.app.monitor") / "static"))
#: how often changed views are pushed to the pages at most (s)
PUSH_PERIOD_S = 0.1
#: a page that falls this many messages behind is dropped (it reconnects and starts afresh)
CLIENT_QUEUE = 256


class MonitorHub:
    """The robots' feeds and the pages connected to them."""

    def __init__(self, feeds: dict[str, RobotFeed]):
        self.feeds = feeds
        self._loop: asyncio.AbstractEventLoop | None = None
        self._dirty: set[tuple[str, str]] = set()
        self._clients: set[asyncio.Queue[dict[str, Any]]] = set()
        for feed in feeds.values():
            feed.listeners.append(self.changed)

    # -------------------------------------------------------------- any thread

    def changed(self, robot_id: str, what: str) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):      # the loop is closing
                loop.call_soon_threadsafe(self._dirty.add, (robot_id, what))

    def snapshot(self, robot: str | None = None) -> dict[str, Any] | None:
        """``/api/snapshot``: every robot's view, or one robot's (None when unknown)."""
        if robot is not None:
            feed = self.feeds.get(robot)
            return None if feed is None else feed.view()
        return {"v": 1, "robots": {rid: feed.view() for rid, feed in self.feeds.items()}}

    # -------------------------------------------------------------- event loop

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=CLIENT_QUEUE)
        q.put_nowait({"kind": "hello", "robots": list(self.feeds)})
        for rid, feed in self.feeds.items():
            q.put_nowait({"kind": "view", "view": feed.view()})
            images = feed.images_message()
            if images is not None:
                q.put_nowait({"kind": "images", "robot": rid, "images": images})
        self._clients.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[dict[str, Any]]) -> None:
        self._clients.discard(q)

    def _broadcast(self, msg: dict[str, Any]) -> None:
        for q in list(self._clients):
            try:
                q.put_nowait(msg)
            except asyncio.QueueFull:
                log.warning("a page fell behind; dropping it")
                self._clients.discard(q)
                with contextlib.suppress(asyncio.QueueFull):
                    q.put_nowait({"kind": "close"})

    async def pump(self) -> None:
        """Push the changed views (and new images) every PUSH_PERIOD_S."""
        while True:
            await asyncio.sleep(PUSH_PERIOD_S)
            if not self._dirty:
                continue
            dirty, self._dirty = self._dirty, set()
            for rid, what in sorted(dirty, key=lambda d: d[1] != "images"):
                feed = self.feeds.get(rid)
                if feed is None:
                    continue
                if what == "images":
                    images = feed.images_message()
                    if images is not None:
                        self._broadcast({"kind": "images", "robot": rid, "images": images})
                else:
                    self._broadcast({"kind": "view", "view": feed.view()})


def create_app(hub: MonitorHub) -> FastAPI:
    """The FastAPI application of ``hub``."""

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.attach(asyncio.get_running_loop())
        task = asyncio.create_task(hub.pump())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    app = FastAPI(title="mmpa monitor", docs_url=None, redoc_url=None, openapi_url=None, lifespan=lifespan)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/")
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html")

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> Response:
        return Response(status_code=204)

    @app.get("/api/snapshot")
    def api_snapshot(robot: str | None = None) -> dict[str, Any]:
        out = hub.snapshot(robot)
        if out is None:
            raise HTTPException(status_code=404, detail=f"unknown robot {robot!r}; known: {', '.join(hub.feeds)}")
        return out

    @app.get("/api/images")
    def api_images(robot: str) -> dict[str, Any]:
        feed = hub.feeds.get(robot)
        if feed is None:
            raise HTTPException(status_code=404, detail=f"unknown robot {robot!r}")
        images = feed.images_message()
        if images is None:
            raise HTTPException(status_code=404, detail=f"no images of robot {robot!r} yet")
        return images

    @app.websocket("/ws")
    async def ws(socket: WebSocket) -> None:
        await socket.accept()
        q = hub.subscribe()

        async def until_gone() -> None:           # the page sends nothing: wait for its disconnect
            with contextlib.suppress(WebSocketDisconnect, RuntimeError):
                while (await socket.receive())["type"] != "websocket.disconnect":
                    pass

        gone = asyncio.create_task(until_gone())
        try:
            while not gone.done():
                getter = asyncio.create_task(q.get())
                await asyncio.wait({getter, gone}, return_when=asyncio.FIRST_COMPLETED)
                if not getter.done():
                    getter.cancel()
                    break
                msg = getter.result()
                if msg.get("kind") == "close":
                    await socket.close()
                    break
                await socket.send_json(msg)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            gone.cancel()
            hub.unsubscribe(q)

    return app


class MonitorServer:
    """uvicorn serving ``create_app(hub)`` on ``host:port`` in a thread (port 0: a free one);
    :attr:`url` once started. A context manager: stopped on exit."""

    def __init__(self, hub: MonitorHub, host: str = "127.0.0.1", port: int = 8080):
        import uvicorn

        self.config = uvicorn.Config(create_app(hub), host=host, port=port, log_level="warning", lifespan="on",
                                     ws="websockets-sansio", access_log=False,
                                     timeout_graceful_shutdown=1)
        self.server = uvicorn.Server(self.config)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        sock = self.server.servers[0].sockets[0]
        host, port = sock.getsockname()[:2]
        return f"http://{host}:{port}/"

    def _serve(self) -> None:
        try:
            self.server.run()
        except SystemExit:          # uvicorn exits when it cannot bind: start() reports it
            pass

    def start(self, timeout_s: float = 10.0) -> MonitorServer:
        """Serve; RuntimeError naming host and port when uvicorn does not start (a port taken)."""
        self._thread = threading.Thread(target=self._serve, name="monitor-http", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self.server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError(f"the web server could not start on {self.config.host}:{self.config.port} "
                                   f"(is the port taken? --port 0 picks a free one)")
            time.sleep(0.01)
        return self

    def stop(self) -> None:
        self.server.should_exit = True
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def __enter__(self) -> MonitorServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@contextlib.contextmanager
def open_monitor(robots: list[Any]) -> Iterator[MonitorHub]:
    """Sessions and feeds of the monitored robots (mmpa_bt.app.monitor.robots), closed on exit.
    Robots with the same session config share one session."""
    from drivers.bus.session import open_session

    with contextlib.ExitStack() as stack:
        sessions: dict[str, Any] = {}
        feeds: dict[str, RobotFeed] = {}
        for robot in robots:
            key = robot.bus.model_dump_json()
            if key not in sessions:
                sessions[key] = stack.enter_context(open_session(robot.bus))
            feed = RobotFeed(sessions[key], robot.robot_id)
            stack.callback(feed.close)
            feeds[robot.robot_id] = feed
        yield MonitorHub(feeds)
