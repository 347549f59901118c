"""The live map at fleet scale in a real browser (headless Chromium through Selenium): the
500-site, 40-vehicle scenario, first from a fixed state (every marker, the home count,
the grouped table, zoom and pan with the wheel and a drag, a vehicle picked on the map
and in the table, updates that patch the page), then from a rehearsal."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.actions.wheel_input import ScrollOrigin
from selenium.webdriver.common.by import By

from fleet_link.geo import GeoPoint, enu_km_to_geodetic
from hazmodel.scenario import load_scenario
from planner.bus.config import BusConfig
from planner.bus.messages import BeliefMessage, VehicleMessage
from planner.bus.state import MissionState
from planner.service.rehearsal import RehearsalOptions, rehearse
from planner.web.server import WebMonitor
from tests.planner.web.support import (
    HOME,
    Started,
    fleet_messages,
    local_only,
    read,
    stop_all,
    until,
)

ROOT = Path(__file__).resolve().parents[3]
SC500 = load_scenario(ROOT / "missions" / "scenario500.toml")

_MAP = """
const map = document.getElementById('map');
const vb = map.getAttribute('viewBox').split(' ').map(Number);
const site0 = document.querySelector('[data-site="0"]');  // none before the area came
const dot = site0 ? site0.querySelector('circle.dot').getBoundingClientRect() : {width: null};
const label = site0 && site0.querySelector('text');
const selected = [...document.querySelectorAll('[data-selected]')].map(
  n => n.getAttribute('data-route') ? 'route:' + n.getAttribute('data-route')
     : n.getAttribute('data-vehicle') ? 'vehicle:' + n.getAttribute('data-vehicle')
     : 'row:' + n.getAttribute('data-row'));
const other = document.querySelector('[data-route]:not([data-selected])');
const rows = {};
for (const body of document.querySelectorAll('#vehicles-table tbody')) {
  rows[body.getAttribute('data-kind')] = [...body.querySelectorAll('tr[data-row]')].map(
    r => r.getAttribute('data-row'));
}
return {viewBox: vb, zoom: Number(map.getAttribute('data-zoom') || 1),
        dot: dot.width, labelShown: !!label && getComputedStyle(label).display !== 'none',
        selecting: map.classList.contains('selecting'), selected: selected.sort(),
        otherOpacity: other ? Number(getComputedStyle(other).strokeOpacity) : null,
        sites: document.querySelectorAll('[data-site]').length,
        vehicles: document.querySelectorAll('[data-vehicle]').length,
        homeCount: document.getElementById('home').getAttribute('data-home-count'),
        homeText: (document.querySelector('#home text.count') || {}).textContent,
        atHomeLabels: [...document.querySelectorAll('.vehicle.at-home text')].filter(
          t => getComputedStyle(t).display !== 'none').length,
        outLabels: [...document.querySelectorAll('.vehicle:not(.at-home) text')].filter(
          t => getComputedStyle(t).display !== 'none').length,
        rows: rows,
        summaries: [...document.querySelectorAll('tr.summary')].map(r => r.textContent),
        seq: Number(document.body.getAttribute('data-seq') || -1)};
