"""SimWorld (ground truth, rounds, site lookup) and the world component's round signal."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from hazmodel.world_params import world_params
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.experiment.headless import run_episode
from planner.strategies.registry import make_strategy
from sitl_sim.truth import ROUND_COMMAND, RoundSignal, SimWorld, WorldComponent
from sitl_sim.world import HazardWorld, draw_layout
from tests.sitl_sim.bus import Bus, Ground, of_type
from tests.sitl_sim.helpers import HOME, at, command, scenario, small_world

SMALL = """
[sites]
count = 8
[run]
max_rounds = 6
[routing.sensing]
iterations = 50
[routing.cleaning]
iterations = 10
"""
#: a world of its own: faster growth, noisier readings, higher initial hazards
TRUTH = "[truth]\ngrowth_rate_max = 0.2\nnoise_std = 10.0\ninitial_max = 150.0\n"


def test_world_from_scenario_is_the_planners_layout():
    """SimWorld.from_scenario draws the layout the planner draws for the same seed."""
    sc = scenario(SMALL)
    world = SimWorld.from_scenario(sc, seed=11)
    layout = draw_layout(sc.sites.count, world_params(sc), 11)
    assert np.array_equal(world.world.positions_km, layout.positions_km)
    assert np.array_equal(world.truth().hazard, np.clip(layout.initial_hazard, 0, 200))
    assert world.round == 1


def test_world_from_scenario_runs_on_the_truth():
    """A scenario's [truth] overrides [hazard] in the simulated world: the same layout,
    the truth's initial hazards (half again as high here) and sensor noise."""
    plain, told = scenario(SMALL), scenario(SMALL + TRUTH)
    a, b = SimWorld.from_scenario(plain, seed=11), SimWorld.from_scenario(told, seed=11)
    assert np.array_equal(a.world.positions_km, b.world.positions_km)
    assert np.allclose(b.truth().hazard, 1.5 * a.truth().hazard)
    assert b.world.params.noise_std == 10.0 and a.world.params.noise_std == 5.0


def test_site_lookup_by_position_within_tolerance():
    """A waypoint within 5 m of a site is that site; 6 m away, or between sites, is none."""
    world = small_world()
    assert world.site_at(*at(100, 0)) == 0
    assert world.site_at(*at(103, 4)) == 0
    assert world.site_at(*at(106, 0)) is None
    assert world.site_at(*at(0, 0)) is None
    g = world.site_geodetic(1)
    assert world.site_at(g.lat, g.lon) == 1


def test_round_signal_is_idempotent_and_never_goes_back():
    """A new round evolves exactly once per round advanced; a repeat is a no-op; going back,
    a fraction or zero is DENIED; visits restart at 0 in the new round."""
    world = small_world(positions_km=((0.1, 0.0), (0.0, 0.2), (-0.15, -0.05)))
    world.world.growth_rate[:] = 0.1
    twin = small_world()
    twin.world.growth_rate[:] = 0.1
    assert world.sense(0).visit == 0 and world.sense(0).visit == 1
    assert world.signal_round(2) is RoundSignal.ADVANCED
    twin.world.evolve()
    assert np.array_equal(world.truth().hazard, twin.world.hazard)
    assert world.signal_round(2) is RoundSignal.DUPLICATE
    assert np.array_equal(world.truth().hazard, twin.world.hazard)
    for bad in (1, 1.5, 0, float("nan")):
        assert world.signal_round(bad) is RoundSignal.DENIED
    assert world.round == 2 and world.evolutions == 1
    rec = world.sense(0)
    assert (rec.round, rec.visit) == (2, 0)
    assert rec.value == twin.world.sense(0, 2, 0)
    assert world.signal_round(4) is RoundSignal.ADVANCED and world.evolutions == 3


def test_world_component_acks_the_round_signal_over_mavlink():
    """MAV_CMD_USER_1 to sysid 250: ACCEPTED for new and repeated rounds, DENIED backwards,
    result_param2 = the round after the command; UNSUPPORTED otherwise; HEARTBEAT is
    generic/invalid-autopilot with custom_mode = round at 1 Hz."""
    world = small_world()
    comp = WorldComponent(world)
    bus = Bus()
    bus.add(comp, 250, 1)
    g = bus.add(Ground(), 255, 190)
    bus.run_until(2.5)
    hbs = [m for _, m in of_type(g, "HEARTBEAT")]
    assert len(hbs) == 3 and (hbs[0].type, hbs[0].autopilot, hbs[0].custom_mode) == (0, 8, 1)
    for r in (2, 2, 1, 3):
        bus.send(g, m2.MAVLink_command_long_message(250, 1, ROUND_COMMAND, 0, r, 0, 0, 0, 0, 0, 0))
    bus.send(g, command(250, 400, 1))
    acks = [(m.command, m.result, m.result_param2, m.target_system)
            for _, m in of_type(g, "COMMAND_ACK")]
    assert acks == [(31010, 0, 2, 255), (31010, 0, 2, 255), (31010, 2, 2, 255),
                    (31010, 0, 3, 255), (400, 3, 3, 255)]
    assert world.evolutions == 2
    bus.run_until(4)
    assert [m for _, m in of_type(g, "HEARTBEAT")][-1].custom_mode == 3


