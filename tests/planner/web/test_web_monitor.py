"""`hazfleet monitor --web`: the live map in a real browser against a rehearsal, the server
alone against a fake planner, and the command.

The browser test drives Debian's headless Chromium (``/usr/bin/chromium`` and
``/usr/bin/chromedriver``, which ``.ci/run`` installs) with Selenium, given both paths so
nothing is downloaded. Every wait is on a condition with a generous deadline; nothing
asserts how long anything took. ``HAZFLEET_LIVE_MAP_PNG=PATH`` also saves the
screenshot there (how ``docs/img/live-map.png`` was made).
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest

from hazmodel.projection import AreaProjection
from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig
from planner.bus.errors import BusMessageError
from planner.bus.planner_side import PlannerBus
from planner.bus.state import MissionState
from planner.service.config import site_positions
from planner.service.rehearsal import RehearsalOptions, rehearse
from planner.web.server import WebMonitor
from planner.web.view import CANVAS
from tests.planner.bus.support import (
    MISSION,
    N_SITES,
    FakeClock,
    monitor_config,
    planner_config,
    publish_round,
    wait_for,
)
from tests.planner.web.support import Started, get, http, local_only, stop_all, suppress, until
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
HOME = (47.3977, 8.5456, 488.0)


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_the_live_map_follows_a_rehearsal_in_a_browser(browser, tmp_path):
    """A rehearsal of scenario 1 (4 rounds); the web monitor joins on port 0 and Chromium
    opens it: every site marker (data-site, data-mu), every vehicle marker
    (data-vehicle) and #round appear; #round and some data-mu change as rounds go; each
    site sits where AreaProjection.to_screen puts it; a page opened late shows the
    current round at once; the page asked for nothing but this server."""
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 4})
    seed = 0
    positions = site_positions(sc, seed)
    started = Started()
    rehearsal = asyncio.create_task(
        rehearse(sc, RehearsalOptions(seed=seed, speedup=250.0), on_start=started))
    monitor: WebMonitor | None = None
    follow: asyncio.Task | None = None
    try:
        await asyncio.wait_for(started.event.wait(), 90)
        client = BusConfig(sc.name, "client", connect=started.bus_cfgs[0].listen,
                           connect_timeout_s=3.0)
        monitor = WebMonitor(client, host="127.0.0.1", port=0)
        url = await monitor.start()
        assert urlparse(url).port not in (None, 0)
        follow = asyncio.create_task(monitor.follow())
        await asyncio.to_thread(browser.get, url)

        want_sites = {str(i) for i in range(sc.sites.count)}
        want_vehicles = {f"uav{k + 1}" for k in range(sc.fleet.uavs)} | \
            {f"ugv{k + 1}" for k in range(sc.fleet.ugvs)}
        first = await until(
            browser, lambda p: {s["id"] for s in p["sites"]} == want_sites
            and all(s["mu"] for s in p["sites"])
            and {v["name"] for v in p["vehicles"]} == want_vehicles
            and (p["round"] or "").isdigit(),
            "every site and vehicle marker and the round", timeout=90)

        # the one projection: each marker where AreaProjection.to_screen puts the site
        projection = AreaProjection(sc.sites.half_width_km)
        expected = projection.to_screen(positions, CANVAS, CANVAS)
        for s in first["sites"]:
            i = int(s["id"])
            for got in ((s["x"], s["y"]), (s["cx"], s["cy"])):
                assert np.allclose([float(got[0]), float(got[1])], expected[i], atol=0.01), s

        # the screenshot once the vehicles are out on a later round
        shot = tmp_path / "live-map.png"
        mid = await until(browser, lambda p: p["round"].isdigit() and int(p["round"]) >= 3
                           and p["routes"] > 0
                           and any(v["placed"] == "true" for v in p["vehicles"]),
                           "round 3 with routes drawn", timeout=120)
        await asyncio.sleep(0.5)
        await asyncio.to_thread(browser.save_screenshot, str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
        if os.environ.get("HAZFLEET_LIVE_MAP_PNG"):
            shutil.copyfile(shot, os.environ["HAZFLEET_LIVE_MAP_PNG"])

        # #round and some data-mu change as rounds advance
        mus = {s["id"]: s["mu"] for s in first["sites"]}
        assert int(mid["round"]) > int(first["round"]) or \
            any(s["mu"] != mus[s["id"]] for s in mid["sites"])
        later = await until(browser, lambda p: int(p["round"]) > int(first["round"]),
                             "#round to change", timeout=120)
        await until(browser, lambda p: any(s["mu"] != mus[s["id"]] for s in p["sites"]),
                     "some data-mu to change", timeout=120)

        # a page opened late shows the current state at once (the server's reduced state)
        await asyncio.to_thread(browser.get, url)
        late = await until(browser, lambda p: (p["round"] or "").isdigit()
                            and len(p["sites"]) == sc.sites.count, "the late page's state")
        assert int(late["round"]) >= int(later["round"])

        await asyncio.wait_for(asyncio.shield(rehearsal), 180)
        end = await until(browser, lambda p: int(p["round"]) == monitor.state.round.round,
                           "the last round")
        assert local_only(end["resources"], url) == []
        assert any(r.endswith("/static/app.js") for r in end["resources"])
    finally:
        await stop_all([follow], [monitor], rehearsal)


_READ_GROUND = """
const pts = (el) => el.getAttribute('points').trim().split(/\\s+/).map(p => p.split(',').map(Number));
return {boundary: [...document.querySelectorAll('[data-boundary]')].map(pts),
        zones: [...document.querySelectorAll('[data-zone]')].map(
          z => ({name: z.getAttribute('data-zone'), points: pts(z)})),
        rally: document.querySelectorAll('[data-rally]').length,
        names: [...document.querySelectorAll('[data-site]')].map(g => g.getAttribute('data-name')),
        labels: [...document.querySelectorAll('[data-site] text')].map(t => t.textContent),
        detours: document.querySelectorAll('[data-route][data-detour="true"]').length,
        round: document.getElementById('round').textContent};
