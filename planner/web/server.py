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
  change (at most every ``push_interval_s``; a view equal to the last one sent is not
  sent again);
* ``POST /control``: an operator's command from the page (:mod:`planner.web.controls`),
  only when the monitor's credentials may control; else 403.

Every request needs the page's token (:mod:`planner.web.access`): :attr:`WebMonitor.url`
is the URL with it, printed once; :attr:`WebMonitor.origin` the address without it.
Binding port 0 takes a free port from the OS.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

from aiohttp import web

from planner.bus.config import BusConfig
from planner.bus.endpoints import is_loopback_host
from planner.bus.errors import BusAuthError, BusClosedError, BusConnectError
from planner.bus.monitor_side import LivelinessUpdate, MessageUpdate, MonitorBus
from planner.bus.state import MissionState
from planner.web.access import PageToken, token_middleware
from planner.web.controls import ControlRequest, access_from_check, send_from_page
from planner.web.errors import ControlRequestError
from planner.web.view import fleet_order, view_model

log = logging.getLogger(__name__)

__all__ = ["WebMonitor", "run_web_monitor"]

_STATIC = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "zoom.js": "text/javascript",
    "controls.js": "text/javascript",
    "chart.js": "text/javascript",
    "estimates.js": "text/javascript",
    "style.css": "text/css",
    "favicon.svg": "image/svg+xml",
}


