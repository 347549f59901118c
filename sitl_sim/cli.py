"""``hazfleet sim SCENARIO``: run a scenario's simulated fleet until interrupted.

Registered into the ``hazfleet`` command line by :func:`register` (called by
``planner.cli``)::

    hazfleet sim SCENARIO [--flavor px4|ardupilot] [--base-port P] [--speedup X]
                          [--loss P] [--latency S] [--seed N] [--record FILE]
                          [--fence-action N] [--signing-key FILE]
                          [--gcs udpout:HOST:PORT ...]

Prints one line per vehicle, then one for the world component, and flushes::

    sysid=1 kind=uav flavor=px4 connect=udpout:127.0.0.1:14541
    ...
    sysid=250 kind=world connect=udpout:127.0.0.1:14540

Vehicle ``sysid`` binds ``127.0.0.1:base_port + sysid`` and the world binds
``base_port`` (``--base-port 0``: OS-chosen ports, as printed); each waits for
a ground station. Runs until SIGINT/SIGTERM, then closes every socket and
exits 0. A bad scenario or option: one line on stderr, exit 2.

``--gcs udpout:HOST:PORT`` (repeatable): the whole fleet's traffic also goes to a ground
station listening there (QGroundControl's 14550), from one socket, and what it sends back
is routed to the vehicles by target system (:mod:`sitl_sim.gcs`). One more line per
ground station after the world's, and its counters on exit::

    gcs=udpout:127.0.0.1:14550 from=127.0.0.1:40219
    ...
    gcs=udpout:127.0.0.1:14550 datagrams_in=40 packets_in=40 routed=38 broadcast=2 unroutable=0 ...

``--signing-key FILE`` (or ``$HAZFLEET_SIGNING_KEY``): every vehicle and the
world component sign what they send and accept only packets signed with that
key (see :mod:`fleet_link.signing`; RADIO_STATUS and RADIO pass unsigned). Without
a key the vehicles still honour a SETUP_SIGNING, so MAVProxy's ``signing setup
PASS`` provisions them. On exit, one line per node gives its signing counters::

    signing sysid=1 signed_ok=120 unsigned_allowed=0 unsigned_dropped=3 bad_signature=1 replayed=2 keys_provisioned=0

(stdout; only when a node signs or was provisioned). The key is never printed or
logged: stderr says ``signing: key from file FILE (fingerprint 1a2b3c4d)``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import dataclasses
import signal
import sys
import time
from typing import Any

from fleet_link.errors import SigningKeyError
from fleet_link.signing import KINDS, add_signing_argument, signing_config_from_args
from hazmodel.errors import ScenarioError
from hazmodel.scenario import load_scenario
from sitl_sim.config import VehicleFaults
from sitl_sim.errors import GcsLinkError, SimConfigError, SimError
from sitl_sim.fleet import FleetOptions, SimFleet, telemetry_rates, vehicle_configs
from sitl_sim.gcs import GcsSpec
from sitl_sim.record import FleetRecord

__all__ = ["register", "run", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
DEFAULT_BASE_PORT = 14540


def register(sub: Any) -> None:
    """Add the ``sim`` subcommand to ``sub``."""
    p = sub.add_parser("sim", help="run a scenario's simulated fleet (SITL) until interrupted",
                       description=__doc__.splitlines()[0])
    p.add_argument("scenario", metavar="SCENARIO", help="scenario TOML file")
    p.add_argument("--flavor", choices=("px4", "ardupilot"), default=None,
                   help="firmware of every vehicle (default: the scenario's per kind)")
    p.add_argument("--base-port", type=int, default=DEFAULT_BASE_PORT, metavar="P",
                   help=f"vehicle N binds P+N, the world P (0: OS-chosen; default {DEFAULT_BASE_PORT})")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    p.add_argument("--speedup", type=float, default=1.0, metavar="X",
                   help="sim time per real time, 1..1000 (default 1)")
    p.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="packet loss probability on every vehicle link, both ways (default 0)")
    p.add_argument("--latency", type=float, default=0.0, metavar="S",
                   help="one-way link latency in seconds (default 0)")
    p.add_argument("--seed", type=int, default=0, metavar="N",
                   help="world layout, sensor noise and link faults seed (default 0)")
    p.add_argument("--telemetry-hz", type=float, default=None, metavar="HZ",
                   help="at most this many heartbeats, positions, statuses and mission-current "
                   "messages per vehicle and real second (default: the autopilots' rates in "
                   "sim time, which a high speedup multiplies)")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="log to FILE every vehicle's position (each turning point and at least "
                   "once per simulated second) and every fence breach as they happen, and on "
                   "exit every reading and cleaning the world produced (JSON lines: kind, "
                   "time, sysid, ...)")
    p.add_argument("--fault", action="append", default=[], metavar="SYSID:FAULT",
                   help="inject a fault into vehicle SYSID (repeatable): no-gps-fix (never a 3D "
                   "fix: its pre-arm check fails), pack=PCT (it starts on a pack at PCT %%), "
                   "battery-fails-at=T (a cell fails at sim time T s: its failsafe returns it)")
    p.add_argument("--fence-action", type=int, default=None, metavar="N",
                   help="every vehicle's geofence breach action, the firmware's parameter "
                   "value: PX4's GF_ACTION (0 none, 1 warning, 2 hold, 3 return, 5 land), "
                   "ArduPilot's FENCE_ACTION (0 report, 1 return, 2 land / rover: hold); "
                   "default: the firmware's, return")
    p.add_argument("--gcs", action="append", default=[], metavar="udpout:HOST:PORT",
                   help="also send the whole fleet's traffic to a ground station listening "
                   "there, from one socket, and route its replies by target system "
                   "(repeatable; QGroundControl listens on udpout:127.0.0.1:14550)")
    add_signing_argument(p)
    p.set_defaults(func=run)


def parse_faults(items: list[str]) -> dict[int, VehicleFaults]:
    """``--fault`` values as each vehicle's :class:`VehicleFaults` (SimError if malformed)."""
    given: dict[int, dict[str, Any]] = {}
    for item in items:
        sysid, sep, fault = item.partition(":")
        name, _, value = fault.partition("=")
        try:
            key = int(sysid)
            if not sep or not 1 <= key <= 255:
                raise ValueError
            if name == "no-gps-fix" and not value:
                given.setdefault(key, {})["no_gps_fix"] = True
            elif name in ("pack", "battery-fails-at") and value:
                field = "pack_pct" if name == "pack" else "battery_fails_at"
                given.setdefault(key, {})[field] = float(value)
            else:
                raise ValueError
        except ValueError:
            raise SimError(f"--fault {item!r}: give SYSID:no-gps-fix, SYSID:pack=PCT or "
                           "SYSID:battery-fails-at=T") from None
    try:
        return {k: VehicleFaults(**v) for k, v in given.items()}
    except (SimConfigError, TypeError) as error:
        raise SimError(f"--fault: {error}") from None


