"""``hazfleet preflight SCENARIO --connect URL ...``: the preflight check alone, and the
table ``run`` and ``rehearse`` print (:func:`format_table`).

The check is the mission machine's (:mod:`planner.mission.preflight`): each of the
scenario's vehicles (found and named as ``hazfleet run`` names them) heartbeats, passes
its pre-arm check, has a 3D fix and a charged pack, its home is where the scenario's is,
and, on the team's ground, holds the geofence and rally points (checked by download,
uploaded where they differ). One row per vehicle, one column per check; exit 0 when every
cell is ``ok``, 1 when one is not or the fleet is not found, 2 on bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from typing import Any

from fleet_link.fleet.commands import ReadPreflight, UploadGeofence
from fleet_link.link import open_link
from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario
from planner.errors import PlannerError
from planner.mission.events import PreflightDone, PreflightTable
from planner.mission.preflight import COLUMNS, cells
from planner.service.actions import geofence_of
from planner.service.config import ServiceConfig, site_positions
from planner.service.discovery import find_roles
from planner.service.wiring import mission_fleet

__all__ = ["format_table", "preflight_command", "register"]


def format_table(table: PreflightTable) -> str:
    """The table as aligned text, a header line first."""
    lines = [("vehicle", *table.columns), *table.rows]
    widths = [max(len(row[i]) for row in lines) for i in range(len(lines[0]))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths)).rstrip()
                     for row in lines)


def register(sub: Any) -> None:
    p = sub.add_parser("preflight", help="check a mission's vehicles before flying them",
                       description=__doc__.splitlines()[0].strip("`"))
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--connect", action="append", required=True, metavar="URL",
                   help="MAVLink connection (udpin:HOST:PORT or udpout:HOST:PORT; repeatable)")
    p.add_argument("--discovery-timeout", type=float, default=10.0, metavar="S",
                   help="how long to wait for the fleet's heartbeats (default 10 s)")
    p.set_defaults(func=preflight_command)


async def check_fleet(scenario: Any, connect: list[str], cfg: ServiceConfig) -> PreflightTable:
    """The preflight table of the scenario's fleet on ``connect``."""
    links = [await open_link(url) for url in connect]
    try:
        fleet = mission_fleet(scenario, site_positions(scenario, 0), links, cfg)
        roles = await find_roles(fleet, cfg, scenario)
        fleet.adopt(((r.sysid, r.kind) for r in roles), lambda _event: None)
        reports = await asyncio.gather(*(fleet.execute(ReadPreflight(r.sysid,
                                                                     cfg.preflight_wait_s))
                                         for r in roles))
        area = scenario.area.fence
        fences = await asyncio.gather(*(fleet.execute(UploadGeofence(
            r.sysid, geofence_of(area), check_first=True)) for r in roles)) \
            if area is not None else [None] * len(roles)
        rows = []
        for role, rep, fence in zip(roles, reports, fences, strict=True):
            row = cells(PreflightDone(role.name, rep.heard, rep.armable, rep.gps_fix,
                                      rep.battery_pct, rep.home_m))
            row.append("ok" if fence is None or fence.ok else "upload failed")
            rows.append((role.name, *row))
        fleet.close()
        ok = all(c in ("ok", "-") for row in rows for c in row[1:])
        return PreflightTable(ok, COLUMNS, tuple(rows))
    finally:
        for link in links:
            await link.close()


def preflight_command(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
        cfg = ServiceConfig(discovery_timeout_s=args.discovery_timeout, world_required=False)
    except (ScenarioError, PlannerError) as error:
        sys.stderr.write(f"hazfleet: {error}\n")
        return 2
    try:
        table = asyncio.run(check_fleet(scenario, args.connect, cfg))
    except (PlannerError, OSError, ValueError) as error:
        sys.stderr.write(f"hazfleet: {error}\n")
        return 1
    print(format_table(table), flush=True)
    print("preflight: " + ("every check passed" if table.ok else "FAILED"), flush=True)
    return 0 if table.ok else 1
