"""``hazfleet rehearse``: the whole mission in one process -- simulated fleet, planner service, bus.

Like :mod:`planner.headless`, this module may import ``sitl_sim`` (the test in
tests/planner/test_headless.py lists the two). It starts a seeded
:class:`sitl_sim.fleet.SimFleet` on loopback UDP, opens one fleet_link link per
simulated node (each vehicle and the world component), a
:class:`~planner.bus.PlannerBus` (a free local endpoint unless told where to
listen), optionally the terminal monitor as a task, and runs a
:class:`~planner.service.PlannerService` until the simulator's truth says every
hazard is below h_safe (read in-process after each round's cleaning) or T.

The metrics are computed exactly as planner/headless.py computes them, from the
sim's truth and the planner's belief; :func:`rounds_rows` gives rounds.csv with
the headless RoundTrace's columns.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fleet_link.client import ClientConfig
from fleet_link.link import LinkConfig, MavlinkLink, open_link
from fleet_link.mission import Timeouts
from planner.bus import BusConfig, PlannerBus, free_local_endpoint
from planner.headless import RoundTrace, final_mae, routes_text
from planner.scenario import Scenario
from planner.service import (
    REHEARSAL_SPEEDUP,
    WORLD_SYSID,
    MissionOutcome,
    PlannerService,
    RoundRecord,
    ServiceConfig,
    ServiceError,
    site_positions,
)
from sitl_sim.fleet import FleetOptions, SimFleet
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


@dataclass
class RehearsalResult:
    """What a rehearsal produced (summary.json and rounds.csv, plus the raw records)."""

    summary: dict[str, Any]
    rows: list[dict[str, Any]]
    outcome: MissionOutcome
    bus_listen: tuple[str, ...]
    wall_s: float
    truths: list[tuple[Truth, Truth]] = field(default_factory=list)  # (start, end) per round


def telemetry_rates(speedup: float, real_hz: float) -> dict[str, float]:
    """FleetOptions rates (sim Hz) giving ``real_hz`` per real second, capped at the sim defaults."""
    def rate(default: float) -> float:
        return min(default, real_hz / speedup)

    return {"heartbeat_hz": rate(1.0), "position_hz": rate(10.0), "status_hz": rate(1.0),
            "mission_current_hz": rate(1.0)}


def _bus_config(scenario: Scenario, opts: RehearsalOptions) -> BusConfig:
    listen = opts.zenoh_listen or (free_local_endpoint(),)
    return BusConfig(mission=scenario.name, mode="peer", listen=tuple(listen),
                     connect=tuple(opts.zenoh_connect) if opts.zenoh_connect else None)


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
    return ServiceConfig(strategy=opts.strategy, seed=opts.seed, time_scale=opts.speedup,
                         world_sysid=WORLD_SYSID, max_rounds=opts.max_rounds, client=client)


async def rehearse(
    scenario: Scenario,
    opts: RehearsalOptions | None = None,
    *,
    on_start: Callable[[PlannerService, SimFleet, BusConfig], Any] | None = None,
) -> RehearsalResult:
    """Run one rehearsal to the end (or T) and return its summary and rounds.

    ``on_start(service, fleet, bus_config)`` (tests) is called once the fleet is
    discovered, before round 1; it may add service listeners.
    Every socket and Zenoh session is closed on return, also on error.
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
                              ugv_battery_endurance_s=BATTERY_ENDURANCE_S)
    bus_cfg = _bus_config(scenario, opts)
    links: list[MavlinkLink] = []
    monitor_task: asyncio.Task | None = None
    truths: list[tuple[Truth, Truth]] = []
    async with SimFleet(scenario, fleet_opts) as fleet:
        if not np.array_equal(fleet.world.world.positions_km, positions):
            raise ServiceError("the simulator's layout differs from the planner's")
        try:
            for info in fleet.endpoints():
                links.append(await open_link(info.connect, LinkConfig()))
            with PlannerBus(bus_cfg) as bus:
                service = PlannerService(
                    scenario, positions, links, cfg, bus=bus,
                    is_finished=lambda _rec: fleet.truth().all_safe,
                    truth=lambda: fleet.truth().hazard,
                )
                try:
                    await service.discover()
                    start_truth: list[Truth] = []

                    def on_event(kind: str, info: dict[str, Any]) -> None:
                        if kind == "round_started":
                            start_truth.append(fleet.truth())
                        elif kind == "round_closed":
                            truths.append((start_truth[-1], fleet.truth()))

                    service.add_listener(on_event)
                    if opts.monitor == "tui":
                        monitor_task = asyncio.get_running_loop().create_task(
                            _monitor(bus_cfg))
                    if on_start is not None:
                        on_start(service, fleet, bus_cfg)
                    outcome = await service.run()
                    # a put is queued, not delivered, when it returns: give subscribers
                    # the mission's last messages before the session (and its token) go
                    await asyncio.sleep(BUS_LINGER_S)
                finally:
                    if monitor_task is not None:
                        await asyncio.sleep(0.3)  # let the dashboard show the end
                        monitor_task.cancel()
                        with contextlib.suppress(asyncio.CancelledError, Exception):
                            await monitor_task
                    service.close()
        finally:
            for link in links:
                await link.close()
    summary = summarise(scenario, opts, outcome, truths)
    rows = rounds_rows(scenario, opts, outcome, truths,
                       {name: slot.role.sysid for name, slot in service.slots.items()})
    wall = time.monotonic() - wall0
    summary["wall_seconds"] = round(wall, 3)
    log.info("rehearsal done in %.1f s: %s", wall, summary)
    return RehearsalResult(summary, rows, outcome, tuple(bus_cfg.listen), wall, truths)


