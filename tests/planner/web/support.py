"""Helpers shared by the live map's tests (no tests here): a headless Chromium driven by
Selenium, offline; reading the page; HTTP requests with or without the page's token.

The browser is Debian's headless Chromium (``/usr/bin/chromium`` and
``/usr/bin/chromedriver``, which ``.ci/run`` installs), given both paths so nothing is
downloaded. Every wait is on a condition with a generous deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import time
import urllib.error
import urllib.request
from typing import Any
from urllib.parse import urlparse

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"


def chrome():
    """A headless Chromium driven by Selenium, offline; skip if it is truly not there."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.access(p, os.X_OK)]
    if missing:
        pytest.skip(f"no {' or '.join(missing)}: install Debian's chromium and chromium-driver "
                    "(apt-get install -y chromium chromium-driver; .ci/run does)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (pip install -e '.[test]')")
    options = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu",
                "--disable-background-networking", "--no-first-run",
                "--disable-dev-shm-usage", "--window-size=1500,980"):
        options.add_argument(arg)
    options.binary_location = CHROMIUM
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=options)


READ_PAGE = """
const round = document.getElementById('round');
const sites = [...document.querySelectorAll('[data-site]')].map(g => ({
  id: g.getAttribute('data-site'), mu: g.getAttribute('data-mu'),
  x: g.getAttribute('data-x'), y: g.getAttribute('data-y'),
  cx: g.querySelector('circle.dot') && g.querySelector('circle.dot').getAttribute('cx'),
  cy: g.querySelector('circle.dot') && g.querySelector('circle.dot').getAttribute('cy'),
  resolved: g.getAttribute('data-resolved')}));
const vehicles = [...document.querySelectorAll('[data-vehicle]')].map(
  g => ({name: g.getAttribute('data-vehicle'), placed: g.getAttribute('data-placed')}));
return {round: round ? round.textContent : null, sites: sites, vehicles: vehicles,
        routes: document.querySelectorAll('[data-route]').length,
        phase: document.getElementById('phase').textContent,
        resources: performance.getEntriesByType('resource').map(e => e.name)};
"""


async def read(driver, script: str = READ_PAGE) -> Any:
    return await asyncio.to_thread(driver.execute_script, script)


async def until(driver, predicate, what: str, timeout: float = 60.0,
                script: str = READ_PAGE) -> Any:
    """Read the page until ``predicate(page)``; fail after ``timeout`` (a deadline, not a
    measurement)."""
    deadline = time.monotonic() + timeout
    while True:
        page = await read(driver, script)
        if predicate(page):
            return page
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}; the page: {page}")
        await asyncio.sleep(0.05)


def local_only(resources: list[str], url: str) -> list[str]:
    """The resources the page loaded from anywhere but the server at ``url``."""
    here = urlparse(url)
    return [r for r in resources
            if urlparse(r).hostname not in ("127.0.0.1", "localhost")
            or urlparse(r).port != here.port]


