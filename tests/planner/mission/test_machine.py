"""The mission machine alone, in virtual time: no sockets, no sleeps, no threads.

A scripted fleet (``planner.experiment.headless.InstantFleet`` with faults injected into its
answers) plays the vehicles; time moves only to the machine's own timers.
"""

from __future__ import annotations

import sqlite3
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.errors import MissionError
from planner.experiment.headless import InstantFleet, run_episode
from planner.mission.data import MissionConfig
from planner.mission.events import (
    Armed,
    CommandDone,
    FleetFound,
    MissionEnded,
    Operator,
    Progress,
    ReadingIn,
    Resumed,
    SendHome,
    SignalRound,
    Start,
    TimerFired,
    Upload,
    UploadDone,
    VehicleBack,
    VehicleLost,
    VehicleReport,
)
from planner.mission.flights import OPEN, TRANSITIONS, FlightState
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.publish import PublishBelief
from planner.mission.records import ACTIONS, EVENTS, from_record, to_record
from planner.mission.replay import JournaledMission, mission_meta, restore
from planner.mission.stages import Stage
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
SC1 = load_scenario(ROOT / "missions" / "scenario1.toml")
#: a small, quick mission: 8 sites, one UAV, one rover, short solves
TINY = SC1.with_overrides(sites={"count": 8}, fleet={"uavs": 1, "ugvs": 1},
                          routing={"sensing": {"iterations": 60},
                                   "cleaning": {"iterations": 20}},
                          run={"max_rounds": 4})


class Scripted(InstantFleet):
    """Instant vehicles whose answers a test may rewrite: ``edit(events) -> events``."""

    def __init__(self, scenario, seed=0, config=None, edit=None, journal=None):
        world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
        cfg = config or MissionConfig(seed=seed, world=True, stop_rule="external")
        machine = MissionRun(scenario, world.positions_km, cfg)
        self.fed: list[tuple[object, float]] = []
        self.actions: list[object] = []
        self.journaled = JournaledMission(machine, journal)
        super().__init__(machine, world, step=self._step)
        self.edit = edit

    def _step(self, event, now):
        self.fed.append((event, now))
        out = self.journaled.step(event, now)
        self.actions.extend(out)
        return out

    def respond(self, actions):
        events = super().respond(actions)
        return self.edit(self, events) if self.edit is not None else events


def _round_of(fleet: Scripted) -> int:
    return fleet.machine.round


def test_headless_is_the_machine_with_instant_vehicles():
    """run_episode drives MissionRun: the scripted fleet with no faults gives the same
    termination round, routes and belief, round by round."""
    ref = run_episode(SC1, "bucb", 2)
    fleet = Scripted(SC1, 2)
    ended = fleet.run()
    assert ended.termination_round == ref.metrics.termination_round and ended.finished
    from planner.metrics import routes_text

    assert [routes_text(r.sensing_plan) for r in fleet.machine.records] == \
        [r.sensing_routes for r in ref.rounds]


def test_every_transition_is_in_the_table_and_others_are_refused():
    """A flight moves only through TRANSITIONS; an impossible move raises MissionError."""
    from planner.errors import FlightError
    from planner.mission.flights import Flight

    f = Flight(1, "uav1", "sensing", 1, (3,), (), 10.0)
    for trigger in ("uploaded", "arm", "armed", "start", "started", "finished"):
        f.move(trigger)
    assert f.state is FlightState.FINISHED
    with pytest.raises(FlightError, match="no transition from finished on lost"):
        f.move("lost")
    assert all((s, "lost") in TRANSITIONS for s in OPEN)


