"""The web monitor's server: joins a mission over Zenoh, reduces it, pushes it to browsers.

:class:`WebMonitor` follows a :class:`planner.bus.monitor_side.MonitorBus` (reconnecting while no
planner listens), applies every update to a :class:`planner.bus.state.MissionState`
(the reducer the terminal monitor and the planner's snapshot use) and serves, with
aiohttp on the asyncio loop it runs in:

* ``GET /``: the page (``static/index.html``, its CSS and JavaScript: no CDN, nothing
  fetched from anywhere but this server, and the tile server when ``--tiles`` names one);
* ``GET /state``: the current view (:func:`planner.web.view.view_model`) as JSON;
* ``GET /events``: server-sent events, one ``state`` event with the whole view on
  connect (a page opened late shows the current state at once) and one after each
  change (at most every ``push_interval_s``).

Binding port 0 takes a free port from the OS; :attr:`WebMonitor.url` tells which.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from importlib import resources
from typing import Any

from aiohttp import web

from planner.bus.config import BusConfig
from planner.bus.endpoints import is_loopback_host
from planner.bus.errors import BusAuthError, BusConnectError
from planner.bus.monitor_side import MonitorBus
from planner.bus.state import MissionState
from planner.web.view import view_model

log = logging.getLogger(__name__)

__all__ = ["WebMonitor", "run_web_monitor"]

_STATIC = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "style.css": "text/css",
}


def _asset(name: str) -> bytes:
    return resources.files("planner.web").joinpath("static", name).read_bytes()


class WebMonitor:
    """A live web map of ``cfg.mission`` (see the module docstring).

    ``await start()`` binds the server and returns its URL; ``await follow()`` joins
    the bus and applies updates until cancelled; ``await close()`` stops both (every
    open event stream ends). ``cfg`` None serves ``state`` alone (tests, replays).
    """

    def __init__(self, cfg: BusConfig | None, *, host: str = "127.0.0.1", port: int = 0,
                 tiles: str | None = None, state: MissionState | None = None,
                 push_interval_s: float = 0.1, retry_s: float = 1.0) -> None:
        if cfg is None and state is None:
            raise ValueError("a WebMonitor needs a bus configuration or a state")
        self.cfg = cfg
        self.host = host
        self.port = port
        self.tiles = tiles
        self.state = state or MissionState(cfg.mission)  # type: ignore[union-attr]
        self.push_interval_s = push_interval_s
        self.retry_s = retry_s
        self.connection = ""
        self.url = ""
        self._runner: web.AppRunner | None = None
        self._clients: set[asyncio.Queue[bytes | None]] = set()
        self._dirty = asyncio.Event()
        self._pusher: asyncio.Task | None = None
        self._closed = False

    # -- the view

    def view(self) -> dict[str, Any]:
        view = view_model(self.state, tiles=self.tiles)
        view["connection"] = self.connection
        return view

    def _view_bytes(self) -> bytes:
        return json.dumps(self.view(), separators=(",", ":")).encode()

    def changed(self) -> None:
        """The state changed: push it (soon) to every open page."""
        self._dirty.set()

    # -- HTTP

    def _app(self) -> web.Application:
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/state", self._state)
        app.router.add_get("/events", self._events)
        app.router.add_get("/static/{name}", self._static)
        return app

    async def _index(self, _request: web.Request) -> web.Response:
        return web.Response(body=_asset("index.html"), content_type="text/html",
                            charset="utf-8", headers={"Cache-Control": "no-cache"})

    async def _static(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in _STATIC:
            raise web.HTTPNotFound()
        return web.Response(body=_asset(name), content_type=_STATIC[name], charset="utf-8",
                            headers={"Cache-Control": "no-cache"})

    async def _state(self, _request: web.Request) -> web.Response:
        return web.Response(body=self._view_bytes(), content_type="application/json")

    async def _events(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                               "Cache-Control": "no-cache",
                                               "X-Accel-Buffering": "no"})
        await response.prepare(request)
        queue: asyncio.Queue[bytes | None] = asyncio.Queue(maxsize=1)
        self._clients.add(queue)
        try:
            data = self._view_bytes()  # the current state at once
            while True:
                await response.write(b"event: state\ndata: " + data + b"\n\n")
                while True:
                    try:
                        following = await asyncio.wait_for(queue.get(), 15.0)
                        break
                    except TimeoutError:
                        await response.write(b": keep-alive\n\n")
                if following is None:  # the monitor is closing
                    break
                data = following
        except (ConnectionResetError, ConnectionError):
            pass
        finally:
            self._clients.discard(queue)
        return response

    async def _push_loop(self) -> None:
        while True:
            await self._dirty.wait()
            self._dirty.clear()
            if self._clients:
                data = self._view_bytes()
                for queue in list(self._clients):
                    with contextlib.suppress(asyncio.QueueEmpty):
                        if queue.full():  # a slow page gets the newest state only
                            queue.get_nowait()
                    queue.put_nowait(data)
            await asyncio.sleep(self.push_interval_s)

    # -- lifecycle

    async def start(self) -> str:
        """Bind the server (port 0: a free port) and return its URL."""
        if not is_loopback_host(self.host):
            log.warning("the web monitor listens on %s: anyone who reaches it sees the "
                        "mission (it has no login)", self.host)
        self._runner = web.AppRunner(self._app(), handle_signals=False, access_log=None,
                                     shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        host, port = self._runner.addresses[0][:2]
        shown = f"[{host}]" if ":" in str(host) else host
        self.url = f"http://{shown}:{port}/"
        self._pusher = asyncio.create_task(self._push_loop(), name="web monitor push")
        log.info("web monitor of %s at %s", self.state.mission, self.url)
        return self.url

    async def follow(self) -> None:
        """Join the bus and apply its updates until cancelled (retrying while nobody
        listens or lets us in)."""
        if self.cfg is None:
            await asyncio.Event().wait()
        cfg = self.cfg
        assert cfg is not None
        while True:
            try:
                async with MonitorBus(cfg) as bus:
                    self.connection = ""
                    self.changed()
                    async for update in bus.updates():
                        if self.state.apply(update):
                            self.changed()
            except BusAuthError as error:
                self.connection = f"{error} (retrying)"
            except BusConnectError:
                self.connection = f"waiting for a planner at {', '.join(cfg.connect or ())}"
            self.changed()
            await asyncio.sleep(self.retry_s)

    async def close(self) -> None:
        """End every event stream and stop the server (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for queue in list(self._clients):
            with contextlib.suppress(asyncio.QueueEmpty):
                queue.get_nowait()
            queue.put_nowait(None)
        if self._pusher is not None:
            self._pusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pusher
        if self._runner is not None:
            await self._runner.cleanup()

    async def __aenter__(self) -> WebMonitor:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def run_web_monitor(cfg: BusConfig, *, host: str = "127.0.0.1", port: int = 0,
                          tiles: str | None = None, on_url: Any = None) -> int:
    """Serve the live map of ``cfg.mission`` until cancelled; ``on_url(url)`` once bound."""
    async with WebMonitor(cfg, host=host, port=port, tiles=tiles) as monitor:
        if on_url is not None:
            on_url(monitor.url)
        await monitor.follow()
    return 0  # pragma: no cover - follow() ends by cancellation
