"""`hazfleet monitor`: pure state, rendering, and the command against a real planner bus."""

from __future__ import annotations

import asyncio
import io
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from planner.bus.endpoints import free_local_endpoint
from planner.bus.keys import KeySpace
from planner.bus.messages import SCHEMA_VERSION, EventMessage, RoundMessage, SnapshotMessage
from planner.bus.monitor_side import LivelinessUpdate, MessageUpdate, RejectedUpdate, SnapshotDone
from planner.bus.planner_side import PlannerBus
from planner.monitor.terminal import MonitorState, render, run_monitor
from tests.planner.bus.support import (
    MISSION,
    N_SITES,
    FakeClock,
    beliefs,
    monitor_config,
    planner_config,
    publish_mission,
    publish_round,
    wait_for,
)

ROOT = Path(__file__).resolve().parents[3]
KS = KeySpace(MISSION)


def _round(seq: int, r: int, run: str = "run-a", phase: str = "sensing") -> RoundMessage:
    return RoundMessage(seq=seq, run=run, time=float(seq), round=r, phase=phase,
                        started_at=0.0, phase_started_at=0.0)


def _event(seq: int, run: str = "run-a") -> EventMessage:
    return EventMessage(seq=seq, run=run, time=float(seq), kind="plan", message=f"e{seq}")


def _msg(message) -> MessageUpdate:
    topic = {"RoundMessage": "round", "EventMessage": "event",
             "SnapshotMessage": "snapshot"}[type(message).__name__]
    return MessageUpdate("k", topic, None, message)


def _recorded_planner_state(rounds=range(1, 4)) -> MonitorState:
    """A MonitorState fed from a PlannerBus snapshot (no network involved after the build)."""
    clock = FakeClock(1.7e9)
    with PlannerBus(planner_config(), now=clock) as bus:
        publish_mission(bus, clock, rounds)
        bus.publish_event("vehicle_lost", "no heartbeat for 5 s", level="warning",
                          vehicle="ugv2")
        bus.link_lost("ugv2")
        snapshot = bus.snapshot()
    state = MonitorState(MISSION)
    state.apply(_msg(snapshot))
    return state


# ----------------------------------------------------------------------------- pure state


def test_an_older_snapshot_does_not_undo_a_newer_live_update():
    """Live round (seq 7) then a snapshot holding seq 5: the state keeps seq 7's round."""
    state = MonitorState(MISSION)
    assert state.apply(_msg(_round(7, 3, phase="cleaning")))
    snap = SnapshotMessage(schema=SCHEMA_VERSION, seq=6, run="run-a", time=6.0, mission=MISSION,
                           round=_round(5, 3), events=(_event(4), _event(6)))
    state.apply(_msg(snap))
    assert state.round.seq == 7 and state.round.phase == "cleaning"
    assert [e.seq for e in state.events] == [4, 6] and state.stale == 1
    assert state.snapshot_received and state.planner_alive is True
    assert not state.apply(_msg(_event(6)))  # a duplicate event is dropped


def test_a_new_planner_run_replaces_the_old_state():
    """A message from another run resets what the old run published."""
    state = MonitorState(MISSION)
    state.apply(_msg(_round(50, 9)))
    state.apply(_msg(_event(51)))
    state.apply(_msg(_round(1, 1, run="run-b")))
    assert state.run == "run-b" and state.round.round == 1 and state.events == []


def test_events_keep_the_last_twenty_in_order():
    """Events arrive out of order and many: the last 20 by seq are kept, sorted."""
    state = MonitorState(MISSION)
    for seq in [*range(30, 0, -1), 31]:
        state.apply(_msg(_event(seq)))
    assert [e.seq for e in state.events] == list(range(12, 32))


def test_liveliness_and_rejections_update_the_state():
    """Planner gone marks every link lost; monitors come and go; rejections are counted."""
    state = MonitorState(MISSION)
    state.apply(LivelinessUpdate(KS.alive_planner, "planner", "planner", True))
    state.apply(LivelinessUpdate(KS.alive_link("uav1"), "link", "uav1", True))
    state.apply(LivelinessUpdate(KS.alive_monitor("m1"), "monitor", "m1", True))
    state.apply(LivelinessUpdate(KS.alive_monitor("m2"), "monitor", "m2", True))
    state.apply(LivelinessUpdate(KS.alive_monitor("m1"), "monitor", "m1", False))
    assert state.planner_alive and state.links == {"uav1": True} and state.monitors == {"m2"}
    state.apply(LivelinessUpdate(KS.alive_planner, "planner", "planner", False))
    assert state.planner_alive is False and state.links == {"uav1": False}
    state.apply(RejectedUpdate(KS.belief, "belief: payload: Invalid JSON"))
    state.apply(SnapshotDone(False))
    assert state.rejected == 1 and "Invalid JSON" in state.last_rejection
    assert state.snapshot_done and not state.snapshot_received


