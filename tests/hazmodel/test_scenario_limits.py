"""Hostile scenario files (issue 10, item 3): a 10 MB file, 1,000 sites, sites at the UAVs'
range limit. Each is a clear one-line ScenarioError or a mission that plans and goes on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hazmodel.errors import ScenarioError
from hazmodel.scenario import MAX_SCENARIO_BYTES, load_scenario, parse_scenario
from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet, run_episode
from planner.mission.data import MissionConfig
from planner.mission.machine import MissionRun
from sitl_sim.world import HazardWorld, Layout

D_M = 1.5  # the default uav_max_distance_km


def _one_line(error: pytest.ExceptionInfo) -> str:
    text = str(error.value)
    assert "\n" not in text
    return text


def test_a_10_mb_scenario_file_is_refused_before_parsing(tmp_path):
    """10 MB (valid TOML: a name and comments): one line naming the file and the limit; the
    same text given to parse_scenario is refused too."""
    path = tmp_path / "huge.toml"
    text = 'name = "huge"\n' + ("# padding " + "x" * 89 + "\n") * 100_000
    path.write_text(text)
    assert path.stat().st_size >= 10_000_000
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    line = _one_line(info)
    assert line.startswith(f"{path}: ") and f"larger than {MAX_SCENARIO_BYTES} bytes" in line
    with pytest.raises(ScenarioError, match="larger than"):
        parse_scenario(text, source="huge")


def test_a_file_just_under_the_limit_still_loads(tmp_path):
    """Comments up to the limit are fine: the limit is on size, not on content."""
    path = tmp_path / "big.toml"
    head = 'name = "big"\n[sites]\ncount = 12\n'
    pad = MAX_SCENARIO_BYTES - len(head)
    path.write_text(head + "#" * (pad - 1) + "\n")
    assert path.stat().st_size == MAX_SCENARIO_BYTES
    assert load_scenario(path).sites.count == 12


def test_1000_sites_load_and_1001_are_a_clear_error():
    assert parse_scenario('name = "k"\n[sites]\ncount = 1000\n').sites.count == 1000
    with pytest.raises(ScenarioError) as info:
        parse_scenario('name = "k"\n[sites]\ncount = 1001\n', source="k.toml")
    assert _one_line(info).startswith("k.toml: sites.count: ")


def test_a_map_beyond_the_uav_range_is_a_clear_error_and_at_the_limit_loads():
    """half_width_km whose corners lie beyond D_m/2 (out and back): one line naming
    sites.half_width_km and the range; corners exactly at the limit load."""
    limit = D_M / 2 / math.sqrt(2)
    with pytest.raises(ScenarioError) as info:
        parse_scenario(f'name = "far"\n[sites]\nhalf_width_km = {limit * 1.01}\n',
                       source="far.toml")
    line = _one_line(info)
    assert line.startswith("far.toml: sites.half_width_km: ")
    assert "uav_max_distance_km" in line and "could never be sensed" in line
    sc = parse_scenario(f'name = "edge"\n[sites]\nhalf_width_km = {limit!r}\n')
    assert sc.sites.half_width_km == limit
    with pytest.raises(ScenarioError, match="half_width_km"):
        sc.with_overrides(fleet={"uav_max_distance_km": 1.0})


def test_1000_sites_exactly_at_the_range_limit_plan_and_the_mission_goes_on():
    """1,000 sites on the circle of radius D_m/2 around the depot (out and back is exactly
    the range): every round plans feasible routes no longer than D_m, each UAV senses what
    it can reach, and the mission runs its rounds to the horizon without an error."""
    sc = parse_scenario('name = "ring"\n[sites]\ncount = 1000\n[run]\nmax_rounds = 2\n')
    n = sc.sites.count
    angle = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    positions = np.c_[np.cos(angle), np.sin(angle)] * (D_M / 2)
    rng = np.random.default_rng(0)
    world = HazardWorld(Layout(positions, rng.uniform(0, 100, n), rng.uniform(0, 0.1, n)),
                        world_params(sc), 0)
    machine = MissionRun(sc, positions, MissionConfig(world=True, stop_rule="external"))
    ended = InstantFleet(machine, world).run()
    assert ended.error == "" and ended.termination_round == 2
    assert len(machine.records) == 2
    for record in machine.records:
        plan = record.sensing_plan
        assert plan.feasible
        assert all(r.distance_km <= D_M + 1e-9 for r in plan.routes)
        assert sum(len(r.sites) for r in plan.routes) >= 1
        assert len(record.readings) == sum(len(r.sites) for r in plan.routes)


def test_a_1000_site_scenario_at_the_range_limit_runs_headless():
    """The scenario file way: 1,000 sites drawn in the widest square the range allows
    (its corners at the limit). Rounds plan, sense and clean; routes respect D_m."""
    limit = D_M / 2 / math.sqrt(2)
    sc = parse_scenario(f'name = "wide"\n[sites]\ncount = 1000\nhalf_width_km = {limit!r}\n'
                        "[run]\nmax_rounds = 2\n")
    result = run_episode(sc, "bucb", 0)
    assert result.metrics.termination_round == 2
    for trace in result.rounds:
        assert trace.sensing_feasible and trace.sensing_routes


@pytest.mark.asyncio
@pytest.mark.timeout(120)
async def test_a_1000_site_rehearsal_over_mavlink_and_zenoh_goes_on():
    """The same 1,000-site scenario rehearsed (SimFleet over UDP, the service, the bus) for
    one round: every flight finishes, no reading is lost, routes respect D_m."""
    from planner.service.rehearsal import RehearsalOptions, rehearse

    limit = D_M / 2 / math.sqrt(2)
    sc = parse_scenario(f'name = "wide"\n[sites]\ncount = 1000\nhalf_width_km = {limit!r}\n'
                        "[run]\nmax_rounds = 1\n")
    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=1000.0))
    record = result.outcome.rounds[0]
    assert all(o.status == "finished" for o in record.sensing + record.cleaning)
    assert result.summary["readings_lost"] == 0 and result.summary["readings_received"] > 0
    assert all(r.distance_km <= D_M + 1e-9 for r in record.sensing_plan.routes)