def http(url: str, *, token: str | None = None, method: str = "GET", body: Any = None,
         headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    """One request (``token``: as an ``Authorization: token`` header); the status, the
    headers and the body, whatever the status; redirects are not followed."""

    class NoRedirect(urllib.request.HTTPRedirectHandler):
        def redirect_request(self, *args, **kw):
            return None

    head = dict(headers or {})
    if token is not None:
        head["Authorization"] = f"token {token}"
    data = None
    if body is not None:
        data = json.dumps(body).encode() if not isinstance(body, bytes) else body
        head.setdefault("Content-Type", "application/json")
    request = urllib.request.Request(url, data=data, method=method, headers=head)
    opener = urllib.request.build_opener(NoRedirect)
    try:
        with opener.open(request, timeout=20) as response:
            return response.status, dict(response.headers), response.read()
    except urllib.error.HTTPError as error:
        return error.code, dict(error.headers), error.read()


def get(monitor, path: str = "") -> bytes:
    """GET ``path`` of a WebMonitor with its token; fails unless 200."""
    status, _headers, body = http(monitor.origin + path, token=monitor.token.value)
    assert status == 200, (path, status, body[:200])
    return body


def suppress():
    return contextlib.suppress(asyncio.CancelledError, Exception)


async def stop_all(tasks=(), monitors=(), rehearsal: asyncio.Task | None = None) -> None:
    """A test's teardown: cancel ``tasks`` (monitors' follow loops), close ``monitors``
    (None skipped), cancel ``rehearsal`` if still running; each awaited, errors kept
    from masking the test's own."""
    for task in tasks:
        if task is not None:
            task.cancel()
            with suppress():
                await task
    for monitor in monitors:
        if monitor is not None:
            await monitor.close()
    if rehearsal is not None:
        if not rehearsal.done():
            rehearsal.cancel()
        with suppress():
            await rehearsal


# ----------------------------------------------------------------------------- a fleet's state

HOME = (47.3977, 8.5456, 488.0)


def fleet_messages(scenario, seed: int = 0, *, out: int = 0, rounds: int = 1) -> list:
    """A mission of ``scenario``'s layout and fleet as the bus carries it, built without a
    planner (deterministic): the area; ``rounds`` rounds, each with every UAV's sensing
    route and every UGV's cleaning route (sites split by bearing from home), a belief
    and events; the last round in sensing; the first ``out`` UAVs out at a site of their
    route, every other vehicle at home; every link alive."""
    import math

    from fleet_link.geo import GeoPoint, enu_km_to_geodetic
    from planner.bus.messages import (
        AreaMessage,
        BeliefMessage,
        EventMessage,
        RoundMessage,
        RouteMessage,
        SiteBelief,
        SitePosition,
        VehicleMessage,
    )
    from planner.bus.monitor_side import LivelinessUpdate
    from planner.service.config import site_positions

    positions = site_positions(scenario, seed)
    home = GeoPoint(*HOME)
    n = len(positions)
    counter = iter(range(1, 10**9))

    def h() -> dict:
        k = next(counter)
        return dict(seq=k, run="run-fleet", time=1000.0 + k)

    uavs = [f"uav{k + 1}" for k in range(scenario.fleet.uavs)]
    ugvs = [f"ugv{k + 1}" for k in range(scenario.fleet.ugvs)]
    by_bearing = sorted(range(n), key=lambda i: math.atan2(positions[i][1], positions[i][0]))

    def split(names: list[str]) -> dict[str, list[int]]:
        size = math.ceil(n / len(names))
        return {name: by_bearing[k * size:(k + 1) * size] for k, name in enumerate(names)}

    messages: list = [AreaMessage(
        **h(), half_width_km=scenario.sites.half_width_km,
        home={"lat": home.lat, "lon": home.lon, "alt": home.alt},
        sites=tuple(SitePosition(id=i, x_km=float(x), y_km=float(y))
                    for i, (x, y) in enumerate(positions)))]
    messages += [LivelinessUpdate(f"hazfleet/{scenario.name}/alive/links/{v}", "link", v, True)
                 for v in (*uavs, *ugvs)]
    sense, clean = split(uavs), split(ugvs)
    for r in range(1, rounds + 1):
        last = r == rounds
        messages.append(RoundMessage(**h(), round=r, phase="sensing", started_at=0.0,
                                     phase_started_at=0.0, total_rounds=10))
        messages.append(EventMessage(**h(), round=r, kind="round_started",
                                     message=f"round {r}"))
        for name, sites in sense.items():
            messages.append(RouteMessage(**h(), vehicle=name, round=r, phase="sensing",
                                         sites=tuple(sites), distance_km=1.0))
        if not last:
            for name, sites in clean.items():
                messages.append(RouteMessage(**h(), vehicle=name, round=r, phase="cleaning",
                                             sites=tuple(sites), distance_km=1.0))
        beliefs = tuple(SiteBelief(id=i, mu=float((i * 7919 % 97) / (r + 1)),
                                   sigma=3.0 / (r + 1), resolved=(i * 31 + r) % 11 == 0)
                        for i in range(n))
        messages.append(BeliefMessage(**h(), round=r, sites=beliefs, remaining=math.fsum(
            b.mu for b in beliefs if not b.resolved)))
    for k, name in enumerate([*uavs, *ugvs]):
        kind = "uav" if name.startswith("uav") else "ugv"
        where = (0.0, 0.0)
        if kind == "uav" and k < out:
            sites = sense[name]
            where = tuple(positions[sites[len(sites) // 2]])
        p = enu_km_to_geodetic(where[0], where[1], home)
        messages.append(VehicleMessage(
            **h(), vehicle=name, sysid=k + 1, kind=kind, status="active" if k < out else "idle",
            task=f"sensing round {rounds}" if k < out else "waiting", lat=p.lat, lon=p.lon,
            battery=100.0 - k))
    return messages


class Started:
    """A rehearsal's ``on_start`` hook for the map's tests: ``event`` is set, and
    ``bus_cfgs`` holds the planner bus's config, once the rehearsal has started."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.bus_cfgs: list = []

    def __call__(self, _service, _fleet, bus_cfg) -> None:
        self.bus_cfgs.append(bus_cfg)
        self.event.set()
