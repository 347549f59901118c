"""The packs in the mission machine (planner/mission/battery.py, planner/packs.py), driven in
virtual time with instant vehicles (the headless engine's): every plan within each
vehicle's reported pack, spent packs swapped and their vehicles back, a tripped failsafe
ending the flight with its readings, journaled, replayed and resumed; and the preflight
check refusing a fleet that is not ready."""

from __future__ import annotations

from pathlib import Path

from hazmodel.battery import pack_model
from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet, run_episode
from planner.metrics import routes_text
from planner.mission.data import MissionConfig
from planner.mission.events import (
    BatteryIs,
    CheckPreflight,
    PreflightDone,
    PreflightTable,
    ReadingAccepted,
    ReadingIn,
    SwapPack,
    Upload,
    UploadFence,
)
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.mission.records import EVENTS
from planner.mission.replay import JournaledMission, mission_meta, replay, restore
from sitl_sim.world import HazardWorld
from tests.planner.mission.test_machine import TINY

ROOT = Path(__file__).resolve().parents[3]
PACKS = load_scenario(ROOT / "missions" / "scenario2_packs.toml")
SC2 = load_scenario(ROOT / "missions" / "scenario2.toml")
SMALL = TINY.with_overrides(fleet={"uav_endurance_min": 4, "ugv_endurance_min": 20,
                                   "battery_swap_min": 1}, run={"max_rounds": 6})
EXTERNAL = dict(world=True, stop_rule="external")


class Watched(InstantFleet):
    """Instant vehicles; every event and its actions kept in order (``seen``), ``edit``
    may rewrite the vehicles' answers."""

    def __init__(self, scenario, seed=0, config=None, edit=None, journal=None):
        world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
        self.cfg = config or MissionConfig(seed=seed, **EXTERNAL)
        self.positions = world.positions_km
        machine = MissionRun(scenario, world.positions_km, self.cfg)
        self.journaled = JournaledMission(machine, journal)
        self.seen: list = []
        super().__init__(machine, world, step=self._step)
        self.edit = edit

    def _step(self, event, now):
        self.seen.append(event)
        out = self.journaled.step(event, now)
        self.seen.extend(out)
        return out

    def respond(self, actions):
        events = super().respond(actions)
        return self.edit(self, events) if self.edit is not None else events

    def of(self, cls) -> list:
        return [x for x in self.seen if isinstance(x, cls)]


def _check_within_packs(fleet: Watched) -> int:
    """Every upload fits the pack its vehicle last reported before it (above the reserve,
    with its dwells and climb); returns how many were checked."""
    sc, planner = fleet.machine.scenario, fleet.machine.planner
    last: dict[str, int] = {}
    checked = 0
    for item in fleet.seen:
        if isinstance(item, BatteryIs):
            last[item.vehicle] = item.pct
        elif isinstance(item, Upload):
            model = pack_model(sc, fleet.machine.vehicles[item.vehicle].kind)
            if model is not None:
                km = planner.route_km(item.sites)
                assert model.fits(last.get(item.vehicle, 100), km, len(item.sites)), \
                    (item, last.get(item.vehicle), model.sortie_pct(km, len(item.sites)))
                checked += 1
    return checked


def test_without_packs_the_plans_are_the_old_ones():
    """A scenario without the keys: the machine plans as before (the packs' part idle)."""
    fleet = Watched(SC2, 1)
    fleet.run()
    assert not fleet.of(BatteryIs) and not fleet.of(SwapPack)
    ref = run_episode(SC2, "bucb", 1)
    assert [routes_text(r.sensing_plan) for r in fleet.machine.records] == \
        [r.sensing_routes for r in ref.rounds]


def test_scenario2_on_packs_plans_within_them_swaps_and_clears():
    """4-minute packs (1.5 km D_m, but a sortie spends most of a pack): every sortie fits
    its pack above the reserve, the spent packs are swapped, both UAVs fly every round
    after their swap, no failsafe trips, and the mission ends cleared."""
    fleet = Watched(PACKS, 0)
    ended = fleet.run()
    assert ended.finished and ended.reason == "every site is safe"
    uploads = [u for u in fleet.of(Upload) if u.vehicle.startswith("uav")]
    assert _check_within_packs(fleet) == len(uploads) > 0
    swaps = fleet.of(SwapPack)
    assert {s.vehicle for s in swaps} == {"uav1", "uav2"} and len(swaps) >= 4
    assert fleet.machine.counters.pack_swaps == len(swaps)
    assert fleet.machine.counters.battery_failsafes == 0
    for rec in fleet.machine.records[1:]:  # swapped between rounds: both planned again
        assert {r.vehicle for r in rec.sensing_plan.routes} == {"uav1", "uav2"}
    # the packs cut the plans short of D_m: at least one round plans less than 1.5 km
    longest = max(r.distance_km for rec in fleet.machine.records for r in rec.sensing_plan.routes)
    assert longest < PACKS.fleet.uav_max_distance_km