def test_a_vehicle_lost_mid_flight_is_dropped_and_planned_again_when_back():
    """uav1 is lost after two readings of round 1: its flight ends ``lost`` at once (no
    deadline waited for), the sites it had passed count as lost readings and the rest as
    unobserved, the readings it sent are kept; round 2 plans without it; once it
    heartbeats again, round 3 plans it again."""
    sc = SC1.with_overrides(run={"max_rounds": 3})
    state = {"lost": False, "back": False}

    def edit(fleet, events):
        out = []
        for ev in events:
            if isinstance(ev, ReadingIn) and ev.vehicle == "uav1" and ev.kind == "hazard" \
                    and not state["lost"]:
                seen = sum(1 for e in out if isinstance(e, ReadingIn) and e.vehicle == "uav1")
                if seen == 2:
                    out.append(Progress("uav1", "reached", 3))  # passed a third site, unheard
                    out.append(VehicleLost("uav1", 3.5))
                    state["lost"] = True
                    continue
            if state["lost"] and not state["back"] and getattr(ev, "vehicle", None) == "uav1":
                continue  # a dead vehicle says nothing
            out.append(ev)
        if state["lost"] and not state["back"] and fleet.machine.round == 2 \
                and fleet.machine.phase == "cleaning":
            out.append(VehicleBack("uav1"))
            state["back"] = True
        return out

    fleet = Scripted(sc, 0, edit=edit)
    fleet.run()
    r1, r2, r3 = fleet.machine.records
    o1 = {o.vehicle: o for o in r1.sensing}
    assert o1["uav1"].status == "lost" and len(o1["uav1"].received) == 2
    planned = len(r1.sensing_plan.route_of("uav1").sites)
    c = fleet.machine.counters
    assert c.vehicles_lost == 1 and c.vehicles_returned == 1
    assert c.readings_lost == 1 and c.readings_unobserved == planned - 3
    assert {r.site for r in r1.readings} >= set(o1["uav1"].received)
    assert [r.vehicle for r in r2.sensing_plan.routes] == ["uav2"]
    assert "uav1" in [r.vehicle for r in r3.sensing_plan.routes]


def test_an_upload_refused_three_times_fails_that_flight_only():
    """uav2's uploads are refused: the machine asks three times (upload_attempts), then its
    flight ends ``upload_failed``; uav1 flies; the failure and the re-attempts are counted."""
    def edit(fleet, events):
        return [replace(ev, ok=False, error="MAV_MISSION_DENIED") if isinstance(ev, UploadDone)
                and ev.vehicle == "uav2" and fleet.machine.phase == "sensing" else ev
                for ev in events]

    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 1}), 1, edit=edit)
    fleet.run()
    uploads = [a for a in fleet.actions if isinstance(a, Upload) and a.vehicle == "uav2"
               and a.phase == "sensing"]
    assert len(uploads) == 3
    out = {o.vehicle: o.status for o in fleet.machine.records[0].sensing}
    assert out == {"uav1": "finished", "uav2": "upload_failed"}
    assert fleet.machine.counters.upload_failures == 1
    assert fleet.machine.counters.retries >= 2
    assert not any(isinstance(a, Start) and a.vehicle == "uav2" for a in fleet.actions)


def test_a_flight_that_never_finishes_times_out_and_a_late_reading_is_refused():
    """uav1 never reports in round 1: when its named deadline timer fires (virtual time
    jumps to it), the flight ends ``timeout``, the vehicle is sent home and rests a round;
    its reading arriving after the phase closed is refused, not used."""
    held: list = []

    def edit(fleet, events):
        out = []
        for ev in events:
            if getattr(ev, "vehicle", None) == "uav1" and isinstance(ev, ReadingIn | Progress) \
                    and fleet.machine.round == 1:
                held.append(ev)
                continue
            out.append(ev)
        return out

    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 3}), 0, edit=edit)
    machine = fleet.machine
    orig = fleet.respond
    late_sent = []

    def respond(actions):
        events = orig(actions)
        if held and not late_sent and machine.phase == "cleaning":
            late_sent.append(held[0])
            events.insert(0, held[0])  # the late reading, after sensing closed
        return events

    fleet.respond = respond
    fleet.run()
    r1 = machine.records[0]
    o1 = {o.vehicle: o for o in r1.sensing}
    assert o1["uav1"].status == "timeout"
    assert o1["uav1"].elapsed_s == pytest.approx(o1["uav1"].deadline_s)
    assert any(isinstance(a, SendHome) and a.vehicle == "uav1" for a in fleet.actions)
    assert late_sent and late_sent[0].site not in {r.site for r in r1.readings
                                                   if r.site in o1["uav1"].sites}
    assert machine.counters.readings_dropped >= 1 and machine.counters.vehicles_timed_out == 1
    assert [r.vehicle for r in machine.records[1].sensing_plan.routes] == ["uav2"]
    assert "uav1" in [r.vehicle for r in machine.records[2].sensing_plan.routes]


