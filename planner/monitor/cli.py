"""``hazfleet monitor``: join a running mission over Zenoh and show it in the terminal,
or (``--web``) on a live map in the browser (:mod:`planner.web`).

A planner started with ``--zenoh-auth FILE`` lets in only its users: give
``--zenoh-user NAME`` (a viewer is enough) and the password in
``--zenoh-password-file FILE`` or ``$HAZFLEET_ZENOH_PASSWORD``. With an operator's
credentials the live map also offers the operator's controls (:mod:`planner.web.controls`).

``--web`` prints the page's URL, with its token, as the first line on stdout (anything
said while it looks for a mission goes to stderr); the token is never printed or logged
again.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from dataclasses import replace

from planner.bus.endpoints import DEFAULT_ENDPOINT
from planner.bus.errors import BusAuthError, BusConfigError, BusConnectError
from planner.bus.keys import check_name
from planner.bus.monitor_side import discover_missions
from planner.bus.options import add_zenoh_arguments, bus_config_from_args


def _mission(text: str) -> str:
    try:
        return check_name(text, "mission name")
    except BusConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value <= 600:
        raise argparse.ArgumentTypeError(f"must be in (0, 600] seconds (got {value:g})")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "monitor", help="watch a running mission over Zenoh",
        description="A terminal dashboard of a running mission: round, remaining belief, each "
        "site's mean and sigma, each vehicle's state, task and progress, recent events. It "
        "joins late (from the planner's snapshot) and leaves without disturbing anything.",
    )
    p.add_argument("--mission", type=_mission, default=None, metavar="M",
                   help="mission name (the scenario's name; default: the only mission whose "
                   "planner is alive at the endpoint)")
    add_zenoh_arguments(p, listen=False)
    p.add_argument("--once", action="store_true",
                   help="print one snapshot and exit: 0 if a planner answered, 1 if none did")
    p.add_argument("--timeout", type=_timeout, default=3.0, metavar="S",
                   help="with --once: how long to wait for a planner (default 3 s)")
    web = p.add_argument_group("live map in the browser (--web)")
    web.add_argument("--web", action="store_true",
                     help="serve a live map of the mission (sites, vehicles, routes, rounds, "
                     "events) on a local web page instead of the terminal view; it needs no "
                     "internet. The URL printed holds the page's token; with an operator's "
                     "--zenoh-user the page also offers pause, resume, recall and abort")
    web.add_argument("--port", type=_port, default=8765, metavar="P",
                     help="with --web: the page's TCP port (default 8765; 0: any free port, "
                     "the URL is printed)")
    web.add_argument("--host", default="127.0.0.1", metavar="ADDRESS",
                     help="with --web: the address to serve on (default 127.0.0.1; the page "
                     "needs its token, but plain http carries it unencrypted)")
    web.add_argument("--tiles", default=None, metavar="URL_TEMPLATE",
                     help="with --web: a basemap from your own tile server, e.g. "
                     "http://tiles.local/{z}/{x}/{y}.png (web-mercator tiles; without it the "
                     "map shows the area in metres)")
    p.set_defaults(func=run)


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be in 0..65535 (got {value})")
    return value


def run(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(_main(args))
    except KeyboardInterrupt:
        return 0


def _err(text: str) -> None:
    print(f"hazfleet monitor: {text}", file=sys.stderr)


async def _main(args: argparse.Namespace) -> int:
    from rich.console import Console

    if args.web and args.once:
        _err("--web and --once do not go together")
        return 2
    if args.tiles is not None and not args.web:
        _err("--tiles needs --web")
        return 2
    if args.tiles is not None and not all(f"{{{k}}}" in args.tiles for k in "zxy"):
        _err(f"--tiles {args.tiles!r}: the template needs {{z}}, {{x}} and {{y}}")
        return 2

    connect = tuple(args.zenoh_connect or (DEFAULT_ENDPOINT,))
    console = Console(stderr=args.web)  # --web: stdout's first line is the page's URL
    mission = args.mission
    try:  # every bus option checked (and the password read) before anything connects
        base = bus_config_from_args(args, mission or "discovery", "client")
    except BusConfigError as error:
        _err(str(error))
        return 2
    credentials, tls = base.credentials, base.tls
    while mission is None:
        try:
            found = await discover_missions(connect, timeout_s=min(args.timeout, 3.0),
                                            multicast_scouting=args.zenoh_multicast,
                                            credentials=credentials, tls=tls)
        except BusAuthError as error:
            _err(str(error))
            return 1
        except BusConnectError:
            found = []
        if len(found) == 1:
            mission = found[0]
        elif len(found) > 1:
            _err(f"several missions are running ({', '.join(found)}): pick one with --mission")
            return 2
        elif args.once:
            _err(f"no planner answered at {', '.join(connect)} within {args.timeout:g} s")
            return 1
        else:
            console.print(f"waiting for a planner at {', '.join(connect)} (Ctrl-C to quit)",
                          style="yellow", highlight=False)
            await asyncio.sleep(1.0)
    try:
        cfg = replace(base, mission=mission, connect_timeout_s=args.timeout)
    except BusConfigError as error:
        _err(str(error))
        return 2
    if args.web:
        from planner.web.server import run_web_monitor

        def on_url(url: str) -> None:
            sys.stdout.write(f"hazfleet monitor: live map of mission {mission} at {url} "
                             "(Ctrl-C to stop)\n")
            sys.stdout.flush()

        try:
            return await run_web_monitor(cfg, host=args.host, port=args.port,
                                         tiles=args.tiles, on_url=on_url)
        except OSError as error:  # the port is taken, the address is not ours
            _err(f"cannot serve on {args.host}:{args.port}: {error.strerror or error}")
            return 1
    from planner.monitor.terminal import run_monitor

    return await run_monitor(cfg, once=args.once, timeout_s=args.timeout, console=console)
