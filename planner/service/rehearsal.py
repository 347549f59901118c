"""``hazfleet rehearse``: the whole mission in one process -- simulated fleet, planner service, bus.

Like :mod:`planner.experiment.headless`, this module may import ``sitl_sim`` (tests/test_package_graph.py
lists the two). It starts a seeded
:class:`sitl_sim.fleet.SimFleet` on loopback UDP and, with
:func:`planner.service.wiring.open_mission` (as ``hazfleet run`` does), one fleet_link
link per simulated node (each vehicle and the world component), the bus (a free
local endpoint unless told where to listen) and the
:class:`~planner.service.shell.PlannerService`; optionally the terminal monitor as a
task; and runs the service until the simulator's truth says every hazard is below
h_safe (read in-process after each round's cleaning) or T.

The service drives the same :class:`~planner.mission.machine.MissionRun` the headless
engine drives; the metrics come from the one module both use
(:mod:`planner.metrics`), fed with the sim's truth around each round.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fleet_link.client import ClientConfig
from fleet_link.link import MavlinkLink
from fleet_link.mission.items import Timeouts
from fleet_link.signing import KINDS, SigningConfig
from hazmodel.scenario import Scenario
from planner.bus.auth import LOCAL_VIEWER, BusAuth
from planner.bus.config import BusConfig
from planner.bus.endpoints import free_local_endpoint
from planner.bus.tls import BusTls
from planner.metrics import (
    TruthSpan,
    episode_metrics,
    estimate_columns,
    name_columns,
    round_trace,
    truth_columns,
    truth_of,
)
from planner.mission.data import MissionConfig, RoundRecord
from planner.mission.replay import mission_meta
from planner.service.config import (
    REHEARSAL_SPEEDUP,
    WORLD_SYSID,
    MissionOutcome,
    ServiceConfig,
    ServiceError,
    site_positions,
)
from planner.service.shell import PlannerService
from planner.service.wiring import (
    JournalSpec,
    chain_key,
    link_signing_summary,
    open_mission,
    run_until_stopped,
    write_mission_files,
)
from sitl_sim.config import VehicleFaults
from sitl_sim.fleet import FleetOptions, SimFleet, telemetry_rates
from sitl_sim.truth import Truth

log = logging.getLogger(__name__)

DEFAULT_SPEEDUP = REHEARSAL_SPEEDUP

#: sim seconds a simulated pack lasts in a rehearsal (the rehearsal never tests endurance)
BATTERY_ENDURANCE_S = 1e7

#: how long the bus stays open after the mission's last message
BUS_LINGER_S = 0.3

SUMMARY_FIELDS = ("termination_round", "cleared", "cumulative_hazard", "cleaning_rate",
                  "final_mae")


@dataclass(frozen=True)
class RehearsalOptions:
    """One rehearsal.

    ``loss``: per-datagram loss on every link (vehicles and world), both ways.
    ``telemetry_hz``: the simulated vehicles' periodic telemetry (heartbeat,
    position, status, mission current) in *real* Hz, at most the sim's defaults in
    sim time: at a high speedup the sim's 1 Hz heartbeats become hundreds per
    real second and parsing them is what costs CPU (and, at 1000x, drops datagrams).
    ``zenoh_listen``/``zenoh_connect``: the planner bus's endpoints (default: a
    free loopback port). ``monitor``: ``"tui"`` runs the terminal dashboard.
    ``zenoh_auth``/``zenoh_tls``/``zenoh_insecure``: the bus's users, TLS files and
    consent to an open non-loopback bus (:class:`~planner.bus.config.BusConfig`); with users,
    the dashboard joins as an extra viewer whose random password never leaves the process.
    ``signing``: one MAVLink 2 signing key for the simulated fleet and the planner's
    links (a :class:`~fleet_link.signing.SigningConfig`); the summary then has the
    links' signing counters under ``"signing"``. ``preflight``: check every vehicle
    before round 1 (``--skip-preflight``: False). ``vehicle_faults``: the simulated
    vehicles' faults by sysid (:class:`sitl_sim.config.VehicleFaults`).
    """

    seed: int = 0
    strategy: str = "bucb"
    speedup: float = DEFAULT_SPEEDUP
    loss: float = 0.0
    monitor: Literal["tui", "none"] = "none"
    zenoh_listen: tuple[str, ...] | None = None
    zenoh_connect: tuple[str, ...] | None = None
    telemetry_hz: float = 5.0
    max_rounds: int | None = None
    service: ServiceConfig | None = None
    journal: str | Path | None = None
    journal_sync: str = "normal"  # a rehearsal survives a killed process, not a power loss
    zenoh_auth: BusAuth | None = None
    zenoh_tls: BusTls | None = None
    zenoh_insecure: bool = False
    signing: SigningConfig | None = None
    preflight: bool = True
    vehicle_faults: Mapping[int, VehicleFaults] = field(default_factory=dict)


@dataclass
class RehearsalResult:
    """What a rehearsal produced (summary.json and rounds.csv, plus the raw records)."""

    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    outcome: MissionOutcome
    bus_listen: tuple[str, ...]
    wall_s: float
    truths: list[TruthSpan] = field(default_factory=list)  # the truth around each round


def _bus_config(scenario: Scenario, opts: RehearsalOptions) -> BusConfig:
    listen = opts.zenoh_listen or (free_local_endpoint(),)
    auth = opts.zenoh_auth
    if auth is not None and opts.monitor == "tui":
        auth = auth.with_local_viewer()
    return BusConfig(mission=scenario.name, mode="peer", listen=tuple(listen),
                     connect=tuple(opts.zenoh_connect) if opts.zenoh_connect else None,
                     auth=auth, credentials=auth.identity if auth is not None else None,
                     tls=opts.zenoh_tls, insecure=opts.zenoh_insecure)


def service_config(opts: RehearsalOptions) -> ServiceConfig:
    """The service settings of a rehearsal (the SITL speedup is the time scale)."""
    if opts.service is not None:
        return opts.service
    # mission transfers and commands run in real (link) time against the sim: the
    # protocol's own timeouts stay at the spec's; only flights are scaled
    # the simulated vehicles answer within milliseconds on loopback: shorter
    # resend timers than the spec's 1.5 s keep a lossy rehearsal quick (ArduPilot's
    # own re-request is 1 s, so a 0.6 s silent window still lets it retry)
    client = ClientConfig(mission=Timeouts(message=0.6, item=0.15), command_timeout=0.3,
                          command_retries=6, confirm_busy_wait=1.0)
    return ServiceConfig(mission=MissionConfig(strategy=opts.strategy, seed=opts.seed,
                                               time_scale=opts.speedup,
                                               max_rounds=opts.max_rounds,
                                               preflight=opts.preflight),
                         world_sysid=WORLD_SYSID, client=client)


async def rehearse(
    scenario: Scenario,
    opts: RehearsalOptions | None = None,
    *,
    on_start: Callable[[PlannerService, SimFleet, BusConfig], Any] | None = None,
    stop: asyncio.Event | None = None,
) -> RehearsalResult:
    """Run one rehearsal to the end (or T, or until ``stop`` is set) and return its
    summary and rounds.

    ``on_start(service, fleet, bus_config)`` (tests) is called once the fleet is
    discovered, before round 1; it may add service listeners. With
    ``opts.journal`` every event and action goes to that SQLite journal.
    Every socket, task and Zenoh session is closed on return, also on error.
    """
    opts = opts or RehearsalOptions()
    cfg = service_config(opts)
    wall0 = time.monotonic()
    positions = site_positions(scenario, opts.seed)
    fleet_opts = FleetOptions(seed=opts.seed, speedup=opts.speedup, loss=opts.loss,
                              world_link_faults=opts.loss > 0,
                              **telemetry_rates(opts.speedup, opts.telemetry_hz),
                              # packs that last a whole round at any speedup (the sim also
                              # swaps packs at home between sorties, as a field team would)
                              uav_battery_endurance_s=BATTERY_ENDURANCE_S,
                              ugv_battery_endurance_s=BATTERY_ENDURANCE_S,
                              signing=opts.signing, vehicle_faults=opts.vehicle_faults)
    bus_cfg = _bus_config(scenario, opts)
    monitor_task: asyncio.Task | None = None
    spans: list[TruthSpan] = []
    journal = None
    if opts.journal is not None:
        meta = mission_meta(scenario, positions, cfg.mission_config(stop_rule="external"),
                            command="rehearse", speedup=opts.speedup, loss=opts.loss)
        journal = JournalSpec(Path(opts.journal), meta, opts.journal_sync,
                              " ".join(sys.argv[1:]), chain_key(opts.signing))
    async with SimFleet(scenario, fleet_opts) as fleet:
        if not np.array_equal(fleet.world.world.positions_km, positions):
            raise ServiceError("the simulator's layout differs from the planner's")
        async with open_mission(scenario, positions, [info.connect for info in fleet.endpoints()],
                                cfg, bus_cfg, journal=journal, signing=opts.signing,
                                truth=lambda: fleet.truth().hazard,
                                verdict=lambda: fleet.truth().all_safe) as service:
            try:
                roles = await service.discover()
                sysids = {r.name: r.sysid for r in roles}
                start_truth: list[Truth] = []

                def on_event(kind: str, info: dict[str, Any]) -> None:
                    if kind == "round_started":
                        start_truth.append(fleet.truth())
                    elif kind == "verdict":  # every report is in: the round's end
                        spans.append(truth_span(start_truth[-1], fleet.truth(), sysids,
                                                service.records[-1]))

                service.add_listener(on_event)
                if opts.monitor == "tui":
                    monitor_task = asyncio.get_running_loop().create_task(_monitor(bus_cfg))
                if on_start is not None:
                    on_start(service, fleet, bus_cfg)
                outcome = await run_until_stopped(service, stop)
                # a put is queued, not delivered, when it returns: give subscribers
                # the mission's last messages before the session (and its token) go
                await asyncio.sleep(BUS_LINGER_S)
            finally:
                if monitor_task is not None:
                    await asyncio.sleep(0.3)  # let the dashboard show the end
                    monitor_task.cancel()
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await monitor_task
    summary = summarise(scenario, opts, outcome, spans)
    if opts.signing is not None:
        summary["signing"] = signing_summary(service.links, fleet)
    rows = rounds_rows(scenario, opts, outcome, spans)
    wall = time.monotonic() - wall0
    summary["wall_seconds"] = round(wall, 3)
    log.info("rehearsal done in %.1f s: %s", wall, summary)
    return RehearsalResult(summary, rows, outcome, tuple(bus_cfg.listen), wall, spans)


def signing_summary(links: Sequence[MavlinkLink], fleet: SimFleet) -> dict[str, Any]:
    """The planner links' signing counters (totals, and ``by_peer``:
    :func:`~planner.service.wiring.link_signing_summary`) and, under ``"sim"``, each
    simulated node's (``"SYSID"`` keys)."""
    body = link_signing_summary(links)
    body["sim"] = {str(info.sysid): {k: getattr(fleet.counters(info.sysid), k) for k in KINDS}
                   for info in fleet.endpoints()}
    return body