"""


@pytest.mark.asyncio
@pytest.mark.timeout(240)
async def test_the_live_map_draws_the_teams_ground_and_the_routes_as_flown(browser, tmp_path):
    """A rehearsal of the example on the team's ground: the page draws the operating
    area's outline, both no-go zones (where AreaProjection.to_screen puts their corners)
    and both rally points, labels every site with its name from the sites file, and draws
    at least one route with its detour corners (data-detour)."""
    from hazmodel.ground_files import scenario_ground

    sc = load_scenario(ROOT / "missions" / "examples" / "plant.toml")
    started = Started()
    rehearsal = asyncio.create_task(
        rehearse(sc, RehearsalOptions(seed=0, speedup=250.0), on_start=started))
    monitor: WebMonitor | None = None
    follow: asyncio.Task | None = None
    try:
        await asyncio.wait_for(started.event.wait(), 90)
        client = BusConfig(sc.name, "client", connect=started.bus_cfgs[0].listen,
                           connect_timeout_s=3.0)
        monitor = WebMonitor(client, host="127.0.0.1", port=0)
        url = await monitor.start()
        follow = asyncio.create_task(monitor.follow())
        await asyncio.to_thread(browser.get, url)
        page = await until(browser, lambda p: p["detours"] and len(p["zones"]) == 2
                           and p["boundary"], "the ground and a detour drawn", timeout=120,
                           script=_READ_GROUND)
        outlines = scenario_ground(sc).outlines()
        projection = AreaProjection(sc.sites.half_width_km)
        for drawn, zone in zip(page["zones"], outlines["zones"], strict=True):
            assert drawn["name"] == zone["name"]
            assert np.allclose(drawn["points"], projection.to_screen(list(zone["outline"]),
                                                                     CANVAS, CANVAS), atol=0.01)
        assert np.allclose(page["boundary"][0], projection.to_screen(
            list(outlines["boundary"]), CANVAS, CANVAS), atol=0.01)
        assert page["rally"] == 2
        names = [p.name for p in sc.sites.points]
        assert page["names"] == names and page["labels"] == names
        shot = tmp_path / "ground-map.png"
        await asyncio.to_thread(browser.save_screenshot, str(shot))
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        if os.environ.get("HAZFLEET_GROUND_MAP_PNG"):
            shutil.copyfile(shot, os.environ["HAZFLEET_GROUND_MAP_PNG"])
        await asyncio.wait_for(asyncio.shield(rehearsal), 180)
    finally:
        await stop_all([follow], [monitor], rehearsal)



# ----------------------------------------------------------------------------- server alone


def _fake_mission(bus: PlannerBus, clock: FakeClock, rounds: range) -> None:
    positions = [(((i % 10) - 4.5) / 10, ((i // 10) - 2) / 5) for i in range(N_SITES)]
    bus.publish_area(1.0, positions, home=HOME)
    for r in rounds:
        publish_round(bus, clock, r)


@pytest.mark.asyncio
async def test_the_server_pushes_the_reduced_state_on_connect_and_after_changes():
    """Against a PlannerBus: /state is the reduced view at once (a late page), /events
    starts with it and sends a newer one after the next round; / and its assets are
    served; an unknown asset is 404; close() ends the open stream."""
    cfg = planner_config()
    clock = FakeClock()
    with PlannerBus(cfg, now=clock) as bus:
        with pytest.raises(BusMessageError):
            bus.publish_area(1.0, [(0.0, 0.0)], home=HOME, site_ids=[1, 2])
        with pytest.raises(BusMessageError):
            bus.publish_area(-1.0, [(0.0, 0.0)], home=HOME)
        _fake_mission(bus, clock, range(1, 3))
        assert bus.snapshot().area == bus.state.area and bus.state.area is not None
        async with WebMonitor(monitor_config(cfg)) as monitor:
            follow = asyncio.create_task(monitor.follow())
            try:
                await wait_for(lambda: monitor.state.round is not None
                               and monitor.state.round.round == 2, 10, "round 2")
                view = json.loads(await asyncio.to_thread(get, monitor, "state"))
                assert view["round"]["round"] == 2 and len(view["sites"]) == N_SITES
                assert view["area"]["projection"] == AreaProjection(1.0).to_dict()
                assert [h[0] for h in view["history"]] == [1, 2]
                page = (await asyncio.to_thread(get, monitor)).decode()
                assert 'id="round"' in page and "/static/app.js" in page
                assert "http" not in page.replace("http://www.w3.org", "")  # no CDN
                for asset in ("app.js", "zoom.js", "controls.js", "chart.js", "estimates.js",
                              "style.css", "favicon.svg"):
                    assert await asyncio.to_thread(get, monitor, "static/" + asset)
                assert await asyncio.to_thread(get, monitor, "favicon.ico")
                status, _, _ = await asyncio.to_thread(http, monitor.origin + "static/nothing.js",
                                                       token=monitor.token.value)
                assert status == 404

                reader, writer = await asyncio.open_connection("127.0.0.1",
                                                               urlparse(monitor.url).port)
                writer.write(b"GET /events HTTP/1.1\r\nHost: x\r\nAuthorization: token "
                             + monitor.token.value.encode() + b"\r\n\r\n")
                await writer.drain()
                first = await _next_state(reader)
                assert first["round"]["round"] == 2
                publish_round(bus, clock, 3)
                newer = first
                while newer["round"]["round"] != 3 or newer["remaining"] != \
                        bus.state.belief.remaining:
                    newer = await asyncio.wait_for(_next_state(reader), 10)
                assert newer["seq"] > first["seq"]
            finally:
                follow.cancel()
                with suppress():
                    await follow
        # the monitor closed: its stream ended
        rest = await asyncio.wait_for(reader.read(), 10)
        assert b"event: state" not in rest or rest.endswith(b"\n\n")
        writer.close()


async def _next_state(reader: asyncio.StreamReader) -> dict:
    while True:
        line = await reader.readline()
        if not line:
            raise AssertionError("the event stream ended")
        if line.startswith(b"data: "):
            return json.loads(line[6:])


@pytest.mark.timeout(90)
def test_hazfleet_monitor_web_prints_its_url_with_a_token_and_never_logs_it_again():
    """`hazfleet -vv monitor --web --port 0` binds a free port and prints, as its first
    line, the URL with the page's token; it serves the mission only to requests with
    that token (in the query, a header or the cookie the page sets): none, or a wrong
    one, gets 401 on every path. After the first line the token appears nowhere in what
    it printed or logged (at debug level), through requests with and without it.
    SIGINT stops it with status 0. Bad option pairs exit 2."""
    cfg = planner_config()
    clock = FakeClock()
    with PlannerBus(cfg, now=clock) as bus:
        _fake_mission(bus, clock, range(1, 2))
        proc = subprocess.Popen(
            [sys.executable, "-m", "planner.cli", "-vv", "monitor", "--web", "--port", "0",
             "--mission", MISSION, "--zenoh-connect", cfg.listen[0]],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        try:
            line = proc.stdout.readline()
            assert "live map of mission scenario1 at http://127.0.0.1:" in line, \
                (line, proc.stderr.read() if proc.poll() is not None else "")
            url = line.split(" at ")[1].split()[0]
            origin, _, query = url.partition("?")
            assert query.startswith("token=") and origin.endswith("/"), url
            token = query[len("token="):]
            assert len(token) >= 32
            deadline = time.monotonic() + 30
            view = {}
            while time.monotonic() < deadline:
                status, _, body = http(f"{origin}state?token={token}")
                assert status == 200, body
                view = json.loads(body)
                if view["round"] is not None and len(view["sites"]) == N_SITES:
                    break
                time.sleep(0.05)
            assert view["round"]["round"] == 1 and len(view["sites"]) == N_SITES
            for path in ("", "state", "events", "static/app.js", "favicon.ico", "nothing"):
                for how in ({}, {"token": "not-" + token}, {"headers": {
                        "Cookie": f"hazfleet-token-{urlparse(origin).port}=wrong"}}):
                    status, _, body = http(origin + path, **how)
                    assert status == 401 and b"token" in body, (path, how, status)
            status, _, _ = http(origin + "state", token=token)
            assert status == 200
            status, headers, _ = http(url)  # the page with the token: a cookie, and back to /
            assert status == 303 and headers["Location"] == "/"
            cookie = headers["Set-Cookie"].split(";")[0]
            assert cookie == f"hazfleet-token-{urlparse(origin).port}={token}"
            assert "HttpOnly" in headers["Set-Cookie"] and "SameSite=Strict" in headers["Set-Cookie"]
            status, _, page = http(origin, headers={"Cookie": cookie})
            assert status == 200 and b"/static/app.js" in page
        finally:
            out, err = stop(proc, signal.SIGINT, grace_s=20)
        assert proc.returncode == 0, err
        assert "web monitor" in err  # it did log, at debug level
        assert token not in out and token not in err, "the token was printed or logged again"
    for args in (["--web", "--once"], ["--tiles", "http://t/{z}/{x}/{y}.png"],
                 ["--web", "--tiles", "http://t/{z}/{x}.png"], ["--web", "--port", "70000"]):
        done = subprocess.run([sys.executable, "-m", "planner.cli", "monitor",
                               "--mission", MISSION, *args], capture_output=True, text=True,
                              cwd=ROOT, timeout=30)
        assert done.returncode == 2 and "Traceback" not in done.stderr, (args, done.stderr)


def _png(rgb: tuple[int, int, int] = (200, 220, 200), size: int = 8) -> bytes:
    """A small one-colour PNG (a stand-in tile)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (struct.pack(">I", len(data)) + kind + data
                + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF))

    raw = b"".join(b"\x00" + bytes(rgb) * size for _ in range(size))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", size, size, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_tiles_from_the_teams_tile_server_draw_the_basemap(browser):
    """--tiles: the page draws the web-mercator tiles of the area, fetched from the given
    (here: a local) tile server and from nowhere else."""
    from aiohttp import web

    from tests.planner.bus.test_state import _mission

    asked: list[str] = []

    async def tile(request: web.Request) -> web.Response:
        asked.append(request.path)
        return web.Response(body=_png(), content_type="image/png")

    app = web.Application()
    app.router.add_get("/{z}/{x}/{y}.png", tile)
    runner = web.AppRunner(app, handle_signals=False, access_log=None)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    tiles_port = runner.addresses[0][1]
    state = MissionState(MISSION)
    for message in _mission()[0]:
        state.apply(message)
    template = f"http://127.0.0.1:{tiles_port}/{{z}}/{{x}}/{{y}}.png"
    try:
        async with WebMonitor(None, state=state, tiles=template) as monitor:
            want = len(monitor.view()["area"]["tiles"])
            assert want > 0
            await asyncio.to_thread(browser.get, monitor.url)
            page = await until(browser, lambda p: len([r for r in p["resources"]
                                                        if f":{tiles_port}/" in r]) >= want,
                                "every tile fetched")
            images = await asyncio.to_thread(
                browser.execute_script,
                "return document.querySelectorAll('#tiles image[data-tile]').length")
            assert images == want and len(set(asked)) == want
            here = urlparse(monitor.url).port
            assert all(urlparse(r).hostname == "127.0.0.1"
                       and urlparse(r).port in (here, tiles_port) for r in page["resources"])
    finally:
        await runner.cleanup()


def test_a_state_without_area_gives_an_empty_map():
    """Before the area is published (or from an older planner) the page has no sites."""
    from planner.web.view import view_model

    view = view_model(MissionState(MISSION))
    assert view["area"] is None and view["sites"] == [] and view["round"] is None
