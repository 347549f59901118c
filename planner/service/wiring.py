"""One mission's parts, wired once for ``hazfleet run`` and ``hazfleet rehearse``.

:func:`open_mission` opens the journal (a new one, or the resumed one appended to),
one fleet_link link per connection string (signed when a key is given), the fleet
facade over them (:class:`fleet_link.fleet.facade.Fleet`, with the scenario's home,
sites and route settings), the Zenoh bus and the
:class:`~planner.service.shell.PlannerService`, and closes them all on the way out,
also on error. :func:`run_until_stopped` runs the service until it ends or a stop
(Ctrl-C, SIGTERM) is asked for; :func:`write_mission_files` writes summary.json and
rounds.csv; :func:`link_signing_summary` the links' signing counters.
"""

from __future__ import annotations

import asyncio
import contextlib
import csv
import io
import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from fleet_link.endpoint import LinkConfig
from fleet_link.fleet.facade import Fleet
from fleet_link.geo import GeoPoint, Site, sites_from_local_km
from fleet_link.link import MavlinkLink, open_link
from fleet_link.routes import RouteConfig
from fleet_link.signing import KINDS, SigningConfig
from hazmodel.scenario import Scenario
from planner.bus.config import BusConfig
from planner.bus.planner_side import PlannerBus
from planner.mission.chain import ChainKey
from planner.mission.journal import Journal
from planner.mission.machine import MissionRun
from planner.service.config import MissionOutcome, ServiceConfig
from planner.service.shell import PlannerService

__all__ = ["JournalSpec", "chain_key", "open_mission", "mission_fleet", "unless_stopped",
           "run_until_stopped", "write_mission_files", "link_signing_summary"]

T = TypeVar("T")


@dataclass(frozen=True)
class JournalSpec:
    """The mission's journal: a new one at ``path`` with ``meta``, or (``meta`` None) the
    resumed one at ``path``, appended to. ``argv`` is the command line it records; ``key``
    the chain's key (None: SHA-256)."""

    path: Path
    meta: Mapping[str, Any] | None
    sync: str = "full"
    argv: str = ""
    key: ChainKey | None = None  # the signing key's: the rows' chain is an HMAC under it

    def open(self) -> Journal:
        if self.meta is None:
            return Journal.append_to(self.path, argv=self.argv, started_at=time.time(),
                                     sync=self.sync, key=self.key)
        return Journal.create(self.path, self.meta, argv=self.argv, started_at=time.time(),
                              sync=self.sync, key=self.key)


def chain_key(signing: SigningConfig | None) -> ChainKey | None:
    """The journal's chain key for a mission signed with ``signing`` (None: unsigned, the
    chain is SHA-256)."""
    return None if signing is None else ChainKey(signing.key, signing.fingerprint)


def mission_fleet(scenario: Scenario, positions_km: np.ndarray, links: Sequence[MavlinkLink],
                  config: ServiceConfig) -> Fleet:
    """The fleet facade over ``links`` for this mission: its home, its sites (km east and
    north of the depot, made geodetic around it), its route settings and the service's
    client timeouts, concurrency and world component."""
    home = GeoPoint(scenario.home.lat, scenario.home.lon, scenario.home.alt)
    positions = np.asarray(positions_km, dtype=float)
    sites = sites_from_local_km(
        {i: (float(e), float(n)) for i, (e, n) in enumerate(positions)}, home)
    if scenario.sites.points:  # the team's own sites: exactly where their file puts them
        sites = {i: Site(i, GeoPoint(p.lat, p.lon, home.alt))
                 for i, p in enumerate(scenario.sites.points)}
    fl = scenario.fleet
    route = RouteConfig(survey_alt_m=fl.survey_altitude_m, sensing_dwell_s=fl.sensing_dwell_s,
                        cleaning_dwell_s=fl.cleaning_dwell_s)
    return Fleet(links, home=home, sites=sites, route=route, client=config.client,
                 max_concurrency=config.max_concurrency, world_sysid=config.world_sysid)