def truth_span(start: Truth, end: Truth, sysids: dict[str, int], record: RoundRecord) -> TruthSpan:
    """The sim's truth around one round, with each plan UGV's removal by role name."""
    removed_by = {
        r.vehicle: float(end.removed_by_vehicle.get(sysids.get(r.vehicle, -1), 0.0)
                         - start.removed_by_vehicle.get(sysids.get(r.vehicle, -1), 0.0))
        for r in record.cleaning_plan.routes}
    return TruthSpan(hazard_start=start.hazard, hazard_end=end.hazard, removed_by=removed_by,
                     removed=float(end.removed_total - start.removed_total),
                     resolved=int(end.resolved.sum()), all_safe=bool(end.all_safe))


async def _monitor(bus_cfg: BusConfig) -> None:
    from planner.monitor.terminal import run_monitor

    viewer = bus_cfg.auth.credentials_of(LOCAL_VIEWER) if bus_cfg.auth is not None else None
    client = BusConfig(mission=bus_cfg.mission, mode="client", connect=bus_cfg.listen,
                       credentials=viewer, tls=bus_cfg.tls)
    await run_monitor(client)


def summarise(scenario: Scenario, opts: RehearsalOptions, outcome: MissionOutcome,
              spans: Sequence[TruthSpan]) -> dict[str, Any]:
    """summary.json: the headless engine's metrics (:mod:`planner.metrics`) plus the link
    counters; an interrupted rehearsal says where it stopped."""
    head: dict[str, Any] = {"scenario": scenario.name, "strategy": opts.strategy,
                            "seed": opts.seed, "speedup": opts.speedup, "loss": opts.loss}
    n = min(len(outcome.rounds), len(spans))
    if n:
        t_end = outcome.termination_round if outcome.ended is not None else n
        metrics = asdict(episode_metrics(outcome.rounds[:n], spans[:n], t_end))
    else:
        metrics = {"termination_round": 0, "cleared": False}
    body = {**head, **metrics, "rounds": len(outcome.rounds), **outcome.counters,
            **truth_columns(truth_of(scenario))}
    if outcome.ended is None:
        body["interrupted"] = True
        body["stopped_in"] = outcome.stopped_in
    return body


def rounds_rows(scenario: Scenario, opts: RehearsalOptions, outcome: MissionOutcome,
                spans: Sequence[TruthSpan]) -> list[dict[str, Any]]:
    """rounds.csv rows: the run's keys plus the columns of :class:`planner.metrics.RoundTrace`
    (and, with the team's named sites, the routes by name)."""
    keys = {"scenario": scenario.name, "strategy": opts.strategy, "seed": opts.seed,
            "rho_max": float(scenario.world_hazard.growth_rate_max)}  # the world's
    truth = truth_columns(truth_of(scenario))  # the world's [truth] beside the planner's
    rows = [{**keys, **asdict(round_trace(rec, span)), **truth,
             **estimate_columns(rec.estimates)}  # a learning strategy's estimates
            for rec, span in zip(outcome.rounds, spans)]
    names = scenario.site_names()
    return [{**row, **name_columns(row, names)} for row in rows] if any(names) else rows


def write_outputs(result: RehearsalResult, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``summary.json`` and ``rounds.csv`` into ``out_dir`` (created)."""
    return write_mission_files(out_dir, result.summary, result.rows)
