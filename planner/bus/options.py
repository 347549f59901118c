"""The ``--zenoh-*`` command-line options, and the bus configuration they give.

:func:`add_zenoh_arguments` adds them to a parser (a planner's listen, users and
insecure options, or a client's user and password file); :func:`bus_config_from_args`
reads them back into a :class:`~planner.bus.config.BusConfig` (reading the users or
password file), with :func:`credentials_from_args` and :func:`tls_from_args` for its
parts.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping

from planner.bus.auth import PASSWORD_ENV, BusAuth, Credentials, check_user, read_password_file
from planner.bus.config import BusConfig, Mode
from planner.bus.endpoints import DEFAULT_ENDPOINT, DEFAULT_PORT, check_endpoint
from planner.bus.errors import BusConfigError
from planner.bus.tls import BusTls


def _endpoint_arg(text: str) -> str:
    try:
        return check_endpoint(text)
    except BusConfigError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, listen: bool = True) -> None:
    """Add ``--zenoh-connect`` (repeatable) and, if ``listen``, ``--zenoh-listen``."""
    group = parser.add_argument_group("Zenoh bus")
    group.add_argument("--zenoh-connect", action="append", type=_endpoint_arg, default=None,
                       metavar="ENDPOINT",
                       help=f"connect to a Zenoh endpoint (repeatable; a monitor's default is "
                       f"{DEFAULT_ENDPOINT})")
    if listen:
        group.add_argument("--zenoh-listen", action="append", type=_endpoint_arg, default=None,
                           metavar="ENDPOINT",
                           help=f"listen on a Zenoh endpoint (repeatable; default "
                           f"{DEFAULT_ENDPOINT}; use tcp/0.0.0.0:{DEFAULT_PORT} to span machines)")
    group.add_argument("--zenoh-multicast", action="store_true",
                       help="enable multicast scouting (off by default: loopback only)")
    if listen:
        group.add_argument("--zenoh-auth", metavar="FILE", default=None,
                           help="users file (TOML: [users.NAME] password, role = operator|"
                           "viewer; see docs/bus.md): only they may connect; operators may "
                           "control. Required to listen beyond loopback")
        group.add_argument("--zenoh-insecure", action="store_true",
                           help="listen beyond loopback (or scout) without --zenoh-auth: "
                           "anyone who reaches the bus can then control the mission")
    else:
        group.add_argument("--zenoh-user", metavar="NAME", default=None,
                           help="authenticate as this Zenoh user (the password from "
                           f"--zenoh-password-file or ${PASSWORD_ENV})")
        group.add_argument("--zenoh-password-file", metavar="FILE", default=None,
                           help="file whose first line is the --zenoh-user's password")
    group.add_argument("--zenoh-tls-ca", metavar="PEM", default=None,
                       help="CA certificate for tls/ endpoints (a planner with it requires "
                       "client certificates)")
    group.add_argument("--zenoh-tls-cert", metavar="PEM", default=None,
                       help="this session's TLS certificate (a planner's: to listen on tls/)")
    group.add_argument("--zenoh-tls-key", metavar="PEM", default=None,
                       help="the private key of --zenoh-tls-cert")


def credentials_from_args(args: argparse.Namespace,
                          environ: Mapping[str, str] | None = None) -> Credentials | None:
    """``--zenoh-user`` with its password (``--zenoh-password-file``, else the
    ``HAZFLEET_ZENOH_PASSWORD`` environment variable), or None without a user."""
    environ = os.environ if environ is None else environ
    user = getattr(args, "zenoh_user", None)
    password_file = getattr(args, "zenoh_password_file", None)
    if user is None:
        if password_file is not None:
            raise BusConfigError("--zenoh-password-file needs --zenoh-user")
        return None
    check_user(user)
    if password_file is not None:
        password = read_password_file(password_file)
    elif environ.get(PASSWORD_ENV):
        password = environ[PASSWORD_ENV]
    else:
        raise BusConfigError(f"--zenoh-user {user} needs a password: --zenoh-password-file "
                             f"FILE or ${PASSWORD_ENV} (never on the command line)")
    return Credentials(user, password)


def tls_from_args(args: argparse.Namespace) -> BusTls | None:
    """The :class:`BusTls` of ``--zenoh-tls-*``, or None when none is given."""
    files = [getattr(args, f"zenoh_tls_{n}", None) for n in ("ca", "cert", "key")]
    if not any(files):
        return None
    return BusTls(*files)


def bus_config_from_args(args: argparse.Namespace, mission: str, mode: Mode) -> BusConfig:
    """The :class:`BusConfig` of the options added by :func:`add_zenoh_arguments`
    (reads the users or password file; raises :class:`BusConfigError`)."""
    connect = getattr(args, "zenoh_connect", None)
    listen = getattr(args, "zenoh_listen", None)
    auth_file = getattr(args, "zenoh_auth", None)
    auth = BusAuth.load(auth_file) if auth_file else None
    credentials = auth.identity if auth is not None else credentials_from_args(args)
    return BusConfig(
        mission=mission, mode=mode,
        listen=tuple(listen) if listen else None,
        connect=tuple(connect) if connect else None,
        multicast_scouting=bool(getattr(args, "zenoh_multicast", False)),
        auth=auth, credentials=credentials, tls=tls_from_args(args),
        insecure=bool(getattr(args, "zenoh_insecure", False)),
    )