def test_a_half_spent_pack_plans_a_shorter_route_and_a_spent_one_none():
    """The same round planned for packs at 100, 60 and 25 %: the range follows the pack."""
    world = HazardWorld.draw(PACKS.sites.count, world_params(PACKS), 0)
    machine = MissionRun(PACKS, world.positions_km, MissionConfig())
    from planner.mission.events import FleetFound

    machine.handle(FleetFound((("uav1", 1, "uav"), ("uav2", 2, "uav"), ("ugv1", 3, "ugv"))), 0.0)
    planner = machine.planner
    model = pack_model(PACKS, "uav")
    for pcts in ({"uav1": 100.0, "uav2": 60.0}, {"uav1": 25.0, "uav2": 100.0}):
        plan = planner.sensing_plan(2, None, ["uav1", "uav2"], pcts)
        for r in plan.routes:
            assert model.fits(pcts[r.vehicle], r.distance_km, len(r.sites))
        full = max(pcts, key=pcts.get)
        assert plan.route_of(full).sites  # a fresh pack flies
    low = planner.sensing_plan(2, None, ["uav1", "uav2"], {"uav1": 25.0, "uav2": 100.0})
    assert low.route_of("uav1").sites == ()  # 5 % above the reserve: less than the climb


def test_rovers_routes_are_cut_to_their_packs():
    """Rover packs of 12 minutes (1.44 km at 2 m/s, less 30 s a site): cleaning routes cut."""
    sc = SC2.with_overrides(fleet={"ugv_endurance_min": 12, "battery_swap_min": 3},
                            run={"max_rounds": 6})
    fleet = Watched(sc, 0)
    fleet.run()
    ugv = [u for u in fleet.of(Upload) if u.vehicle.startswith("ugv")]
    assert _check_within_packs(fleet) == len(ugv) > 0


def test_a_tripped_failsafe_ends_the_flight_and_keeps_its_readings():
    """uav1's pack reports its failsafe after its first reading of round 2: its flight
    ends at once (aborted, counted), that reading counts, the rest is planned again, and
    the spent pack is swapped."""
    def edit(fleet, events):
        out, done = [], fleet.__dict__.setdefault("tripped", [])
        for e in events:
            out.append(e)
            if (not done and isinstance(e, ReadingIn) and e.vehicle == "uav1"
                    and fleet.machine.round == 2):
                done.append(e.site)
                out.append(BatteryIs("uav1", 9, None, True))
        if done and len(done) == 1:  # the rest of its sortie never happens
            out = [e for e in out if not (getattr(e, "vehicle", None) == "uav1"
                                          and isinstance(e, ReadingIn) and e.site != done[0]
                                          and fleet.machine.round == 2)]
        return out

    fleet = Watched(PACKS, 0, edit=edit)
    ended = fleet.run()
    assert ended is not None and fleet.tripped
    site = fleet.tripped[0]
    assert fleet.machine.counters.battery_failsafes == 1
    rec2 = fleet.machine.records[1]
    assert site in [r.site for r in rec2.readings]
    taken = [a for a in fleet.of(ReadingAccepted) if a.round == 2 and a.vehicle == "uav1"]
    assert [a.site for a in taken] == [site]
    out2 = {o.vehicle: o for o in rec2.sensing}
    assert out2["uav1"].status == "aborted"
    assert any(s.vehicle == "uav1" for s in fleet.of(SwapPack))


