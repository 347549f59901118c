"""The model-based policy (planner/strategies/model.py): its registration, and the policy
in the planner, in short headless runs and in end states built by hand (the ablation's
parameter sets, benchmarks/ablation.py, for the parts switched off)."""

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from benchmarks.ablation import SETS
from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.experiment.cli import _strategies
from planner.experiment.headless import run_episode
from planner.strategies.model import BEST, ORACLE_PLUS, ModelPolicy
from planner.strategies.registry import STRATEGIES, make_strategy
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
MISSIONS = ROOT / "missions"


def test_best_and_oracle_plus_are_registered_everywhere():
    """``best`` and its bound are registered (the experiment takes them); ``model``, the
    former alias of ``best``, is the ablation's parameter set of the same parameters."""
    assert {"best", "oracle_plus"} <= set(STRATEGIES) and "model" not in STRATEGIES
    assert _strategies("best,bucb,oracle,oracle_plus") == ["best", "bucb", "oracle",
                                                           "oracle_plus"]
    assert make_strategy("oracle_plus").uses_truth and not make_strategy("best").uses_truth
    assert make_strategy("best").params == SETS["model"] == BEST
    assert make_strategy("oracle_plus").params == ORACLE_PLUS
    assert isinstance(make_strategy("best"), ModelPolicy)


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


def _strategy(name: str):
    """A registered strategy, or an ablation's parameter set of the model policy."""
    return make_strategy(name, SETS.get(name))


def _last_round_planner(strategy: str) -> RoundPlanner:
    """Scenario 1 near its end: eight sites left, the model belief sure of each (20 +- 3,
    one at 23 +- 3), 163 units in all: the means fit the fleet's 200 with room for
    z = 37 / 24 = 1.54 deviations, but not for the endgame's two (211)."""
    sc = load_scenario(MISSIONS / "scenario1.toml")
    world = HazardWorld.draw(sc.sites.count, world_params(sc), 3)
    planner = RoundPlanner(world.positions_km, sc, _strategy(strategy), 3)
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
    unit of the world's truth, its growth rates drawn from the paper's range."""
    sc = load_scenario(MISSIONS / "scenario1.toml")
    world = HazardWorld.draw(sc.sites.count, world_params(sc), world_seed)
    planner = RoundPlanner(world.positions_km, sc, _strategy(strategy), world_seed)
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
    # the growth rates as the paper's range draws them (whatever prior the belief has)
    pf.rho[:] = rng.uniform(0.0, sc.hazard.growth_rate_max, pf.rho.shape)
    return planner, world


@pytest.mark.parametrize("world_seed", [3, 6, 7])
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
