"""The model-based policy (planner/policy.py): its equations by hand, its belief, its
registration and short headless runs."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.experiment.cli import _strategies
from planner.experiment.headless import run_episode
from planner.routing.problems import CleaningCopy
from planner.strategies import STRATEGIES, make_strategy
from planner.strategies.model import (
    POLICIES,
    GivenCopiesProblem,
    ParticleBelief,
    arrival_owners,
    critical_sites,
    endgame_amounts,
    expected_copies,
    expected_removal,
    marginal_growth,
    model_step,
    orient_routes,
    reading_loglik,
    robust_sigmas,
    sensing_value,
    site_copies,
    spread_kernel,
    unit_prize,
    visit_outcome,
    visit_removal,
)
from sitl_sim.world import HazardWorld, next_hazard
from sitl_sim.world import spread_kernel as world_kernel

ROOT = Path(__file__).resolve().parents[3]
MISSIONS = ROOT / "missions"


# --- the equations ---------------------------------------------------------------------


def test_model_step_is_the_worlds_equation():
    """The planner's copy of the dynamics gives the simulator's next hazard (known rho)."""
    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.5, 0.5, (6, 2))
    h, rho = rng.uniform(0, 150, 6), rng.uniform(0, 0.1, 6)
    sc = load_scenario(MISSIONS / "scenario1.toml")
    params = world_params(sc)
    k = spread_kernel(pos, "m")
    assert k == pytest.approx(world_kernel(pos, "m"))
    mine = model_step(h, rho, params.spread_coefficient * (k @ h), params.carrying_capacity)
    truth = next_hazard(h, rho, k, params, np.zeros(6, bool))
    assert mine == pytest.approx(truth)


def test_reading_loglik_gaussian_and_clipped_zero():
    """A positive reading: -z^2/2; a zero reading: log Phi(-H/s)."""
    h = np.array([10.0, 20.0])
    assert reading_loglik(h, 15.0, 5.0) == pytest.approx([-0.5, -0.5])
    assert np.exp(reading_loglik(np.array([0.0]), 0.0, 5.0)) == pytest.approx([0.5])
    assert np.exp(reading_loglik(np.array([5.0]), 0.0, 5.0)) == pytest.approx([0.158655], rel=1e-4)


def test_visit_removal_is_min_of_hazard_unit_and_tank():
    h = np.array([10.0, 40.0, 40.0])
    assert visit_removal(h, 25.0, 100.0) == pytest.approx([10, 25, 25])
    assert visit_removal(h, 25.0, 15.0) == pytest.approx([10, 15, 15])
    assert visit_removal(h, 25.0, -1.0) == pytest.approx([0, 0, 0])


def test_marginal_growth_and_unit_prize():
    """g = rho (1 - 2H/K) + outflow; prize m (1 + h g); horizon 0 is the paper's mu."""
    m, rho = np.array([0.0, 100.0, 150.0]), np.array([0.1, 0.1, 0.1])
    g = marginal_growth(m, rho, 200.0, np.array([0.01, 0.01, 0.01]))
    assert g == pytest.approx([0.11, 0.01, -0.04])
    assert unit_prize(m, g, 0.0) == pytest.approx(m)
    assert unit_prize(m, g, 10.0) == pytest.approx([0.0, 110.0, 150.0])
    assert unit_prize(m, g, 10.0, power=0.0) == pytest.approx([2.1, 1.1, 1.0])


def test_endgame_amounts_and_critical_sites():
    assert endgame_amounts(np.array([0.0, 10.0]), np.array([0.1, 2.0]), 2.0, 1.0) == \
        pytest.approx([1.0, 14.0])
    # 120 + 20 + 20 = 160 over 200 per round: 0.8 rounds left; 120 / 50 = 2.4 rounds
    crit = critical_sites(np.array([120.0, 20.0, 20.0]), 50.0, 200.0, 1.0)
    assert crit.tolist() == [True, True, True]
    crit = critical_sites(np.array([120.0, 20.0, 20.0] + [100.0] * 10), 50.0, 200.0, 1.0)
    assert crit.tolist() == [False] * 13


