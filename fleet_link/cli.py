"""``hazfleet mission ...``: mission upload, download, clear and start from a ground station.

Registered into the ``hazfleet`` command line by :func:`register` (called by
``planner.cli``)::

    hazfleet mission upload   --connect URL [--sysid N] FILE   (.plan or .waypoints)
    hazfleet mission download --connect URL [--sysid N] FILE
    hazfleet mission clear    --connect URL [--sysid N]
    hazfleet mission start    --connect URL [--sysid N]

Common options: ``--heartbeat-timeout S`` (wait for the vehicle),
``--timeout S`` / ``--retries N`` (mission protocol reply timeout and retry
budget), ``--command-timeout S``, ``--tlog PATH`` (record the link), ``--verify``
(upload: download and compare afterwards), ``--signing-key FILE`` (MAVLink 2
signing: a file of 64 hex digits or a passphrase, as MAVProxy's ``signing key``;
``$HAZFLEET_SIGNING_KEY`` may hold it instead). With a key the line ends with the
signing counters (``; signing: N signed ok, M dropped (...)``); a key that cannot
be loaded exits 2, naming the file, never showing the key.

Exit status: 0 on success; 1 when the vehicle refused or timed out (including
no heartbeat in time); 2 on bad arguments or a bad file. Exactly one line is
printed: on stdout for success, on stderr for a failure. Library warnings are
silenced unless ``-v`` is given.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fleet_link.client import ClientConfig, VehicleClient
from fleet_link.endpoint import LinkConfig, parse_connection_string
from fleet_link.errors import (
    ConnectionStringError,
    FleetLinkError,
    InvalidSystemIdError,
    LinkError,
    MissionFileError,
    MissionValidationError,
    SigningKeyError,
    VehicleNotFoundError,
)
from fleet_link.geo import GeoPoint
from fleet_link.link import open_link
from fleet_link.mission import Timeouts, ack_name
from fleet_link.mission_files import MissionFile, read_mission_file, write_mission_file
from fleet_link.registry import check_sysid
from fleet_link.routes import MissionLimits, validate_items
from fleet_link.signing import (
    SigningConfig,
    add_signing_argument,
    signing_config_from_args,
    signing_line,
)
from fleet_link.tlog import TlogWriter

__all__ = ["register", "main", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE"]

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

log = logging.getLogger(__name__)


def _say(line: str, *, error: bool = False) -> None:
    """Write the command's one line of output (stdout, or stderr for a failure)."""
    stream = sys.stderr if error else sys.stdout
    stream.write(line + "\n")
    stream.flush()


class _Outcome(Exception):
    """Internal: carries the one output line and the exit status."""

    def __init__(self, code: int, line: str) -> None:
        super().__init__(line)
        self.code = code
        self.line = line


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", required=True, metavar="URL", help="udpin:HOST:PORT or udpout:HOST:PORT")
    p.add_argument("--sysid", type=int, default=None, help="vehicle system id (default: first seen)")
    p.add_argument("--heartbeat-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the vehicle's heartbeat (default 10)")
    p.add_argument("--timeout", type=float, default=1.5, metavar="S",
                   help="mission protocol reply timeout in seconds (default 1.5)")
    p.add_argument("--retries", type=int, default=5, help="mission protocol retries (default 5)")
    p.add_argument("--command-timeout", type=float, default=1.0, metavar="S",
                   help="COMMAND_LONG resend period in seconds (default 1)")
    p.add_argument("--tlog", metavar="PATH", default=None, help="record the link to a .tlog")
    add_signing_argument(p)


def register(sub: Any) -> None:
    """Add the ``mission`` subcommand (with upload/download/clear/start) to ``sub``."""
    mission = sub.add_parser("mission", help="upload, download, clear or start a vehicle's mission",
                             description=__doc__.splitlines()[0])
    msub = mission.add_subparsers(dest="mission_command", metavar="ACTION")
    msub.required = True

    up = msub.add_parser("upload", help="upload a .plan or .waypoints file")
    _common(up)
    up.add_argument("--verify", action="store_true", help="download and compare after uploading")
    up.add_argument("--max-alt", type=float, default=500.0, metavar="M",
                    help="reject relative altitudes above M metres (default 500)")
    up.add_argument("file", metavar="FILE")
    up.set_defaults(func=_cmd_upload)

    down = msub.add_parser("download", help="download the mission to a .plan or .waypoints file")
    _common(down)
    down.add_argument("file", metavar="FILE")
    down.set_defaults(func=_cmd_download)

    clear = msub.add_parser("clear", help="clear the vehicle's mission")
    _common(clear)
    clear.set_defaults(func=_cmd_clear)

    start = msub.add_parser("start", help="arm and start the uploaded mission")
    _common(start)
    start.set_defaults(func=_cmd_start)