async def _monitor(bus_cfg: BusConfig) -> None:
    from planner.monitor import run_monitor

    client = BusConfig(mission=bus_cfg.mission, mode="client", connect=bus_cfg.listen)
    await run_monitor(client)


def summarise(scenario: Scenario, opts: RehearsalOptions, outcome: MissionOutcome,
              truths: Sequence[tuple[Truth, Truth]]) -> dict[str, Any]:
    """summary.json: the headless engine's metrics (from truth and belief) plus the link counters."""
    t_end = outcome.termination_round
    end = truths[-1][1]
    last = outcome.rounds[-1]
    cumulative = float(sum(float(start.hazard.sum()) for start, _ in truths))
    mu_final = _final_mae_belief(last)
    c = outcome.counters
    return {
        "scenario": scenario.name, "strategy": opts.strategy, "seed": opts.seed,
        "speedup": opts.speedup, "loss": opts.loss,
        "termination_round": t_end,
        "cleared": bool(end.all_safe),
        "cumulative_hazard": cumulative,
        "cleaning_rate": float(end.removed_total) / t_end,
        "final_mae": final_mae(mu_final, end.hazard),
        "final_mae_before_cleaning": final_mae(last.mu_before_reports, end.hazard),
        "rounds": len(outcome.rounds),
        "retries": c["retries"],
        "readings_received": c["readings_received"],
        "readings_lost": c["readings_lost"],
        "readings_unobserved": c["readings_unobserved"],
        "readings_dropped": c["readings_dropped"],
        "reports_received": c["reports_received"],
        "reports_lost": c["reports_lost"],
        "vehicles_lost": c["vehicles_lost"],
        "vehicles_returned": c["vehicles_returned"],
        "vehicles_timed_out": c["vehicles_timed_out"],
        "vehicles_aborted": c["vehicles_aborted"],
        "upload_failures": c["upload_failures"],
        "start_failures": c["start_failures"],
    }


def _final_mae_belief(record: RoundRecord) -> np.ndarray:
    from planner.service import final_mae_belief

    return final_mae_belief(record.mu_before_reports, record.mu_after, record.reports)


def rounds_rows(scenario: Scenario, opts: RehearsalOptions, outcome: MissionOutcome,
                truths: Sequence[tuple[Truth, Truth]],
                sysids: dict[str, int]) -> list[dict[str, Any]]:
    """rounds.csv rows: the run's keys plus the columns of planner.headless.RoundTrace."""
    keys = {"scenario": scenario.name, "strategy": opts.strategy, "seed": opts.seed,
            "rho_max": float(scenario.hazard.growth_rate_max)}
    rows = []
    for rec, (start, end) in zip(outcome.rounds, truths):
        sensed = {r.site for r in rec.readings}
        visited = sensed | {s for r in rec.cleaning_plan.routes for s in r.sites}
        removed_total = float(end.removed_total - start.removed_total)
        removed_by = {
            r.vehicle: float(end.removed_by_vehicle.get(sysids.get(r.vehicle, -1), 0.0)
                             - start.removed_by_vehicle.get(sysids.get(r.vehicle, -1), 0.0))
            for r in rec.cleaning_plan.routes}
        trace = RoundTrace(
            round=rec.round, hazard_start=float(start.hazard.sum()),
            remaining_hazard=float(end.hazard.sum()),
            mean_remaining_hazard=float(end.hazard.mean()),
            mae=final_mae(rec.mu_after, end.hazard),
            mean_variance=rec.mean_variance,
            sites_sensed=len(sensed),
            sensing_ratio=len(sensed) / len(visited) if visited else 0.0,
            removed=removed_total,
            removed_per_ugv=";".join(repr(removed_by[v]) for v in removed_by),
            sites_resolved=int(end.resolved.sum()),
            sensing_objective=rec.sensing_plan.objective,
            sensing_feasible=rec.sensing_plan.feasible,
            cleaning_objective=rec.cleaning_plan.objective,
            cleaning_feasible=rec.cleaning_plan.feasible,
            sensing_routes=routes_text(rec.sensing_plan),
            cleaning_routes=routes_text(rec.cleaning_plan),
        )
        rows.append({**keys, **asdict(trace)})
    return rows


def write_outputs(result: RehearsalResult, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``summary.json`` and ``rounds.csv`` into ``out_dir`` (created)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(result.summary, indent=2) + "\n", encoding="utf-8")
    rounds_path = out / "rounds.csv"
    buf = io.StringIO()
    if result.rows:
        writer = csv.DictWriter(buf, fieldnames=list(result.rows[0]))
        writer.writeheader()
        writer.writerows(result.rows)
    rounds_path.write_text(buf.getvalue(), encoding="utf-8")
    return summary_path, rounds_path
