"""The operator's controls on the live map, in a real browser (headless Chromium through
Selenium) against real Zenoh sessions with users: the page's login (no token, no page),
an operator's page that pauses a rehearsal and resumes it (journal read back), a
viewer's page without controls, and every control confirmed before it is sent."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from selenium.webdriver.common.by import By

from hazmodel.scenario import load_scenario
from planner.bus.auth import BusAuth, Credentials
from planner.bus.config import BusConfig
from planner.bus.endpoints import free_local_endpoint
from planner.bus.planner_side import PlannerBus
from planner.mission.journal import JournalReader
from planner.mission.stages import Stage
from planner.service.rehearsal import RehearsalOptions, rehearse
from planner.web.server import WebMonitor
from tests.planner.bus.support import PASSWORDS, USERS_TOML, FakeClock, private, publish_round
from tests.planner.web.support import HOME, http, read, stop_all, suppress, until
from tests.waiting import wait_until_async

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"

_CONTROLS = """
const status = document.getElementById('control-status');
const dialog = document.getElementById('confirm');
return {controls: document.querySelectorAll('#controls [data-control]').length,
        buttons: [...document.querySelectorAll('#controls [data-control]')].map(
          b => b.getAttribute('data-control') + (b.disabled ? ':off' : '')),
        note: document.getElementById('access-note').textContent,
        status: status ? status.getAttribute('data-state') : null,
        said: status ? status.textContent : null,
        open: !!dialog && dialog.open,
        title: dialog ? dialog.querySelector('h3').textContent : null,
        picked: (document.getElementById('control-vehicle') || {}).value,
        round: document.getElementById('round').textContent,
        sites: document.querySelectorAll('[data-site]').length,
        events: [...document.querySelectorAll('#events li')].map(li => li.textContent),
        body: document.body ? document.body.innerText.slice(0, 300) : ''};