def test_sensing_value_is_the_bucb_form():
    assert sensing_value(np.array([3.0]), np.array([2.0]), 20.0) == pytest.approx([43.0])


def test_site_copies_decreasing_loads_one_per_ugv_prize_per_unit():
    """60 over two UGVs: copies 25 and 25 (owned), worth 25 u each; 10: one shared copy."""
    copies = site_copies(np.array([60.0, 10.0, 0.0]), np.array([2.0, 3.0, 9.0]), 25.0, 2)
    assert [(c.site, c.k, c.demand, c.value, c.owner) for c in copies] == [
        (0, 1, 25.0, 50.0, 0), (0, 2, 25.0, 50.0, 1), (1, 1, 10.0, 30.0, None)]
    problem = GivenCopiesProblem(np.zeros((3, 2)) + 0.1, np.array([60.0, 10.0, 0.0]),
                                 ("a", "b"), 100.0, 25.0, given=tuple(copies))
    assert problem.copies == tuple(copies)


def test_expected_removal_counts_what_the_visit_finds_after_earlier_visits():
    """Particles 0, 10, 30, 60: the first visit (load 25) takes 0, 10, 25, 25 (mean 15);
    the second, after 25 removed, 0, 0, 5, 25 (mean 7.5)."""
    h = np.array([[0.0, 10.0, 30.0, 60.0]])
    assert expected_removal(h, 0.0, 25.0) == pytest.approx([15.0])
    assert expected_removal(h, 25.0, 25.0) == pytest.approx([7.5])


def test_expected_copies_price_the_expected_load_and_drop_empty_ones():
    """Each copy's load and prize become its expected removal (prize = unit value x load);
    a copy whose visit is expected to find nothing is dropped."""
    h = np.array([[20.0, 40.0], [0.0, 0.0]])
    copies = (CleaningCopy(0, 1, 25.0, 50.0, 0), CleaningCopy(0, 2, 15.0, 30.0, 1),
              CleaningCopy(1, 1, 5.0, 10.0, None))
    out = expected_copies(copies, h, np.array([2.0, 2.0]), 25.0)
    assert [(c.site, c.k, c.owner) for c in out] == [(0, 1, 0), (0, 2, 1)]
    assert [c.demand for c in out] == pytest.approx([22.5, 7.5])
    assert [c.value for c in out] == pytest.approx([45.0, 15.0])


def test_arrival_owners_give_copy_one_to_the_first_ugv_to_arrive():
    """Site 0 (copies owned by a, b) is reached by b first: b takes copy 1, a copy 2. A
    shared single copy and a site not reached by all its copies keep their owners."""
    from planner.core import CleaningVisit

    copies = (CleaningCopy(0, 1, 25.0, 50.0, 0), CleaningCopy(0, 2, 10.0, 20.0, 1),
              CleaningCopy(1, 1, 5.0, 10.0, None),
              CleaningCopy(2, 1, 25.0, 50.0, 1), CleaningCopy(2, 2, 5.0, 10.0, 0))
    visits = [CleaningVisit("b", 0, 10.0, 0.1), CleaningVisit("a", 1, 5.0, 0.2),
              CleaningVisit("a", 0, 25.0, 0.3), CleaningVisit("b", 2, 25.0, 0.4)]
    out = arrival_owners(copies, visits, ("a", "b"))
    assert [c.owner for c in out] == [1, 0, None, 1, 0]
    assert arrival_owners(copies, [], ("a", "b")) == copies


def test_visit_outcome_follows_the_arrival_order_and_the_tanks():
    """Site 0 holds 30, site 1 holds 20 (every particle), tanks of 40, Q_unit 25. With b
    first at site 0, b takes 25 there and has 15 left for site 1: 5 remain, nothing is
    clear, 45 removed. With a first, b takes the last 5 at site 0 and all of site 1."""
    from planner.core import CleaningVisit

    h = np.array([[30.0, 30.0], [20.0, 20.0]])
    b_first = [CleaningVisit("b", 0, 0.0, 1.0), CleaningVisit("a", 0, 0.0, 2.0),
               CleaningVisit("b", 1, 0.0, 3.0)]
    a_first = [b_first[1], b_first[0], b_first[2]]
    assert visit_outcome(h, b_first, 25.0, 40.0, 1.0) == pytest.approx((0.0, 45.0))
    assert visit_outcome(h, a_first, 25.0, 40.0, 1.0) == pytest.approx((1.0, 50.0))
    assert h[0, 0] == 30.0  # the belief itself is not touched


