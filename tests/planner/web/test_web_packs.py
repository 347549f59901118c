"""The packs on the live map: each vehicle's row shows its pack's state beside its battery
(swapping, failsafe or the time left, as the planner publishes it: VehicleMessage.pack),
from the view model (pure) to the page in a real browser."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from hazmodel.scenario import load_scenario
from planner.bus.messages import VehicleMessage
from planner.bus.state import MissionState
from planner.web.server import WebMonitor
from planner.web.view import view_model
from tests.planner.web.support import fleet_messages, until

ROOT = Path(__file__).resolve().parents[3]
SC2 = load_scenario(ROOT / "missions" / "scenario2.toml")
PACKS = {"uav1": "swapping", "uav2": "failsafe", "ugv1": "12:30 left"}

_ROWS = """
const out = {};
for (const r of document.querySelectorAll('tr[data-row]')) {
  out[r.getAttribute('data-row')] = r.children[5].textContent;
}
return {rows: out};
"""


def _state() -> MissionState:
    state = MissionState(SC2.name)
    for m in fleet_messages(SC2):
        if isinstance(m, VehicleMessage) and m.vehicle in PACKS:
            m = m.model_copy(update={"pack": PACKS[m.vehicle]})
        state.apply(m)
    return state


def test_the_view_carries_each_vehicles_pack():
    vehicles = {v["name"]: v for v in view_model(_state())["vehicles"]}
    assert {name: v["pack"] for name, v in vehicles.items()} == {
        name: PACKS.get(name, "") for name in vehicles}


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_the_page_shows_the_pack_beside_the_battery(browser):
    state = _state()
    battery = {name: round(v.battery) for name, v in state.vehicles.items()}
    async with WebMonitor(None, state=state) as monitor:
        await asyncio.to_thread(browser.get, monitor.url)
        page = await until(browser, lambda p: len(p["rows"]) == len(battery),
                           "every vehicle's row", script=_ROWS)
    assert page["rows"] == {
        name: f"{pct}%" + (f" {PACKS[name]}" if name in PACKS else "")
        for name, pct in battery.items()}
