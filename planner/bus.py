"""The hazfleet Zenoh bus: session config, key space, the planner's and the monitors' sides.

The planner service opens a :class:`PlannerBus` (a Zenoh *peer* listening on
``tcp/127.0.0.1:7447`` by default) and publishes the mission's state on the
key space of ``docs/bus.md``; a ``hazfleet monitor`` opens a
:class:`MonitorBus` (a Zenoh *client* connecting to the planner), subscribes
to everything under ``hazfleet/<mission>/``, asks the snapshot queryable for
the current state once on join, and follows liveliness tokens. No router is
needed (see ``../shared/notes/ZENOH.md``).

Who may connect (docs/bus.md, "Authentication and access control"): a planner
given a users file (:class:`BusAuth`) lets in only those users (Zenoh
user/password) and, by Zenoh access control, lets viewers read and operators also
send control requests (:meth:`PlannerBus.serve_control`, :func:`send_control`).
Without one it listens on loopback only (:class:`BusConfig` refuses anything else
unless ``insecure``).

Threading: Zenoh runs callbacks on its own threads. :class:`PlannerBus` keeps
its snapshot behind a lock; :class:`MonitorBus` hands every sample to its
asyncio loop with ``loop.call_soon_threadsafe`` and never calls Zenoh from a
callback.

Close every session: an unclosed session with callback subscribers hangs the
interpreter at exit. Both classes are context managers and ``close()`` is
idempotent.
"""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import json
import logging
import math
import os
import re
import secrets
import shutil
import socket
import stat
import tempfile
import threading
import time
import tomllib
from collections import deque
from collections.abc import AsyncIterator, Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import zenoh
from pydantic import ValidationError

from planner.bus_messages import (
    NAME_PATTERN,
    SCHEMA_VERSION,
    BeliefMessage,
    BusMessage,
    EventLevel,
    EventMessage,
    PayloadError,
    Phase,
    PlanSummary,
    RoundMessage,
    RouteMessage,
    RoutePhase,
    SiteBelief,
    SnapshotMessage,
    VehicleKind,
    VehicleMessage,
    VehicleStatus,
    parse_payload,
)
from planner.errors import PlannerError

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"

_NAME = re.compile(NAME_PATTERN)
_ENDPOINT = re.compile(r"^[a-z][a-z0-9\-]*/\S+$")

Mode = Literal["peer", "client"]


class BusError(PlannerError):
    """Base of the bus's errors; ``str()`` is one line fit for a person."""


class BusConfigError(BusError):
    """A bus configuration is invalid (bad mission name, endpoint, mode)."""


class BusConnectError(BusError):
    """A session could not be opened: nothing listens there, or the port is taken."""


class BusAuthError(BusConnectError):
    """Something listens at the endpoint but did not let this session in: a wrong user
    name or password, no credentials where the planner requires them, or TLS settings
    that do not match."""


class BusRefusedError(BusError):
    """A control request was not let through (access control: not an operator's
    credentials) although the mission's planner is alive."""


class BusMessageError(BusError):
    """A ``publish_*`` call was given content that does not fit its payload model."""


class BusClosedError(BusError):
    """The bus was used after ``close()``."""


# ----------------------------------------------------------------------------- configuration


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it can be one Zenoh key chunk (see NAME_PATTERN), else raise."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise BusConfigError(f"invalid {what} {name!r}: use 1-64 letters, digits, '_', '.' or "
                             "'-', starting with a letter or digit")
    return name


def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a Zenoh locator (``tcp/HOST:PORT``), else raise."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        hint = f" (did you mean tcp/{endpoint}?)" if isinstance(endpoint, str) and \
            re.match(r"^\S+:\d+$", endpoint) else ""
        raise BusConfigError(f"invalid Zenoh endpoint {endpoint!r}: expected PROTO/HOST:PORT, "
                             f"e.g. {DEFAULT_ENDPOINT}{hint}")
    return endpoint


# ----------------------------------------------------------------------------- authentication

#: where a client's Zenoh password may come from besides ``--zenoh-password-file`` (never
#: the command line, where every user of the machine can read it)
PASSWORD_ENV = "HAZFLEET_ZENOH_PASSWORD"

BusRole = Literal["operator", "viewer"]
ROLES: tuple[BusRole, ...] = ("operator", "viewer")

#: the viewer a rehearsal adds for its own dashboard (a random password, in memory only)
LOCAL_VIEWER = "hazfleet-local-viewer"

_USER = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.@-]{0,63}$")


def check_user(name: object, what: str = "Zenoh user name") -> str:
    """Return ``name`` if it can be a Zenoh user name (no ``:``, no spaces), else raise."""
    if not isinstance(name, str) or not _USER.match(name):
        raise BusConfigError(f"invalid {what} {name!r}: use 1-64 letters, digits, '_', '.', "
                             "'@' or '-', starting with a letter or digit")
    return name


def _check_password(password: object, whose: str) -> str:
    if not isinstance(password, str) or not password:
        raise BusConfigError(f"{whose}: the password is empty")
    if password != password.strip() or any(c in password for c in "\r\n\0"):
        raise BusConfigError(f"{whose}: a password may not hold line breaks or begin or end "
                             "with white space")
    if len(password) > 256:
        raise BusConfigError(f"{whose}: the password is longer than 256 characters")
    return password


@dataclass(frozen=True)
class Credentials:
    """A Zenoh user name and password (the password never appears in ``repr``)."""

    user: str
    password: str = field(repr=False)

    def __post_init__(self) -> None:
        check_user(self.user)
        _check_password(self.password, f"user {self.user!r}")


@dataclass(frozen=True)
class BusUser:
    """One user the planner lets in, and what they may do (see :func:`access_control`)."""

    name: str
    password: str = field(repr=False)
    role: BusRole = "viewer"

    def __post_init__(self) -> None:
        check_user(self.name)
        _check_password(self.password, f"user {self.name!r}")
        if self.role not in ROLES:
            raise BusConfigError(f"user {self.name!r}: role {self.role!r} is not one of "
                                 f"{', '.join(ROLES)}")


def _private_file_mode(path: Path, what: str) -> None:
    """Refuse a secrets file everyone may read; warn when its group may."""
    try:
        mode = path.stat().st_mode
    except OSError as error:
        raise BusConfigError(f"{what} {path}: {error.strerror or error}") from None
    if mode & stat.S_IROTH:
        raise BusConfigError(f"{what} {path} is readable by every user of this machine: "
                             f"chmod 600 {path}")
    if mode & (stat.S_IRGRP | stat.S_IWGRP):
        log.warning("%s %s is readable by its group (chmod 600 keeps it private)", what, path)