def _fail(line: str, code: int) -> int:
    sys.stderr.write(line + "\n")
    sys.stderr.flush()
    return code


def _options(args: argparse.Namespace) -> FleetOptions:
    if not 1.0 <= args.speedup <= 1000.0:
        raise SimError(f"--speedup must be in 1..1000, got {args.speedup:g}")
    if not 0.0 <= args.loss < 1.0:
        raise SimError(f"--loss must be in [0, 1), got {args.loss:g}")
    if not args.latency >= 0:
        raise SimError(f"--latency must be >= 0, got {args.latency:g}")
    if args.base_port and not 1 <= args.base_port <= 65535 - 255:
        raise SimError(f"--base-port must be 0 or 1..{65535 - 255}, got {args.base_port}")
    rates = {}
    if args.telemetry_hz is not None:
        if not args.telemetry_hz > 0:
            raise SimError(f"--telemetry-hz must be > 0, got {args.telemetry_hz:g}")
        rates = telemetry_rates(args.speedup, args.telemetry_hz)
    gcs = tuple(GcsSpec.parse(text) for text in args.gcs)
    if len(set(gcs)) < len(gcs):
        raise SimError("--gcs: the same ground station twice")
    return FleetOptions(flavor=args.flavor, host=args.host, base_port=args.base_port,
                        speedup=args.speedup, loss=args.loss, latency_s=args.latency,
                        seed=args.seed, fence_action=args.fence_action, gcs=gcs,
                        vehicle_faults=parse_faults(args.fault),
                        **rates)


