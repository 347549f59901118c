"""``hazfleet area export SCENARIO --plan OUT.plan``: a scenario's operating area, no-go
zones and rally points as a QGroundControl ``.plan``.

The plan holds the scenario's ``[area]`` as loaded (:class:`hazmodel.area.AreaSpec`: the
geofence's inclusion and exclusion polygons and circles, the rally points) with the
scenario's depot as the planned home and no mission items; QGroundControl opens it in
its plan view (fence and rally tabs), and ``[area] plan`` reads it back. Exit 0 with
one line on stdout; a bad scenario, a scenario without an area, or a file that cannot
be written: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from hazmodel.area import plan_dict
from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario

__all__ = ["register", "export"]


def register(sub: Any) -> None:
    """Add ``area`` (with ``export``) to the ``hazfleet`` subcommands."""
    p = sub.add_parser("area", help="a scenario's operating area as a QGroundControl .plan",
                       description=__doc__.splitlines()[0])
    area = p.add_subparsers(dest="area_command", metavar="ACTION")
    area.required = True
    e = area.add_parser("export", help="write the area, no-go zones and rally points to a "
                        ".plan")
    e.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file with an [area]")
    e.add_argument("--plan", required=True, type=Path, metavar="OUT.plan",
                   help="the .plan to write (QGroundControl's JSON)")
    e.set_defaults(func=export)


def export(args: argparse.Namespace) -> int:
    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as error:
        print(f"hazfleet area export: error: {error}", file=sys.stderr)
        return 2
    fence = scenario.area.fence
    if fence is None:
        print(f"hazfleet area export: error: {args.scenario}: no [area] (an operating area "
              "comes from [area] plan = \"FILE.plan\")", file=sys.stderr)
        return 2
    if args.plan.suffix.lower() != ".plan":
        print(f"hazfleet area export: error: --plan {args.plan}: a QGroundControl plan file "
              "ends in .plan", file=sys.stderr)
        return 2
    home = (scenario.home.lat, scenario.home.lon, scenario.home.alt)
    text = json.dumps(plan_dict(fence, home), indent=4, sort_keys=True, allow_nan=False)
    try:
        args.plan.write_text(text + "\n", encoding="utf-8")
    except OSError as error:
        print(f"hazfleet area export: error: --plan {args.plan}: cannot write: "
              f"{error.strerror or error}", file=sys.stderr)
        return 2
    zones = len(fence.zone_names)
    print(f"wrote {args.plan}: {len(fence.polygons) + len(fence.circles) - zones} inclusion "
          f"shape(s), {zones} no-go zone(s), {len(fence.rally)} rally point(s)")
    return 0