def test_continuous_mode_evolves_with_sim_time_and_denies_the_signal():
    """evolve_period_s=10: the world evolves at t=10, 20, ... by itself; the round signal is
    DENIED in this mode."""
    base = small_world()
    world = SimWorld(base.world, base.home, evolve_period_s=10.0)
    comp = WorldComponent(world)
    bus = Bus()
    bus.add(comp, 250, 1)
    bus.add(Ground(), 255, 190)
    bus.run_until(25)
    assert world.round == 3 and world.evolutions == 2
    assert world.signal_round(4) is RoundSignal.DENIED


def _rehearse(sc, strategy, seed):
    """planner/headless.py's loop, but with SimWorld and the round signal instead of evolve()."""
    world = SimWorld.from_scenario(sc, seed)
    comp = WorldComponent(world)
    planner = RoundPlanner(world.world.positions_km, sc.assumed(), make_strategy(strategy), seed)
    cap = sc.fleet.ugv_capacity
    hazards, removed, t_end = [], [], sc.run.max_rounds
    for t in range(1, sc.run.max_rounds + 1):
        assert world.round == t
        hazards.append(float(world.truth().hazard.sum()))
        splan = planner.sensing_plan(t, None)
        readings = [Reading(s, world.sense(s).value, t) for r in splan.routes for s in r.sites]
        planner.ingest_readings(t, readings)
        cplan = planner.cleaning_plan(t, None)
        tank = {r.vehicle: cap for r in cplan.routes}
        reports, removed_by = [], dict.fromkeys(tank, 0.0)
        for visit in planner.cleaning_visits(cplan):
            out = world.clean(visit.site, tank[visit.vehicle], sysid=0)
            tank[visit.vehicle] -= out.removed
            removed_by[visit.vehicle] += out.removed
            reports.append(CleanReport(visit.site, visit.planned, out.hazard_remains, t))
        planner.ingest_reports(t, reports)
        removed.append(sum(removed_by.values()))
        if world.truth().all_safe:
            t_end = t
            break
        if t < sc.run.max_rounds:
            for _ in range(2):  # the planner retries: the duplicate changes nothing
                comp.receive(_packed(m2.MAVLink_command_long_message(
                    250, 1, ROUND_COMMAND, 0, t + 1, 0, 0, 0, 0, 0, 0)), 0.0)
    return hazards, removed, t_end


def _packed(msg):
    enc = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    return m2.MAVLink(None).parse_buffer(msg.pack(enc))[0]


@pytest.mark.parametrize("strategy,seed,truth", [("bucb", 3, ""), ("point_estimate", 5, ""),
                                                 ("bucb", 3, TRUTH)])
def test_rehearsal_through_simworld_reproduces_the_headless_engine(strategy, seed, truth):
    """Driving SimWorld with the round signal (round starts at 1, readings of the current
    round with visit 0, cleaning in arrival order) gives the headless engine's numbers
    exactly: per-round hazard, removal and termination round; also in a world with its
    own [truth] (the planner told [hazard] alone)."""
    sc = scenario(SMALL + truth)
    ref = run_episode(sc, strategy, seed)
    hazards, removed, t_end = _rehearse(sc, strategy, seed)
    assert t_end == ref.metrics.termination_round
    assert hazards == [r.hazard_start for r in ref.rounds]
    assert removed == [r.removed for r in ref.rounds]
    assert sum(removed) / t_end == ref.metrics.cleaning_rate


def test_truth_snapshot_is_a_copy():
    """truth() returns copies: mutating them does not touch the world."""
    world = SimWorld(HazardWorld.draw(5, world_params(scenario("[sites]\ncount = 5")), 1),
                     small_world().home)
    snap = world.truth()
    snap.hazard[:] = -1
    assert (world.truth().hazard >= 0).all()
    assert HOME[0] == world.home.lat