def test_a_disarm_before_the_end_aborts_after_the_grace_period():
    """uav1 disarms after its first reading (a failsafe): abort_grace_s later its flight ends
    ``aborted`` with that reading kept; a disarm followed by an armed heartbeat within the
    grace (a stale heartbeat) does not abort uav2."""
    def edit(fleet, events):
        out = []
        dead = False
        for ev in events:
            if fleet.machine.round != 1 or fleet.machine.phase != "sensing":
                out.append(ev)
                continue
            if isinstance(ev, ReadingIn) and ev.vehicle == "uav1":
                if dead:
                    continue
                out.extend([ev, Armed("uav1", False)])
                dead = True
                continue
            if dead and getattr(ev, "vehicle", None) == "uav1":
                continue
            if isinstance(ev, CommandDone) and ev.vehicle == "uav2" and ev.command == "start":
                out.extend([ev, Armed("uav2", False), Armed("uav2", True)])
                continue
            out.append(ev)
        return out

    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 2}), 0, edit=edit)
    fleet.run()
    o1 = {o.vehicle: o for o in fleet.machine.records[0].sensing}
    assert o1["uav1"].status == "aborted" and o1["uav1"].received == o1["uav1"].sites[:1]
    assert o1["uav1"].elapsed_s == pytest.approx(fleet.machine.config.abort_grace_s)
    assert o1["uav2"].status == "finished"
    assert fleet.machine.counters.vehicles_aborted == 1
    assert "uav1" in [r.vehicle for r in fleet.machine.records[1].sensing_plan.routes]


def test_readings_are_ingested_in_plan_order_whatever_their_arrival_order():
    """Readings arriving in reverse order give the belief of the in-order run: the machine
    lists them route by route, as the plan does."""
    def edit(fleet, events):
        readings = [e for e in events if isinstance(e, ReadingIn)]
        rest = [e for e in events if not isinstance(e, ReadingIn)]
        return readings[::-1] + rest

    a = Scripted(SC1.with_overrides(run={"max_rounds": 2}), 4)
    a.run()
    b = Scripted(SC1.with_overrides(run={"max_rounds": 2}), 4, edit=edit)
    b.run()
    for ra, rb in zip(a.machine.records, b.machine.records):
        assert ra.readings == rb.readings and ra.reports == rb.reports
        assert np.array_equal(ra.mu_after, rb.mu_after)


def test_operator_pause_holds_between_rounds_and_resume_goes_on():
    """``pause`` lets the round finish, then holds before the next (no round signal); while
    paused the machine waits; ``resume`` signals the next round; ``abort`` recalls every
    vehicle and ends the mission."""
    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 5}), 0)
    m = fleet.machine
    pending = list(fleet.respond(m.handle(FleetFound(
        (("uav1", 1, "uav"), ("uav2", 2, "uav"), ("ugv1", 3, "ugv"), ("ugv2", 4, "ugv"))), 0.0)))
    # drive by hand through the scripted answers
    pending += fleet.respond(m.handle(Operator("pause", who="test"), 0.0))
    while pending:
        pending.extend(fleet.respond(m.handle(pending.pop(0), 0.0)))
    assert m.stage is Stage.PAUSED and m.round == 1 and len(m.records) == 1
    assert m.next_timer() is None
    acts = m.handle(Operator("resume"), 1.0)
    assert [a for a in acts if isinstance(a, SignalRound)] == [SignalRound(2)]
    pending = fleet.respond(acts)
    while pending and m.flight_states() != {"uav1": "running", "uav2": "running"}:
        pending.extend(fleet.respond(m.handle(pending.pop(0), 1.0)))
    acts = m.handle(Operator("abort", who="test"), 2.0)
    assert m.stage is Stage.ENDED and m.ended.reason == "aborted by the operator"
    # the flying vehicles go home; the rovers, idle at home, are only no longer planned
    assert {a.vehicle for a in acts if isinstance(a, SendHome)} == {"uav1", "uav2"}