@dataclass(frozen=True)
class BusAuth:
    """Who may connect to the planner's session, and as what.

    ``users``: each one's name, password and role (``operator``: read everything and
    control; ``viewer``: read state, events, snapshot and liveliness only). From them
    the planner's session gets a Zenoh ``usrpwd`` dictionary (written to a private
    temporary file only while ``zenoh.open`` reads it) and an access-control policy
    (:func:`access_control`). ``identity``: the planner's own credentials, used only
    when it connects (``--zenoh-connect``) to a peer that requires them.
    """

    users: tuple[BusUser, ...]
    identity: Credentials | None = None
    source: str = ""

    def __post_init__(self) -> None:
        users = tuple(self.users)
        if not users:
            raise BusConfigError(f"{self.source or 'Zenoh users'}: no users")
        names = [u.name for u in users]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise BusConfigError(f"{self.source or 'Zenoh users'}: user(s) listed twice: "
                                 f"{', '.join(twice)}")
        object.__setattr__(self, "users", users)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> BusAuth:
        """Read a users file (TOML; see docs/bus.md)::

            [users.alice]
            password = "..."
            role = "operator"      # or "viewer"

            [planner]              # optional: the planner's own identity
            user = "planner"
            password = "..."

        Raises :class:`BusConfigError` (one line) for a missing, unreadable, malformed or
        world-readable file.
        """
        path = Path(path)
        what = "Zenoh users file"
        _private_file_mode(path, what)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as error:
            raise BusConfigError(f"{what} {path}: {error.strerror or error}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as error:
            raise BusConfigError(f"{what} {path}: not TOML: {error}") from None
        unknown = set(data) - {"users", "planner"}
        if unknown:
            raise BusConfigError(f"{what} {path}: unknown table(s) "
                                 f"{', '.join(sorted(unknown))} (expected [users.NAME] and "
                                 "[planner])")
        table = data.get("users")
        if not isinstance(table, dict) or not table:
            raise BusConfigError(f"{what} {path}: no [users.NAME] tables")
        users = []
        for name, entry in table.items():
            if not isinstance(entry, dict):
                raise BusConfigError(f"{what} {path}: users.{name} is not a table")
            extra = set(entry) - {"password", "role"}
            if extra:
                raise BusConfigError(f"{what} {path}: users.{name}: unknown key(s) "
                                     f"{', '.join(sorted(extra))} (password, role)")
            if "role" not in entry:
                raise BusConfigError(f"{what} {path}: users.{name}: no role "
                                     f"({' or '.join(ROLES)})")
            try:
                users.append(BusUser(name, entry.get("password", ""), entry["role"]))
            except BusConfigError as error:
                raise BusConfigError(f"{what} {path}: {error}") from None
        identity = None
        if "planner" in data:
            entry = data["planner"]
            if not isinstance(entry, dict) or set(entry) != {"user", "password"}:
                raise BusConfigError(f"{what} {path}: [planner] needs exactly user and "
                                     "password")
            try:
                identity = Credentials(entry["user"], entry["password"])
            except BusConfigError as error:
                raise BusConfigError(f"{what} {path}: planner: {error}") from None
        return cls(tuple(users), identity, source=str(path))

    def names(self, role: BusRole) -> list[str]:
        return [u.name for u in self.users if u.role == role]

    def dictionary(self) -> str:
        """The Zenoh ``usrpwd`` dictionary: ``user:password`` lines."""
        return "".join(f"{u.name}:{u.password}\n" for u in self.users)

    def with_local_viewer(self) -> BusAuth:
        """These users plus :data:`LOCAL_VIEWER` with a fresh random password (a
        rehearsal's own dashboard); the same object if it is there already."""
        if LOCAL_VIEWER in (u.name for u in self.users):
            return self
        user = BusUser(LOCAL_VIEWER, secrets.token_urlsafe(24), "viewer")
        return replace(self, users=(*self.users, user))

    def credentials_of(self, name: str) -> Credentials | None:
        for u in self.users:
            if u.name == name:
                return Credentials(u.name, u.password)
        return None

    def describe(self) -> str:
        ops, viewers = len(self.names("operator")), len(self.names("viewer"))
        return f"{ops} operator(s), {viewers} viewer(s)"


def access_control(auth: BusAuth, keys: KeySpace) -> dict[str, Any]:
    """The planner session's Zenoh ``access_control`` (default deny), keyed by the
    authenticated user name.

    Everyone listed (viewers and operators) may: receive the mission's puts and
    liveliness tokens, declare subscribers on ``hazfleet/M/**`` and liveliness
    subscribers on ``hazfleet/M/alive/**``, ask the snapshot (query in, reply out),
    query liveliness (``hazfleet/M/alive/**`` and ``hazfleet/*/alive/planner`` for
    discovery) and declare a monitor's token under ``hazfleet/M/alive/monitors/``.
    Operators may also query ``hazfleet/M/control`` and get its reply. Nobody may put
    or delete anything on the planner's side. A denied query is dropped by Zenoh: the
    asking side gets no reply (see :func:`send_control`).
    """
    p = keys.prefix

    def rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict:
        return {"id": rule_id, "permission": "allow", "flows": [flow], "messages": messages,
                "key_exprs": key_exprs}

    read_rules = [
        rule("state_out", "egress", ["put", "declare_queryable"], [f"{p}/**"]),
        rule("alive_out", "egress", ["liveliness_token"], [f"{p}/alive/**"]),
        rule("snapshot_reply", "egress", ["reply"], [f"{p}/snapshot"]),
        rule("subscribe", "ingress", ["declare_subscriber"], [f"{p}/**"]),
        rule("subscribe_alive", "ingress", ["declare_liveliness_subscriber"],
             [f"{p}/alive/**"]),
        rule("ask_alive", "ingress", ["liveliness_query"],
             [f"{p}/alive/**", "hazfleet/*/alive/planner"]),
        rule("snapshot_query", "ingress", ["query"], [f"{p}/snapshot"]),
        rule("monitor_token", "ingress", ["liveliness_token"], [f"{p}/alive/monitors/*"]),
    ]
    control_rules = [
        rule("control_query", "ingress", ["query"], [keys.control]),
        rule("control_reply", "egress", ["reply"], [keys.control]),
    ]
    subjects = []
    policies = []
    viewers, operators = auth.names("viewer"), auth.names("operator")
    if viewers:
        subjects.append({"id": "viewers", "usernames": viewers})
        policies.append({"rules": [r["id"] for r in read_rules], "subjects": ["viewers"]})
    if operators:
        subjects.append({"id": "operators", "usernames": operators})
        policies.append({"rules": [r["id"] for r in read_rules + control_rules],
                         "subjects": ["operators"]})
    return {"enabled": True, "default_permission": "deny", "rules": read_rules + control_rules,
            "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class BusTls:
    """TLS files (PEM) for ``tls/HOST:PORT`` endpoints.

    The planner (listening) presents ``cert``/``key``; with ``ca`` it also requires
    every client to present a certificate signed by that CA (mutual TLS). A client
    checks the planner's certificate against ``ca`` (its name must match the
    endpoint's host) and, with ``cert``/``key``, presents its own.
    """

    ca: str | None = None
    cert: str | None = None
    key: str | None = None

    def __post_init__(self) -> None:
        if (self.cert is None) != (self.key is None):
            raise BusConfigError("--zenoh-tls-cert and --zenoh-tls-key go together")
        if self.ca is None and self.cert is None:
            raise BusConfigError("TLS needs --zenoh-tls-ca or --zenoh-tls-cert/--zenoh-tls-key")
        for what, name in (("CA certificate", self.ca), ("certificate", self.cert),
                           ("private key", self.key)):
            if name is not None and not Path(name).is_file():
                raise BusConfigError(f"TLS {what} {name}: no such file")
        if self.key is not None:
            _private_file_mode(Path(self.key), "TLS private key")


def read_password_file(path: str | os.PathLike[str]) -> str:
    """The first line of ``path`` (its line break removed)."""
    path = Path(path)
    _private_file_mode(path, "Zenoh password file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise BusConfigError(f"Zenoh password file {path}: "
                             f"{getattr(error, 'strerror', None) or error}") from None
    return text.splitlines()[0] if text.strip() else ""


def endpoint_host(endpoint: str) -> tuple[str, str, int | None]:
    """``(protocol, host, port)`` of a locator (``port`` None when it has none)."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        port_text = tail[1:] if tail.startswith(":") else ""
    else:
        host, _, port_text = rest.rpartition(":")
        if not host:
            host, port_text = rest, ""
    return proto, host, int(port_text) if port_text.isdigit() else None


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether only this machine can reach ``endpoint`` (127.0.0.0/8, ::1, localhost,
    a unix socket)."""
    proto, host, _port = endpoint_host(endpoint)
    if proto.startswith("unixsock"):
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class BusConfig:
    """Where a bus session listens and connects.

    ``mode="peer"`` is the planner: it listens on ``listen`` (default
    ``tcp/127.0.0.1:7447``) and may also connect to other peers.
    ``mode="client"`` is a monitor: it connects to ``connect`` (default
    ``tcp/127.0.0.1:7447``) and listens nowhere. Multicast and gossip scouting
    are off unless ``multicast_scouting`` is set; shared memory is off.

    ``connect_timeout_s`` bounds a client's open (it fails when nothing listens);
    ``block_timeout_s`` bounds how long a planner put may block on a stalled
    monitor before Zenoh closes that monitor's link (it reconnects by itself).

    Authentication (docs/bus.md): a planner with ``auth`` lets in only those users,
    each with its role's permissions; ``credentials`` is who this session is (a
    client's user, or the planner's own identity when it connects out). ``tls``:
    certificates for ``tls/`` endpoints. Without ``auth`` a planner may listen on
    loopback only (and not scout): anyone who reaches an open bus can control the
    mission. ``insecure=True`` lifts that (with a warning), for a trusted network.
    """

    mission: str
    mode: Mode = "peer"
    listen: tuple[str, ...] | None = None
    connect: tuple[str, ...] | None = None
    multicast_scouting: bool = False
    connect_timeout_s: float = 3.0
    block_timeout_s: float = 0.5
    auth: BusAuth | None = None
    credentials: Credentials | None = None
    tls: BusTls | None = None
    insecure: bool = False

    def __post_init__(self) -> None:
        check_name(self.mission, "mission name")
        if self.mode not in ("peer", "client"):
            raise BusConfigError(f"invalid bus mode {self.mode!r}: expected 'peer' or 'client'")
        listen = self.listen
        connect = self.connect
        if listen is None:
            listen = (DEFAULT_ENDPOINT,) if self.mode == "peer" else ()
        if connect is None:
            connect = () if self.mode == "peer" else (DEFAULT_ENDPOINT,)
        listen, connect = tuple(listen), tuple(connect)
        for endpoint in (*listen, *connect):
            check_endpoint(endpoint)
        if self.mode == "client" and listen:
            raise BusConfigError("a client session does not listen: give --zenoh-connect only")
        if not listen and not connect and not self.multicast_scouting:
            raise BusConfigError("a session with no listen or connect endpoint sees nobody")
        if not (self.connect_timeout_s > 0 and math.isfinite(self.connect_timeout_s)):
            raise BusConfigError(f"connect_timeout_s must be > 0 (got {self.connect_timeout_s})")
        if not (self.block_timeout_s > 0 and math.isfinite(self.block_timeout_s)):
            raise BusConfigError(f"block_timeout_s must be > 0 (got {self.block_timeout_s})")
        if self.mode == "client" and self.auth is not None:
            raise BusConfigError("a client session lets nobody in: give it credentials, not "
                                 "a users file")
        if self.mode == "peer" and self.auth is None and not self.insecure:
            exposed = [e for e in listen if not is_loopback_endpoint(e)]
            if exposed:
                raise BusConfigError(
                    f"listening on {', '.join(exposed)} without --zenoh-auth would let anyone "
                    "who reaches it control the mission: give --zenoh-auth FILE (or "
                    "--zenoh-insecure on a trusted network)")
            if self.multicast_scouting:
                raise BusConfigError("multicast scouting without --zenoh-auth would let any "
                                     "peer on the network control the mission: give "
                                     "--zenoh-auth FILE (or --zenoh-insecure)")
        uses_tls = [e for e in (*listen, *connect) if e.startswith("tls/")]
        if uses_tls and self.tls is None:
            raise BusConfigError(f"{uses_tls[0]} needs TLS files: --zenoh-tls-ca (and, to "
                                 "listen, --zenoh-tls-cert and --zenoh-tls-key)")
        if self.mode == "peer" and self.tls is not None and \
                any(e.startswith("tls/") for e in listen) and self.tls.cert is None:
            raise BusConfigError("listening on tls/ needs --zenoh-tls-cert and --zenoh-tls-key")
        object.__setattr__(self, "listen", listen)
        object.__setattr__(self, "connect", connect)

    @property
    def keys(self) -> KeySpace:
        return KeySpace(self.mission)

    def describe(self) -> str:
        """One line: mode, endpoints and who (never a password), for logs and errors."""
        parts = []
        if self.listen:
            parts.append("listening on " + ", ".join(self.listen))
        if self.connect:
            parts.append("connecting to " + ", ".join(self.connect))
        text = f"{self.mode} " + " and ".join(parts or ["with scouting only"])
        if self.auth is not None:
            text += f", letting in {self.auth.describe()}"
        elif self.mode == "peer":
            text += ", open to anyone who reaches it (no --zenoh-auth)"
        if self.credentials is not None and self.mode == "client":
            text += f", as {self.credentials.user}"
        return text

    @property
    def exposed(self) -> list[str]:
        """Listen endpoints other machines may reach."""
        return [e for e in self.listen or () if not is_loopback_endpoint(e)]


def zenoh_config(cfg: BusConfig, *, dictionary_file: str | os.PathLike[str] | None = None
                 ) -> zenoh.Config:
    """The ``zenoh.Config`` of ``cfg`` (built with ``insert_json5``).

    A planner with users (``cfg.auth``) needs ``dictionary_file``, the file holding
    ``cfg.auth.dictionary()``; :func:`open_zenoh` writes it and opens the session.
    """
    if cfg.auth is not None and dictionary_file is None:
        raise BusConfigError("a session that lets users in needs its dictionary file: open "
                             "it with open_zenoh()")
    z = zenoh.Config()
    z.insert_json5("mode", json.dumps(cfg.mode))
    z.insert_json5("listen/endpoints", json.dumps(list(cfg.listen)))
    z.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    z.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    z.insert_json5("scouting/gossip/enabled", json.dumps(cfg.multicast_scouting))
    z.insert_json5("transport/shared_memory/enabled", "false")
    if cfg.mode == "client":  # a client's open fails at once when nothing listens yet
        z.insert_json5("connect/timeout_ms", json.dumps(max(1, int(cfg.connect_timeout_s * 1000))))
    z.insert_json5("connect/retry",
                   "{period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2}")
    # microseconds; default 5 s: a SIGSTOPped monitor would block every put that long
    z.insert_json5("transport/link/tx/queue/congestion_control/block/wait_before_close",
                   json.dumps(max(1000, int(cfg.block_timeout_s * 1e6))))
    if cfg.credentials is not None:
        z.insert_json5("transport/auth/usrpwd/user", json.dumps(cfg.credentials.user))
        z.insert_json5("transport/auth/usrpwd/password", json.dumps(cfg.credentials.password))
    if cfg.auth is not None:
        z.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(dictionary_file)))
        z.insert_json5("access_control", json.dumps(access_control(cfg.auth, cfg.keys)))
    tls = cfg.tls
    if tls is not None:
        if tls.ca is not None:
            z.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(tls.ca))
        if tls.cert is not None:
            if cfg.mode == "peer":
                z.insert_json5("transport/link/tls/listen_certificate", json.dumps(tls.cert))
                z.insert_json5("transport/link/tls/listen_private_key", json.dumps(tls.key))
            z.insert_json5("transport/link/tls/connect_certificate", json.dumps(tls.cert))
            z.insert_json5("transport/link/tls/connect_private_key", json.dumps(tls.key))
        # the planner with a CA checks its clients' certificates; a client with a
        # certificate presents it
        mtls = tls.ca is not None if cfg.mode == "peer" else tls.cert is not None
        z.insert_json5("transport/link/tls/enable_mtls", json.dumps(mtls))
    return z