# ----------------------------------------------------------------------------- rendering


def _text(renderable, width: int) -> str:
    console = Console(width=width, file=io.StringIO(), color_system=None, record=True)
    console.print(renderable)
    return console.export_text()


@pytest.mark.parametrize("width", [80, 120])
def test_render_fits_fifty_sites_and_shows_everything(width):
    """Round, remaining belief, all 50 sites' mu/sd, vehicles' status/task/progress, events."""
    state = _recorded_planner_state()
    text = _text(render(state, width=width), width)
    lines = text.splitlines()
    assert all(len(line) <= width for line in lines)
    assert "round 3/10" in text and "cleaning" in text
    assert f"remaining belief {state.remaining:.2f}" in text
    assert "3/50 sites resolved" in text
    belief_rows = [line for line in lines if line.lstrip("│ ").split(" ")[0].isdigit()]
    assert len(belief_rows) <= 13  # 4+ site groups a row: 50 sites in at most 13 lines
    cells = " ".join(belief_rows).replace("│", " ").split()
    ids = {int(c) for c in cells[0::3]}
    assert ids == set(range(N_SITES))
    mus = [float(c) for c in cells[1::3]]
    assert sorted(mus) == sorted(round(s.mu, 2) for s in state.belief.sites)
    for needle in ("uav1", "ugv2", "active", "sensing", "cleaning", "2/5", "1/4", "lost",
                   "vehicle_lost", "no heartbeat for 5 s", "round_started"):
        assert needle in text, needle


def test_the_header_has_a_line_of_the_world_s_estimates_only_when_there_are_some():
    """A learning strategy's estimates (the round message's): one short line, each
    parameter's estimate +- sd and its configured value; none without."""
    state = MonitorState(MISSION)
    state.apply(_round(1, 2))
    assert "estimates" not in _text(render(state), 100)
    state.apply(RoundMessage(
        seq=2, run="run-a", time=2.0, round=2, phase="closed", started_at=0.0,
        phase_started_at=0.0, estimates={"round": 2, "parameters": [
            {"name": "growth_rate_max", "prior": 0.1, "mean": 0.1234, "std": 0.0211},
            {"name": "noise_std", "prior": 5.0, "mean": 6.5, "std": 0.5}]}))
    lines = [line for line in _text(render(state), 100).splitlines() if "estimates" in line]
    assert len(lines) == 1
    assert ("estimates after round 2: growth_rate_max 0.123±0.021 (0.1), "
            "noise_std 6.5±0.5 (5)") in lines[0]


def test_render_of_an_empty_state_does_not_fail():
    """A monitor that knows nothing yet renders placeholders."""
    text = _text(render(MonitorState(MISSION)), 80)
    assert "no belief yet" in text and "no vehicles yet" in text and "round -" in text


# ----------------------------------------------------------------------------- the command


def hazfleet(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planner.cli", *args], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout, env={"COLUMNS": "100",
                                                                     "PATH": "/usr/bin:/bin"})


def test_monitor_once_prints_the_round_and_sites_and_exits_0():
    """`hazfleet monitor --once` against a PlannerBus here: round 3, all sites, exit 0."""
    clock = FakeClock()
    with PlannerBus(planner_config(), now=clock) as bus:
        publish_mission(bus, clock, range(1, 4))
        proc = hazfleet("monitor", "--once", "--mission", MISSION,
                        "--zenoh-connect", bus.cfg.listen[0])
        # without --mission: the only running mission is found by liveliness
        found = hazfleet("monitor", "--once", "--zenoh-connect", bus.cfg.listen[0])
    assert proc.returncode == 0, proc.stderr
    assert "round 3/10" in proc.stdout and "remaining belief" in proc.stdout
    assert all(f" {i} " in proc.stdout for i in range(N_SITES))
    assert "ugv1" in proc.stdout and "cleaning round 3" in proc.stdout
    assert found.returncode == 0, found.stderr
    assert "round 3/10" in found.stdout and f"mission {MISSION}" in found.stdout


@pytest.mark.parametrize("mission", [["--mission", MISSION], []])
def test_monitor_once_without_planner_exits_1_within_the_timeout(mission):
    """Nothing listening: exit 1 once the timeout passes (a monitor that waited on would
    hit the subprocess's deadline and fail the test), one line, no traceback."""
    proc = hazfleet("monitor", "--once", "--timeout", "1", *mission,
                    "--zenoh-connect", free_local_endpoint(), timeout=60)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr + proc.stdout
    assert "no planner" in proc.stderr + proc.stdout