"""


def _users(tmp_path: Path) -> BusAuth:
    return BusAuth.load(private(tmp_path / "users.toml", USERS_TOML))


def _monitor(mission: str, listen: tuple[str, ...], user: str) -> WebMonitor:
    return WebMonitor(BusConfig(mission, "client", connect=listen,
                                credentials=Credentials(user, PASSWORDS[user]),
                                connect_timeout_s=5.0))


async def _controls(driver) -> dict:
    return await read(driver, _CONTROLS)


async def _click(driver, css: str) -> None:
    element = await asyncio.to_thread(driver.find_element, By.CSS_SELECTOR, css)
    await asyncio.to_thread(element.click)


async def _command(driver, control: str, answer: str = "confirm") -> dict:
    """Click ``control``, see the dialog ask, then confirm (or cancel) it; the page's
    acknowledgement."""
    await _click(driver, f'#controls [data-control="{control}"]')
    asked = await until(driver, lambda p: p["open"], f"the dialog for {control}",
                        script=_CONTROLS)
    await _click(driver, "#confirm [data-confirm]" if answer == "confirm"
                 else "#confirm [data-cancel]")
    want = "accepted" if answer == "confirm" else "cancelled"
    done = await until(driver, lambda p: not p["open"] and p["status"] in
                       (want, "refused", "error"), f"{control} answered", script=_CONTROLS)
    done["asked"] = asked["title"]
    return done


@pytest.mark.asyncio
@pytest.mark.timeout(300)
async def test_an_operator_pauses_and_resumes_a_rehearsal_from_the_page(browser, tmp_path):
    """A rehearsal whose bus has an operator and a viewer, and a live map for each. The
    page without the token is refused (401). The operator's page offers the controls;
    pause, confirmed in the dialog, is acknowledged on the page and holds the mission
    after its round (no next round starts, the page shows "paused"). The viewer's page,
    meanwhile, has no controls and its server refuses a control request. Abort asked
    and cancelled sends nothing; resume carries the mission to its end. The journal
    holds the operator's pause and resume, by the operator's user, and nothing else."""
    auth = _users(tmp_path)
    journal = tmp_path / "journal.sqlite"
    sc = load_scenario(SC1).with_overrides(run={"max_rounds": 6})
    started = asyncio.Event()
    begun: list = []

    def on_start(service, _fleet, bus_cfg):
        begun.append((service, bus_cfg))
        started.set()

    rehearsal = asyncio.create_task(rehearse(
        sc, RehearsalOptions(seed=0, speedup=200.0, zenoh_auth=auth, journal=journal),
        on_start=on_start))
    monitors: list[WebMonitor] = []
    follows: list[asyncio.Task] = []
    try:
        await asyncio.wait_for(started.wait(), 120)
        service, bus_cfg = begun[0]
        machine = service.machine
        for user in ("ops", "viewer"):
            monitor = _monitor(sc.name, bus_cfg.listen, user)
            await monitor.start()
            monitors.append(monitor)
            follows.append(asyncio.create_task(monitor.follow()))
        ops, viewer = monitors

        # no token: refused, in the browser and on every path
        await asyncio.to_thread(browser.get, ops.origin)
        refused = await until(browser, lambda p: "401" in p["body"], "the refusal",
                              script="return {body: document.body.innerText};")
        assert "token" in refused["body"]
        assert await asyncio.to_thread(browser.find_elements, By.ID, "map") == []
        for path in ("", "state", "control"):
            status, _, _ = await asyncio.to_thread(http, ops.origin + path)
            assert status == 401, path

        await asyncio.to_thread(browser.get, ops.url)
        page = await until(browser, lambda p: p["controls"] > 0 and p["round"].isdigit(),
                           "the operator's controls", timeout=120, script=_CONTROLS)
        assert sorted(page["buttons"]) == ["abort", "pause", "recall", "recall_all",
                                           "resume", "resume-vehicle"]
        assert page["note"] == "operator: ops"
        paused = await _command(browser, "pause")
        assert paused["status"] == "accepted", paused
        assert paused["asked"] == "Pause the mission?"
        await wait_until_async(lambda: machine.stage is Stage.PAUSED, 150,
                               "the pause after a round")
        held = len(machine.records)
        await until(browser, lambda p: any("paused" in e for e in p["events"]),
                    "the page to show the pause", timeout=60, script=_CONTROLS)

        # the viewer's page, while the mission holds: no controls, and none accepted
        await asyncio.to_thread(browser.get, viewer.url)
        seen = await until(browser, lambda p: "may not control" in p["note"]
                           and p["sites"] == sc.sites.count, "the viewer's page",
                           timeout=60, script=_CONTROLS)
        assert seen["controls"] == 0 and seen["status"] is None
        status, _, body = await asyncio.to_thread(
            http, viewer.origin + "control", token=viewer.token.value, method="POST",
            body={"action": "resume"})
        assert status == 403 and not json.loads(body)["accepted"]

        await asyncio.to_thread(browser.get, ops.url)
        await until(browser, lambda p: p["controls"] > 0, "the controls again",
                    script=_CONTROLS)
        cancelled = await _command(browser, "abort", answer="cancel")
        assert cancelled["status"] == "cancelled" and "nothing sent" in cancelled["said"]
        assert machine.stage is Stage.PAUSED and len(machine.records) == held
        resumed = await _command(browser, "resume")
        assert resumed["status"] == "accepted", resumed
        result = await asyncio.wait_for(asyncio.shield(rehearsal), 200)
        assert len(machine.records) > held
        assert result.outcome.ended is not None
        assert result.outcome.ended.reason != "aborted by the operator"
        await until(browser, lambda p: all(b.endswith(":off") for b in p["buttons"]),
                    "the controls off after the end", timeout=60, script=_CONTROLS)
    finally:
        await stop_all(follows, monitors, rehearsal)

    with JournalReader(journal) as reader:
        ops_events = [(e.round, json.loads(e.body)) for e in reader.events()
                      if e.kind == "operator"]
        published = [(a.round, json.loads(a.body)) for a in reader.actions()
                     if a.kind == "publish"]
    assert [(o["action"], o["vehicle"], o["who"], o["refused"]) for _, o in ops_events] == [
        ("pause", None, "ops", ""), ("resume", None, "ops", "")]
    paused = [r for r, b in published
              if b["topic"] == "event" and b["fields"]["kind"] == "paused"]
    assert paused == [ops_events[0][0]]  # held after the round the pause landed in


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_recall_one_recall_all_and_abort_are_confirmed_then_sent(browser, tmp_path):
    """Against a planner bus with users whose control handler records what reaches it:
    a vehicle picked in the table is the one recall acts on; recall all sends one recall
    per vehicle in the fleet's order; a cancelled abort sends nothing, a confirmed one
    is sent; a refusal's reason shows on the page. A request the page did not make
    (another origin, not JSON, an unknown action) is refused before the bus."""
    auth = _users(tmp_path)
    cfg = BusConfig("scenario1", "peer", listen=(free_local_endpoint(),), auth=auth,
                    credentials=auth.identity)
    calls: list[tuple[str, str | None, str]] = []

    def handler(action: str, vehicle: str | None, who: str) -> str | None:
        calls.append((action, vehicle, who))
        return "the mission has ended" if action == "pause" else None

    clock = FakeClock()
    with PlannerBus(cfg, now=clock) as bus:
        bus.serve_control(handler)
        positions = [(((i % 5) - 2) / 5, ((i // 5) - 2) / 5) for i in range(20)]
        bus.publish_area(1.0, positions, home=HOME)
        publish_round(bus, clock, 1)
        async with _monitor(cfg.mission, cfg.listen, "ops") as monitor:
            follow = asyncio.create_task(monitor.follow())
            try:
                await asyncio.to_thread(browser.get, monitor.url)
                await until(browser, lambda p: p["controls"] > 0 and p["sites"] == 20,
                            "the controls", timeout=60, script=_CONTROLS)
                names = [v["name"] for v in monitor.view()["vehicles"]]
                assert names == ["uav1", "uav2", "ugv1", "ugv2"]

                await _click(browser, '[data-row="uav2"]')  # (its position is off the map)
                await until(browser, lambda p: p["picked"] == "uav2", "uav2 picked",
                            script=_CONTROLS)
                recalled = await _command(browser, "recall")
                assert recalled["asked"] == "Recall uav2?" and recalled["status"] == "accepted"
                everyone = await _command(browser, "recall_all")
                assert everyone["asked"] == "Recall all 4 vehicles?"
                assert everyone["status"] == "accepted" and "4 recalls" in everyone["said"]
                await _command(browser, "abort", answer="cancel")
                refused = await _command(browser, "pause")
                assert refused["status"] == "refused" and "the mission has ended" in \
                    refused["said"]
                aborted = await _command(browser, "abort")
                assert aborted["status"] == "accepted"
                assert calls == [("recall", "uav2", "ops"), *[("recall", n, "ops")
                                                             for n in names],
                                 ("pause", None, "ops"), ("abort", None, "ops")]

                url = monitor.origin + "control"
                token = monitor.token.value
                for how, want in (
                        ({"body": {"action": "abort"},
                          "headers": {"Origin": "http://elsewhere.example"}}, 403),
                        ({"body": b"action=abort",
                          "headers": {"Content-Type": "application/x-www-form-urlencoded"}},
                         403),
                        ({"body": {"action": "launch"}}, 400),
                        ({"body": {"action": "recall"}}, 400),
                        ({"body": {"action": "pause", "vehicle": "uav1"}}, 400)):
                    status, _, _ = await asyncio.to_thread(http, url, token=token,
                                                           method="POST", **how)
                    assert status == want, how
                assert len(calls) == 7  # none of those reached the planner
            finally:
                follow.cancel()
                with suppress():
                    await follow
