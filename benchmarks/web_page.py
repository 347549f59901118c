"""The live map's main-thread load in a real browser: the share of time the page spends in
long tasks (over 50 ms, the browser's Long Tasks API) while a mission's updates stream
in, at 50 and 500 sites, for this page and the previous one, in the same run.

A deterministic mission feeds a :class:`planner.web.server.WebMonitor` (no planner, no
bus: the page's cost alone): the area, two rounds of routes and beliefs, then for
``--seconds`` every vehicle's state every 0.5 s (the planner service's
``state_period_s``) with the UAVs out moving along their routes, and a new belief every
2 s. 500 sites: scenario500's 20 UAVs and 20 UGVs, 10 UAVs out; 50 sites: 4 and 4, 2
out. The server pushes the view at most every 0.1 s, as in the field. Headless Chromium
(Debian's, through Selenium) opens the page with its token; a PerformanceObserver
installed before the page's scripts collects long tasks; the window starts once the
page shows every site (the first draw is reported apart).

The previous page is ``planner/web/static`` at ``--previous`` (default f748e4c, the
page before issue 25), served by the same server (its view is a superset of what the old
page reads).

Usage::

    python benchmarks/web_page.py [--seconds 15] [--sizes 50 500] [--previous REF]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fleet_link.geo import GeoPoint, enu_km_to_geodetic  # noqa: E402
from hazmodel.scenario import load_scenario  # noqa: E402
from planner.bus.messages import BeliefMessage, VehicleMessage  # noqa: E402
from planner.bus.state import MissionState  # noqa: E402
from planner.web.server import WebMonitor  # noqa: E402
from tests.planner.web.support import HOME, chrome, fleet_messages  # noqa: E402

PAGE_FILES = ("index.html", "app.js", "style.css")
STATE_PERIOD_S = 0.5
BELIEF_PERIOD_S = 2.0

_OBSERVE = """
window.__longtasks = [];
new PerformanceObserver((list) => {
  for (const e of list.getEntries()) window.__longtasks.push([e.startTime, e.duration]);
}).observe({type: "longtask", buffered: true});
"""


def previous_page(ref: str, into: Path) -> Path:
    """The page's files at git ``ref``, written into ``into``."""
    for name in PAGE_FILES:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{ref}:planner/web/static/{name}"],
                              check=True, capture_output=True).stdout
        (into / name).write_bytes(text)
    return into


def mission(sites: int) -> tuple[MissionState, list, list[str]]:
    """The mission's state after two rounds, and what moves: the UAVs out with their
    routes' points (km) to walk along."""
    sc = load_scenario(ROOT / "missions" / "scenario500.toml")
    if sites != 500:
        sc = sc.with_overrides(sites={"count": sites}, fleet={"uavs": 4, "ugvs": 4})
    out = sc.fleet.uavs // 2
    messages = fleet_messages(sc, out=out, rounds=2)
    state = MissionState(sc.name)
    for m in messages:
        state.apply(m)
    positions = {s.id: (s.x_km, s.y_km) for s in state.area.sites}
    walkers = [(name, [(0.0, 0.0), *(positions[i] for i in state.routes[name].sites),
                       (0.0, 0.0)])
               for name in (f"uav{k + 1}" for k in range(out))]
    return state, walkers, list(state.vehicles)


def _along(points: list[tuple[float, float]], f: float) -> tuple[float, float]:
    """The point a fraction ``f`` (0..1) along the polyline ``points``."""
    legs = [math.dist(a, b) for a, b in zip(points, points[1:])]
    goal = (f % 1.0) * sum(legs)
    for (a, b), length in zip(zip(points, points[1:]), legs):
        if goal <= length and length > 0:
            t = goal / length
            return a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
        goal -= length
    return points[-1]