def _listening(endpoints: Sequence[str]) -> list[str]:
    """The tcp/tls endpoints that accept a TCP connection right now."""
    found = []
    for endpoint in endpoints:
        proto, host, port = endpoint_host(endpoint)
        if proto not in ("tcp", "tls") or port is None:
            continue
        try:
            with socket.create_connection((host, port), timeout=1.0):
                found.append(endpoint)
        except OSError as error:
            log.debug("%s does not accept a TCP connection: %s", endpoint, error)
    return found


def _open_error(cfg: BusConfig, error: Exception) -> BusConnectError:
    text = str(error).split(" at ")[0]
    if cfg.mode == "peer":
        return BusConnectError(f"cannot open the planner's Zenoh session ({cfg.describe()}): "
                               f"{text}")
    there = _listening(cfg.connect or ())
    if there:
        tls = ", or TLS settings that do not match" if cfg.tls is not None or any(
            e.startswith("tls/") for e in there) else ""
        if cfg.credentials is not None:
            return BusAuthError(f"authentication failed: {', '.join(there)} did not let user "
                                f"{cfg.credentials.user!r} in (wrong user name or "
                                f"password{tls})")
        return BusAuthError(f"{', '.join(there)} listens but did not let this session in: the "
                            "planner requires authentication (--zenoh-user NAME with "
                            f"--zenoh-password-file FILE or ${PASSWORD_ENV}){tls}")
    return BusConnectError(f"no Zenoh session ({cfg.describe()}): {text}")