def test_orient_routes_tries_every_way_round_of_the_routes_that_share_a_site():
    """Routes a and b share site 1, c shares nothing: only a and b are flipped, all four
    ways are scored, the best is kept, and a tie keeps the plan as solved."""
    from planner.routing.problems import Plan, Route

    plan = Plan("cleaning", (Route("a", (0, 1), 2.0, (5.0, 25.0)),
                             Route("b", (1, 2), 2.0, (10.0, 5.0)),
                             Route("c", (3, 4), 2.0, (5.0, 5.0))), 0.0, True, 1)
    seen = []

    def score(routes):
        seen.append(tuple(r.sites for r in routes))
        return 1.0 if routes[1].sites == (2, 1) and routes[0].sites == (0, 1) else 0.0

    out = orient_routes(plan, score)
    assert [r.sites for r in out.routes] == [(0, 1), (2, 1), (3, 4)]
    assert out.routes[1].loads == (5.0, 10.0)  # the loads travel with their sites
    assert len(seen) == 4 and all(s[2] == (3, 4) for s in seen)
    assert orient_routes(plan, lambda routes: 0.0) is plan


def test_robust_sigmas_is_the_largest_z_that_fits():
    """m 10 + 20 with s 2 + 3 in a 40 tank: z = (40 - 30) / 5 = 2, capped at z_max; means
    that exceed the tanks give None."""
    m, s = np.array([10.0, 20.0]), np.array([2.0, 3.0])
    assert robust_sigmas(m, s, 40.0, 3.0) == pytest.approx(2.0)
    assert robust_sigmas(m, s, 40.0, 1.5) == pytest.approx(1.5)
    assert robust_sigmas(m, s, 25.0, 2.0) is None


# --- the model belief ------------------------------------------------------------------


def _pf(n=2, seed=0):
    return ParticleBelief(n, 400, 100.0, 0.1, np.zeros((n, n)), 0.0, 200.0, 5.0,
                          np.random.default_rng(seed))


def test_particles_concentrate_on_repeated_readings():
    pf = _pf()
    rng = np.random.default_rng(1)
    for _ in range(4):
        pf.observe(0, 40.0, rng)
    assert pf.mean[0] == pytest.approx(40.0, abs=3.0)
    assert pf.std[0] < 4.0
    assert pf.std[1] > 20.0  # the other site is still the prior U(0, 100)


def test_a_dirty_report_keeps_a_residue_and_a_clean_one_resolves():
    pf = _pf()
    rng = np.random.default_rng(2)
    for _ in range(3):
        pf.observe(0, 24.0, rng)
    pf.clean(0, 25.0, 100.0, remains=True, safe=1.0, rng=rng)
    assert pf.mean[0] >= 1.0 and (pf.h[0] >= 1.0).all()  # the residue the report says
    pf.clean(1, 25.0, 100.0, remains=False, safe=1.0, rng=rng)
    assert pf.resolved[1] and pf.mean[1] == 0.0


# --- registration and the policy in the planner --------------------------------------


def test_best_and_oracle_plus_are_registered_everywhere():
    assert {"best", "model", "oracle_plus"} <= set(STRATEGIES) & set(POLICIES)
    assert _strategies("best,bucb,oracle,oracle_plus") == ["best", "bucb", "oracle",
                                                           "oracle_plus"]
    assert make_strategy("oracle_plus").uses_truth and not make_strategy("best").uses_truth
    assert make_strategy("best").params == make_strategy("model").params


