"""The bus's configuration: where a session listens and connects and who it is; opening it.

:class:`BusConfig` says where a session listens and connects and who it is
(endpoints: planner/bus/endpoints.py; users and access control: planner/bus/auth.py;
certificates: planner/bus/tls.py); :func:`zenoh_config` turns it into Zenoh's
settings, :func:`open_zenoh` (blocking) and :func:`open_session` (asyncio) open it.
Who may connect (docs/bus.md, "Authentication and access control"): a planner given a
users file (:class:`~planner.bus.auth.BusAuth`) lets in only those users and, by
Zenoh access control (:func:`~planner.bus.auth.access_control`), lets viewers read
and operators also send control requests. Without one it listens on loopback only
(:class:`BusConfig` refuses anything else unless ``insecure``). The ``--zenoh-*``
command-line options that build one: planner/bus/options.py.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import shutil
import socket
import tempfile
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import zenoh

from planner.bus.auth import PASSWORD_ENV, BusAuth, Credentials, access_control
from planner.bus.endpoints import (
    DEFAULT_ENDPOINT,
    check_endpoint,
    endpoint_host,
    is_loopback_endpoint,
)
from planner.bus.errors import BusAuthError, BusConfigError, BusConnectError
from planner.bus.keys import KeySpace, check_name
from planner.bus.tls import BusTls

log = logging.getLogger("planner.bus")  # one logger name for the whole bus, as before the split

Mode = Literal["peer", "client"]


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