def open_zenoh(cfg: BusConfig) -> zenoh.Session:
    """Open ``cfg``'s Zenoh session (blocking).

    With users (``cfg.auth``) their ``user:password`` dictionary is written to a
    file of mode 0600 in a private temporary directory (0700) for ``zenoh.open`` to
    read, and removed as soon as it returns (Zenoh reads it once, at open). Raises
    :class:`BusAuthError` when the endpoint listens but does not let this session in
    (a wrong password), :class:`BusConnectError` otherwise.
    """
    tmp: str | None = None
    try:
        dictionary = None
        if cfg.auth is not None:
            tmp = tempfile.mkdtemp(prefix="hazfleet-zenoh-")
            dictionary = os.path.join(tmp, "users")
            fd = os.open(dictionary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(cfg.auth.dictionary())
        try:
            session = zenoh.open(zenoh_config(cfg, dictionary_file=dictionary))
        except zenoh.ZError as error:
            raise _open_error(cfg, error) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if cfg.mode == "peer":
        if cfg.auth is None and cfg.insecure and (cfg.exposed or cfg.multicast_scouting):
            log.warning("the Zenoh bus listens on %s with no authentication (--zenoh-insecure): "
                        "anyone who reaches it can pause, abort or recall the mission",
                        ", ".join(cfg.exposed) or "multicast scouting")
        elif cfg.auth is not None and cfg.exposed and not any(
                e.startswith("tls/") for e in cfg.exposed):
            log.info("the Zenoh bus on %s authenticates its users but is not encrypted "
                     "(tls/ endpoints with --zenoh-tls-* would be)", ", ".join(cfg.exposed))
    return session


def free_local_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` for a port free right now (Zenoh does not report port 0's)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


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


# ----------------------------------------------------------------------------- key space

Topic = Literal["round", "belief", "route", "vehicle", "event", "snapshot"]
Role = Literal["planner", "link", "monitor"]


@dataclass(frozen=True)
class KeySpace:
    """The keys of one mission (documented in ``docs/bus.md``)."""

    mission: str

    def __post_init__(self) -> None:
        check_name(self.mission, "mission name")

    @property
    def prefix(self) -> str:
        return f"hazfleet/{self.mission}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    @property
    def round(self) -> str:
        return f"{self.prefix}/round"

    @property
    def belief(self) -> str:
        return f"{self.prefix}/belief"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def snapshot(self) -> str:
        return f"{self.prefix}/snapshot"

    @property
    def control(self) -> str:
        """The operator's control queryable (docs/bus.md): a get with a JSON payload
        ``{"action": ..., "vehicle": ..., "who": ...}``; the reply is the acknowledgement."""
        return f"{self.prefix}/control"

    def route(self, vehicle: str) -> str:
        return f"{self.prefix}/routes/{check_name(vehicle, 'vehicle name')}"

    def vehicle_state(self, vehicle: str) -> str:
        return f"{self.prefix}/vehicles/{check_name(vehicle, 'vehicle name')}/state"

    @property
    def alive_all(self) -> str:
        return f"{self.prefix}/alive/**"

    @property
    def alive_planner(self) -> str:
        return f"{self.prefix}/alive/planner"

    def alive_link(self, vehicle: str) -> str:
        return f"{self.prefix}/alive/links/{check_name(vehicle, 'vehicle name')}"

    def alive_monitor(self, monitor_id: str) -> str:
        return f"{self.prefix}/alive/monitors/{check_name(monitor_id, 'monitor id')}"

    def classify(self, key: str) -> tuple[Topic, str | None] | None:
        """``(topic, vehicle)`` of a data key of this mission, or None if it is not one."""
        head = self.prefix + "/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        match parts:
            case ["round"]:
                return "round", None
            case ["belief"]:
                return "belief", None
            case ["events"]:
                return "event", None
            case ["snapshot"]:
                return "snapshot", None
            case ["routes", name] if _NAME.match(name):
                return "route", name
            case ["vehicles", name, "state"] if _NAME.match(name):
                return "vehicle", name
        return None

    def classify_alive(self, key: str) -> tuple[Role, str] | None:
        """``(role, name)`` of a liveliness key of this mission, or None."""
        head = self.prefix + "/alive/"
        if not key.startswith(head):
            return None
        parts = key[len(head):].split("/")
        match parts:
            case ["planner"]:
                return "planner", "planner"
            case ["links", name] if _NAME.match(name):
                return "link", name
            case ["monitors", name] if _NAME.match(name):
                return "monitor", name
        return None


# ----------------------------------------------------------------------------- planner side


def _one_line(error: ValidationError, what: str) -> str:
    first = error.errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or what
    return f"{what}: {where}: {first.get('msg', 'invalid')}"


class PlannerBus:
    """The planner's side of the bus: publishers, liveliness tokens, the snapshot queryable.

    ``with PlannerBus(cfg) as bus:`` opens a Zenoh peer session (raises
    :class:`BusConnectError` if it cannot listen). Each ``publish_*`` method
    validates its content into the payload model (raising
    :class:`BusMessageError` if it does not fit), stores it in the in-memory
    snapshot, puts its JSON (``congestion_control=BLOCK``) and returns the
    message. Puts take microseconds on loopback, so the asyncio service may call
    these from its event loop; a stalled monitor can block one put for at most
    ``cfg.block_timeout_s`` before Zenoh drops that monitor's link. Methods are
    thread-safe.

    Puts are not delayed until a subscriber matches: a monitor declares its
    subscriber before it queries the snapshot, so a put it missed while its
    declaration was in flight is already in the snapshot it gets.

    ``now`` gives the ``time`` field of every message (wall clock by default;
    inject a simulated clock in SITL and tests). ``events_kept`` is how many
    recent events the snapshot carries.
    """

    def __init__(self, cfg: BusConfig, *, now: Callable[[], float] = time.time,
                 events_kept: int = 50) -> None:
        if cfg.mode != "peer":
            raise BusConfigError("the planner's bus must be a peer session (mode='peer')")
        if events_kept < 1:
            raise BusConfigError(f"events_kept must be >= 1 (got {events_kept})")
        self.cfg = cfg
        self.keys = cfg.keys
        self._now = now
        self._lock = threading.RLock()
        self._session: zenoh.Session | None = None
        self._closed = False
        self._run = ""
        self._seq = 0
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._link_tokens: dict[str, zenoh.LivelinessToken] = {}
        self._links_seen: set[str] = set()
        self._planner_token: zenoh.LivelinessToken | None = None
        self._queryable: zenoh.Queryable | None = None
        self._control: zenoh.Queryable | None = None
        self._round: RoundMessage | None = None
        self._belief: BeliefMessage | None = None
        self._routes: dict[str, RouteMessage] = {}
        self._vehicles: dict[str, VehicleMessage] = {}
        self._events: deque[EventMessage] = deque(maxlen=events_kept)
        self.queries_answered = 0

    # -- lifecycle

    def open(self) -> PlannerBus:
        with self._lock:
            if self._closed:
                raise BusClosedError("this PlannerBus was closed; make a new one")
            if self._session is not None:
                return self
            session = open_zenoh(self.cfg)  # BusConnectError if it cannot listen
            self._session = session
            try:
                self._run = str(session.zid())
                self._planner_token = session.liveliness().declare_token(self.keys.alive_planner)
                self._queryable = session.declare_queryable(
                    self.keys.snapshot, self._on_query, complete=True)
            except BaseException:
                self.close()
                raise
        log.info("bus open: mission %s, %s, run %s", self.cfg.mission, self.cfg.describe(),
                 self._run)
        return self

    def close(self) -> None:
        """Undeclare every token, publisher and queryable and close the session (idempotent)."""
        with self._lock:
            self._closed = True
            session, self._session = self._session, None
            if session is None:
                return
            entities: list[Any] = [*self._link_tokens.values(), *self._publishers.values()]
            if self._planner_token is not None:
                entities.append(self._planner_token)
            if self._queryable is not None:
                entities.append(self._queryable)
            if getattr(self, "_control", None) is not None:
                entities.append(self._control)
                self._control = None
            self._link_tokens.clear()
            self._publishers.clear()
            self._planner_token = self._queryable = None
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as error:  # a broken entity must not keep the session open
                log.debug("undeclare failed: %s", error)
        session.close()
        log.info("bus closed: mission %s", self.cfg.mission)

    def __enter__(self) -> PlannerBus:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def run(self) -> str:
        """This run's id (the session's Zenoh id), as in every message's ``run``."""
        return self._run

    @property
    def seq(self) -> int:
        """The ``seq`` of the last message published."""
        return self._seq

    # -- publishing

    def _session_or_raise(self) -> zenoh.Session:
        if self._session is None:
            raise BusClosedError("the planner bus is not open" if not self._closed
                                 else "the planner bus is closed")
        return self._session

    def _publisher(self, key: str) -> zenoh.Publisher:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._session_or_raise().declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = publisher
        return publisher

    def _publish(self, key: str, model: type[BusMessage], fields: dict[str, Any],
                 store: Callable[[Any], None]) -> Any:
        with self._lock:
            self._session_or_raise()
            seq = self._seq + 1
            try:
                message = model(schema=SCHEMA_VERSION, seq=seq, run=self._run,
                                time=float(self._now()), **fields)
            except ValidationError as error:
                raise BusMessageError(_one_line(error, key)) from None
            self._seq = seq
            store(message)
            self._publisher(key).put(message.to_json())
        return message

    def publish_round(
        self, round_index: int, phase: Phase, *,
        started_at: float | None = None, phase_started_at: float | None = None,
        total_rounds: int | None = None,
        sensing: PlanSummary | Mapping[str, Any] | None = None,
        cleaning: PlanSummary | Mapping[str, Any] | None = None,
    ) -> RoundMessage:
        """Publish ``hazfleet/M/round``.

        ``started_at`` defaults to the previous message's if the round is the
        same, else now; ``phase_started_at`` likewise per (round, phase). A
        plan summary left out is carried over from the previous message of the
        same round (so publishing the cleaning phase keeps the sensing plan).
        """
        now = float(self._now())
        with self._lock:
            last = self._round
            same_round = last is not None and last.round == round_index
            same_phase = same_round and last.phase == phase
            fields = dict(
                round=round_index, phase=phase,
                started_at=started_at if started_at is not None
                else (last.started_at if same_round else now),
                phase_started_at=phase_started_at if phase_started_at is not None
                else (last.phase_started_at if same_phase else now),
                total_rounds=total_rounds if total_rounds is not None
                else (last.total_rounds if last is not None else None),
                sensing=sensing if sensing is not None
                else (last.sensing if same_round else None),
                cleaning=cleaning if cleaning is not None
                else (last.cleaning if same_round else None),
            )
            return self._publish(self.keys.round, RoundMessage, fields,
                                 lambda m: setattr(self, "_round", m))

    def publish_belief(
        self, round_index: int, mu: Sequence[float], sigma: Sequence[float],
        resolved: Sequence[bool], *, site_ids: Sequence[int] | None = None,
    ) -> BeliefMessage:
        """Publish ``hazfleet/M/belief`` from per-site arrays (numpy arrays are fine).

        Site ids default to the array index; ``remaining`` is computed (sum of
        mu over unresolved sites).
        """
        mu_list = [float(x) for x in mu]
        sigma_list = [float(x) for x in sigma]
        resolved_list = [bool(x) for x in resolved]
        ids = list(range(len(mu_list))) if site_ids is None else [int(i) for i in site_ids]
        if not len(mu_list) == len(sigma_list) == len(resolved_list) == len(ids):
            raise BusMessageError(
                f"{self.keys.belief}: mu, sigma, resolved and site_ids differ in length "
                f"({len(mu_list)}, {len(sigma_list)}, {len(resolved_list)}, {len(ids)})")
        try:
            sites = tuple(SiteBelief(id=i, mu=m, sigma=s, resolved=r)
                          for i, m, s, r in zip(ids, mu_list, sigma_list, resolved_list))
        except ValidationError as error:
            raise BusMessageError(_one_line(error, self.keys.belief)) from None
        remaining = math.fsum(s.mu for s in sites if not s.resolved)
        return self._publish(self.keys.belief, BeliefMessage,
                             dict(round=round_index, sites=sites, remaining=remaining),
                             lambda m: setattr(self, "_belief", m))

    def publish_route(
        self, vehicle: str, round_index: int, phase: RoutePhase, sites: Sequence[int],
        distance_km: float, *, loads: Sequence[float] | None = None,
    ) -> RouteMessage:
        """Publish ``hazfleet/M/routes/<vehicle>``: the ordered site ids (depot excluded)."""
        key = self._key(self.keys.route, vehicle)
        fields = dict(vehicle=vehicle, round=round_index, phase=phase,
                      sites=tuple(int(s) for s in sites), distance_km=float(distance_km),
                      loads=None if loads is None else tuple(float(x) for x in loads))
        return self._publish(key, RouteMessage, fields,
                             lambda m: self._routes.__setitem__(vehicle, m))

    def publish_vehicle(
        self, vehicle: str, *, sysid: int, kind: VehicleKind, status: VehicleStatus,
        flavor: str = "", task: str = "", round_index: int | None = None,
        progress: float | None = None, reached: int = 0, total: int = 0,
        lat: float | None = None, lon: float | None = None, battery: float | None = None,
    ) -> VehicleMessage:
        """Publish ``hazfleet/M/vehicles/<vehicle>/state``.

        ``progress`` defaults to ``reached / total`` (0 when total is 0).
        """
        key = self._key(self.keys.vehicle_state, vehicle)
        if progress is None:
            progress = reached / total if total > 0 else 0.0
        fields = dict(vehicle=vehicle, sysid=sysid, kind=kind, flavor=flavor, status=status,
                      task=task, round=round_index, progress=float(progress), reached=reached,
                      total=total, lat=lat, lon=lon, battery=battery)
        return self._publish(key, VehicleMessage, fields,
                             lambda m: self._vehicles.__setitem__(vehicle, m))

    def publish_event(
        self, kind: str, message: str = "", *, level: EventLevel = "info",
        round_index: int | None = None, vehicle: str | None = None,
    ) -> EventMessage:
        """Publish on ``hazfleet/M/events``; ``round_index`` defaults to the current round."""
        with self._lock:
            if round_index is None and self._round is not None:
                round_index = self._round.round
            fields = dict(kind=kind, message=message, level=level, round=round_index,
                          vehicle=vehicle)
            return self._publish(self.keys.events, EventMessage, fields, self._events.append)

    def _key(self, make: Callable[[str], str], vehicle: str) -> str:
        try:
            return make(vehicle)
        except BusConfigError as error:
            raise BusMessageError(str(error)) from None

    # -- liveliness

    def link_alive(self, vehicle: str) -> None:
        """Declare ``hazfleet/M/alive/links/<vehicle>`` (no-op if already declared)."""
        key = self._key(self.keys.alive_link, vehicle)
        with self._lock:
            if vehicle not in self._link_tokens:
                self._link_tokens[vehicle] = \
                    self._session_or_raise().liveliness().declare_token(key)
                self._links_seen.add(vehicle)

    def link_lost(self, vehicle: str) -> None:
        """Undeclare the vehicle's link token (no-op if it has none)."""
        with self._lock:
            token = self._link_tokens.pop(vehicle, None)
        if token is not None:
            token.undeclare()

    @property
    def links(self) -> dict[str, bool]:
        """Every vehicle whose link was declared: whether its token is declared now."""
        with self._lock:
            return {v: v in self._link_tokens for v in sorted(self._links_seen)}

    # -- snapshot

    def snapshot(self) -> SnapshotMessage:
        """The current state as the snapshot queryable replies it."""
        with self._lock:
            return SnapshotMessage(
                schema=SCHEMA_VERSION, seq=self._seq, run=self._run or "-",
                time=float(self._now()), mission=self.cfg.mission, round=self._round,
                belief=self._belief, routes=dict(self._routes), vehicles=dict(self._vehicles),
                events=tuple(self._events), links=self.links,
            )

    # -- operator control

    def serve_control(self, handler: Callable[[str, str | None, str], str | None], *,
                      on_malformed: Callable[[str], None] | None = None) -> None:
        """Answer control queries: ``handler(action, vehicle, who)`` returns None to accept
        (it must only queue the command: it runs on a Zenoh thread) or a refusal reason.
        A payload that is not a control request is refused here and reported to
        ``on_malformed(reason)`` (to journal it). The reply is ``{"accepted": bool,
        "action", "vehicle", "reason"}``. Texts from the request are cut to printable
        characters (``action`` 32, ``vehicle`` and ``who`` 64).

        Who may ask is access control's business (:func:`access_control`): with users
        configured only operators' queries reach this handler; ``who`` is what the
        operator's client says (its Zenoh user name by default)."""
        keys = self.keys

        def text(value: object, limit: int) -> str:
            return "".join(c for c in str(value) if c.isprintable())[:limit]

        def on_query(query: zenoh.Query) -> None:
            with query:
                reason: str | None
                action, vehicle = "", None
                try:
                    raw = query.payload.to_bytes() if query.payload is not None else b""
                    body = json.loads(raw or b"{}")
                    if not isinstance(body, dict):
                        raise ValueError("not a JSON object")
                    action = text(body.get("action", ""), 32)
                    raw_vehicle = body.get("vehicle")
                    vehicle = None if raw_vehicle in (None, "") else text(raw_vehicle, 64)
                    reason = handler(action, vehicle, text(body.get("who", ""), 64))
                except ValueError as error:  # UnicodeDecodeError is one
                    reason = f"not a control request: {text(error, 200)}"
                    if on_malformed is not None:
                        try:
                            on_malformed(reason)
                        except Exception:
                            log.exception("control on_malformed failed")
                except Exception as error:  # the handler's own failure is a refusal
                    log.exception("control handler failed")
                    reason = f"planner error: {error}"
                reply = {"accepted": reason is None, "action": action, "vehicle": vehicle,
                         "reason": reason or ""}
                try:
                    query.reply(keys.control, json.dumps(reply),
                                encoding=zenoh.Encoding.APPLICATION_JSON)
                except Exception:
                    log.exception("control reply failed")

        with self._lock:
            self._control = self._session_or_raise().declare_queryable(keys.control, on_query,
                                                                       complete=True)

    def _on_query(self, query: zenoh.Query) -> None:
        # on a Zenoh thread: build under the lock, serialize and reply outside it
        with query:
            try:
                payload = self.snapshot().to_json()
                query.reply(self.keys.snapshot, payload,
                            encoding=zenoh.Encoding.APPLICATION_JSON)
                self.queries_answered += 1
            except Exception:
                log.exception("snapshot query failed")


# ----------------------------------------------------------------------------- monitor side


@dataclass(frozen=True)
class MessageUpdate:
    """A validated message from a data key (or the snapshot reply)."""

    key: str
    topic: Topic
    name: str | None
    message: BusMessage


@dataclass(frozen=True)
class LivelinessUpdate:
    """A liveliness token of the planner, a link or a monitor appeared or vanished."""

    key: str
    role: Role
    name: str
    alive: bool


@dataclass(frozen=True)
class RejectedUpdate:
    """A payload that did not validate (or a key outside the key space); ignored."""

    key: str
    reason: str


@dataclass(frozen=True)
class SnapshotDone:
    """The snapshot query finished; ``received`` tells whether a planner answered."""

    received: bool


BusUpdate = MessageUpdate | LivelinessUpdate | RejectedUpdate | SnapshotDone


@dataclass
class MonitorStats:
    received: int = 0
    rejected: int = 0
    dropped: int = 0
    snapshots: int = 0


def decode_sample(keys: KeySpace, key: str, payload: bytes) -> MessageUpdate | RejectedUpdate:
    """Validate one data sample of ``keys``'s mission (pure; used on Zenoh threads)."""
    where = keys.classify(key)
    if where is None:
        return RejectedUpdate(key, "not a key of the hazfleet key space")
    topic, name = where
    try:
        message = parse_payload(topic, payload)
    except PayloadError as error:
        return RejectedUpdate(key, str(error))
    vehicle = getattr(message, "vehicle", None)
    if name is not None and vehicle != name:
        return RejectedUpdate(key, f"payload is about {vehicle!r}, the key about {name!r}")
    if isinstance(message, SnapshotMessage) and message.mission != keys.mission:
        return RejectedUpdate(key, f"snapshot of mission {message.mission!r}")
    return MessageUpdate(key, topic, name, message)


class _PendingOpen:
    """A ``zenoh.open`` running in a worker thread whose awaiting task may be cancelled."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._abandoned = False
        self._session: zenoh.Session | None = None

    def run(self, cfg: BusConfig) -> zenoh.Session | None:
        session = open_zenoh(cfg)
        with self._lock:
            if self._abandoned:
                session.close()
                return None
            self._session = session
            return session

    def abandon(self) -> None:
        with self._lock:
            self._abandoned = True
            session, self._session = self._session, None
        if session is not None:
            session.close()


async def open_session(cfg: BusConfig) -> zenoh.Session:
    """Open a session off the event loop; a cancelled open closes its session when it lands."""
    pending = _PendingOpen()
    try:
        session = await asyncio.to_thread(pending.run, cfg)
    except asyncio.CancelledError:
        pending.abandon()
        raise
    if session is None:  # pragma: no cover - only when abandoned, which raised above
        raise asyncio.CancelledError
    return session


class MonitorBus:
    """A monitor's side of the bus (asyncio).

    ``async with MonitorBus(cfg) as bus:`` opens a client session (raises
    :class:`BusConnectError` when no planner listens within
    ``cfg.connect_timeout_s``), declares ``hazfleet/M/alive/monitors/<id>``,
    subscribes to ``hazfleet/M/**`` and ``hazfleet/M/alive/**`` (with history)
    and asks the snapshot queryable once. ``async for update in bus.updates()``
    then yields :data:`BusUpdate` items in arrival order: the snapshot reply, a
    :class:`SnapshotDone`, live messages, liveliness changes and rejected
    payloads. When the planner's token reappears after vanishing (a restart,
    or a link Zenoh closed) the snapshot is asked again.

    Payloads are validated on Zenoh's threads and handed to the loop; at most
    ``queue_size`` updates wait, newer ones are dropped and counted in
    ``stats.dropped``. Nothing here ever publishes to the planner's keys, so
    joining and leaving cannot disturb it.
    """

    def __init__(self, cfg: BusConfig, *, snapshot_timeout_s: float = 2.0,
                 queue_size: int = 10_000) -> None:
        if cfg.mode != "client":
            raise BusConfigError("a monitor's bus must be a client session (mode='client')")
        self.cfg = cfg
        self.keys = cfg.keys
        self.snapshot_timeout_s = snapshot_timeout_s
        self.queue_size = queue_size
        self.stats = MonitorStats()
        self.monitor_id = ""
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[BusUpdate | None] = asyncio.Queue()
        self._closed = False
        self._planner_alive: bool | None = None

    async def __aenter__(self) -> MonitorBus:
        if self._closed or self._session is not None:
            raise BusClosedError("a MonitorBus opens once")
        self._loop = asyncio.get_running_loop()
        self._session = await open_session(self.cfg)
        try:
            session = self._session
            self.monitor_id = str(session.zid())
            self._entities.append(session.declare_subscriber(self.keys.all, self._on_sample))
            self._entities.append(session.liveliness().declare_subscriber(
                self.keys.alive_all, self._on_alive, history=True))
            self._entities.append(
                session.liveliness().declare_token(self.keys.alive_monitor(self.monitor_id)))
            self.request_snapshot()
        except BaseException:
            self.close()
            raise
        log.info("monitor %s joined mission %s (%s)", self.monitor_id, self.cfg.mission,
                 self.cfg.describe())
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent); ends ``updates()``."""
        if self._closed:
            return
        self._closed = True
        session, self._session = self._session, None
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as error:
                log.debug("undeclare failed: %s", error)
        self._entities.clear()
        if session is not None:
            session.close()
        self._queue.put_nowait(None)

    def request_snapshot(self) -> None:
        """Ask the snapshot queryable; the reply and a :class:`SnapshotDone` arrive as updates."""
        if self._session is None:
            raise BusClosedError("the monitor bus is not open")
        received = [False]

        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is None:
                self._hand(RejectedUpdate(self.keys.snapshot, f"query error: {reply.err}"))
                return
            update = decode_sample(self.keys, str(sample.key_expr), sample.payload.to_bytes())
            if isinstance(update, MessageUpdate) and update.topic == "snapshot":
                received[0] = True
            self._hand(update)

        def on_done() -> None:
            self._hand(SnapshotDone(received[0]))

        self._session.get(self.keys.snapshot, zenoh.handlers.Callback(on_reply, on_done),
                          timeout=self.snapshot_timeout_s)

    def pending(self) -> list[BusUpdate]:
        """Take the updates already waiting, without blocking."""
        taken: list[BusUpdate] = []
        while not self._queue.empty():
            update = self._queue.get_nowait()
            if update is None:  # closed: keep the end marker for updates()
                self._queue.put_nowait(None)
                break
            taken.append(update)
        return taken

    async def updates(self) -> AsyncIterator[BusUpdate]:
        """Yield updates until the bus is closed."""
        while True:
            update = await self._queue.get()
            if update is None:
                return
            yield update

    # -- Zenoh threads

    def _hand(self, update: BusUpdate) -> None:
        loop = self._loop
        if loop is None or self._closed:
            return
        try:
            loop.call_soon_threadsafe(self._enqueue, update)
        except RuntimeError:  # the loop is closed: we are shutting down
            pass

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            if sample.kind != zenoh.SampleKind.PUT:
                return
            self._hand(decode_sample(self.keys, key, sample.payload.to_bytes()))
        except Exception:
            log.exception("monitor sample callback failed")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            where = self.keys.classify_alive(key)
            if where is None:
                self._hand(RejectedUpdate(key, "not a liveliness key of the key space"))
                return
            self._hand(LivelinessUpdate(key, where[0], where[1],
                                        sample.kind == zenoh.SampleKind.PUT))
        except Exception:
            log.exception("monitor liveliness callback failed")

    # -- loop thread

    def _enqueue(self, update: BusUpdate) -> None:
        if self._closed:
            return
        if isinstance(update, RejectedUpdate):
            self.stats.rejected += 1
            log.debug("rejected payload on %s: %s", update.key, update.reason)
        elif isinstance(update, MessageUpdate):
            self.stats.received += 1
            if update.topic == "snapshot":
                self.stats.snapshots += 1
        elif isinstance(update, LivelinessUpdate) and update.role == "planner":
            came_back = update.alive and self._planner_alive is False
            self._planner_alive = update.alive
            if came_back:
                log.info("planner of %s is back: asking the snapshot again", self.cfg.mission)
                try:
                    self.request_snapshot()
                except (BusClosedError, zenoh.ZError) as error:
                    log.warning("cannot ask the snapshot again: %s", error)
        if self._queue.qsize() >= self.queue_size:
            self.stats.dropped += 1
            if self.stats.dropped == 1:
                log.warning("monitor is falling behind: dropping updates")
            return
        self._queue.put_nowait(update)


async def discover_missions(connect: Sequence[str], *, timeout_s: float = 3.0,
                            multicast_scouting: bool = False,
                            credentials: Credentials | None = None,
                            tls: BusTls | None = None) -> list[str]:
    """The missions whose planner is alive behind ``connect`` (liveliness query).

    Raises :class:`BusConnectError` if nothing listens there (:class:`BusAuthError` if
    it does not let these credentials in).
    """
    cfg = BusConfig(mission="discovery", mode="client", connect=tuple(connect),
                    multicast_scouting=multicast_scouting, connect_timeout_s=timeout_s,
                    credentials=credentials, tls=tls)
    session = await open_session(cfg)
    try:
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()
        found: set[str] = set()
        pattern = re.compile(r"^hazfleet/([^/]+)/alive/planner$")

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                match = pattern.match(str(reply.ok.key_expr))
                if match:
                    found.add(match.group(1))

        def on_done() -> None:
            try:
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result(None))
            except RuntimeError:
                pass

        session.liveliness().get("hazfleet/*/alive/planner",
                                 zenoh.handlers.Callback(on_reply, on_done), timeout=timeout_s)
        await asyncio.wait_for(done, timeout_s + 1.0)
        return sorted(found)
    finally:
        session.close()


CONTROL_ACTIONS = ("pause", "resume", "abort", "recall")


async def _planner_alive(session: zenoh.Session, keys: KeySpace, timeout_s: float) -> bool:
    """Whether the mission's planner token answers a liveliness query (off the loop)."""

    def ask() -> bool:
        replies = session.liveliness().get(keys.alive_planner, timeout=timeout_s)
        return any(r.ok is not None for r in replies)

    try:
        return await asyncio.to_thread(ask)
    except zenoh.ZError:
        return False


async def send_control(cfg: BusConfig, action: str, vehicle: str | None = None, *,
                       who: str = "", timeout_s: float = 5.0) -> dict[str, Any]:
    """Ask the planner of ``cfg.mission`` to ``action`` (a control query); returns its
    acknowledgement ``{"accepted", "action", "vehicle", "reason"}``.

    ``who`` defaults to ``cfg.credentials.user``. Raises :class:`BusAuthError` if the
    endpoint does not let these credentials in, :class:`BusConnectError` if nothing
    listens, :class:`BusRefusedError` if the planner is alive but the request got no
    answer (access control dropped it: not an operator), :class:`BusError` if no
    planner of that mission answers within ``timeout_s``.
    """
    if not who and cfg.credentials is not None:
        who = cfg.credentials.user
    session = await open_session(cfg)
    try:
        loop = asyncio.get_running_loop()
        done: asyncio.Future[dict[str, Any] | None] = loop.create_future()

        def settle(value: dict[str, Any] | None) -> None:
            try:
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result(value))
            except RuntimeError:
                pass

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                try:
                    ack = json.loads(reply.ok.payload.to_bytes())
                except ValueError:
                    ack = None
                settle(ack if isinstance(ack, dict) else
                       {"accepted": False, "reason": "unreadable acknowledgement"})

        body = json.dumps({"action": action, "vehicle": vehicle, "who": who})
        session.get(cfg.keys.control, zenoh.handlers.Callback(on_reply, lambda: settle(None)),
                    payload=body, timeout=timeout_s)
        ack = await asyncio.wait_for(done, timeout_s + 1.0)
        if ack is None:
            # a query access control drops gets no reply, like one nobody serves: the
            # planner's token (which viewers may see) tells the two apart
            as_user = f" for user {cfg.credentials.user!r}" if cfg.credentials else ""
            if await _planner_alive(session, cfg.keys, min(timeout_s, 2.0)):
                if cfg.credentials is None:  # an open bus: no access control to blame
                    raise BusError(f"the planner of mission {cfg.mission} is alive but did "
                                   "not answer the control request (it does not take control "
                                   "yet?)")
                raise BusRefusedError(
                    f"refused: no permission{as_user} to control mission {cfg.mission}: its "
                    "planner is alive but the control request got no answer (a viewer's "
                    "credentials? or the planner does not take control yet)")
            raise BusError(f"no planner of mission {cfg.mission} answered the control request "
                           f"(none is running there, or no permission{as_user})")
        return ack
    finally:
        session.close()


__all__ = [
    "CONTROL_ACTIONS", "send_control",
    "LOCAL_VIEWER", "PASSWORD_ENV", "ROLES", "BusAuth", "BusAuthError", "BusRefusedError",
    "BusTls", "BusUser", "Credentials", "access_control", "check_user", "credentials_from_args",
    "endpoint_host", "is_loopback_endpoint", "open_zenoh", "read_password_file",
    "tls_from_args",
    "DEFAULT_ENDPOINT", "DEFAULT_PORT", "BusClosedError", "BusConfig", "BusConfigError",
    "BusConnectError", "BusError", "BusMessageError", "BusUpdate", "KeySpace",
    "LivelinessUpdate", "MessageUpdate", "MonitorBus", "MonitorStats", "PlannerBus",
    "RejectedUpdate", "SnapshotDone", "add_zenoh_arguments", "bus_config_from_args",
    "check_endpoint", "check_name", "decode_sample", "discover_missions", "free_local_endpoint",
    "open_session", "zenoh_config",
]

