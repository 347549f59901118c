"""A strategy that estimates the world, for the tests of where its estimates show (no tests
here): :class:`Estimating`, registered by :func:`register` for one test only.

It plans as BUCB does and, after each round's reports, says it estimates two of the
world's parameters, the growth rate's maximum and the sensors' noise, with values that
change every round (:func:`expected`), so that each place that shows them (the journal,
rounds.csv, the bus, the map, the report) can be checked against what it should show.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hazmodel.scenario import Scenario, load_scenario
from planner.beliefs import CleanReport
from planner.strategies.base import PlannerView
from planner.strategies.estimates import Estimate, WorldEstimates
from planner.strategies.paper import BUCB
from planner.strategies.registry import STRATEGIES, StrategyChoice

NAME = "estimating"
#: the parameters it estimates, in the order it gives them
PARAMETERS = ("growth_rate_max", "noise_std")

ROOT = Path(__file__).resolve().parents[2]
#: a small, quick mission of scenario 1 (8 sites, one UAV and one rover, 5 rounds at most)
TINY = load_scenario(ROOT / "missions" / "scenario1.toml").with_overrides(
    sites={"count": 8}, fleet={"uavs": 1, "ugvs": 1},
    routing={"sensing": {"iterations": 60}, "cleaning": {"iterations": 20}},
    run={"max_rounds": 5})


def expected(t: int, scenario: Scenario) -> WorldEstimates:
    """What :class:`Estimating` says after round ``t`` of ``scenario``."""
    rho, noise = scenario.hazard.growth_rate_max, scenario.belief.noise_std
    return WorldEstimates(t, (
        Estimate("growth_rate_max", rho, rho * (1.0 + 0.25 * t), rho / (1.0 + t)),
        Estimate("noise_std", noise, noise + 0.5 * t, 2.0 / t)))


class Estimating(BUCB):
    """BUCB that says it estimates the world (:func:`expected`) once a round has closed."""

    name = NAME

    def __init__(self) -> None:
        self.scenario: Scenario | None = None
        self.round = 0

    def bind(self, planner: PlannerView) -> None:
        self.scenario = planner.scenario

    def observe_reports(self, round_index: int, reports: Sequence[CleanReport]) -> None:
        self.round = round_index

    def world_estimates(self) -> WorldEstimates | None:
        if self.round == 0 or self.scenario is None:
            return None
        return expected(self.round, self.scenario)


def register(monkeypatch) -> None:
    """:class:`Estimating` in the registry under :data:`NAME`, for the test at hand."""
    monkeypatch.setitem(STRATEGIES, NAME, StrategyChoice(
        NAME, "a test's: BUCB that says it estimates the world", Estimating))


def estimate_columns(t: int, scenario: Scenario) -> dict[str, float]:
    """The rounds.csv columns of round ``t``'s :func:`expected` estimates."""
    out: dict[str, float] = {}
    for e in expected(t, scenario).estimates:
        out.update({f"est_{e.name}": e.mean, f"est_{e.name}_sd": e.std,
                    f"est_{e.name}_prior": e.prior})
    return out


def mission_publications(strategy: str = NAME, seed: int = 2, scenario: Scenario = TINY):
    """A headless mission of ``scenario`` under ``strategy``: the machine and every bus
    publication it made, in order."""
    from hazmodel.world_params import world_params
    from planner.experiment.headless import InstantFleet
    from planner.mission.data import MissionConfig
    from planner.mission.machine import MissionRun
    from planner.mission.publish import Publication
    from sitl_sim.world import HazardWorld

    world = HazardWorld.draw(scenario.sites.count, world_params(scenario), seed)
    machine = MissionRun(scenario, world.positions_km,
                         MissionConfig(strategy=strategy, seed=seed, world=True,
                                       stop_rule="external"))
    published: list = []

    def step(event, now):
        actions = machine.handle(event, now)
        published.extend(a for a in actions if isinstance(a, Publication))
        return actions

    InstantFleet(machine, world, step=step).run()
    return machine, published