class WebMonitor:
    """A live web map of ``cfg.mission`` (see the module docstring).

    ``await start()`` binds the server and returns its URL; ``await follow()`` joins
    the bus and applies updates until cancelled; ``await close()`` stops both (every
    open event stream ends). ``cfg`` None serves ``state`` alone (tests, replays).

    ``token``: the page's token (a new random one by default). ``assets``: the directory
    the page's files are served from (default: ``planner/web/static``; the browser
    benchmark serves an earlier page this way).
    """

    def __init__(self, cfg: BusConfig | None, *, host: str = "127.0.0.1", port: int = 0,
                 tiles: str | None = None, state: MissionState | None = None,
                 push_interval_s: float = 0.1, retry_s: float = 1.0,
                 token: PageToken | None = None, assets: Path | None = None,
                 control_timeout_s: float = 5.0) -> None:
        if cfg is None and state is None:
            raise ValueError("a WebMonitor needs a bus configuration or a state")
        self.cfg = cfg
        self.host = host
        self.port = port
        self.tiles = tiles
        self.state = state or MissionState(cfg.mission)  # type: ignore[union-attr]
        self.push_interval_s = push_interval_s
        self.retry_s = retry_s
        self.token = token or PageToken()
        self.assets: Traversable = assets if assets is not None else \
            resources.files("planner.web").joinpath("static")
        self.control_timeout_s = control_timeout_s
        self.user = cfg.credentials.user if cfg is not None and cfg.credentials else None
        self.access = access_from_check(self.user, None)
        self.connection = ""
        self.origin = ""
        self.url = ""
        self._bound_port = 0
        self._runner: web.AppRunner | None = None
        self._clients: set[asyncio.Queue[bytes | None]] = set()
        self._dirty = asyncio.Event()
        self._pusher: asyncio.Task | None = None
        self._bus: MonitorBus | None = None
        self._check: asyncio.Task | None = None
        self._control_lock = asyncio.Lock()
        self._closed = False

    # -- the view

    def view(self) -> dict[str, Any]:
        view = view_model(self.state, tiles=self.tiles)
        view["connection"] = self.connection
        view["controls"] = self.access.to_view()
        return view

    def _view_bytes(self) -> bytes:
        return json.dumps(self.view(), separators=(",", ":")).encode()

    def changed(self) -> None:
        """The state changed: push it (soon) to every open page."""
        self._dirty.set()

    # -- HTTP

    def _app(self) -> web.Application:
        app = web.Application(middlewares=[token_middleware(self.token,
                                                            lambda: self._bound_port)])
        app.router.add_get("/", self._index)
        app.router.add_get("/state", self._state)
        app.router.add_get("/events", self._events)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/favicon.ico", self._favicon)
        app.router.add_post("/control", self._control)
        return app

    def _asset(self, name: str) -> web.Response:
        if name not in _STATIC:
            raise web.HTTPNotFound()
        try:
            body = self.assets.joinpath(name).read_bytes()
        except FileNotFoundError:
            raise web.HTTPNotFound() from None
        kind = _STATIC[name]
        return web.Response(body=body, content_type=kind,
                            charset="utf-8" if kind.startswith("text/") else None,
                            headers={"Cache-Control": "no-cache"})

    async def _index(self, _request: web.Request) -> web.Response:
        return self._asset("index.html")

    async def _static(self, request: web.Request) -> web.Response:
        return self._asset(request.match_info["name"])

    async def _favicon(self, _request: web.Request) -> web.Response:
        return self._asset("favicon.svg")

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

    async def _control(self, request: web.Request) -> web.Response:
        if not self.access.enabled:
            return web.json_response({"accepted": False, "reason": self.access.note},
                                     status=403)
        try:
            ask = ControlRequest.from_body(await request.json())
        except ValueError:
            return web.json_response({"accepted": False, "reason": "not JSON"}, status=400)
        except ControlRequestError as error:
            return web.json_response({"accepted": False, "reason": str(error)}, status=400)
        bus = self._bus
        if bus is None:
            return web.json_response({"accepted": False, "reason": "the monitor is not "
                                      "connected to the planner"}, status=503)
        async with self._control_lock:  # one command at a time, in the order clicked
            answer = await send_from_page(bus, ask, vehicles=fleet_order(self.state),
                                          who=self.user or "", timeout_s=self.control_timeout_s)
        return web.json_response(answer)

    async def _push_loop(self) -> None:
        last = b""
        while True:
            await self._dirty.wait()
            self._dirty.clear()
            if self._clients:
                data = self._view_bytes()
                if data == last:  # nothing shown changed
                    await asyncio.sleep(self.push_interval_s)
                    continue
                last = data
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
            log.warning("the web monitor listens on %s: the page needs its token, but plain "
                        "http carries the token and the mission unencrypted", self.host)
        self._runner = web.AppRunner(self._app(), handle_signals=False, access_log=None,
                                     shutdown_timeout=1.0)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        host, port = self._runner.addresses[0][:2]
        self._bound_port = int(port)
        shown = f"[{host}]" if ":" in str(host) else host
        self.origin = f"http://{shown}:{port}/"
        self.url = f"{self.origin}?token={self.token.value}"
        self._pusher = asyncio.create_task(self._push_loop(), name="web monitor push")
        log.info("web monitor of %s at %s (the token is not logged)", self.state.mission,
                 self.origin)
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
                    self._bus = bus
                    self.connection = ""
                    self.changed()
                    async for update in bus.updates():
                        if self._asks_access(update):
                            self._check_access(bus)
                        if self.state.apply(update):
                            self.changed()
            except BusAuthError as error:
                self.connection = f"{error} (retrying)"
            except BusConnectError:
                self.connection = f"waiting for a planner at {', '.join(cfg.connect or ())}"
            finally:
                self._bus = None
            self.changed()
            await asyncio.sleep(self.retry_s)

    def _asks_access(self, update: object) -> bool:
        """Whether to ask (again) if this monitor may control: a planner (again), and
        while view only, each snapshot and round message (a planner answers the check
        once it takes control, which may be after its first messages)."""
        if isinstance(update, LivelinessUpdate):
            return update.role == "planner" and update.alive
        return (not self.access.enabled and isinstance(update, MessageUpdate)
                and update.topic in ("snapshot", "round"))

    def _check_access(self, bus: MonitorBus) -> None:
        """Ask the planner whether this monitor may control (in the background)."""
        if self.user is None:
            return
        if self._check is not None and not self._check.done():
            return

        async def check() -> None:
            try:
                allowed = await bus.may_control()
            except (BusClosedError, TimeoutError):
                return
            access = access_from_check(self.user, allowed)
            if access != self.access:
                self.access = access
                log.info("web monitor: %s", access.note)
                self.changed()

        self._check = asyncio.create_task(check(), name="web monitor control check")

    async def close(self) -> None:
        """End every event stream and stop the server (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for queue in list(self._clients):
            with contextlib.suppress(asyncio.QueueEmpty):
                queue.get_nowait()
            queue.put_nowait(None)
        for task in (self._pusher, self._check):
            if task is not None:
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await task
        if self._runner is not None:
            await self._runner.cleanup()

    async def __aenter__(self) -> WebMonitor:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


async def run_web_monitor(cfg: BusConfig, *, host: str = "127.0.0.1", port: int = 0,
                          tiles: str | None = None, on_url: Any = None) -> int:
    """Serve the live map of ``cfg.mission`` until cancelled; ``on_url(url)`` once bound
    (the URL holds the page's token: print it once, log it never)."""
    async with WebMonitor(cfg, host=host, port=port, tiles=tiles) as monitor:
        if on_url is not None:
            on_url(monitor.url)
        await monitor.follow()
    return 0  # pragma: no cover - follow() ends by cancellation
