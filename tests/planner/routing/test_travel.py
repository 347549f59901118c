"""Both VRPPs on the team's ground (planner/routing/travel.py): every route's length is its
path around the no-go zones, the range holds on those paths, a banned leg is never
planned, and the mission's planner builds the matrix once."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hazmodel.ground_files import scenario_ground, scenario_network, site_points_km
from hazmodel.routing import CleaningSettings, ILSSettings, PyVRPSettings
from hazmodel.scenario import load_scenario
from planner.core import RoundPlanner, cleaning_visit_order
from planner.errors import RoutingError
from planner.routing.cleaning import solve_cleaning
from planner.routing.problems import CleaningProblem, SensingProblem
from planner.routing.pyvrp_data import UNREACHABLE, int_distances
from planner.routing.sensing import solve_sensing
from planner.routing.starts import Seeded
from planner.routing.travel import Travel
from planner.strategies.registry import make_strategy

PLANT = Path(__file__).resolve().parents[3] / "missions" / "examples" / "plant.toml"
SC = load_scenario(PLANT)
POS = site_points_km(SC)


def _travel() -> Travel:
    return Travel.of(scenario_network(SC, POS))


def _legs(sites):
    stops = [0, *(s + 1 for s in sites), 0]
    return list(zip(stops[:-1], stops[1:]))


@pytest.mark.parametrize("settings", [
    ILSSettings(iterations=200, exact_max_sites=0), PyVRPSettings(iterations=200,
                                                                  exact_max_sites=0),
    ILSSettings(iterations=200)])
def test_sensing_routes_are_measured_around_the_zones_and_keep_the_range(settings):
    travel = _travel()
    values = np.linspace(5.0, 40.0, len(POS))
    plan = solve_sensing(SensingProblem(POS, values, ("uav1", "uav2"), 1.5, travel=travel),
                         Seeded(settings, 3), 1)
    assert plan.feasible and any(r.sites for r in plan.routes)
    for r in plan.routes:
        assert r.distance_km == pytest.approx(travel.route_km(r.sites))
        assert r.distance_km <= 1.5 + 1e-9
        assert sum(travel.units[a, b] for a, b in _legs(r.sites)) <= 15000


def test_a_banned_leg_is_never_planned_again():
    """Ban every leg the first plan flies: no later plan of either VRPP takes one."""
    travel = _travel()
    values = np.full(len(POS), 30.0)
    settings = Seeded(ILSSettings(iterations=200), 1)
    first = solve_sensing(SensingProblem(POS, values, ("a", "b"), 1.5, travel=travel),
                          settings, 1)
    banned = {tuple(sorted(leg)) for r in first.routes if r.sites for leg in _legs(r.sites)}
    for a, b in banned:
        travel = travel.without(a, b)
    assert {(a, b) for a, b in travel.banned} == banned
    assert all(travel.units[a, b] == travel.units[b, a] == UNREACHABLE for a, b in banned)
    again = solve_sensing(SensingProblem(POS, values, ("a", "b"), 1.5, travel=travel),
                          settings, 2)
    for r in again.routes:
        assert not {tuple(sorted(leg)) for leg in _legs(r.sites)} & banned
    mu = np.full(len(POS), 20.0)
    clean = solve_cleaning(CleaningProblem(POS, mu, ("g1", "g2"), 100.0, 25.0, travel=travel),
                           Seeded(CleaningSettings(iterations=50), 1), 1)
    for r in clean.routes:
        assert not {tuple(sorted(leg)) for leg in _legs(r.sites)} & banned
        assert r.distance_km == pytest.approx(travel.route_km(r.sites))


def test_the_solvers_take_the_matrix_in_their_usual_units():
    travel = _travel()
    assert np.array_equal(travel.units, int_distances(travel.km))
    net = scenario_network(SC, POS)
    euclid = np.hypot(*(net.nodes[:, None] - net.nodes[None]).transpose(2, 0, 1))
    assert np.all(travel.km >= euclid - 1e-12) and np.any(travel.km > euclid + 0.01)
    with pytest.raises(RoutingError, match="travel matrix is of 12 sites, the problem has 3"):
        SensingProblem(POS[:3], np.ones(3), ("a",), 1.5, travel=travel)


def test_the_mission_planner_builds_its_matrix_once_and_bans_a_breachs_leg():
    planner = RoundPlanner(POS, SC, make_strategy("bucb"), 0)
    assert planner.travel is not None
    assert np.array_equal(planner.depot_km, planner.travel.km[0, 1:])
    first = planner.travel
    planner.sensing_plan(1)
    planner.cleaning_plan(1)
    assert planner.travel is first  # no round rebuilds it
    assert scenario_network(SC, POS) is first.network  # the layout's network, kept
    assert planner.ban_leg(None, 3) and not planner.ban_leg(3, None)  # once, either way
    assert planner.travel.units[0, 4] == UNREACHABLE
    assert scenario_ground(SC) is scenario_ground(SC)


def test_rovers_reach_shared_sites_by_the_length_of_their_paths():
    """The building stands between site 0 (pump house) and site 1 (east tank): a rover's
    arrival at each visit is its distance along the paths around it, not the straight
    legs (the order in which the ground truth sees rovers that share a site)."""
    travel = _travel()
    routes = [("ugv1", (0, 1), (10.0, 10.0)), ("ugv2", (1,), (10.0,))]
    straight = cleaning_visit_order(POS, routes)
    around = cleaning_visit_order(POS, routes, travel=travel)
    assert [v.arrival_km for v in around if v.vehicle == "ugv1"] == pytest.approx(
        np.cumsum(travel.legs_km((0, 1))))
    assert {(v.vehicle, v.site) for v in around} == {(v.vehicle, v.site) for v in straight}
    ugv1 = [v.arrival_km for v in straight if v.vehicle == "ugv1"]
    assert ugv1[1] < [v.arrival_km for v in around if v.vehicle == "ugv1"][1]