def test_events_and_actions_round_trip_through_records():
    """Every event kind survives to_record / from_record unchanged (the journal's form)."""
    samples = [
        FleetFound((("uav1", 1, "uav"), ("ugv1", 2, "ugv"))), VehicleLost("uav1", 3.25),
        UploadDone("uav1", 4, True, 1, "", 77, ((3, 2), (5, 3)), 5),
        ReadingIn("uav1", "hazard", 77, 3, 12.345678901234567), TimerFired(),
        Resumed((VehicleReport("uav1", True, True, 77, 3, False), VehicleReport("ugv1", False))),
        Operator("recall", "uav1", "alice"),
    ]
    assert {type(s).KIND for s in samples} <= set(EVENTS)
    for s in samples:
        kind, body = to_record(s)
        assert from_record(kind, body) == s
    publish = PublishBelief(1, (1.5,), (0.5,), (False,))
    kind, body = to_record(publish)
    assert body == {"topic": "belief",
                    "fields": {"round": 1, "mu": [1.5], "sigma": [0.5], "resolved": [False]}}
    assert from_record(kind, body, table=ACTIONS) == publish


# ----------------------------------------------------------------------------- resume


def _record(tmp_path: Path, scenario, seed: int, edit=None) -> tuple[Path, Scripted]:
    path = tmp_path / "journal.sqlite"
    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
    cfg = MissionConfig(seed=seed, world=True, stop_rule="external")
    journal = Journal.create(path, mission_meta(scenario, world.positions_km, cfg))
    fleet = Scripted(scenario, seed, cfg, edit=edit, journal=journal)
    fleet.run()
    journal.close()
    return path, fleet


def _prefix(src: Path, dst: Path, k: int) -> Path:
    """A copy of the journal with only its first ``k`` events (as if the planner died)."""
    dst.write_bytes(src.read_bytes())
    with sqlite3.connect(dst) as db:
        db.execute("DELETE FROM actions WHERE event_seq > ?", (k,))
        db.execute("DELETE FROM events WHERE seq > ?", (k,))
    return dst


def test_resume_from_every_prefix_gives_the_uninterrupted_state(tmp_path):
    """For every k, a machine restored from the journal's first k events is in exactly the
    state the uninterrupted machine was in after its k-th event (belief, flights, timers,
    counters, rounds), and replays the recorded actions identically."""
    path, fleet = _record(tmp_path, TINY, 3)
    n = len(fleet.fed)
    assert n > 20
    # the uninterrupted machine's state after each event
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), 3)
    ref = MissionRun(TINY, world.positions_km, fleet.machine.config)
    states = []
    for event, now in fleet.fed:
        ref.handle(event, now)
        states.append(ref.state_summary())
    for k in range(1, n + 1):
        machine = restore(_prefix(path, tmp_path / f"p{k}.sqlite", k)).machine
        assert machine.state_summary() == states[k - 1], f"prefix {k}"
        (tmp_path / f"p{k}.sqlite").unlink()


def test_a_resumed_running_flight_counts_what_it_sent_while_the_planner_was_down(tmp_path):
    """The planner dies while uav1 flies (after its first reading); when it comes back the
    vehicle says it finished that mission: the flight ends ``finished``, the readings sent
    meanwhile count as lost, and the machine goes on to the next phase."""
    sc = SC1.with_overrides(run={"max_rounds": 1})
    fleet = Scripted(sc, 0)
    m = fleet.machine
    pending = fleet.respond(m.handle(FleetFound(tuple(
        [("uav1", 1, "uav"), ("uav2", 2, "uav"), ("ugv1", 3, "ugv"), ("ugv2", 4, "ugv")])),
        0.0))
    # feed until uav1's first reading, then "crash": drop every undelivered event
    while pending:
        ev = pending.pop(0)
        pending.extend(fleet.respond(m.handle(ev, 0.0)))
        if isinstance(ev, ReadingIn) and ev.vehicle == "uav1":
            break
    uav2_left = [e for e in pending if getattr(e, "vehicle", None) == "uav2"]
    flights = m.flight_states()
    assert flights["uav1"] == "running"
    mission_id = m.flights.current["uav1"].mission_id
    acts = m.handle(Resumed((VehicleReport("uav1", True, False, mission_id, 99, True),
                             VehicleReport("uav2", True, True, m.flights.current["uav2"].mission_id,
                                           1, False),
                             VehicleReport("ugv1", True), VehicleReport("ugv2", True))), 5.0)
    assert m.flight_states()["uav1"] == "finished"
    assert any(a.KIND == "watch" and a.vehicle == "uav2" for a in acts)
    for ev in uav2_left:  # uav2 was still flying: its readings keep coming
        fleet.respond(m.handle(ev, 6.0))
    assert m.phase == "cleaning"
    planned = len(m.book.plans["sensing"].route_of("uav1").sites)
    assert m.counters.readings_lost == planned - 1