@contextlib.asynccontextmanager
async def open_mission(
    scenario: Scenario, positions_km: np.ndarray, connect: Sequence[str],
    config: ServiceConfig, bus: BusConfig, *, journal: JournalSpec | None = None,
    machine: MissionRun | None = None, signing: SigningConfig | None = None,
    truth: Callable[[], np.ndarray] | None = None, verdict: Callable[[], bool] | None = None,
) -> AsyncIterator[PlannerService]:
    """``async with open_mission(...) as service:`` -- the journal (if any), the links to
    ``connect``, the fleet, the bus and the service (``machine``: a resumed one;
    ``truth``/``verdict``: a rehearsal's), every one closed on exit. The service's
    links stay readable after the exit (their counters). A new journal that got no event
    (discovery failed, or the run was stopped before it) is removed on the way out: it
    would block the same command's rerun and holds nothing to resume."""
    opened = journal.open() if journal is not None else None
    created = opened
    links: list[MavlinkLink] = []
    try:
        for url in connect:
            links.append(await open_link(url, LinkConfig(), signing=signing))
        with PlannerBus(bus) as planner_bus:
            service = PlannerService(
                scenario, positions_km, mission_fleet(scenario, positions_km, links, config),
                config, bus=planner_bus, journal=opened, machine=machine, truth=truth,
                verdict=verdict)
            opened = None  # the service closes it
            try:
                yield service
            finally:
                await service.aclose()
    finally:
        if opened is not None:
            opened.close()
        if created is not None:
            created.discard_if_unused()
        for link in links:
            await link.close()


async def _done_first(task: asyncio.Task, stop: asyncio.Event) -> bool:
    """Wait until ``task`` is done or ``stop`` is set; whether ``task`` is done."""
    waiter = asyncio.get_running_loop().create_task(stop.wait(), name="hazfleet stop")
    try:
        await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        waiter.cancel()
    return task.done()


async def unless_stopped(work: Awaitable[T], stop: asyncio.Event | None) -> T | None:
    """``await work``, or None as soon as ``stop`` is set (Ctrl-C, SIGTERM): ``work`` is
    then cancelled (finding the fleet, which may wait its whole discovery timeout)."""
    if stop is None:
        return await work
    task = asyncio.ensure_future(work)
    if await _done_first(task, stop):
        return task.result()
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    return None


async def run_until_stopped(service: PlannerService,
                            stop: asyncio.Event | None) -> MissionOutcome:
    """``service.run()``, or, once ``stop`` is set (Ctrl-C, SIGTERM), the outcome so far:
    the rounds closed, the counters and where the mission stood (the journal keeps the rest)."""
    if stop is None:
        return await service.run()
    run = asyncio.get_running_loop().create_task(service.run(), name="hazfleet mission")
    if await _done_first(run, stop):
        return run.result()
    m = service.machine
    where = f"round {m.round}, {m.stage.value}" + (f" ({m.phase})" if m.stage.value in
                                                    ("flying", "truth") else "")
    run.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await run
    # a step may still run in the machine's thread: wait for it before reading the machine
    await service.settled()
    return service.outcome(stopped_in=where)


def write_mission_files(out: str | Path, summary: Mapping[str, Any],
                        rows: Sequence[Mapping[str, Any]]) -> tuple[Path, Path]:
    """``out/summary.json`` and ``out/rounds.csv`` (``out`` created); their paths."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    summary_path = folder / "summary.json"
    summary_path.write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    rounds_path = folder / "rounds.csv"
    buf = io.StringIO()
    if rows:
        # every row's columns, in their first row's order (a learning strategy's est_
        # columns may begin after round 1)
        columns = list(dict.fromkeys(k for row in rows for k in row))
        writer = csv.DictWriter(buf, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    rounds_path.write_text(buf.getvalue(), encoding="utf-8")
    return summary_path, rounds_path


def link_signing_summary(links: Sequence[MavlinkLink]) -> dict[str, Any]:
    """The links' signing counters for summary.json: totals, and each peer's by
    ``HOST:PORT`` (the peers of every link; a key's use, never the key)."""
    body: dict[str, Any] = {k: sum(getattr(link.counters, k) for link in links) for k in KINDS}
    by_peer: dict[str, Any] = {}
    for link in links:
        by_peer.update(link.counters.signing_dict()["by_peer"])
    body["by_peer"] = by_peer
    return body
