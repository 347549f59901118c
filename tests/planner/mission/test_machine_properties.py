"""The mission machine under arbitrary faults (hypothesis), in virtual time.

A fault plan, drawn by hypothesis, rewrites what the instant vehicles answer: what
comes over the radio (readings, progress, armed states) may be lost, duplicated or
reordered; results of the shell's own tasks (uploads, commands, the round signal)
may be delayed but always arrive, as in the service; vehicles are lost and come
back, disarm, are recalled; the operator pauses and resumes; malformed events
arrive. Whatever the plan:

* no exception escapes the machine;
* it is never stuck: with nothing left to hear it always has a timer (or it is
  paused, waiting for the operator), and the mission ends by T;
* it is deterministic: the same events at the same times give the same actions;
* it never flies anything twice: a start is asked again only after a start failed,
  and never once the flight is running or over.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet
from planner.mission.data import MissionConfig
from planner.mission.events import (
    Armed,
    CommandDone,
    FleetFound,
    Operator,
    Progress,
    ReadingIn,
    Start,
    TimerFired,
    UploadDone,
    VehicleBack,
    VehicleLost,
    VehicleSays,
)
from planner.mission.machine import MissionRun
from planner.mission.stages import Stage
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
TINY = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    sites={"count": 6}, fleet={"uavs": 2, "ugvs": 2},
    routing={"sensing": {"iterations": 30}, "cleaning": {"iterations": 10}},
    run={"max_rounds": 3})
VEHICLES = ("uav1", "uav2", "ugv1", "ugv2")
RADIO = (ReadingIn, Progress, Armed, VehicleSays)  # what a lossy link carries
OPS = ("drop", "dup", "swap", "delay", "lost", "back", "disarm", "arm", "timer", "pause",
       "resume", "recall", "garbage", "says")

# derandomized: the same 150 plans every run (reproducible in CI), no example database
plans = st.lists(st.tuples(st.integers(0, 250), st.sampled_from(OPS),
                           st.sampled_from(VEHICLES)), max_size=40)


def _play(plan, seed: int):
    """Run one mission with ``plan``'s faults; returns (machine, the (event, now) log)."""
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), seed)
    machine = MissionRun(TINY, world.positions_km,
                         MissionConfig(seed=seed, world=True, stop_rule="external"))
    fleet = InstantFleet(machine, world)
    log: list[tuple[object, float]] = []
    actions: list[object] = []
    now = 0.0
    faults: dict[int, list[tuple[str, str]]] = {}
    for at, op, vehicle in plan:
        faults.setdefault(at, []).append((op, vehicle))

    def feed(event) -> list:
        log.append((event, now))
        out = machine.handle(event, now)
        actions.extend(out)
        return fleet.respond(out)

    pending = feed(FleetFound(tuple((v, i + 1, v[:3]) for i, v in enumerate(VEHICLES))))
    step = 0
    while machine.ended is None:
        step += 1
        assert step < 5000, "the mission does not end"
        for op, v in faults.get(step, ()):
            if op == "drop":
                radio = [e for e in pending if isinstance(e, RADIO)]
                if radio:
                    pending.remove(radio[0])
            elif op == "dup":
                radio = [e for e in pending if isinstance(e, RADIO)]
                if radio:
                    pending.append(radio[0])
            elif op == "swap" and len(pending) > 1:
                pending[0], pending[1] = pending[1], pending[0]
            elif op == "delay" and pending:
                pending.append(pending.pop(0))
            elif op == "lost":
                pending.insert(0, VehicleLost(v, 3.0))
            elif op == "back":
                pending.insert(0, VehicleBack(v))
            elif op in ("disarm", "arm"):
                pending.insert(0, Armed(v, op == "arm"))
            elif op == "timer":
                due = machine.next_timer()
                if due is not None:
                    now = max(now, due)
                pending.insert(0, TimerFired())
            elif op in ("pause", "resume"):
                pending.insert(0, Operator(op))
            elif op == "recall":
                pending.insert(0, Operator("recall", v, "fuzz"))
            elif op == "garbage":
                pending[:0] = [ReadingIn(v, "hazard", 12345, 999, 1.0),
                               UploadDone(v, 999, True, mission_id=5),
                               CommandDone(v, 999, "start", True),
                               Progress(v, "finished", 3)]
            elif op == "says":
                pending.insert(0, VehicleSays(v, "warning", "Failsafe: fuzz"))
        if not pending:
            if machine.stage is Stage.PAUSED:
                pending.append(Operator("resume"))
                continue
            due = machine.next_timer()
            assert due is not None, f"stuck in {machine.stage.value}: nothing to wait for"
            now = max(now, due)
            pending.append(TimerFired())
            continue
        pending.extend(feed(pending.pop(0)))
    return machine, log, actions


def _starts_are_never_repeated_needlessly(log, actions) -> None:
    """For each flight: a Start is asked again only after a failed start answer."""
    starts = Counter(a.flight for a in actions if isinstance(a, Start))
    failed = Counter(e.flight for e, _ in log
                     if isinstance(e, CommandDone) and e.command == "start" and not e.ok)
    for flight, n in starts.items():
        assert n <= 1 + failed[flight], (flight, n, failed[flight])


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(plan=plans, seed=st.integers(0, 3))
def test_no_fault_plan_breaks_the_machine(plan, seed):
    """Any fault plan: no exception, the mission ends by T, a start is never repeated
    needlessly, and replaying the log on a fresh machine gives the same actions."""
    machine, log, actions = _play(plan, seed)
    assert machine.ended is not None
    assert machine.ended.termination_round <= TINY.run.max_rounds
    _starts_are_never_repeated_needlessly(log, actions)
    for rec in machine.records:
        planned = {s for r in rec.sensing_plan.routes for s in r.sites}
        assert {r.site for r in rec.readings} <= planned
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), seed)
    again = MissionRun(TINY, world.positions_km, machine.config)
    replayed = []
    for event, now in log:
        replayed.extend(again.handle(event, now))
    assert replayed == actions
