"""The headless round engine end to end: metrics, traces, fairness and determinism."""

import multiprocessing
from pathlib import Path

import numpy as np
import pytest

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.core import RoundPlanner
from planner.experiment.headless import run_episode
from planner.strategies.registry import make_strategy
from sitl_sim.world import HazardWorld

ROOT = Path(__file__).resolve().parents[3]
SCENARIO1 = load_scenario(ROOT / "missions" / "scenario1.toml")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bucb_clears_scenario1_and_metrics_are_consistent(seed):
    """A few seeds of scenario 1: cleared, T_end = rounds run, metrics add up from the traces."""
    result = run_episode(SCENARIO1, "bucb", seed)
    m = result.metrics
    assert m.cleared and m.termination_round == len(result.rounds) <= 15
    assert m.cumulative_hazard == pytest.approx(sum(r.hazard_start for r in result.rounds))
    assert m.cleaning_rate == pytest.approx(sum(r.removed for r in result.rounds) / len(result.rounds))
    last = result.rounds[-1]
    assert last.remaining_hazard == 0.0 and last.sites_resolved == 20
    assert 0 <= m.final_mae < 5
    for r in result.rounds:
        assert r.sensing_feasible and r.cleaning_feasible
        assert 0.0 <= r.sensing_ratio <= 1.0
        per_ugv = [float(x) for x in r.removed_per_ugv.split(";")]
        assert len(per_ugv) == 2 and all(0 <= x <= 100 + 1e-9 for x in per_ugv)
        assert sum(per_ugv) == pytest.approx(r.removed)


def test_oracle_is_not_worse_than_bucb_on_average():
    """Over 6 seeds of scenario 1 the Oracle needs no more rounds than BUCB on average."""
    oracle = [run_episode(SCENARIO1, "oracle", s).metrics.termination_round for s in range(6)]
    bucb = [run_episode(SCENARIO1, "bucb", s).metrics.termination_round for s in range(6)]
    assert np.mean(oracle) <= np.mean(bucb)


def test_same_seed_gives_every_strategy_the_same_world():
    """Layout, initial hazards, growth rates and round-1 hazard sum agree across strategies."""
    starts = {s: run_episode(SCENARIO1, s, 4).rounds[0].hazard_start
              for s in ("bucb", "random", "oracle")}
    assert len(set(starts.values())) == 1
    a = HazardWorld.draw(20, world_params(SCENARIO1), 4)
    b = HazardWorld.draw(20, world_params(SCENARIO1), 4)
    assert np.array_equal(a.positions_km, b.positions_km)
    assert np.array_equal(a.growth_rate, b.growth_rate)


def test_same_noise_for_the_same_site_and_round_whatever_the_strategy():
    """Two planners sensing site 3 in round 2 receive the identical reading."""
    w1 = HazardWorld.draw(20, world_params(SCENARIO1), 9)
    w2 = HazardWorld.draw(20, world_params(SCENARIO1), 9)
    _ = [w1.sense(s, 1) for s in range(10)]  # a different history of readings
    assert w1.sense(3, 2) == w2.sense(3, 2)


def _episode_in_child(args):
    strategy, seed = args
    r = run_episode(SCENARIO1, strategy, seed)
    return r.metrics, [(t.sensing_routes, t.cleaning_routes) for t in r.rounds]


def test_determinism_across_processes():
    """The same run in two spawned processes and in this one gives identical numbers and routes."""
    here = _episode_in_child(("random", 3))
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        a, b = pool.map(_episode_in_child, [("random", 3), ("random", 3)])
    assert a == b == here


def test_planner_can_plan_for_the_vehicles_still_alive():
    """Asking for a subset of the fleet routes only those vehicles (the service's need)."""
    world = HazardWorld.draw(20, world_params(SCENARIO1), 0)
    planner = RoundPlanner(world.positions_km, SCENARIO1, make_strategy("bucb"), 0)
    plan = planner.sensing_plan(1, vehicles=["uav2"])
    assert [r.vehicle for r in plan.routes] == ["uav2"] and plan.routes[0].sites
    assert planner.cleaning_plan(1, vehicles=[]).routes == ()