# ----------------------------------------------------------------- plumbing
def _check_args(args: argparse.Namespace) -> None:
    try:
        parse_connection_string(args.connect)
        if args.sysid is not None:
            check_sysid(args.sysid)
    except (ConnectionStringError, InvalidSystemIdError) as exc:
        raise _Outcome(EXIT_USAGE, f"error: {exc}") from None
    for name in ("heartbeat_timeout", "timeout", "command_timeout"):
        if not getattr(args, name) > 0:
            raise _Outcome(EXIT_USAGE, f"error: --{name.replace('_', '-')} must be positive")
    if args.retries < 0:
        raise _Outcome(EXIT_USAGE, "error: --retries must be >= 0")


def _client_config(args: argparse.Namespace) -> ClientConfig:
    return ClientConfig(
        mission=Timeouts(message=args.timeout, max_retries=args.retries),
        command_timeout=args.command_timeout,
        heartbeat_timeout=args.heartbeat_timeout,
    )


def _signing(args: argparse.Namespace) -> SigningConfig | None:
    try:
        return signing_config_from_args(args)
    except SigningKeyError as exc:
        raise _Outcome(EXIT_USAGE, f"error: {exc}") from None


async def _with_vehicle(args: argparse.Namespace, action: Any) -> str:
    signing = _signing(args)
    tlog = None
    if args.tlog:
        try:
            tlog = TlogWriter(args.tlog)
        except OSError as exc:
            raise _Outcome(EXIT_USAGE, f"error: cannot open tlog {args.tlog}: {exc}") from None
    try:
        link = await open_link(args.connect, LinkConfig(), tlog=tlog, signing=signing)
    except OSError as exc:
        if tlog is not None:
            tlog.close()
        raise _Outcome(EXIT_FAILED, f"error: cannot open {args.connect}: {exc}") from None
    client: VehicleClient | None = None
    try:
        try:
            info = await link.wait_for_vehicle(args.sysid, timeout=args.heartbeat_timeout)
        except VehicleNotFoundError as exc:
            tail = "; " + signing_line(link.counters) if signing is not None else ""
            raise _Outcome(EXIT_FAILED, f"failed: {exc}{tail}") from None
        client = VehicleClient(link, info.sysid, compid=info.compid, config=_client_config(args))
        try:
            line = await action(client)
        except _Outcome as out:
            if signing is not None:
                out.line += "; " + signing_line(link.counters)
            raise
        return line + ("; " + signing_line(link.counters) if signing is not None else "")
    finally:
        if client is not None:
            client.close()
        await link.close()


def _run(args: argparse.Namespace, coro_fn: Any) -> int:
    fleet_logger = logging.getLogger("fleet_link")
    previous = fleet_logger.level
    if getattr(args, "verbose", 0) == 0:
        fleet_logger.setLevel(logging.ERROR)
    try:
        _check_args(args)
        line = asyncio.run(coro_fn())
        _say(line)
        return EXIT_OK
    except _Outcome as out:
        _say(out.line, error=True)
        return out.code
    except LinkError as exc:
        _say(f"failed: {exc}", error=True)
        return EXIT_FAILED
    except FleetLinkError as exc:
        _say(f"error: {exc}", error=True)
        return EXIT_USAGE
    except KeyboardInterrupt:
        _say("interrupted", error=True)
        return EXIT_FAILED
    finally:
        fleet_logger.setLevel(previous)


def _vehicle_name(client: VehicleClient) -> str:
    info = client.info
    firmware = info.firmware.value if info is not None else "unknown"
    if firmware == client.flavor.name:
        return f"vehicle {client.sysid} ({firmware})"
    return f"vehicle {client.sysid} ({firmware}, {client.flavor.name} behaviour)"


def _ack_text(res: Any) -> str:
    if getattr(res, "stage", "") == "verified":
        return "final ACK lost, mission confirmed by download"
    return f"ACK {res.ack_name}"