def test_a_journal_with_packs_replays_and_resumes(tmp_path):
    """The packs' events and actions are journaled: the journal replays identically and
    a machine restored from it stands where the mission stood, swaps included."""
    path = tmp_path / "j.sqlite"
    world = HazardWorld.draw(SMALL.sites.count, world_params(SMALL), 3)
    cfg = MissionConfig(seed=3, **EXTERNAL)
    journal = Journal.create(path, mission_meta(SMALL, world.positions_km, cfg,
                                                command="test"), sync="normal")
    fleet = Watched(SMALL, 3, config=cfg, journal=journal)
    fleet.run()
    journal.close()
    assert fleet.of(SwapPack) and fleet.of(BatteryIs)
    result = replay(path)
    assert result.ok and result.machine.ended is not None
    restored = restore(path).machine
    assert restored.state_summary() == fleet.machine.state_summary()
    assert restored.packs.summary() == fleet.machine.packs.summary()


def test_a_machine_cut_while_a_pack_is_swapped_carries_on_from_its_journal(tmp_path):
    """Stop feeding a mission while a swap is under way (its fresh pack not reported),
    a machine fed the events so far holds the swap (and equals another fed the same); fed
    the rest, it ends as the uninterrupted one."""
    held = []

    def slow(fleet, events):  # the fresh packs come only once a phase waits for them
        fresh = [e for e in events if isinstance(e, BatteryIs) and e.pct == 100]
        held.extend(fresh)
        events = [e for e in events if e not in fresh]
        if held and fleet.machine.stage.value == "packs":
            events, held[:] = [*held, *events], []
        return events

    whole = Watched(SMALL, 3, edit=slow)
    whole.run()
    events = [x for x in whole.seen if isinstance(x, tuple(EVENTS.values()))]
    cut = next(i for i, e in enumerate(events) if isinstance(e, BatteryIs) and e.pct == 100)
    assert cut > 0
    first = MissionRun(SMALL, whole.positions, whole.cfg)
    for e in events[:cut]:
        first.handle(e, 0.0)
    assert first.packs.swapping  # a swap under way
    summary = first.state_summary()
    again = MissionRun(SMALL, whole.positions, whole.cfg)
    for e in events[:cut]:
        again.handle(e, 0.0)
    assert again.state_summary() == summary
    for e in events[cut:]:
        again.handle(e, 0.0)
    assert again.state_summary() == whole.machine.state_summary()


def test_the_preflight_check_refuses_a_fleet_not_ready():
    """uav1 without a 3D fix, ugv1 on a 40 % pack: the table says so, the mission ends
    with an error before any upload."""
    def not_ready(fleet, events):
        out = []
        for e in events:
            if isinstance(e, PreflightDone) and e.vehicle == "uav1":
                e = PreflightDone("uav1", True, False, 1, 100, 0.0)
            elif isinstance(e, PreflightDone) and e.vehicle == "ugv1":
                e = PreflightDone("ugv1", True, True, 3, 40, 3.0)
            out.append(e)
        return out

    fleet = Watched(SC2, 0, config=MissionConfig(preflight=True, **EXTERNAL), edit=not_ready)
    ended = fleet.run()
    assert not ended.finished and ended.termination_round == 0
    assert ended.error == "preflight failed: uav1, ugv1 (nothing flown)"
    assert len(fleet.of(CheckPreflight)) == 4 and not fleet.of(Upload)
    (table,) = fleet.of(PreflightTable)
    assert not table.ok and table.columns[:5] == ("heartbeat", "armable", "gps", "battery",
                                                  "home")
    rows = {r[0]: r[1:] for r in table.rows}
    assert rows["uav1"][:5] == ("ok", "pre-arm check fails", "fix type 1", "ok", "ok")
    assert rows["ugv1"][:5] == ("ok", "ok", "ok", "40 %", "ok")
    assert set(rows["uav2"]) <= {"ok", "-"}


def test_a_ready_fleet_passes_and_flies_as_without_the_check():
    ground = load_scenario(ROOT / "missions" / "examples" / "plant.toml")
    checked = Watched(ground, 0, config=MissionConfig(preflight=True, max_rounds=2))
    plain = Watched(ground, 0, config=MissionConfig(max_rounds=2))
    checked.run()
    plain.run()
    (table,) = checked.of(PreflightTable)
    assert table.ok and all(set(r[1:]) == {"ok"} for r in table.rows)  # fence column too
    assert checked.of(UploadFence)
    assert [routes_text(r.sensing_plan) for r in checked.machine.records] == \
        [routes_text(r.sensing_plan) for r in plain.machine.records]
