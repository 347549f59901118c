"""The strategy seam (planner/strategies/base.py): every hook declared, called directly by
the planner in order, with a read-only view of the planner, never the planner itself."""

import inspect

import numpy as np
import pytest

import planner.core
from hazmodel.scenario import parse_scenario
from planner.beliefs import CleanReport, Reading
from planner.core import RoundPlanner
from planner.routing.problems import Plan, Route
from planner.strategies.base import PlannerView, Strategy, StrategyBase
from planner.strategies.registry import STRATEGIES, make_strategy

SCENARIO = parse_scenario('name = "seam"\n[sites]\ncount = 4\n')
POSITIONS = np.array([[0.1, 0.0], [0.3, 0.0], [0.0, -0.2], [-0.4, 0.1]])
HOOKS = ("bind", "scores", "observe_readings", "cleaning_plan", "observe_reports")


class Recorder(StrategyBase):
    """Scores like BUCB's prior (1 each) and records every call with what it was given."""

    name = "recorder"

    def __init__(self, plan: Plan | None = None) -> None:
        self.calls: list[tuple] = []
        self.plan = plan

    def bind(self, planner):
        self.calls.append(("bind", planner))

    def scores(self, ctx):
        self.calls.append(("scores", ctx.round))
        return np.ones(ctx.belief.n_sites)

    def observe_readings(self, round_index, readings):
        self.calls.append(("observe_readings", round_index, list(readings)))

    def cleaning_plan(self, round_index, vehicles):
        self.calls.append(("cleaning_plan", round_index, tuple(vehicles)))
        return self.plan

    def observe_reports(self, round_index, reports):
        self.calls.append(("observe_reports", round_index, list(reports)))


def test_the_protocol_declares_every_hook_and_every_registered_strategy_has_them():
    """Strategy names the five hooks; each registered strategy is one (the paper's take
    the defaults of StrategyBase: no state, the planner's own cleaning)."""
    declared = {name for name, _ in inspect.getmembers(Strategy, inspect.isfunction)}
    assert set(HOOKS) <= declared
    for name in STRATEGIES:
        strategy = make_strategy(name)
        assert isinstance(strategy, Strategy) and isinstance(strategy, StrategyBase), name
        assert strategy.name == name and isinstance(strategy.uses_truth, bool)
    base = StrategyBase()
    assert base.cleaning_plan(1, ("ugv1",)) is None
    assert base.observe_readings(1, []) is None and base.observe_reports(1, []) is None


def test_the_planner_calls_each_hook_in_order_with_a_view_not_itself():
    """bind once with a PlannerView; then scores, observe_readings, cleaning_plan,
    observe_reports as the round goes."""
    rec = Recorder()
    p = RoundPlanner(POSITIONS, SCENARIO, rec, seed=3)
    (kind, view), = rec.calls
    assert kind == "bind" and isinstance(view, PlannerView) and not isinstance(view, RoundPlanner)
    assert (view.scenario, view.seed, view.uavs, view.ugvs) == (SCENARIO, 3, p.uavs, p.ugvs)
    assert view.belief is p.belief and view.n_sites == 4
    s = p.sensing_plan(1)
    readings = [Reading(x, 30.0, 1) for x in s.visited]
    p.ingest_readings(1, readings)
    c = p.cleaning_plan(1)
    reports = [CleanReport(v.site, v.planned, False, 1) for v in p.cleaning_visits(c)]
    p.ingest_reports(1, reports)
    assert [call[0] for call in rec.calls] == list(HOOKS)
    assert rec.calls[2] == ("observe_readings", 1, readings)
    assert rec.calls[3] == ("cleaning_plan", 1, p.ugvs)
    assert rec.calls[4] == ("observe_reports", 1, reports)


def test_the_view_is_live_and_read_only():
    """The view shows the planner's arrays as they change and cannot write them; its
    visit order and solver settings are the planner's."""
    rec = Recorder()
    p = RoundPlanner(POSITIONS, SCENARIO, rec, seed=3)
    view = rec.calls[0][1]
    with pytest.raises(ValueError):
        view.positions_km[0, 0] = 9.0
    with pytest.raises(ValueError):
        view.sensing_counts[0] = 9
    p.ingest_readings(1, [Reading(2, 30.0, 1)])
    assert view.sensing_counts.tolist() == [0, 0, 1, 0]
    assert np.array_equal(view.positions_km, POSITIONS)
    plan = Plan("cleaning", (Route("ugv1", (1, 0), 0.6, (25.0, 5.0)),), 0.0, True)
    assert view.cleaning_visits(plan) == p.cleaning_visits(plan)
    assert view.solve_settings(2, planner.core.CLEANING) == p.solve_settings(2, planner.core.CLEANING)


def test_a_strategys_cleaning_plan_replaces_the_planners_and_none_keeps_it():
    """A Plan from the hook is the round's plan; None is the planner's own (BUCB's)."""
    own = Plan("cleaning", (Route("ugv1", (0,), 0.2, (5.0,)),), 0.0, True, 1)
    p = RoundPlanner(POSITIONS, SCENARIO, Recorder(own), seed=3)
    assert p.cleaning_plan(1) is own
    default = RoundPlanner(POSITIONS, SCENARIO, Recorder(None), seed=3).cleaning_plan(1)
    bucb = RoundPlanner(POSITIONS, SCENARIO, make_strategy("bucb"), seed=3).cleaning_plan(1)
    assert default.routes == bucb.routes


def test_the_planner_probes_no_hook():
    """RoundPlanner calls the hooks the protocol declares: no getattr in planner/core.py."""
    assert "getattr" not in inspect.getsource(planner.core)