def test_restore_refuses_a_journal_that_does_not_replay(tmp_path):
    """A journal whose recorded actions differ from what its events give (edited, or from
    another planner version) is refused by restore with the row named."""
    path, _ = _record(tmp_path, TINY, 1)
    with sqlite3.connect(path) as db:
        (seq,) = db.execute("SELECT seq FROM actions WHERE kind = 'upload' LIMIT 1").fetchone()
        db.execute("UPDATE actions SET body = replace(body, '\"phase\":\"sensing\"', "
                   "'\"phase\":\"cleaning\"') WHERE seq = ?", (seq,))
    from planner.mission.journal import JournalError

    with pytest.raises(JournalError, match=f"actions row {seq}"):
        restore(path)


def test_the_machine_refuses_what_is_not_an_event():
    """Anything but a mission event is a MissionError, not silently ignored."""
    m = MissionRun(TINY, np.zeros((8, 2)), MissionConfig())
    with pytest.raises(MissionError, match="not a mission event"):
        m.handle("hello", 0.0)
    with pytest.raises(MissionError, match="needs a UAV and a rover"):
        m.handle(FleetFound((("uav1", 1, "uav"),)), 0.0)
    assert MissionEnded(1, True, "x").KIND == "mission_ended"


def _drive_until(fleet: Scripted, stop, *, drop=lambda ev: False) -> list:
    """Feed the scripted fleet's answers until ``stop(machine)``; returns what is undelivered."""
    m = fleet.machine
    sc = m.scenario
    roles = tuple([(f"uav{i + 1}", i + 1, "uav") for i in range(sc.fleet.uavs)]
                  + [(f"ugv{i + 1}", sc.fleet.uavs + i + 1, "ugv") for i in range(sc.fleet.ugvs)])
    pending = list(fleet.respond(m.handle(FleetFound(roles), 0.0)))
    while pending and not stop(m):
        ev = pending.pop(0)
        if drop(ev):
            continue
        pending.extend(fleet.respond(m.handle(ev, 0.0)))
    assert stop(m)
    return pending


@pytest.mark.parametrize("held,armed,seq,finished,want_state,want_start,want_arm", [
    ("ours", True, 2, False, "running", False, False),  # it flies: not started again
    ("ours", True, 0, False, "running", False, False),  # armed: maybe starting, never twice
    ("ours", False, 9, True, "finished", False, False),  # it flew it all while we were down
    ("ours", False, 0, False, "arming", False, True),  # it disarmed unflown: arm it again
    ("other", False, 0, False, "start_failed", False, False),  # its mission is gone
])
def test_a_flight_caught_starting_is_reconciled_without_flying_anything_twice(
        held, armed, seq, finished, want_state, want_start, want_arm):
    """The planner died after asking uav1 to start and before the answer: on resume the
    flight runs on, ends, is armed again (then started with the phase) or fails, from what
    the vehicle reports, and a start is never repeated on a vehicle that may be flying;
    the collector is told the mission again (Watch) whenever the flight keeps it."""
    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 1}), 0)
    m = fleet.machine
    _drive_until(fleet, lambda m: m.flight_states().get("uav1") == "starting",
                 drop=lambda ev: isinstance(ev, CommandDone) and ev.command == "start")
    f = m.flights.current["uav1"]
    mission = f.mission_id if held == "ours" else f.mission_id + 1
    other = m.flights.current["uav2"]  # uav2 flies on, and says so
    reports = (VehicleReport("uav1", True, armed, mission, seq, finished),
               VehicleReport("uav2", True, True, other.mission_id, 1, False),
               VehicleReport("ugv1", True), VehicleReport("ugv2", True))
    acts = m.handle(Resumed(reports), 10.0)
    assert m.flight_states()["uav1"] == want_state
    assert any(isinstance(a, Start) and a.vehicle == "uav1" for a in acts) is want_start
    assert any(a.KIND == "arm" and a.vehicle == "uav1" for a in acts) is want_arm
    watched = any(a.KIND == "watch" and a.vehicle == "uav1" for a in acts)
    assert watched


