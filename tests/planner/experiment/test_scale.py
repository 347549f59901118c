"""Fleets ten and twenty times larger (issues 12 and 28): the 200-, 500- and 1,000-site
scenarios.

Default suite: the files load with every site reachable, and one headless round of the
500- and of the 1,000-site scenario plans feasible routes for the whole fleet (the
cleaning solve split per UGV). ``HAZFLEET_SLOW=1`` adds the 200-site scenario
rehearsed end to end (SimFleet over UDP, the service, Zenoh) against the headless
engine.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from hazmodel.scenario import load_scenario
from planner.experiment.headless import run_episode

ROOT = Path(__file__).resolve().parents[3]
SLOW = pytest.mark.skipif(not os.environ.get("HAZFLEET_SLOW"),
                          reason="slow: set HAZFLEET_SLOW=1")


@pytest.mark.parametrize("name, sites, vehicles", [("scenario200", 200, 8),
                                                     ("scenario500", 500, 20),
                                                     ("scenario1000", 1000, 40)])
def test_the_scale_scenarios_keep_scenario_2s_density_and_reach(name, sites, vehicles):
    sc = load_scenario(ROOT / "missions" / f"{name}.toml")
    assert sc.sites.count == sites and sc.fleet.uavs == sc.fleet.ugvs == vehicles
    area = (2 * sc.sites.half_width_km) ** 2
    assert sites / area == pytest.approx(50.0, rel=0.01)  # scenario 2: 50 sites per km^2
    assert 2 * sc.sites.half_width_km * math.sqrt(2) <= sc.fleet.uav_max_distance_km


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name, vehicles", [("scenario500", 20), ("scenario1000", 40)])
def test_a_large_round_plans_feasible_routes_for_the_whole_fleet(name, vehicles):
    """One round of the 500- and 1,000-site scenarios: a UAV route within D_m for each
    UAV, a UGV route within Q_m for each UGV, no site on two UAVs, more than 40% of the
    sites sensed, every UGV loaded (the area holds far more hazard than the fleet's
    tanks)."""
    sc = load_scenario(ROOT / "missions" / f"{name}.toml").with_overrides(
        run={"max_rounds": 1})
    result = run_episode(sc, "bucb", 0)
    trace = result.rounds[0]
    assert trace.sensing_feasible and trace.cleaning_feasible
    routes = [r.split(":", 1)[1] for r in trace.sensing_routes.split("|")]
    assert len(routes) == vehicles
    sensed = [s for r in routes for s in r.split("-") if s]
    assert len(sensed) == len(set(sensed)) > 0.4 * sc.sites.count
    per_ugv = [float(x) for x in trace.removed_per_ugv.split(";")]
    assert len(per_ugv) == vehicles and all(0 < x <= 100 + 1e-9 for x in per_ugv)
    assert np.isfinite(result.metrics.cumulative_hazard)


@SLOW
@pytest.mark.asyncio
@pytest.mark.timeout(1500)
@pytest.mark.parametrize("name", ["scenario200", "scenario1000"])
async def test_the_large_scenarios_rehearse_end_to_end(name):
    """8 UAVs and 8 rovers (200 sites), 40 and 40 (1,000 sites) over MAVLink and Zenoh:
    no reading or report lost, the mission cleared within one round of the headless
    engine, round 1 planned as headless.

    Not route for route every round, as scenario 1 is (test_rehearsal.py): where several
    UGVs serve one site, the engine orders their visits by distance along the routes plus
    the dwell at each earlier site (planner.core.cleaning_visit_order) while SITL rovers
    also start seconds apart, so a near tie can go the other way and the hazard each
    removes (then the beliefs) may differ. Measured with seed 0: all 20 rounds route for
    route the same, both clear after round 20, but rounds 13 and 17 remove slightly
    different amounts (764.18 in SITL, 762.55 headless in round 13); with an earlier load
    assignment the removals differed in round 14 and the routes parted from round 15."""
    from planner.service.rehearsal import RehearsalOptions, rehearse

    sc = load_scenario(ROOT / "missions" / f"{name}.toml")
    ref = run_episode(sc, "bucb", 0)
    result = await rehearse(sc, RehearsalOptions(seed=0, speedup=1000.0))
    assert result.summary["readings_lost"] == result.summary["reports_lost"] == 0
    assert result.summary["cleared"] is True
    assert abs(result.summary["termination_round"] - ref.metrics.termination_round) <= 1
    first = result.rows[0]
    assert (first["sensing_routes"], first["cleaning_routes"]) == (
        ref.rounds[0].sensing_routes, ref.rounds[0].cleaning_routes)
