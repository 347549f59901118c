"""The headless engine: :class:`planner.mission.machine.MissionRun` with instant vehicles.

With :mod:`planner.service.rehearsal`, the one place in ``planner`` that imports
``sitl_sim``. It drives the same mission machine the asyncio service drives,
but plays every vehicle in-process and at once (no MAVLink, no travel time), so
that experiments run fast: an upload succeeds, a started UAV reports a reading
at each of its sites (the world's noise keyed by site and round), started rovers
clean in the order vehicles of equal speed reach the sites, and the world's
round signal evolves the hazards. With a scenario's packs (``hazmodel/battery.py``) each
vehicle's pack drains by the model's cost of every sortie it flies, is reported
(:class:`~planner.mission.events.BatteryIs`, before the sortie's end) as a vehicle
reports it, and is swapped at once when the machine asks. One :func:`run_episode` is one run of
Algorithm 2 for one (scenario, strategy, seed, rho_max); it returns the
metrics of docs/method.md (:mod:`planner.metrics`) and the per-round traces.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hazmodel.battery import PackModel, pack_model, reported_pct
from hazmodel.scenario import Scenario
from hazmodel.world_params import WorldParams, world_params  # noqa: F401  (re-exported)
from planner.core import cleaning_visit_order, dwell_km
from planner.metrics import (
    EpisodeMetrics,
    RoundTrace,
    TruthSpan,
    episode_metrics,
    estimate_columns,
    round_trace,
    truth_columns,
    truth_of,
)
from planner.mission.data import MissionConfig
from planner.mission.events import (
    Arm,
    BatteryIs,
    CheckPreflight,
    Command,
    CommandDone,
    FenceDone,
    FleetFound,
    MissionEnded,
    NeedTruth,
    NeedVerdict,
    Phase,
    PreflightDone,
    Progress,
    ProgressKind,
    ReadingIn,
    ReadingKind,
    RoundBegins,
    SignalRound,
    Start,
    SwapPack,
    TimerFired,
    TruthIs,
    Upload,
    UploadDone,
    UploadFence,
    VerdictIs,
    WorldStepped,
)
from planner.mission.machine import MissionRun
from planner.strategies.model import PolicyParams
from planner.strategies.registry import make_strategy
from sitl_sim.world import HazardWorld

__all__ = ["run_episode", "run_episode_detail", "EpisodeDetail", "EpisodeResult", "InstantFleet"]


@dataclass(frozen=True)
class EpisodeResult:
    scenario: str
    strategy: str
    seed: int
    rho_max: float
    metrics: EpisodeMetrics
    rounds: tuple[RoundTrace, ...]
    # the keys of [hazard] the scenario's [truth] sets: (key, the world's value, the
    # planner's); () without a [truth] (the world is what the planner assumes)
    truth: tuple[tuple[str, Any, Any], ...] = ()
    # a learning strategy's estimates of the world: each round's est_ columns
    # (planner.metrics.estimate_columns; {} for a round without); () when it learns none
    estimates: tuple[dict[str, float], ...] = ()

    def truth_columns(self) -> dict[str, Any]:
        return truth_columns(self.truth)

    def run_row(self) -> dict:
        return {"scenario": self.scenario, "strategy": self.strategy, "seed": self.seed,
                "rho_max": self.rho_max, **asdict(self.metrics), **self.truth_columns()}

    def round_rows(self) -> list[dict]:
        keys = {"scenario": self.scenario, "strategy": self.strategy, "seed": self.seed,
                "rho_max": self.rho_max}
        truth = self.truth_columns()
        est = self.estimates or ({},) * len(self.rounds)
        return [{**keys, **asdict(r), **truth, **e} for r, e in zip(self.rounds, est)]


class InstantFleet:
    """Vehicles that do at once what the machine asks, against an in-process world.

    :meth:`run` feeds ``machine`` until the mission ends, and keeps a
    :class:`~planner.metrics.TruthSpan` per round.
    """

    def __init__(self, machine: MissionRun, world: HazardWorld,
                 on_round: Callable[[RoundTrace], None] | None = None, *,
                 step: Callable[[Any, float], list] | None = None) -> None:
        self.machine = machine
        self.step = step or machine.handle  # e.g. a JournaledMission's step
        self.on_round = on_round
        self.world = world
        self.capacity = machine.scenario.fleet.ugv_capacity
        self.truths: list[TruthSpan] = []
        self._start_hazard: np.ndarray = world.hazard
        self._uploads: dict[int, Upload] = {}
        self._removed_by: dict[str, float] = {}
        self._now = 0.0
        self.ended: MissionEnded | None = None
        sc = machine.scenario
        self._models: dict[str, PackModel | None] = {k: pack_model(sc, k) for k in ("uav", "ugv")}
        self._px4 = {"uav": sc.fleet.uav_flavor == "px4", "ugv": sc.fleet.ugv_flavor == "px4"}
        self.packs: dict[str, float] = {}  # vehicle -> percent left (a scenario's packs)

    def run(self) -> MissionEnded:
        sc = self.machine.scenario
        fleet = tuple([(f"uav{i + 1}", i + 1, "uav") for i in range(sc.fleet.uavs)]
                      + [(f"ugv{i + 1}", sc.fleet.uavs + i + 1, "ugv")
                         for i in range(sc.fleet.ugvs)])
        pending: list = [FleetFound(fleet)]
        while self.ended is None:
            if not pending:  # nothing left to say: time passes to the machine's next timer
                due = self.machine.next_timer()
                if due is None:
                    raise RuntimeError("the mission machine waits for nothing")
                self._now = max(self._now, due)
                pending.append(TimerFired())
            event = pending.pop(0)
            pending.extend(self.respond(self.step(event, self._now)))
        return self.ended

    def respond(self, actions: list) -> list:
        """The events that answer ``actions`` (tests override this to inject faults)."""
        return self._carry_out(actions)

    def _carry_out(self, actions: list) -> list:
        """The events the vehicles and the world answer ``actions`` with, in order."""
        events: list = []
        starts: list[Upload] = []
        for action in actions:
            if isinstance(action, Upload):
                self._uploads[action.flight] = action
                events.append(UploadDone(action.vehicle, action.flight, True,
                                         mission_id=action.flight,
                                         site_seqs=tuple((s, k + 1)
                                                         for k, s in enumerate(action.sites)),
                                         items=len(action.sites) + 1))
            elif isinstance(action, UploadFence):  # every vehicle holds what it is given
                events.append(FenceDone(action.vehicle, True, uploaded=not action.check))
            elif isinstance(action, Arm):
                events.append(CommandDone(action.vehicle, action.flight, Command.ARM, True))
            elif isinstance(action, Start):
                events.append(CommandDone(action.vehicle, action.flight, Command.START, True))
                starts.append(self._uploads[action.flight])
            elif isinstance(action, RoundBegins):
                self._start_hazard = self.world.hazard
                self._removed_by = {}
            elif isinstance(action, NeedTruth):
                events.append(TruthIs(action.round, action.phase,
                                      tuple(float(x) for x in self.world.hazard)))
            elif isinstance(action, NeedVerdict):
                events.append(VerdictIs(action.round, self._close_round()))
            elif isinstance(action, SignalRound):
                self.world.evolve()
                events.append(WorldStepped(action.round, True))
            elif isinstance(action, CheckPreflight):  # every one ready, at home
                pct = reported_pct(self.packs.get(action.vehicle, 100.0))
                events.append(PreflightDone(action.vehicle, True, True, 3, pct, 0.0))
            elif isinstance(action, SwapPack):  # the field team is quick here
                self.packs[action.vehicle] = 100.0
                events.append(self._battery(action.vehicle))
            elif isinstance(action, MissionEnded):
                self.ended = action
        if starts:
            events.extend(self._fly(starts))
        return events

    def _battery(self, vehicle: str) -> BatteryIs:
        """What the vehicle reports of its pack now (PX4 estimates the time left)."""
        kind = self.machine.vehicles[vehicle].kind
        model, pct = self._models[kind], self.packs.get(vehicle, 100.0)
        left = model.time_left_s(pct) if model is not None and self._px4[kind] else None
        return BatteryIs(vehicle, reported_pct(pct), None if left is None else float(int(left)))

    def _landed(self, up: Upload) -> list:
        """A sortie's end: its pack's reading (a scenario's packs), then the finish."""
        done = Progress(up.vehicle, ProgressKind.FINISHED, len(up.sites) + 1)
        model = self._models["uav" if up.phase is Phase.SENSING else "ugv"]
        if model is None or self.machine.planner is None:
            return [done]
        km = self.machine.planner.route_km(up.sites)
        pct = self.packs.get(up.vehicle, 100.0) - model.sortie_pct(km, len(up.sites))
        self.packs[up.vehicle] = pct
        return [self._battery(up.vehicle), done]

    def _fly(self, flights: list[Upload]) -> list:
        events: list = []
        if flights[0].phase is Phase.SENSING:
            for up in flights:
                for site in up.sites:
                    events.append(ReadingIn(up.vehicle, ReadingKind.HAZARD, up.flight, site,
                                            self.world.sense(site, up.round, 0)))
                events.extend(self._landed(up))
            return events
        tank = {up.vehicle: self.capacity for up in flights}
        self._removed_by = dict.fromkeys(tank, 0.0)
        by_vehicle = {up.vehicle: up for up in flights}
        routes = [(up.vehicle, up.sites, up.loads) for up in flights]
        travel = self.machine.planner.travel if self.machine.planner is not None else None
        for visit in cleaning_visit_order(self.machine.positions_km, routes,
                                          dwell_km(self.machine.scenario), travel):
            vehicle, site = visit.vehicle, visit.site
            outcome = self.world.clean(site, tank[vehicle], visit.planned)
            tank[vehicle] -= outcome.removed
            self._removed_by[vehicle] += outcome.removed
            events.append(ReadingIn(vehicle, ReadingKind.CLEANING, by_vehicle[vehicle].flight,
                                    site, 1.0 if outcome.hazard_remains else 0.0))
        for up in flights:
            events.extend(self._landed(up))
        return events

    def _close_round(self) -> bool:
        """The round's truth span; returns the stop rule (step 11: every H below h_safe)."""
        removed_by = dict(self._removed_by)
        span = TruthSpan(
            hazard_start=self._start_hazard, hazard_end=self.world.hazard,
            removed_by=removed_by, removed=sum(removed_by.values()),
            resolved=int(self.world.resolved.sum()), all_safe=self.world.all_safe())
        self.truths.append(span)
        if self.on_round is not None:  # the machine's record of this round is its last
            self.on_round(round_trace(self.machine.records[-1], span))
        return span.all_safe


@dataclass(frozen=True)
class EpisodeDetail:
    """One run with everything the report's single-run figures draw: the result, the
    site layout, the planner's record of every round and the truth around each."""

    result: EpisodeResult
    positions_km: np.ndarray
    initial_hazard: np.ndarray
    records: tuple  # planner.mission.data.RoundRecord per round
    truths: tuple[TruthSpan, ...]


def run_episode_detail(
    scenario: Scenario,
    strategy: str,
    seed: int,
    rho_max: float | None = None,
    on_round: Callable[[RoundTrace], None] | None = None,
    policy: PolicyParams | None = None,
) -> EpisodeDetail:
    """:func:`run_episode`, keeping the layout, the records and the truths (the same run:
    the same seed gives the same result). The world is drawn from ``[hazard]`` overridden
    by ``[truth]``; the machine (the planner) is given ``[hazard]`` alone."""
    params = world_params(scenario, rho_max)
    world = HazardWorld.draw(scenario.sites.count, params, seed)
    initial = world.hazard
    machine = MissionRun(scenario, world.positions_km,
                         MissionConfig(strategy=strategy, seed=seed, world=True,
                                       stop_rule="external"),
                         strategy=make_strategy(strategy, policy))
    fleet = InstantFleet(machine, world, on_round)
    ended = fleet.run()
    traces = tuple(round_trace(rec, span) for rec, span in zip(machine.records, fleet.truths))
    metrics = episode_metrics(machine.records, fleet.truths, ended.termination_round)
    truth = tuple((k, getattr(params, k), a) for k, _, a in truth_of(scenario))  # as run
    estimates = tuple(estimate_columns(rec.estimates) for rec in machine.records)
    result = EpisodeResult(scenario=scenario.name, strategy=strategy, seed=int(seed),
                           rho_max=float(params.growth_rate_max), metrics=metrics,
                           rounds=traces, truth=truth,
                           estimates=estimates if any(estimates) else ())
    return EpisodeDetail(result, np.asarray(world.positions_km, dtype=float), initial,
                         tuple(machine.records), tuple(fleet.truths))


def run_episode(
    scenario: Scenario,
    strategy: str,
    seed: int,
    rho_max: float | None = None,
    on_round: Callable[[RoundTrace], None] | None = None,
    policy: PolicyParams | None = None,
) -> EpisodeResult:
    """One run of Algorithm 2 against the simulated world (the mission machine, headless):
    of the registered strategy ``strategy``, or with ``policy``, of the model policy with
    those parameters under the name ``strategy`` (an ablation's parameter set)."""
    return run_episode_detail(scenario, strategy, seed, rho_max, on_round, policy).result
