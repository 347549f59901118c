"""One run as the single-run figures draw it (:class:`RunView`), from one of three sources:

- an experiment's run: :func:`run_view_from_experiment` runs it again from the scenario
  (and a parameter set's policy parameters) kept in ``DIR/runs/<key>.json``
  (:func:`planner.experiment.headless.run_episode_detail` is deterministic: the same
  seed gives the same run, which is checked against the stored termination round);
- a mission journal (``hazfleet run`` / ``rehearse`` write ``journal.sqlite``):
  :func:`run_view_from_journal` restores the machine from it
  (:func:`planner.mission.replay.restore`); the layout and the beliefs are the
  planner's, the truth is not in a journal;
- a rehearsal's or mission's ``rounds.csv`` alone: :func:`run_view_from_rounds_csv`; its
  routes are in the file, the layout comes from the scenario file and seed
  (:func:`planner.service.config.site_positions`, the simulator's draw too), and a
  journal beside the file is used when there is one.

The site layout is in km east/north of home, drawn through
:class:`hazmodel.projection.AreaProjection`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np

from hazmodel.ground import Network
from hazmodel.ground_files import scenario_ground, scenario_network
from hazmodel.scenario import Scenario
from planner.errors import PlannerError
from planner.report.data import (
    Experiment,
    ReportError,
    RunRow,
    parse_number,
    parse_routes,
    read_rounds_csv,
)
from planner.strategies.model import PolicyParams

__all__ = ["RunView", "RoundView", "run_view_from_experiment", "run_view_from_journal",
           "run_view_from_rounds_csv", "stored_run"]

@dataclass(frozen=True)
class RoundView:
    """One round on the map."""

    round: int
    sensing_routes: dict[str, list[int]]
    cleaning_routes: dict[str, list[int]]
    hazard: np.ndarray | None  # per site at the round's start (true or believed), or None


@dataclass
class RunView:
    """One run as the single-run figures draw it."""

    label: str  # "scenario2 bucb seed 0"
    half_width_km: float
    positions_km: np.ndarray | None  # (n, 2), or None when the layout is unknown
    rounds: list[RoundView]
    traces: list[dict]  # rounds.csv-like rows, round 1 first
    initial_hazard: np.ndarray | None = None
    initial_is_truth: bool = False  # the initial hazard: the truth (else the first belief)
    hazard_is_truth: bool = False  # the rounds' hazards: the truth (else the planner's belief)
    true_hazard_by_round: list[np.ndarray] | None = None  # at each round's start, if known
    note: str = ""
    # the team's ground (hazmodel.ground): its outlines (boundary, zones, rally) and the
    # paths routes fly around the zones; the sites' names from the team's file
    ground: dict | None = None
    network: Network | None = None
    names: tuple[str, ...] = ()
    home: tuple[float, float, float] | None = None  # lat, lon, alt (None: not known)
    # the maps' basemap (planner.report.basemap.BasemapTile), when --tiles gave one
    basemap: list = field(default_factory=list)

    def route_points(self, sites: Sequence[int]) -> list[tuple[float, float]]:
        """A route as flown (km): from the depot through each leg's detour corners (on the
        team's ground) and its sites back to the depot."""
        assert self.positions_km is not None
        pos = self.positions_km
        legs = self.network.route_corners(tuple(sites)) if self.network is not None else None
        points: list[tuple[float, float]] = [(0.0, 0.0)]
        ends = [tuple(pos[s]) for s in sites if 0 <= s < len(pos)] + [(0.0, 0.0)]
        for k, end in enumerate(ends):
            if legs is not None and k < len(legs):
                points.extend(legs[k])
            points.append((float(end[0]), float(end[1])))
        return points

    @property
    def n_rounds(self) -> int:
        return len(self.rounds) or len(self.traces)

    def visit_counts(self, phase: str) -> np.ndarray | None:
        """Visits per site over the whole run by the phase's vehicles."""
        if self.positions_km is None:
            return None
        counts = np.zeros(len(self.positions_km), dtype=int)
        for rv in self.rounds:
            routes = rv.sensing_routes if phase == "sensing" else rv.cleaning_routes
            for sites in routes.values():
                for s in sites:
                    if 0 <= s < len(counts):
                        counts[s] += 1
        return counts


def _rounds_from_traces(traces: Sequence[dict]) -> list[RoundView]:
    return [RoundView(int(parse_number(t.get("round"), i + 1)), parse_routes(t.get("sensing_routes")),
                      parse_routes(t.get("cleaning_routes")), None)
            for i, t in enumerate(traces)]


