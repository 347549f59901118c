"""The live map's side panel shows a learning strategy's estimates of the world: a small
table (parameter, configured value, estimate +- sd) updated each round, in a real browser
following a real planner bus; hidden while there are none, and for a strategy that learns
none. (Every wait is on a condition with a generous deadline.)"""

from __future__ import annotations

import asyncio

import pytest

from planner.bus.planner_side import PlannerBus
from planner.mission.publish import PublishRound, RoundPhase
from planner.service.publisher import MissionPublisher
from planner.web.server import WebMonitor
from planner.web.view import view_model
from tests.planner.bus.support import FakeClock, monitor_config, planner_config, wait_for
from tests.planner.estimating import TINY, expected, mission_publications, register
from tests.planner.web.support import stop_all, until

_PANEL = """
const panel = document.getElementById('estimates-panel');
return {seq: +(document.body.getAttribute('data-seq') || -1),
        phase: document.getElementById('phase').textContent,
        round: document.getElementById('round').textContent,
        hidden: panel.hidden, visible: panel.offsetParent !== null,
        title: document.getElementById('estimates-round').textContent,
        rows: [...document.querySelectorAll('#estimates-table tbody tr')].map(tr =>
          [tr.getAttribute('data-estimate'), ...[...tr.children].map(td => td.textContent)])};
"""


def _sig(x: float) -> str:
    """The page's number: three significant digits, no trailing zeros (estimates.js)."""
    return f"{float(f'{x:.3g}'):g}"


def _rows(t: int) -> list[list[str]]:
    return [[e.name, e.name, _sig(e.prior), f"{_sig(e.mean)} \u00b1 {_sig(e.std)}"]
            for e in expected(t, TINY).estimates]


@pytest.mark.asyncio
@pytest.mark.timeout(180)
async def test_the_side_panel_shows_each_round_s_estimates(browser, monkeypatch):
    register(monkeypatch)
    _, published = mission_publications()
    closes = [i for i, a in enumerate(published)
              if isinstance(a, PublishRound) and a.phase is RoundPhase.CLOSED]
    assert len(closes) >= 2
    cfg, clock = planner_config(), FakeClock()
    with PlannerBus(cfg, now=clock) as bus:
        publisher = MissionPublisher(bus, lambda: {})

        def publish(actions) -> None:
            for action in actions:
                clock.advance(1)
                publisher.publish(action)

        # round 1 under way: no estimates yet, the table hidden
        first_cleaning = next(i for i, a in enumerate(published) if isinstance(a, PublishRound)
                              and a.phase is RoundPhase.CLEANING)
        publish(published[:first_cleaning + 1])
        monitor = WebMonitor(monitor_config(cfg))
        follow = None
        try:
            await monitor.start()
            follow = asyncio.create_task(monitor.follow())
            await wait_for(lambda: monitor.state.round is not None
                           and monitor.state.round.phase == "cleaning", 10, "round 1 cleaning")
            await asyncio.to_thread(browser.get, monitor.url)
            page = await until(browser, lambda p: p["phase"] == "cleaning", "round 1 cleaning",
                               script=_PANEL)
            assert page["hidden"] and not page["visible"] and page["rows"] == []

            start = first_cleaning + 1
            for t, end in enumerate(closes[:3], start=1):
                publish(published[start:end + 1])
                start = end + 1
                page = await until(browser, lambda p, t=t: p["phase"] == "closed"
                                   and p["round"] == str(t), f"round {t} closed",
                                   script=_PANEL)
                assert not page["hidden"] and page["visible"]
                assert page["title"] == f"after round {t}"
                assert page["rows"] == _rows(t)
            # the next round's sensing keeps the last round's estimates
            begins = next(i for i, a in enumerate(published) if i >= start
                          and isinstance(a, PublishRound) and a.phase is RoundPhase.SENSING)
            publish(published[start:begins + 1])
            page = await until(browser, lambda p: p["phase"] == "sensing", "the next round",
                               script=_PANEL)
            assert page["rows"] == _rows(min(3, len(closes))) and page["visible"]
            assert [e for e in browser.get_log("browser") if e["level"] == "SEVERE"] == []
        finally:
            await stop_all([follow], [monitor])


def test_the_view_has_no_estimates_for_a_strategy_that_learns_none():
    _, published = mission_publications("bucb")
    with PlannerBus(planner_config(), now=FakeClock()) as bus:
        publisher = MissionPublisher(bus, lambda: {})
        for action in published:
            publisher.publish(action)
        assert bus.state.round.phase == "finished"
        assert view_model(bus.state)["estimates"] is None