def test_monitor_once_for_a_mission_nobody_plans_exits_1():
    """A planner runs another mission: the snapshot query ends unanswered, exit 1."""
    with PlannerBus(planner_config(mission="scenario2")) as bus:
        proc = hazfleet("monitor", "--once", "--timeout", "2", "--mission", MISSION,
                        "--zenoh-connect", bus.cfg.listen[0])
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "no planner of mission 'scenario1'" in proc.stdout


def test_monitor_rejects_bad_options():
    """A malformed endpoint or mission is refused by the parser: exit 2, no traceback."""
    for args in (["--zenoh-connect", "127.0.0.1:7447"], ["--mission", "a/b"],
                 ["--timeout", "0"]):
        proc = hazfleet("monitor", "--once", *args)
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, args
    assert "did you mean tcp/127.0.0.1:7447" in hazfleet(
        "monitor", "--zenoh-connect", "127.0.0.1:7447").stderr


@pytest.mark.asyncio
async def test_live_dashboard_follows_the_planner_and_stops_cleanly_on_cancel():
    """The Live app renders live updates and, cancelled (Ctrl-C), closes its session."""
    clock = FakeClock()
    with PlannerBus(planner_config(), now=clock) as bus:
        publish_mission(bus, clock, range(1, 3))
        out = io.StringIO()
        console = Console(file=out, width=100, color_system=None, force_terminal=False)
        states: list[MonitorState] = []
        task = asyncio.create_task(run_monitor(monitor_config(bus.cfg), console=console,
                                               refresh_s=0.05, on_state=states.append))
        try:
            await wait_for(lambda: states and states[-1].snapshot_received, 2.0)
            state = states[-1]
            publish_round(bus, clock, 3)
            await wait_for(lambda: state.belief.round == 3, 1.0)
            await asyncio.sleep(0.2)
            await wait_for(lambda: len(state.monitors) == 1, 1.0)
        finally:
            task.cancel()
            with pytest.raises(asyncio.CancelledError):
                await task
        assert "round 3/10" in out.getvalue()
        # the monitor's token vanished: it left
        await asyncio.sleep(0.1)
        assert bus.is_open


def test_render_on_the_teams_ground_names_the_sites_and_marks_the_zones():
    """The example's area as the planner service publishes it (names from the sites file,
    the ground's outlines): the sites table and the routes name the sites, and the
    character map marks the cells inside the no-go zones (``#``), none of them a site's."""
    from hazmodel.ground_files import scenario_ground, site_points_km
    from hazmodel.scenario import load_scenario
    from planner.monitor.terminal import area_map, site_cells, zone_cells

    sc = load_scenario(ROOT / "missions" / "examples" / "plant.toml")
    names = sc.site_names()
    clock = FakeClock(1.7e9)
    with PlannerBus(planner_config(mission=sc.name), now=clock) as bus:
        bus.publish_area(sc.sites.half_width_km, site_points_km(sc),
                         home=(sc.home.lat, sc.home.lon, sc.home.alt), names=names,
                         ground=scenario_ground(sc).outlines())
        bus.publish_round(1, "sensing", total_rounds=10)
        bus.publish_route("uav1", 1, "sensing", [0, 1], 1.2)
        bus.publish_vehicle("uav1", sysid=1, kind="uav", flavor="px4", status="active",
                            task="sensing round 1", round_index=1, reached=0, total=3)
        bus.publish_belief(1, *beliefs(1, len(names)))
        snapshot = bus.snapshot()
    state = MonitorState(sc.name)
    state.apply(_msg(snapshot))
    text = _text(render(state, width=120), 120)
    assert all(len(line) <= 120 for line in text.splitlines())
    assert f"{names[0]}, {names[1]} (1.2 km)" in text  # the route by name
    for i, name in enumerate(names):  # the sites table: id and name (cut to 12)
        assert f"{i} {name[:12]}" in text, name
    cols, rows = 40, 20
    zones = set(zone_cells(state, cols, rows))
    assert zones and not zones & set(site_cells(state, cols, rows).values())
    drawn = _text(area_map(state, cols, rows), 60).splitlines()
    assert sum(line.count("#") for line in drawn) >= len(zones) > 4


def test_a_vehicle_s_pack_shows_beside_its_battery():
    """The bus's ``pack`` field (docs/battery.md): a swap under way, or the time left."""
    clock = FakeClock(1.7e9)
    with PlannerBus(planner_config(), now=clock) as bus:
        publish_mission(bus, clock, range(1, 2))
        bus.publish_vehicle("uav1", sysid=1, kind="uav", flavor="px4", status="idle",
                            battery=31.0, pack="swapping")
        bus.publish_vehicle("uav2", sysid=2, kind="uav", flavor="px4", status="active",
                            battery=88.0, pack="3:31 left")
        snapshot = bus.snapshot()
    state = MonitorState(MISSION)
    state.apply(_msg(snapshot))
    text = _text(render(state, width=120), 120)
    assert "31% swapping" in text and "88% 3:31 left" in text