def stored_run(folder: Path, key: str) -> tuple[Scenario, PolicyParams | None]:
    """The scenario an experiment's run was run with (``DIR/runs/<key>.json``), and the
    model policy's parameters when it ran a parameter set (an ablation's; else None)."""
    path = Path(folder) / "runs" / f"{key}.json"
    try:
        body = json.loads(path.read_text(encoding="utf-8"))
        policy = body.get("policy")
        return (Scenario.model_validate(body["scenario"]),
                None if policy is None else PolicyParams.from_dict(policy))
    except FileNotFoundError:
        raise ReportError(f"{path}: no stored run (the runs/ folder of the experiment is "
                          "needed to draw one run's maps)") from None
    except Exception as error:  # JSON, KeyError, pydantic: a stored run we cannot read
        raise ReportError(f"{path}: unreadable stored run: {str(error).splitlines()[0]}") \
            from None


def _stored_key(folder: Path, run: RunRow) -> str:
    """The key the run was stored under: rho_max as given or the scenario's default, with
    or without a scale (only a score-scale sweep names it)."""
    rho_names = [repr(float(run.rho_max)), "default"]
    scales = [f"__scale-{float(run.scale)!r}", ""]
    # a truth sweep names its values (the CSV writes them as the key does); a file's own
    # [truth] is not in the key, so with both the key names some of the run's truth
    named = [f"{k}-{w}" for k, w, _ in run.truth]
    truths = ["__truth-" + "-".join(sub) for n in range(len(named), 0, -1)
              for sub in combinations(named, n)] + [""]
    for truth in truths:
        for rho in rho_names:
            for scale in scales:
                key = f"{run.scenario}__{run.strategy}{truth}__rho-{rho}{scale}__seed{run.seed}"
                if (Path(folder) / "runs" / f"{key}.json").is_file():
                    return key
    return f"{run.scenario}__{run.strategy}{truths[0]}__rho-default__seed{run.seed}"


def run_view_from_experiment(exp: Experiment, run: RunRow) -> RunView:
    """One experiment run, run again headless from its stored scenario (deterministic)."""
    from planner.experiment.headless import run_episode_detail

    key = _stored_key(exp.folder, run)
    scenario, policy = stored_run(exp.folder, key)
    rho = None if key.split("__rho-")[1].startswith("default") else run.rho_max
    detail = run_episode_detail(scenario, run.strategy, run.seed, rho, policy=policy)
    again = detail.result.metrics.termination_round
    note = ""
    if again != run.termination_round:
        note = (f"run again, this run ended in round {again}, not {run.termination_round} as "
                "stored: the code changed since the experiment")
    rounds = []
    for rec, span in zip(detail.records, detail.truths):
        rounds.append(RoundView(
            rec.round, {r.vehicle: list(r.sites) for r in rec.sensing_plan.routes},
            {r.vehicle: list(r.sites) for r in rec.cleaning_plan.routes},
            np.asarray(span.hazard_start, dtype=float)))
    traces = [dict(row) for row in detail.result.round_rows()]
    return RunView(
        label=f"{run.scenario} {run.strategy} seed {run.seed}",
        half_width_km=scenario.sites.half_width_km, positions_km=detail.positions_km,
        rounds=rounds, traces=traces, initial_hazard=np.asarray(detail.initial_hazard),
        initial_is_truth=True, hazard_is_truth=True,
        true_hazard_by_round=[np.asarray(s.hazard_start, dtype=float) for s in detail.truths],
        note=note, **_ground_of(scenario, detail.positions_km))


