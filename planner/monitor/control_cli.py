"""``hazfleet control ACTION [VEHICLE]``: an operator's command to a running mission over Zenoh.

:data:`DESCRIPTION` and :data:`EXIT_CODES` are what ``hazfleet control --help`` says: the
actions, what is journaled, authentication, and the exit codes (0 accepted, 1 refused or
no answer, 2 bad usage).
"""

from __future__ import annotations

import argparse
import asyncio
import getpass
import json
import sys
from dataclasses import replace

from planner.bus.errors import BusAuthError, BusConfigError, BusError, BusRefusedError
from planner.bus.keys import check_name
from planner.bus.monitor_side import CONTROL_ACTIONS, send_control
from planner.bus.options import add_zenoh_arguments, bus_config_from_args

DESCRIPTION = (
    "Send an operator's command to a running mission over Zenoh: pause (hold after the "
    "current round), resume (go on; with a VEHICLE: plan a recalled vehicle again), abort "
    "(recall every vehicle home and end the mission), recall VEHICLE (send one vehicle home; "
    "it is not planned until resumed). The planner answers on the control queryable's reply. "
    "Every request that reaches the planner, accepted or refused, is journaled (an operator "
    "event with the reason of a refusal) and shown on the events topic. A planner started "
    "with --zenoh-auth FILE lets in only the users of that file and takes control only from "
    "operators: give --zenoh-user NAME and the password in --zenoh-password-file FILE or "
    "$HAZFLEET_ZENOH_PASSWORD (never on the command line). A request that the bus's access "
    "control drops (a viewer's) never reaches the planner, so it is not journaled: this "
    "command reports it as 'refused: no permission', and the mission is not touched.")
EXIT_CODES = (
    "Exit codes: 0 accepted; 1 refused by the planner (the reason on stderr), refused by "
    "access control (no permission), authentication failed, or no answer within --timeout; "
    "2 bad usage.")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("control", help="pause, resume, abort or recall in a running mission",
                       description=DESCRIPTION, epilog=EXIT_CODES)
    p.add_argument("action", choices=CONTROL_ACTIONS, metavar="ACTION",
                   help=f"one of {', '.join(CONTROL_ACTIONS)}")
    p.add_argument("vehicle", nargs="?", default=None, metavar="VEHICLE",
                   help="the vehicle (recall; resume of a recalled vehicle)")
    p.add_argument("--mission", required=True, metavar="NAME",
                   help="the mission (the scenario's name)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="how long to wait for the planner's answer (default 5 s)")
    p.add_argument("--json", action="store_true", help="print the acknowledgement as JSON")
    add_zenoh_arguments(p, listen=False)
    p.set_defaults(func=control_command)


def control_command(args: argparse.Namespace) -> int:
    try:
        check_name(args.mission, "mission name")
        if args.action == "recall" and not args.vehicle:
            raise BusConfigError("recall needs a VEHICLE")
        if not 0 < args.timeout <= 600:
            raise BusConfigError(f"--timeout must be in (0, 600] seconds (got {args.timeout:g})")
        cfg = replace(bus_config_from_args(args, args.mission, "client"),
                      connect_timeout_s=min(args.timeout, 10.0))
    except BusConfigError as error:
        sys.stderr.write(f"hazfleet: {error}\n")
        return 2
    who = cfg.credentials.user if cfg.credentials is not None else ""
    if not who:
        try:
            who = getpass.getuser()
        except Exception:
            who = ""
    try:
        ack = asyncio.run(send_control(cfg, args.action, args.vehicle, who=who,
                                       timeout_s=args.timeout))
    except BusAuthError as error:
        sys.stderr.write(f"hazfleet: {args.mission}: {error}\n")
        return 1
    except BusRefusedError as error:
        sys.stderr.write(f"hazfleet: {args.mission}: {args.action} {error}\n")
        return 1
    except (BusError, TimeoutError) as error:
        sys.stderr.write(f"hazfleet: {error or 'no answer from the planner'}\n")
        return 1
    if args.json:
        print(json.dumps(ack))
    elif ack.get("accepted"):
        print(f"{args.mission}: {args.action}{' ' + args.vehicle if args.vehicle else ''} "
              "accepted")
    else:
        sys.stderr.write(f"hazfleet: {args.mission}: {args.action} refused: "
                         f"{ack.get('reason', '')}\n")
    return 0 if ack.get("accepted") else 1
