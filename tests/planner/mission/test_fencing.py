"""The geofence's part of the mission machine (planner/mission/fencing.py), in virtual time
with scripted instant vehicles: every vehicle is given the fence before round 1, a failed
upload is tried again and then the vehicle is not flown, a breach ends its flight (its
readings kept) and bans the leg it was on, a resume checks the fence again, and a
journal of a mission on the team's ground replays."""

from __future__ import annotations

from pathlib import Path

from hazmodel.scenario import load_scenario
from planner.mission.events import (
    FenceBreach,
    FenceDone,
    FleetFound,
    ReadingIn,
    Resumed,
    RoundBegins,
    Upload,
    UploadFence,
    VehicleLost,
    VehicleReport,
)
from planner.mission.journal import Journal
from planner.mission.publish import PublishEvent, PublishRoute
from planner.mission.replay import mission_meta, replay
from planner.mission.stages import Stage
from tests.planner.mission.test_machine import Scripted, _drive_until

ROOT = Path(__file__).resolve().parents[3]
PLANT = load_scenario(ROOT / "missions" / "examples" / "plant.toml").with_overrides(
    run={"max_rounds": 3}, routing={"sensing": {"iterations": 100},
                                    "cleaning": {"iterations": 20}})


def test_every_vehicle_is_given_the_geofence_before_round_1():
    fleet = Scripted(PLANT, 0)
    fleet.run()
    acts = fleet.actions
    fences = [a for a in acts if isinstance(a, UploadFence)]
    assert sorted(a.vehicle for a in fences) == ["uav1", "uav2", "ugv1", "ugv2"]
    first_round = next(i for i, a in enumerate(acts) if isinstance(a, RoundBegins))
    last_fence_done = max(i for i, (e, _) in enumerate(fleet.fed) if isinstance(e, FenceDone))
    assert all(acts.index(a) < first_round for a in fences)
    assert last_fence_done < next(i for i, (e, _) in enumerate(fleet.fed)
                                  if isinstance(e, ReadingIn))
    routes = [a for a in acts if isinstance(a, PublishRoute)]
    assert routes and all(a.path is not None for a in routes)
    assert any(len(a.path) > len(a.sites) + 2 for a in routes)  # a detour was planned
    assert sorted(fleet.machine.fencing.fenced) == ["uav1", "uav2", "ugv1", "ugv2"]


def test_a_vehicle_whose_fence_never_uploads_is_not_flown():
    def fail_uav2(fleet, events):
        return [FenceDone(e.vehicle, False, error="DENIED") if isinstance(e, FenceDone)
                and e.vehicle == "uav2" else e for e in events]

    fleet = Scripted(PLANT, 0, edit=fail_uav2)
    fleet.run()
    asks = [a.vehicle for a in fleet.actions if isinstance(a, UploadFence)]
    assert asks.count("uav2") == 3  # the service's upload attempts
    flown = {a.vehicle for a in fleet.actions if isinstance(a, Upload)}
    assert "uav2" not in flown and {"uav1", "ugv1", "ugv2"} <= flown
    assert fleet.machine.counters.fence_failures == 1
    said = [a for a in fleet.actions if isinstance(a, PublishEvent) and a.kind == "fence"
            and a.vehicle == "uav2"]
    assert said and "not flown without it" in said[-1].message


def test_a_breach_ends_the_flight_keeps_its_readings_and_bans_its_leg():
    """uav1 breaches after its first reading of round 1: its flight ends breached with
    that reading in the belief, the leg from that site to the next is banned, and no later
    route of any vehicle takes it."""
    state: dict = {}

    def breach_after_first(fleet, events):
        out = []
        for e in events:
            out.append(e)
            if isinstance(e, ReadingIn) and e.vehicle == "uav1" and "site" not in state:
                state["site"] = e.site
                out.append(FenceBreach("uav1", "Geofence violated, returning"))
                break  # the rest of uav1's flight never happens
        if "site" in state:
            out = [e for e in out if not (getattr(e, "vehicle", None) == "uav1"
                                          and isinstance(e, ReadingIn) and e.site != state["site"])]
        return out

    fleet = Scripted(PLANT, 0, edit=breach_after_first)
    fleet.run()
    m = fleet.machine
    r1 = m.records[0]
    assert {o.vehicle: o.status for o in r1.sensing}["uav1"] == "breached"
    assert state["site"] in {r.site for r in r1.readings}
    route = r1.sensing_plan.route_of("uav1").sites
    k = route.index(state["site"])
    nxt = route[k + 1] + 1 if k + 1 < len(route) else 0
    leg = tuple(sorted((state["site"] + 1, nxt)))
    assert leg in m.planner.travel.banned
    assert m.counters.fence_breaches == 1
    for rec in m.records[1:]:
        for plan in (rec.sensing_plan, rec.cleaning_plan):
            for r in plan.routes:
                stops = [0, *(s + 1 for s in r.sites), 0]
                assert leg not in {tuple(sorted(p)) for p in zip(stops[:-1], stops[1:])}
    said = [a.message for a in fleet.actions if isinstance(a, PublishEvent)
            and a.kind == "fence_breach"]
    assert any("planned no more" in s for s in said)


def test_a_resumed_mission_checks_that_every_vehicle_still_holds_its_fence():
    fleet = Scripted(PLANT, 0)
    m = fleet.machine
    _drive_until(fleet, lambda m: m.stage is Stage.FLYING)
    reports = tuple(VehicleReport(v, True) for v in ("uav1", "uav2", "ugv1", "ugv2"))
    acts = m.handle(Resumed(reports), 5.0)
    assert sorted((a.vehicle, a.check) for a in acts if isinstance(a, UploadFence)) == [
        ("uav1", True), ("uav2", True), ("ugv1", True), ("ugv2", True)]
    m.handle(FenceDone("uav1", False, error="timeout"), 6.0)  # uav1 lost it: sent again
    again = m.handle(FenceDone("uav1", False, error="timeout"), 6.5)
    assert [(a.vehicle, a.check) for a in again if isinstance(a, UploadFence)] == [
        ("uav1", False)]


def test_a_journal_on_the_teams_ground_replays(tmp_path):
    path = tmp_path / "journal.sqlite"
    fleet0 = Scripted(PLANT, 1)
    meta = mission_meta(PLANT, fleet0.machine.positions_km, fleet0.machine.config)
    with Journal.create(path, meta) as journal:
        fleet = Scripted(PLANT, 1, journal=journal)
        fleet.run()
    result = replay(path)
    assert result.ok and result.events > 50
    assert result.machine.records[-1].round == fleet.machine.records[-1].round
    assert any(isinstance(e, FenceDone) for e, _ in fleet.fed)


def test_a_vehicle_lost_while_its_fence_uploads_is_not_waited_for():
    m = Scripted(PLANT, 0).machine
    roles = (("uav1", 1, "uav"), ("uav2", 2, "uav"), ("ugv1", 3, "ugv"), ("ugv2", 4, "ugv"))
    m.handle(FleetFound(roles), 0.0)
    assert m.stage is Stage.FENCING
    for v in ("uav1", "ugv1", "ugv2"):
        m.handle(FenceDone(v, True), 1.0)
    assert m.stage is Stage.FENCING  # waits for uav2
    acts = m.handle(VehicleLost("uav2", 3.0), 2.0)
    assert m.stage is Stage.FLYING and m.round == 1
    assert {a.vehicle for a in acts if isinstance(a, Upload)} <= {"uav1"}