async def _serve(fleet: SimFleet, stop: asyncio.Event, log: FleetRecord | None = None) -> None:
    await fleet.start()
    try:
        if log is not None:
            log.attach(fleet)
        for info in fleet.endpoints():
            sys.stdout.write(info.line() + "\n")
        for gcs in fleet.gcs_links():
            sys.stdout.write(gcs.line() + "\n")
        sys.stdout.flush()
        await stop.wait()
    finally:
        await fleet.stop()
        if log is not None:
            log.close(fleet)
        write_signing_counters(fleet)
        write_gcs_counters(fleet)


def write_gcs_counters(fleet: SimFleet) -> None:
    """One ``gcs=udpout:H:P datagrams_in=.. routed=.. ...`` line per ground station."""
    if fleet.runtime is None or not fleet.gcs_links():
        return
    sys.stdout.write("".join(f"gcs={g.spec.url} {g.counters.line()}\n"
                             for g in fleet.gcs_links()))
    sys.stdout.flush()


def write_signing_counters(fleet: SimFleet) -> None:
    """One ``signing sysid=N signed_ok=.. ...`` line per node that signs or was provisioned."""
    if fleet.runtime is None:
        return
    lines = []
    for info in fleet.endpoints():
        c = fleet.counters(info.sysid)
        if fleet.runtime.signing_of(info.sysid) is None and not c.keys_provisioned:
            continue
        fields = " ".join(f"{k}={getattr(c, k)}" for k in (*KINDS, "keys_provisioned"))
        lines.append(f"signing sysid={info.sysid} {fields}\n")
    if lines:
        sys.stdout.write("".join(lines))
        sys.stdout.flush()


async def _main(fleet: SimFleet, record: FleetRecord | None = None) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(ValueError, NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    try:
        await _serve(fleet, stop, record)
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def run(args: argparse.Namespace) -> int:
    """The ``sim`` subcommand: exit 0 after SIGINT/SIGTERM, 1 if a socket cannot bind, 2 on bad input."""
    try:
        scenario = load_scenario(args.scenario)
        options = _options(args)
        signing = signing_config_from_args(args, wall_clock=time.time)
        if signing is not None:
            options = dataclasses.replace(options, signing=signing)
        if options.fence_action is not None:  # a value each vehicle's firmware has
            try:
                vehicle_configs(scenario, options)
            except SimConfigError as exc:
                raise SimConfigError(f"--fence-action {options.fence_action}: {exc}") from None
        fleet = SimFleet(scenario, options)
    except (ScenarioError, SimError, SigningKeyError) as exc:
        return _fail(f"error: {exc}", EXIT_USAGE)
    record = None
    if args.record is not None:
        try:
            record = FleetRecord(args.record)
        except OSError as exc:
            return _fail(f"error: --record {args.record}: cannot write: {exc.strerror or exc}",
                         EXIT_USAGE)
    if signing is not None:
        sys.stderr.write(f"signing: {signing.describe()}\n")
        sys.stderr.flush()
    try:
        asyncio.run(_main(fleet, record))
    except GcsLinkError as exc:
        return _fail(f"failed: {exc}", EXIT_FAILED)
    except OSError as exc:
        return _fail(f"failed: cannot bind the fleet's sockets: {exc}", EXIT_FAILED)
    except KeyboardInterrupt:  # a SIGINT before the handlers were installed
        return EXIT_OK
    return EXIT_OK