"""


async def _map(driver) -> dict:
    return await read(driver, _MAP)


async def _act(driver, build) -> None:
    def run():
        chain = ActionChains(driver)
        build(chain)
        chain.perform()
    await asyncio.to_thread(run)


def _severe(driver) -> list:
    return [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_the_map_of_500_sites_and_40_vehicles_zooms_pans_picks_and_patches(browser):
    """A fixed state of the 500-site scenario, 8 UAVs out and 32 vehicles at home: every
    marker is there; home shows one count (no label per vehicle there) and site numbers
    wait for a zoom; the table groups UAVs and UGVs, naturally sorted, under a summary
    each. The wheel zooms about the pointer (markers keep their size on the screen, site
    numbers appear), a drag pans, reset shows the whole area. A click on a vehicle on
    the map, or on its table row, highlights its route and dims the others; again
    clears it. An update patches the page: the same site element, its new belief."""
    messages = fleet_messages(SC500, out=8, rounds=2)
    state = MissionState(SC500.name)
    for m in messages:
        state.apply(m)
    async with WebMonitor(None, state=state) as monitor:
        await asyncio.to_thread(browser.get, monitor.url)
        page = await until(browser, lambda p: p["sites"] == 500 and p["vehicles"] == 40
                           and p["rows"].get("ugv"), "500 sites and 40 vehicles", script=_MAP)
        assert page["homeCount"] == "32" and page["homeText"] == "12 UAV, 20 UGV"
        assert page["atHomeLabels"] == 0 and page["outLabels"] == 8
        assert page["rows"] == {"uav": [f"uav{k}" for k in range(1, 21)],
                                "ugv": [f"ugv{k}" for k in range(1, 21)]}
        assert page["summaries"][0].startswith("UAVs: 20") and "8 active" in page["summaries"][0]
        assert "12 at home" in page["summaries"][0] and page["summaries"][1].startswith("UGVs: 20")
        assert page["viewBox"] == [0, 0, 1000, 1000] and not page["labelShown"]
        dot = page["dot"]

        svg = await asyncio.to_thread(browser.find_element, By.ID, "map")
        await _act(browser, lambda c: c.scroll_from_origin(ScrollOrigin.from_element(svg), 0, -500))
        zoomed = await until(browser, lambda p: p["zoom"] > 2, "the wheel to zoom in", script=_MAP)
        assert zoomed["viewBox"][2] == pytest.approx(1000 / zoomed["zoom"], rel=1e-3)
        assert zoomed["dot"] == pytest.approx(dot, rel=0.1)  # markers keep their size
        assert zoomed["labelShown"]  # room for the site numbers now

        await _act(browser, lambda c: c.click_and_hold(svg).move_by_offset(120, 80).release())
        panned = await until(browser, lambda p: p["viewBox"][:2] != zoomed["viewBox"][:2],
                             "the drag to pan", script=_MAP)
        assert panned["viewBox"][0] < zoomed["viewBox"][0] and \
            panned["viewBox"][1] < zoomed["viewBox"][1] and panned["zoom"] == zoomed["zoom"]
        await asyncio.to_thread(browser.find_element(By.ID, "zoom-reset").click)
        await until(browser, lambda p: p["viewBox"] == [0, 0, 1000, 1000], "reset", script=_MAP)

        # a vehicle out in the field, clicked on the map
        glyph = await asyncio.to_thread(browser.find_element, By.CSS_SELECTOR,
                                        '[data-vehicle="uav3"] path')
        await asyncio.to_thread(glyph.click)
        picked = await until(browser, lambda p: p["selecting"], "uav3 picked", script=_MAP)
        assert picked["selected"] == ["route:uav3", "row:uav3", "vehicle:uav3"]
        assert picked["otherOpacity"] < 0.2  # the other routes dimmed
        await asyncio.to_thread(glyph.click)
        await until(browser, lambda p: not p["selecting"] and p["selected"] == [],
                    "uav3 let go", script=_MAP)
        # a vehicle at home, picked in the table
        row = await asyncio.to_thread(browser.find_element, By.CSS_SELECTOR, '[data-row="ugv12"]')
        await asyncio.to_thread(row.click)
        picked = await until(browser, lambda p: p["selecting"], "ugv12 picked", script=_MAP)
        assert picked["selected"] == ["route:ugv12", "row:ugv12", "vehicle:ugv12"]

        # an update patches what changed: the same site element shows the new belief
        await read(browser, "window.__site0 = document.querySelector('[data-site=\"0\"]');"
                            "window.__uav1 = document.querySelector('[data-vehicle=\"uav1\"]');")
        belief = state.belief
        sites = (belief.sites[0].model_copy(update={"mu": 123.0}), *belief.sites[1:])
        where = enu_km_to_geodetic(0.3, -0.2, GeoPoint(*HOME))
        state.apply(BeliefMessage(schema=1, seq=state.seq + 1, run=state.run, time=0.0,
                                  round=belief.round, sites=sites, remaining=sum(
                                      s.mu for s in sites if not s.resolved)))
        uav1 = state.vehicles["uav1"]
        state.apply(uav1.model_copy(update={"seq": state.seq + 1, "lat": where.lat,
                                            "lon": where.lon}))
        assert isinstance(state.vehicles["uav1"], VehicleMessage)
        monitor.changed()
        await until(browser, lambda p: p["seq"] == state.seq, "the update", script=_MAP)
        same = await read(browser, """
            const s = document.querySelector('[data-site="0"]');
            return {site: window.__site0 === s && s.isConnected, mu: s.getAttribute('data-mu'),
                    uav1: window.__uav1 === document.querySelector('[data-vehicle="uav1"]'),
                    sites: document.querySelectorAll('[data-site]').length};""")
        assert same == {"site": True, "mu": "123", "uav1": True, "sites": 500}
        assert _severe(browser) == []
        resources = (await read(browser))["resources"]
        assert local_only(resources, monitor.url) == []


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_the_500_site_rehearsal_in_a_browser(browser):
    """A rehearsal of the 500-site, 40-vehicle scenario (one round): every site and
    vehicle marker on the page, the wheel zooms the view, a vehicle picked in the table
    highlights its route; after the end the planner reads "ended" and the links
    "finished", not "gone" and red "lost"."""
    sc = SC500.with_overrides(run={"max_rounds": 1})
    started = Started()
    rehearsal = asyncio.create_task(
        rehearse(sc, RehearsalOptions(seed=0, speedup=250.0), on_start=started))
    monitor: WebMonitor | None = None
    follow: asyncio.Task | None = None
    try:
        await asyncio.wait_for(started.event.wait(), 120)
        monitor = WebMonitor(BusConfig(sc.name, "client", connect=started.bus_cfgs[0].listen,
                                       connect_timeout_s=3.0))
        await monitor.start()
        follow = asyncio.create_task(monitor.follow())
        await asyncio.to_thread(browser.get, monitor.url)
        page = await until(browser, lambda p: p["sites"] == 500 and p["vehicles"] == 40,
                           "every site and vehicle marker", timeout=150, script=_MAP)
        svg = await asyncio.to_thread(browser.find_element, By.ID, "map")
        await _act(browser, lambda c: c.scroll_from_origin(ScrollOrigin.from_element(svg), 0, -300))
        zoomed = await until(browser, lambda p: p["zoom"] > 1.5, "the wheel to zoom", script=_MAP)
        assert zoomed["viewBox"][2] < page["viewBox"][2]
        await until(browser, lambda p: p["routes"] >= 20, "the sensing routes", timeout=150)
        row = await asyncio.to_thread(browser.find_element, By.CSS_SELECTOR, '[data-row="uav7"]')
        await asyncio.to_thread(row.click)
        picked = await until(browser, lambda p: p["selecting"], "uav7 picked", script=_MAP)
        assert "route:uav7" in picked["selected"] and picked["otherOpacity"] < 0.2

        await asyncio.wait_for(asyncio.shield(rehearsal), 240)
        words = """return {planner: document.getElementById('planner').textContent,
            links: [...new Set([...document.querySelectorAll('tr[data-row] td:nth-child(2)')]
                .map(td => td.textContent))]};"""
        end = await until(browser, lambda p: p["planner"] == "ended"
                          and p["links"] == ["finished"], "the words after the end",
                          timeout=60, script=words)
        assert end == {"planner": "ended", "links": ["finished"]}
        assert _severe(browser) == []
    finally:
        await stop_all([follow], [monitor], rehearsal)


_CHART = """
const pts = [...document.querySelectorAll('#chart circle[data-round]')];
return {closed: pts.filter(c => !c.hasAttribute('data-open')).map(c => +c.getAttribute('data-round')),
        open: pts.filter(c => c.hasAttribute('data-open')).map(c => +c.getAttribute('data-round')),
        label: [...document.querySelectorAll('#chart text.open')].map(t => t.textContent)};
"""


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_the_chart_draws_the_closed_rounds_and_the_one_in_progress_apart(browser):
    """Three rounds, the third in sensing: the chart (chart.js) draws rounds 1 and 2 as
    closed points and round 3 as the open one, labelled in progress."""
    state = MissionState(SC500.name)
    for m in fleet_messages(SC500, rounds=3):
        state.apply(m)
    async with WebMonitor(None, state=state) as monitor:
        await asyncio.to_thread(browser.get, monitor.url)
        page = await until(browser, lambda p: p["open"], "the chart", script=_CHART)
    assert page == {"closed": [1, 2], "open": [3], "label": ["round 3 in progress"]}
