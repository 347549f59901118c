"""A learning strategy's estimates on the Zenoh bus: the round's message carries them from
the round's close on (and the next rounds' messages carry them over), a monitor on a real
session sees each round's, a late one gets them in the snapshot; a strategy that learns
none sends no ``estimates`` key at all (older monitors forbid unknown fields)."""

from __future__ import annotations

import asyncio
import json
import math

import pytest
import zenoh

from planner.bus.config import zenoh_config
from planner.bus.messages import RoundMessage
from planner.bus.monitor_side import MonitorBus
from planner.mission.publish import PublishRound, RoundPhase
from planner.monitor.terminal import MonitorState
from planner.service.publisher import MissionPublisher
from tests.planner.bus.support import (
    MISSION,
    follow,
    monitor_config,
    wait_for,
)
from tests.planner.estimating import TINY, expected, mission_publications, register


def _as_bus(t: int) -> dict:
    return {"round": t, "parameters": tuple({"name": e.name, "prior": e.prior, "mean": e.mean,
                                             "std": e.std} for e in expected(t, TINY).estimates)}


def _closes(published: list) -> list[int]:
    """The index in ``published`` of each round's closing message."""
    return [i for i, a in enumerate(published)
            if isinstance(a, PublishRound) and a.phase is RoundPhase.CLOSED]


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_monitor_sees_each_round_s_estimates_with_the_round(planner, monkeypatch):
    register(monkeypatch)
    bus, clock = planner
    machine, published = mission_publications()
    closes = _closes(published)
    assert len(closes) == len(machine.records) >= 2
    publisher = MissionPublisher(bus, lambda: {})
    state = MonitorState(MISSION)
    raw: list[dict] = []
    with zenoh.open(zenoh_config(monitor_config(bus.cfg))) as session:
        sub = session.declare_subscriber(bus.keys.round, lambda s: raw.append(
            json.loads(s.payload.to_bytes())))
        async with MonitorBus(monitor_config(bus.cfg)) as mon:
            task = asyncio.create_task(follow(mon, state))
            try:
                await wait_for(lambda: state.snapshot_done, 5.0, "the snapshot")
                start = 0
                for t, end in enumerate(closes, start=1):
                    for action in published[start:end + 1]:
                        clock.advance(1)
                        publisher.publish(action)
                    start = end + 1
                    await wait_for(lambda t=t: state.round is not None
                                   and state.round.phase == "closed"
                                   and state.round.round == t, 5.0, f"round {t} closed")
                    assert state.round.estimates.model_dump() == _as_bus(t)
                for action in published[start:]:  # the mission's end carries them over
                    publisher.publish(action)
                await wait_for(lambda: state.round.phase == "finished", 5.0, "the end")
                assert state.round.estimates.model_dump() == _as_bus(len(closes))
            finally:
                task.cancel()
        await wait_for(lambda: any(m["phase"] == "finished" for m in raw), 5.0, "raw end")
        sub.undeclare()
    # before round 1 closed the key is absent; from then on every message carries one
    first = next(i for i, m in enumerate(raw) if m["phase"] == "closed")
    assert all("estimates" not in m for m in raw[:first])
    assert all(m["estimates"]["round"] == m["round"] - (m["phase"] != "closed")
               for m in raw[first:] if m["phase"] != "finished")

    # a monitor joining late gets the latest in the snapshot
    late = MonitorState(MISSION)
    async with MonitorBus(monitor_config(bus.cfg)) as mon:
        task = asyncio.create_task(follow(mon, late))
        try:
            await wait_for(lambda: late.snapshot_received, 5.0, "the late snapshot")
            assert late.round.estimates.model_dump() == _as_bus(len(closes))
        finally:
            task.cancel()


def test_a_strategy_that_learns_nothing_sends_no_estimates_key(planner):
    bus, _ = planner
    _, published = mission_publications("bucb")
    publisher = MissionPublisher(bus, lambda: {})
    sent: list[RoundMessage] = []
    for action in published:
        publisher.publish(action)
        if isinstance(action, PublishRound):
            sent.append(bus.state.round)
    assert sent and all(m.estimates is None for m in sent)
    assert all("estimates" not in json.loads(m.to_json()) for m in sent)
    assert "estimates" not in json.loads(bus.snapshot().to_json())["round"]


def test_a_parameter_not_yet_estimated_is_left_out_not_the_round(planner):
    bus, _ = planner
    publisher = MissionPublisher(bus, lambda: {})
    publisher.publish(PublishRound(1, RoundPhase.CLOSED, estimates={
        "growth_rate_max": {"prior": 0.1, "mean": 0.12, "std": 0.01},
        "noise_std": {"prior": 5.0, "mean": 5.0, "std": math.inf}}))
    sent = bus.state.round
    assert sent.round == 1 and sent.phase == "closed"
    assert [p.name for p in sent.estimates.parameters] == ["growth_rate_max"]