# ----------------------------------------------------------------- commands
def _cmd_upload(args: argparse.Namespace) -> int:
    def load() -> MissionFile:
        try:
            mission = read_mission_file(args.file)
            validate_items(mission.items, MissionLimits(max_alt_m=args.max_alt))
        except MissionFileError as exc:
            raise _Outcome(EXIT_USAGE, f"error: {exc}") from None
        except MissionValidationError as exc:
            raise _Outcome(EXIT_USAGE, f"error: {args.file}: {exc}") from None
        return mission

    async def go() -> str:
        mission = load()
        home = (mission.home.lat, mission.home.lon, mission.home.alt) if mission.home else None

        async def action(client: VehicleClient) -> str:
            n = len(mission.items)
            if args.verify:
                res = await client.upload_and_verify(mission.items, home=home)
                if not res.ok:
                    ack = res.upload.ack_name
                    raise _Outcome(EXIT_FAILED, f"failed: upload to {_vehicle_name(client)}: {res.error} (ACK {ack})")
                return f"uploaded {n} items to {_vehicle_name(client)}: {_ack_text(res.upload)}, verified by download"
            res = await client.upload_mission(mission.items, home=home)
            if not res.ok:
                raise _Outcome(EXIT_FAILED, f"failed: upload to {_vehicle_name(client)}: {res.error} (ACK {res.ack_name})")
            return f"uploaded {n} items to {_vehicle_name(client)}: {_ack_text(res)}"

        return await _with_vehicle(args, action)

    # Read the file before touching the network so a bad file exits 2 at once.
    try:
        _check_args(args)
        load()
    except _Outcome as out:
        _say(out.line, error=True)
        return out.code
    return _run(args, go)


def _cmd_download(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.suffix.lower() not in (".plan", ".waypoints", ".txt", ".mission", ".wpl"):
        _say(f"error: {args.file}: unknown mission file type {path.suffix!r} (use .plan or .waypoints)", error=True)
        return EXIT_USAGE

    async def action(client: VehicleClient) -> str:
        res = await client.download_mission(strip=False)
        if not res.ok or res.items is None:
            raise _Outcome(EXIT_FAILED, f"failed: download from {_vehicle_name(client)}: {res.error}")
        raw = res.items
        home = None
        if client.flavor.seq0_is_home and raw:
            try:
                home = GeoPoint(raw[0].lat, raw[0].lon, raw[0].z)
            except FleetLinkError:
                home = None
        items = client.flavor.strip_download(raw)
        info = client.info
        mission = MissionFile(
            items=items,
            home=home,
            firmware_type=info.autopilot if info is not None else 0,
            vehicle_type=info.mav_type if info is not None else 0,
        )
        try:
            write_mission_file(path, mission)
        except (OSError, MissionFileError) as exc:
            raise _Outcome(EXIT_USAGE, f"error: cannot write {args.file}: {exc}") from None
        return f"downloaded {len(items)} items from {_vehicle_name(client)} to {args.file}"

    return _run(args, lambda: _with_vehicle(args, action))


def _cmd_clear(args: argparse.Namespace) -> int:
    async def action(client: VehicleClient) -> str:
        res = await client.clear_mission()
        if not res.ok:
            raise _Outcome(EXIT_FAILED, f"failed: clear on {_vehicle_name(client)}: {res.error} (ACK {res.ack_name})")
        return f"cleared the mission on {_vehicle_name(client)}: ACK {ack_name(res.ack)}"

    return _run(args, lambda: _with_vehicle(args, action))


def _cmd_start(args: argparse.Namespace) -> int:
    async def action(client: VehicleClient) -> str:
        res = await client.start_mission()
        steps = ", ".join(f"{name} {r.result_name}" for name, r in res.steps)
        if not res.ok:
            raise _Outcome(EXIT_FAILED, f"failed: start on {_vehicle_name(client)}: {res.error} ({steps})")
        return f"started the mission on {_vehicle_name(client)}: {steps}"

    return _run(args, lambda: _with_vehicle(args, action))


def main(argv: Sequence[str] | None = None) -> int:
    """Stand-alone entry point (``python -m fleet_link.cli mission ...``)."""
    parser = argparse.ArgumentParser(prog="fleet_link")
    parser.add_argument("-v", "--verbose", action="count", default=0)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2))
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