@pytest.mark.parametrize("uav2_holds,uploads", [(True, ["uav1"]), (False, ["uav1", "uav2"])])
def test_a_flight_caught_uploading_is_uploaded_again(uav2_holds, uploads):
    """Died while uav1 uploaded (uav2 done, waiting for the arms): uav1's upload is asked
    again (nothing has flown); uav2's too only if it no longer holds its mission."""
    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 1}), 0)
    m = fleet.machine
    _drive_until(fleet, lambda m: m.flight_states() == {"uav1": "uploading", "uav2": "uploaded"},
                 drop=lambda ev: isinstance(ev, UploadDone) and ev.vehicle == "uav1")
    held = m.flights.current["uav2"].mission_id if uav2_holds else None
    reports = (VehicleReport("uav1", True), VehicleReport("uav2", True, False, held, 0, False),
               VehicleReport("ugv1", True), VehicleReport("ugv2", True))
    acts = m.handle(Resumed(reports), 10.0)
    assert [a.vehicle for a in acts if isinstance(a, Upload)] == uploads
    assert m.flight_states() == {v: "uploading" if v in uploads else "uploaded"
                                 for v in ("uav1", "uav2")}


def test_a_resume_asks_again_for_what_may_not_have_been_done():
    """Killed right after an operator's abort while both UAVs flew (their SendHome requests
    may never have reached them): the resumed, ended machine sends home again the one that
    did not acknowledge, not the one that did."""
    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 2}), 0)
    m = fleet.machine
    _drive_until(fleet, lambda m: m.flight_states().get("uav1") == "running")
    homes = [a.vehicle for a in m.handle(Operator("abort"), 1.0) if isinstance(a, SendHome)]
    assert sorted(homes) == ["uav1", "uav2"] and m.ended is not None
    m.handle(CommandDone("uav2", 0, "home", True), 1.5)
    reports = tuple(VehicleReport(v, True) for v in ("uav1", "uav2", "ugv1", "ugv2"))
    again = [a.vehicle for a in m.handle(Resumed(reports), 2.0) if isinstance(a, SendHome)]
    assert again == ["uav1"]


def test_a_vehicle_absent_on_resume_is_lost_once_and_nothing_is_asked_twice():
    """uav1 had finished; uav2 was flying home (every reading in) when the planner died, and
    no longer answers: its flight ends lost, which closes the phase; the cleaning phase then
    asks for each rover's upload exactly once (the absent are lost after the flights are
    reconciled, so the new phase's flights are not reconciled too)."""
    fleet = Scripted(SC1.with_overrides(run={"max_rounds": 1}), 0)
    m = fleet.machine
    _drive_until(fleet, lambda m: m.flight_states().get("uav1") == "finished" and all(
        f.state is FlightState.RUNNING and len(f.values) == len(f.sites)
        for v, f in m.flights.current.items() if v == "uav2"),
        drop=lambda ev: isinstance(ev, Progress) and ev.kind == "finished"
        and ev.vehicle == "uav2")
    reports = (VehicleReport("uav1", True), VehicleReport("uav2", False),
               VehicleReport("ugv1", True), VehicleReport("ugv2", True))
    acts = m.handle(Resumed(reports), 5.0)
    assert m.phase == "cleaning" and m.counters.vehicles_lost == 1
    uploads = [a.vehicle for a in acts if isinstance(a, Upload)]
    assert uploads and sorted(uploads) == sorted(set(uploads))
    out = {o.vehicle: o.status for o in m.book.sensing}
    assert out == {"uav1": "finished", "uav2": "lost"}