def test_the_policy_is_deterministic_and_keyed_by_seed():
    """Two planners with the same seed and inputs give the same plans; the model belief
    is a function of the seed (no global randomness)."""
    sc = load_scenario(MISSIONS / "scenario1.toml")
    world = HazardWorld.draw(sc.sites.count, world_params(sc), 4)

    def plans(seed):
        p = RoundPlanner(world.positions_km, sc, make_strategy("best"), seed)
        s = p.sensing_plan(1)
        p.ingest_readings(1, [Reading(x, world.sense(x, 1), 1) for x in s.visited])
        c = p.cleaning_plan(1)
        p.ingest_reports(1, [CleanReport(v.site, v.planned, True, 1)
                             for v in p.cleaning_visits(c)])
        return s.routes, c.routes, p.strategy.pf.h.copy()

    a, b = plans(4), plans(4)
    assert a[0] == b[0] and a[1] == b[1] and np.array_equal(a[2], b[2])
    assert not np.array_equal(a[2], plans(5)[2])


@pytest.mark.timeout(300)
@pytest.mark.parametrize("scenario,limit", [("scenario1", 12), ("scenario2", 30),
                                            ("scenario3", 20)])
def test_best_clears_each_scenario_headless(scenario, limit):
    sc = load_scenario(MISSIONS / f"{scenario}.toml")
    r = run_episode(sc, "best", 1)
    assert r.metrics.cleared and r.metrics.termination_round <= limit
    assert all(t.cleaning_feasible for t in r.rounds)


@pytest.mark.timeout(120)
def test_oracle_plus_clears_scenario1():
    r = run_episode(load_scenario(MISSIONS / "scenario1.toml"), "oracle_plus", 2)
    assert r.metrics.cleared and r.metrics.termination_round <= 10


def test_a_journaled_best_mission_replays_identically(tmp_path, capsys):
    """The policy's state moves only with the machine's events: ``hazfleet replay`` of a
    headless mission journaled with ``best`` gives every recorded action back."""
    from planner.cli import main
    from planner.experiment.headless import InstantFleet
    from planner.mission.data import MissionConfig
    from planner.mission.journal import Journal
    from planner.mission.machine import MissionRun
    from planner.mission.replay import JournaledMission, mission_meta

    sc = load_scenario(MISSIONS / "scenario1.toml").with_overrides(
        sites={"count": 8}, fleet={"uavs": 1, "ugvs": 1},
        routing={"sensing": {"iterations": 60}, "cleaning": {"iterations": 20}},
        run={"max_rounds": 5})
    world = HazardWorld.draw(sc.sites.count, world_params(sc), 2)
    cfg = MissionConfig(strategy="best", seed=2, world=True, stop_rule="external")
    path = tmp_path / "j.sqlite"
    journal = Journal.create(path, mission_meta(sc, world.positions_km, cfg, command="test"),
                             sync="normal")
    machine = MissionRun(sc, world.positions_km, cfg)
    InstantFleet(machine, world, step=JournaledMission(machine, journal).step).run()
    journal.close()
    assert main(["replay", str(path)]) == 0
    assert "replayed identically" in capsys.readouterr().out


def _last_round_planner(strategy: str) -> RoundPlanner:
    """Scenario 1 near its end: eight sites left, the model belief sure of each (20 +- 3,
    one at 23 +- 3), 163 units in all: the means fit the fleet's 200 with room for
    z = 37 / 24 = 1.54 deviations, but not for the endgame's two (211)."""
    sc = load_scenario(MISSIONS / "scenario1.toml")
    world = HazardWorld.draw(sc.sites.count, world_params(sc), 3)
    planner = RoundPlanner(world.positions_km, sc, make_strategy(strategy), 3)
    pf = planner.strategy.pf
    rng = np.random.default_rng(0)
    live = np.arange(8)
    pf.resolved[:] = True
    pf.resolved[live] = False
    for site in live:
        centre = 23.0 if site == 0 else 20.0
        z = rng.standard_normal(pf.m)
        pf.h[site] = centre + 3.0 * (z - z.mean()) / z.std()
    return planner