def run_view_from_journal(path: str | Path, traces: Sequence[dict] | None = None) -> RunView:
    """One mission from its journal: the planner's layout, routes and beliefs (the belief
    before each round colours its map; a journal holds no truth)."""
    from planner.mission.replay import restore

    restored = restore(path)
    machine, meta = restored.machine, restored.meta
    scenario = machine.scenario
    positions = np.asarray(meta["positions_km"], dtype=float)
    config = meta.get("config", {})
    n = len(positions)
    prior = np.full(n, float(scenario.belief.prior_mean))
    rounds = []
    before = prior
    for rec in machine.records:
        rounds.append(RoundView(rec.round,
                                {r.vehicle: list(r.sites) for r in rec.sensing_plan.routes},
                                {r.vehicle: list(r.sites) for r in rec.cleaning_plan.routes},
                                before))
        before = np.asarray(rec.mu_after, dtype=float)
    world = Scenario.model_validate(meta["scenario"])  # with the world's [truth], if any
    if traces is None:
        from planner.metrics import belief_row, truth_columns, truth_of

        told = truth_columns(truth_of(world))  # the world's [truth] beside the planner's
        traces = [{**belief_row(rec), **told} for rec in machine.records]
    strategy = config.get("strategy", "?")
    seed = config.get("seed", "?")
    initial = simulated_initial_hazard(world, seed, positions) \
        if meta.get("command") == "rehearse" else None
    truth = initial is not None
    if truth:
        note = ("from the rehearsal's journal: the route maps show the planner's beliefs (a "
                "journal holds no truth); the initial map is the simulator's seeded draw")
    else:
        initial = (np.asarray(machine.records[0].mu_after, dtype=float) if machine.records
                   else None)
        note = ("from the mission journal: hazards are the planner's beliefs (a journal holds "
                "no truth); the initial map is the belief after round 1's readings")
    return RunView(
        label=f"{scenario.name} {strategy} seed {seed} ({meta.get('command', 'mission')})",
        half_width_km=scenario.sites.half_width_km, positions_km=positions, rounds=rounds,
        traces=list(traces), initial_hazard=initial, initial_is_truth=truth,
        hazard_is_truth=False, note=note, **_ground_of(scenario, positions))


def _ground_of(scenario: Scenario, positions: np.ndarray) -> dict:
    """The RunView fields of a scenario's home and own ground (none without one)."""
    names = scenario.site_names()
    home = (scenario.home.lat, scenario.home.lon, scenario.home.alt)
    ground = scenario_ground(scenario)
    if ground is None:
        return {"names": names if any(names) else (), "home": home}
    return {"ground": ground.outlines(), "network": scenario_network(scenario, positions),
            "names": names if any(names) else (), "home": home}


def simulated_initial_hazard(scenario: Scenario, seed, positions_km: np.ndarray):
    """The simulator's initial hazards of a seeded run, ``H_i(0) ~ U(0, initial_max)``: the
    layout stream's draw after the positions (:mod:`hazmodel.layout`, as
    ``sitl_sim.world.draw_layout`` draws them); None when the layout is not that seed's."""
    from hazmodel.layout import draw_positions, layout_generator, scenario_positions

    try:
        rng = layout_generator(int(seed))
    except (TypeError, ValueError):
        return None
    n = len(positions_km)
    drawn = draw_positions(rng, n, scenario.sites.half_width_km)
    if scenario.sites.points:  # the team's sites: the square's draw is set aside
        drawn = scenario_positions(scenario, int(seed))
    if not np.array_equal(drawn, np.asarray(positions_km, dtype=float)):
        return None
    return rng.uniform(0.0, scenario.world_hazard.initial_max, size=n)  # the world's


def run_view_from_rounds_csv(path: str | Path, scenario: Scenario | None = None,
                             seed: int | None = None) -> RunView:
    """One run from a rehearsal's or mission's rounds.csv (a journal beside it is used when
    there is one; else the layout needs the scenario, and the seed from the file or
    ``seed``)."""
    path = Path(path)
    traces = read_rounds_csv(path)
    if not traces:
        raise ReportError(f"{path}: no rounds")
    journal = path.with_name("journal.sqlite")
    if journal.is_file():
        try:
            view = run_view_from_journal(journal, traces)
            view.note = (f"layout, routes and beliefs from {journal.name}, per-round metrics "
                         f"from {path.name}; {view.note}")
            return view
        except PlannerError:
            pass  # an unreadable journal: the file alone still draws the curves
    first = traces[0]
    name = first.get("scenario") or (scenario.name if scenario else path.parent.name)
    strategy = first.get("strategy", "")
    if seed is None and first.get("seed") not in (None, ""):
        seed = int(first["seed"])
    summary = path.with_name("summary.json")
    if (seed is None or not strategy) and summary.is_file():
        try:
            body = json.loads(summary.read_text(encoding="utf-8"))
            seed = int(body["seed"]) if seed is None and "seed" in body else seed
            strategy = strategy or str(body.get("strategy", ""))
        except (ValueError, KeyError, TypeError):
            pass
    positions = None
    half_width = scenario.sites.half_width_km if scenario else 0.5
    note = ""
    if scenario is not None and seed is not None:
        from planner.service.config import site_positions

        positions = site_positions(scenario, seed)
    else:
        note = ("no journal beside rounds.csv and no --scenario: the layout is unknown, the "
                "maps are not drawn")
    return RunView(label=f"{name} {strategy} seed {seed if seed is not None else '?'}".strip(),
                   half_width_km=half_width, positions_km=positions,
                   rounds=_rounds_from_traces(traces), traces=traces, note=note)
