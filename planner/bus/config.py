"""The bus's configuration: endpoints, sessions, users, access control, TLS, command-line options.

:class:`BusConfig` says where a session listens and connects and who it is;
:func:`open_zenoh` (blocking) and :func:`open_session` (asyncio) open it. Who may
connect (docs/bus.md, "Authentication and access control"): a planner given a
users file (:class:`BusAuth`) lets in only those users and, by Zenoh access control
(:func:`access_control`), lets viewers read and operators also send control
requests. Without one it listens on loopback only (:class:`BusConfig` refuses
anything else unless ``insecure``).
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
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import zenoh

from planner.bus.errors import BusAuthError, BusConfigError, BusConnectError
from planner.bus.keys import KeySpace, check_name

log = logging.getLogger("planner.bus")  # one logger name for the whole bus, as before the split

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"

_ENDPOINT = re.compile(r"^[a-z][a-z0-9\-]*/\S+$")

Mode = Literal["peer", "client"]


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
             [f"{p}/alive/**", KeySpace.PLANNERS]),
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
    return proto.startswith("unixsock") or is_loopback_host(host)


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) names this machine only."""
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