def test_a_round_whose_means_fit_plans_every_site_at_m_plus_z_s_with_tank_to_spare():
    """``best``'s rounds with slack (``robust_fill``, ``z >= robust_min_sigmas``): each site is
    planned at ``m + z s`` with the largest ``z`` that fits, so the site at 23 +- 3 gets a
    second visit (27.6 > Q_unit = 25: the last round clears it in more of the worlds the
    belief allows), every live site is visited, and the tanks are planned 10% over (a UGV
    removes what is there, so the plan is about visits, not loads). Without the slack rule
    (``best_no_robust``) the same belief plans one visit there."""
    plan = _last_round_planner("best").cleaning_plan(6)
    visits = Counter(s for r in plan.routes for s in r.sites)
    assert visits[0] == 2 and set(visits) == set(range(8))
    planned = {s: 0.0 for s in range(8)}
    for r in plan.routes:
        assert sum(r.loads) <= 1.1 * 100.0 + 1e-6
        for s, load in zip(r.sites, r.loads):
            planned[s] += load
    assert planned[0] == pytest.approx(23.0 + 3.0 * 37.0 / 24.0, abs=0.05)
    plain = _last_round_planner("best_no_robust").cleaning_plan(6)
    assert Counter(s for r in plain.routes for s in r.sites)[0] == 1


def test_a_robust_round_needs_at_least_robust_min_sigmas():
    """Below ``robust_min_sigmas`` deviations of room the round is planned as any other
    (``_robust_z`` is None); at or above it, the largest z that fits."""
    planner = _last_round_planner("best")
    pol = planner.strategy
    m, s, _ = pol._stats()
    assert pol._robust_z(m, s, 2) == pytest.approx(37.0 / 24.0, abs=1e-6)
    pol.pf.h[1] += 30.0  # 193 units: room for 7 / 24 of a deviation
    m, s, _ = pol._stats()
    assert pol._robust_z(m, s, 2) is None


def _two_big_sites_planner(strategy: str, world_seed: int) -> tuple[RoundPlanner, HazardWorld]:
    """Scenario 1 near its end: seven sites left, two of them at 40 and 38 (two visits
    each), the others at 15-20, 173 units for the fleet's 200; the belief is within one
    unit of the world's truth."""
    sc = load_scenario(MISSIONS / "scenario1.toml")
    world = HazardWorld.draw(sc.sites.count, world_params(sc), world_seed)
    planner = RoundPlanner(world.positions_km, sc, make_strategy(strategy), world_seed)
    pf = planner.strategy.pf
    rng = np.random.default_rng(0)
    centres = np.array([40.0, 38.0, 20.0, 20.0, 20.0, 20.0, 15.0])
    pf.resolved[:] = True
    pf.resolved[:7] = False
    truth = np.zeros(sc.sites.count)
    truth[:7] = centres
    world._hazard = truth
    for site, centre in enumerate(centres):
        z = rng.standard_normal(pf.m)
        pf.h[site] = centre + (z - z.mean()) / z.std()
    return planner, world


@pytest.mark.parametrize("world_seed", [1, 3, 7])
def test_best_drives_shared_routes_the_way_round_that_clears_everything(world_seed):
    """Who reaches a shared site first takes up to Q_unit there, whichever copy it was
    planned with. In these end states (three of the first twelve layouts) the solver's
    routes, driven as solved, leave a residue in the world: the first UGV at a two-visit
    site spends tank the plan gave another site. ``best`` drives them the other way round,
    and the world's own cleaning, visit by visit in arrival order, leaves every site below
    h_safe; without the rule (``best_no_orient``) a site is left dirty."""
    def run(strategy):
        planner, world = _two_big_sites_planner(strategy, world_seed)
        plan = planner.cleaning_plan(6)
        tank = {r.vehicle: planner.scenario.fleet.ugv_capacity for r in plan.routes}
        for visit in planner.cleaning_visits(plan):
            tank[visit.vehicle] -= world.clean(visit.site, tank[visit.vehicle]).removed
        return world.all_safe(), plan

    cleared, plan = run("best")
    assert cleared
    assert {s for r in plan.routes for s in r.sites} == set(range(7))
    cleared, _ = run("best_no_orient")
    assert not cleared