async def feed(monitor: WebMonitor, state: MissionState, walkers: list, names: list[str],
               seconds: float) -> int:
    """Stream the updates for ``seconds``; how many messages were applied."""
    home = GeoPoint(*HOME)
    walking = dict(walkers)
    applied = 0
    start = time.monotonic()
    tick = 0
    while (now := time.monotonic() - start) < seconds:
        for name in names:
            v = state.vehicles[name]
            update: dict = {"seq": state.seq + 1}
            if name in walking:
                x, y = _along(walking[name], now / 40.0 + 0.1 * names.index(name))
                p = enu_km_to_geodetic(x, y, home)
                update.update(lat=p.lat, lon=p.lon, progress=min(1.0, now / seconds))
            state.apply(v.model_copy(update=update))
            applied += 1
        if tick % int(BELIEF_PERIOD_S / STATE_PERIOD_S) == 0:
            b = state.belief
            sites = tuple(s.model_copy(update={"mu": s.mu * (0.97 if (s.id + tick) % 3 else 1.0)})
                          for s in b.sites)
            state.apply(BeliefMessage(schema=1, seq=state.seq + 1, run=state.run,
                                      time=1e4 + tick, round=b.round, sites=sites,
                                      remaining=math.fsum(s.mu for s in sites
                                                          if not s.resolved)))
            applied += 1
        monitor.changed()
        tick += 1
        await asyncio.sleep(STATE_PERIOD_S)
    assert all(isinstance(state.vehicles[n], VehicleMessage) for n in names)
    return applied


async def measure(driver, sites: int, assets: Path | None, seconds: float) -> dict:
    state, walkers, names = mission(sites)
    async with WebMonitor(None, state=state, assets=assets) as monitor:
        await asyncio.to_thread(driver.get, monitor.url)
        deadline = time.monotonic() + 120
        while await asyncio.to_thread(driver.execute_script,
                                      "return document.querySelectorAll('[data-site]').length"
                                      ) != sites:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the page did not show {sites} sites")
            await asyncio.sleep(0.05)
        await asyncio.sleep(1.0)  # the first draw's tasks are over
        t0 = await asyncio.to_thread(driver.execute_script, "return performance.now()")
        applied = await feed(monitor, state, walkers, names, seconds)
        t1, tasks = await asyncio.to_thread(
            driver.execute_script, "return [performance.now(), window.__longtasks]")
    inside = [d for s, d in tasks if s >= t0]
    first = [d for s, d in tasks if s < t0]
    return {"sites": sites, "window_s": (t1 - t0) / 1000, "messages": applied,
            "tasks": len(inside), "busy_s": sum(inside) / 1000,
            "share": sum(inside) / (t1 - t0), "max_ms": max(inside, default=0.0),
            "first_draw_ms": max(first, default=0.0)}


async def main(args: argparse.Namespace) -> int:
    driver = chrome()
    driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": _OBSERVE})
    rows = []
    started = time.monotonic()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            old = previous_page(args.previous, Path(tmp))
            for sites in args.sizes:
                for label, assets in ((f"previous ({args.previous})", old), ("this page", None)):
                    row = await measure(driver, sites, assets, args.seconds)
                    rows.append((label, row))
                    print(f"{label:>18}  {sites:4d} sites: {row['tasks']:3d} long tasks, "
                          f"{row['busy_s']:5.2f} s of {row['window_s']:5.1f} s = "
                          f"{100 * row['share']:5.1f}%  (longest {row['max_ms']:4.0f} ms; "
                          f"first draw's longest task {row['first_draw_ms']:4.0f} ms; "
                          f"{row['messages']} messages)", flush=True)
    finally:
        driver.quit()
    print(f"\nlong-task share of the page's main thread while updates stream in "
          f"({time.monotonic() - started:.0f} s in all):")
    print("| page | sites | long tasks | in long tasks | share | longest | first draw |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for label, r in rows:
        print(f"| {label} | {r['sites']} | {r['tasks']} | {r['busy_s']:.2f} s of "
              f"{r['window_s']:.1f} s | {100 * r['share']:.1f}% | {r['max_ms']:.0f} ms | "
              f"{r['first_draw_ms']:.0f} ms |")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=15.0,
                        help="how long updates stream in per page (default 15)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[50, 500],
                        help="site counts (default 50 500)")
    parser.add_argument("--previous", default="f748e4c",
                        help="git ref of the page to compare with (default f748e4c)")
    sys.exit(asyncio.run(main(parser.parse_args())))
