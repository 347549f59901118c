"""A learning strategy's estimates in the rounds.csv of a rehearsal and of ``hazfleet run``
(their rows from the machine's records: est_ columns per estimated parameter), and none
for a strategy that learns none."""

from __future__ import annotations

from hazmodel.world_params import world_params
from planner.experiment.headless import InstantFleet
from planner.metrics import belief_row
from planner.mission.data import MissionConfig
from planner.mission.machine import MissionRun
from planner.service.config import MissionOutcome
from planner.service.rehearsal import RehearsalOptions, rounds_rows
from sitl_sim.world import HazardWorld
from tests.planner.estimating import NAME, TINY, estimate_columns, register


def _mission(strategy: str, seed: int = 2):
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), seed)
    machine = MissionRun(TINY, world.positions_km,
                         MissionConfig(strategy=strategy, seed=seed, world=True,
                                       stop_rule="external"))
    fleet = InstantFleet(machine, world)
    ended = fleet.run()
    outcome = MissionOutcome(tuple(machine.records), ended.finished, ended.termination_round,
                             {}, ended)
    return outcome, fleet.truths


def _est(row: dict) -> dict:
    return {k: v for k, v in row.items() if k.startswith("est_")}


def test_a_rehearsal_s_and_a_run_s_rows_have_the_round_s_estimates(monkeypatch):
    register(monkeypatch)
    outcome, spans = _mission(NAME)
    rows = rounds_rows(TINY, RehearsalOptions(strategy=NAME, seed=2), outcome, spans)
    assert len(rows) == len(outcome.rounds) >= 2
    assert [_est(r) for r in rows] == [estimate_columns(r["round"], TINY) for r in rows]
    runs = [belief_row(rec) for rec in outcome.rounds]
    assert [_est(r) for r in runs] == [estimate_columns(r["round"], TINY) for r in runs]


def test_a_strategy_that_learns_nothing_has_no_estimate_columns():
    outcome, spans = _mission("bucb")
    rows = rounds_rows(TINY, RehearsalOptions(seed=2), outcome, spans)
    assert rows and not any(_est(r) for r in rows)
    assert not any(_est(belief_row(rec)) for rec in outcome.rounds)
