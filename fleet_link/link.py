"""MAVLink 2 over asyncio UDP, using pymavlink's codec.

:class:`MavlinkLink` owns one UDP socket. Connection strings follow pymavlink:

* ``udpin:HOST:PORT`` -- bind HOST:PORT and learn peers from what arrives
  (port 0 lets the OS choose; :attr:`MavlinkLink.local_address` tells which);
* ``udpout:HOST:PORT`` -- send to HOST:PORT from an OS-chosen local port.
  A vehicle on a ``udpin`` socket sends nothing until it hears us, so our
  ground-station HEARTBEAT goes out at 1 Hz from the moment the link opens.

Outgoing messages are encoded by a single ``MAVLink`` encoder with our
srcSystem/srcComponent (255/190 by default); incoming bytes go to one parser
per peer address (robust parsing), so an interleaving of two peers' streams
can never splice their packets. UDP carries whole packets, so bytes left over
at the end of a datagram (a truncated packet) are counted and dropped rather
than allowed to swallow the start of the next datagram. Corrupt, truncated or random bytes never
raise out of :meth:`MavlinkLink.feed_datagram`; they are counted in
:attr:`LinkCounters.parse_errors`.

Every decoded message passes through the :class:`~fleet_link.registry.VehicleRegistry`
first: only messages from the peer owning their sysid reach the subscribers
of that sysid, so a message from an unknown sysid, or from a second peer
claiming a sysid, never reaches another vehicle's state.

Time is injected: ``now`` (monotonic seconds, default :func:`time.monotonic`,
which is also asyncio's loop clock) drives the registry; the optional
:class:`~fleet_link.tlog.TlogWriter` has its own wall clock.

**Signing.** With ``signing=`` a :class:`~fleet_link.signing.SigningConfig`, the
one encoder signs everything sent (its timestamp starts from the config's
injected wall clock and never lags it, so a restarted link is always ahead of
its previous life), and every per-peer parser checks signatures against one
:class:`~fleet_link.signing.SigningSession`: the parsers share one stream
timestamp table, so a captured packet replayed from another source port is
still a replay. Unsigned, wrongly signed and replayed packets are dropped
before the registry sees them, and counted per peer
(:attr:`LinkCounters.signing_by_peer`) and in total (``signed_ok``,
``unsigned_allowed``, ``unsigned_dropped``, ``bad_signature``, ``replayed``).
RADIO_STATUS and RADIO pass unsigned. SETUP_SIGNING (which carries a key) is
never written to the tlog, sent or received.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import (
    ConnectionStringError,
    LinkClosedError,
    ReplyTimeoutError,
    VehicleNotFoundError,
)
from fleet_link.registry import (
    RegistryEvent,
    VehicleInfo,
    VehicleRegistry,
    check_compid,
    check_sysid,
)
from fleet_link.signing import (
    REJECT_REASON,
    SETUP_SIGNING_ID,
    SigningConfig,
    SigningCounters,
    SigningSession,
    totals_dict,
)
from fleet_link.tlog import TlogWriter

__all__ = [
    "Endpoint",
    "LinkConfig",
    "LinkCounters",
    "MavlinkLink",
    "Subscription",
    "parse_connection_string",
    "open_link",
]

log = logging.getLogger(__name__)

Peer = tuple[str, int]
MessageCallback = Callable[[Any, Peer], None]
EventCallback = Callable[[RegistryEvent], None]


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``mode`` is ``"udpin"`` or ``"udpout"``."""

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_connection_string(url: str) -> Endpoint:
    """Parse ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (``udp:`` means udpin, as in pymavlink).

    ``udpin://HOST:PORT`` (MAVSDK style) is accepted too. Raises
    :class:`~fleet_link.errors.ConnectionStringError` with the reason.
    """
    if not isinstance(url, str) or not url:
        raise ConnectionStringError(f"empty connection string {url!r}")
    text = url.strip().replace("://", ":", 1)
    scheme, sep, rest = text.partition(":")
    if not sep:
        raise ConnectionStringError(
            f"connection string {url!r} must look like udpin:HOST:PORT or udpout:HOST:PORT"
        )
    scheme = scheme.lower()
    if scheme == "udp":
        scheme = "udpin"
    if scheme not in ("udpin", "udpout"):
        raise ConnectionStringError(
            f"connection string {url!r}: unsupported scheme {scheme!r} (use udpin or udpout)"
        )
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text:
        raise ConnectionStringError(f"connection string {url!r} has no :PORT")
    try:
        port = int(port_text)
    except ValueError:
        raise ConnectionStringError(
            f"connection string {url!r}: port {port_text!r} is not a number"
        ) from None
    if not 0 <= port <= 65535:
        raise ConnectionStringError(f"connection string {url!r}: port {port} is outside 0..65535")
    if scheme == "udpout" and port == 0:
        raise ConnectionStringError(f"connection string {url!r}: udpout needs a real port")
    if not host:
        host = "0.0.0.0" if scheme == "udpin" else "127.0.0.1"
    host = host.strip("[]")
    return Endpoint(scheme, host, port)


@dataclass(frozen=True)
class LinkConfig:
    """Link settings. Times in seconds."""

    source_system: int = 255
    source_component: int = 190
    heartbeat_interval: float = 1.0
    link_loss_timeout: float = 3.0
    housekeeping_interval: float = 0.25
    max_peers: int = 256  # parsers kept per peer address (LRU beyond this)

    def __post_init__(self) -> None:
        check_sysid(self.source_system)
        check_compid(self.source_component)
        if self.heartbeat_interval <= 0 or self.housekeeping_interval <= 0:
            raise ValueError("intervals must be positive")
        if self.max_peers < 1:
            raise ValueError("max_peers must be >= 1")


@dataclass
class LinkCounters:
    """What went through the link (mutable counters)."""

    datagrams_received: int = 0
    bytes_received: int = 0
    messages_received: int = 0
    parse_errors: int = 0  # bad CRC, junk bytes, truncated packets, parser exceptions
    unknown_messages: int = 0  # valid packets whose message id is not in the common dialect
    messages_sent: int = 0
    send_errors: int = 0
    callback_errors: int = 0
    # signing (all zero without a key): see fleet_link.signing
    signed_ok: int = 0
    unsigned_allowed: int = 0  # RADIO_STATUS / RADIO let through unsigned
    unsigned_dropped: int = 0
    bad_signature: int = 0
    replayed: int = 0
    signing_by_peer: dict[Peer, SigningCounters] = field(default_factory=dict)

    @property
    def signing_dropped(self) -> int:
        """Every packet the signing checks refused."""
        return self.unsigned_dropped + self.bad_signature + self.replayed

    def signing_dict(self) -> dict[str, Any]:
        """The signing totals and, under ``by_peer``, each peer's (``"HOST:PORT"`` keys)."""
        return {**totals_dict(self),
                "by_peer": {f"{h}:{p}": c.as_dict() for (h, p), c in self.signing_by_peer.items()}}


class Subscription:
    """Handle returned by :meth:`MavlinkLink.subscribe`; :meth:`close` removes it (idempotent)."""

    def __init__(self, remove: Callable[[], None]) -> None:
        self._remove: Callable[[], None] | None = remove

    def close(self) -> None:
        """Stop delivering messages to this subscription."""
        if self._remove is not None:
            remove, self._remove = self._remove, None
            remove()

    @property
    def active(self) -> bool:
        """True until :meth:`close` is called."""
        return self._remove is not None

    def __enter__(self) -> Subscription:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, link: MavlinkLink) -> None:
        self._link = link

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self._link.feed_datagram(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        log.debug("udp error: %s", exc)


class MavlinkLink:
    """One UDP socket speaking MAVLink 2 to any number of vehicles.

    Create with :func:`open_link` (or construct and ``await link.start()``).
    Without :meth:`start`, :meth:`feed_datagram` still works, which is how the
    parser and registry are tested without sockets.
    """

    def __init__(
        self,
        endpoint: Endpoint | str,
        config: LinkConfig | None = None,
        *,
        now: Callable[[], float] = time.monotonic,
        tlog: TlogWriter | None = None,
        signing: SigningConfig | None = None,
        link_id: int | None = None,
    ) -> None:
        self.endpoint = (
            parse_connection_string(endpoint) if isinstance(endpoint, str) else endpoint
        )
        self.config = config or LinkConfig()
        self.now = now
        self.tlog = tlog
        self.registry = VehicleRegistry(now, self.config.link_loss_timeout)
        self.counters = LinkCounters()
        self._encoder = mavlink2.MAVLink(
            None, srcSystem=self.config.source_system, srcComponent=self.config.source_component
        )
        self._parsers: OrderedDict[Peer, mavlink2.MAVLink] = OrderedDict()
        self.signing: SigningSession | None = None
        if signing is not None:
            self.signing = SigningSession(signing, self.counters, link_id=link_id,
                                          max_peers=self.config.max_peers)
            self.counters.signing_by_peer = self.signing.by_peer  # the same dict, kept live
            self.signing.attach_encoder(self._encoder)
        self._subs: dict[int | None, dict[int, MessageCallback]] = {}
        self._event_listeners: dict[int, EventCallback] = {}
        self._next_id = 0
        self._transport: asyncio.DatagramTransport | None = None
        self._tasks: list[asyncio.Task] = []
        self._closed = False
        self.local_address: Peer | None = None

    # ------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        """Open the UDP socket and start the heartbeat and link-loss tasks."""
        if self._closed:
            raise LinkClosedError("link is closed")
        loop = asyncio.get_running_loop()
        if self.endpoint.mode == "udpin":
            local = (self.endpoint.host, self.endpoint.port)
        else:
            local = ("127.0.0.1" if self.endpoint.host.startswith("127.") else "0.0.0.0", 0)
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _Protocol(self), local_addr=local
        )
        self._transport = transport  # type: ignore[assignment]
        sockname = transport.get_extra_info("sockname")
        self.local_address = (sockname[0], sockname[1])
        log.info("link %s open on %s:%d", self.endpoint, *self.local_address)
        self._tasks = [
            asyncio.create_task(self._heartbeat_loop(), name="fleet_link-heartbeat"),
            asyncio.create_task(self._housekeeping_loop(), name="fleet_link-housekeeping"),
        ]

    async def close(self) -> None:
        """Stop tasks, close the socket and the tlog. Idempotent."""
        if self._closed:
            return
        self._closed = True
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self.tlog is not None:
            self.tlog.close()

    @property
    def closed(self) -> bool:
        """True after :meth:`close`."""
        return self._closed

    async def __aenter__(self) -> MavlinkLink:
        if self._transport is None:
            await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --------------------------------------------------------------- receive
    def feed_datagram(self, data: bytes, peer: Peer) -> list[Any]:
        """Decode ``data`` from ``peer``, update the registry and dispatch.

        Never raises. Returns the messages that were routed to subscribers
        (useful in tests).
        """
        routed: list[Any] = []
        self.counters.datagrams_received += 1
        self.counters.bytes_received += len(data)
        if not data:  # a zero-length datagram carries no packet: junk, counted
            self.counters.parse_errors += 1
            return routed
        parser = self._parser_for(peer)
        try:
            messages = parser.parse_buffer(bytes(data)) or []
        except Exception as exc:  # pymavlink may raise on pathological input
            self.counters.parse_errors += 1
            log.debug("parser error from %s: %s", peer, exc)
            self._parsers.pop(peer, None)
            return routed
        if parser.buf_len() > 0:
            # UDP carries whole packets: bytes left over at the end of a datagram
            # are a truncated packet. Drop them so they cannot swallow the start
            # of the next datagram.
            self.counters.parse_errors += 1
            self._parsers.pop(peer, None)
        for msg in messages:
            try:
                mtype = msg.get_type()
            except Exception:  # pragma: no cover - defensive
                self.counters.parse_errors += 1
                continue
            if mtype == "BAD_DATA":
                if self.signing is not None and getattr(msg, "reason", "") == REJECT_REASON:
                    continue  # refused by the signing checks: counted by kind there
                self.counters.parse_errors += 1
                continue
            if mtype.startswith("UNKNOWN"):
                # A valid packet of a message outside the common dialect (e.g.
                # ArduPilot's ardupilotmega extras): not an error, not routed.
                self.counters.unknown_messages += 1
                continue
            self.counters.messages_received += 1
            if msg.get_msgId() == SETUP_SIGNING_ID:
                continue  # a key in the clear: never logged, never routed
            if self.tlog is not None:
                with contextlib.suppress(Exception):
                    self.tlog.write(msg.get_msgbuf())
            routable, events = self.registry.accept(msg, peer)
            for event in events:
                self._emit(event)
            if routable:
                routed.append(msg)
                self._dispatch(msg, peer)
        return routed

    def _parser_for(self, peer: Peer) -> mavlink2.MAVLink:
        parser = self._parsers.get(peer)
        if parser is None:
            if self.signing is not None:
                parser = self.signing.new_parser(peer)
            else:
                parser = mavlink2.MAVLink(None)
                parser.robust_parsing = True
            self._parsers[peer] = parser
            while len(self._parsers) > self.config.max_peers:
                self._parsers.popitem(last=False)
        else:
            self._parsers.move_to_end(peer)
        return parser

    def _dispatch(self, msg: Any, peer: Peer) -> None:
        sysid = msg.get_srcSystem()
        for key in (sysid, None):
            for callback in list(self._subs.get(key, {}).values()):
                try:
                    callback(msg, peer)
                except Exception:
                    self.counters.callback_errors += 1
                    log.exception("message callback failed")

    def _emit(self, event: RegistryEvent) -> None:
        for callback in list(self._event_listeners.values()):
            try:
                callback(event)
            except Exception:
                self.counters.callback_errors += 1
                log.exception("event callback failed")

    # ---------------------------------------------------------- subscribers
    def subscribe(self, sysid: int | None, callback: MessageCallback) -> Subscription:
        """Call ``callback(msg, peer)`` for every routable message from ``sysid`` (None: all)."""
        if sysid is not None:
            check_sysid(sysid)
        self._next_id += 1
        key = self._next_id
        self._subs.setdefault(sysid, {})[key] = callback

        def remove() -> None:
            bucket = self._subs.get(sysid)
            if bucket is not None:
                bucket.pop(key, None)
                if not bucket:
                    del self._subs[sysid]

        return Subscription(remove)

    def add_event_listener(self, callback: EventCallback) -> Subscription:
        """Call ``callback(event)`` for registry events (appeared, lost, returned, clash)."""
        self._next_id += 1
        key = self._next_id
        self._event_listeners[key] = callback
        return Subscription(lambda: self._event_listeners.pop(key, None))

    @property
    def subscription_count(self) -> int:
        """Number of live message subscriptions (tests use it to find leaks)."""
        return sum(len(b) for b in self._subs.values())

    # ------------------------------------------------------------------ send
    def encode(self, msg: Any) -> bytes:
        """Encode ``msg`` with our srcSystem/srcComponent and the next sequence number
        (signed when the link has a key)."""
        if self.signing is not None:
            self.signing.stamp()
        buf = msg.pack(self._encoder)
        self._encoder.seq = (self._encoder.seq + 1) % 256
        return buf

    def send(self, msg: Any, peer: Peer | None = None) -> None:
        """Encode and send ``msg`` to ``peer`` (default: every known destination)."""
        if self._closed:
            raise LinkClosedError("link is closed")
        if msg.get_msgId() == SETUP_SIGNING_ID:
            raise ValueError("fleet_link does not send SETUP_SIGNING (it would put a key on "
                             "the air and in the tlog); provision keys with MAVProxy")
        buf = self.encode(msg)
        destinations = [peer] if peer is not None else self._broadcast_destinations()
        for dest in destinations:
            self._sendto(buf, dest)
        if self.tlog is not None and destinations:
            self.tlog.write(buf)

    def send_to_vehicle(self, sysid: int, msg: Any) -> None:
        """Send ``msg`` to the peer owning ``sysid`` (udpout: the configured address)."""
        check_sysid(sysid)
        peer = self.registry.owner_peer(sysid)
        if peer is None:
            if self.endpoint.mode == "udpout":
                peer = (self.endpoint.host, self.endpoint.port)
            else:
                raise VehicleNotFoundError(f"no heartbeat from sysid {sysid} yet")
        self.send(msg, peer)

    def _broadcast_destinations(self) -> list[Peer]:
        dests: list[Peer] = []
        if self.endpoint.mode == "udpout":
            dests.append((self.endpoint.host, self.endpoint.port))
        for info in self.registry.vehicles(include_lost=True):
            if info.peer not in dests:
                dests.append(info.peer)  # type: ignore[arg-type]
        return dests

    def _sendto(self, buf: bytes, dest: Peer) -> None:
        if self._transport is None:
            self.counters.send_errors += 1
            return
        try:
            self._transport.sendto(buf, dest)
            self.counters.messages_sent += 1
        except (OSError, ValueError) as exc:
            self.counters.send_errors += 1
            log.debug("sendto %s failed: %s", dest, exc)

    def heartbeat_message(self) -> Any:
        """Our ground-station HEARTBEAT (type GCS, autopilot INVALID, state ACTIVE)."""
        return mavlink2.MAVLink_heartbeat_message(
            type=mavlink2.MAV_TYPE_GCS,
            autopilot=mavlink2.MAV_AUTOPILOT_INVALID,
            base_mode=0,
            custom_mode=0,
            system_status=mavlink2.MAV_STATE_ACTIVE,
            mavlink_version=3,
        )

    async def _heartbeat_loop(self) -> None:
        while True:
            with contextlib.suppress(LinkClosedError):
                self.send(self.heartbeat_message())
            await asyncio.sleep(self.config.heartbeat_interval)

    async def _housekeeping_loop(self) -> None:
        while True:
            await asyncio.sleep(self.config.housekeeping_interval)
            for event in self.registry.check_timeouts():
                self._emit(event)

    # --------------------------------------------------------------- waiting
    async def wait_for_message(
        self,
        sysid: int | None,
        predicate: Callable[[Any], bool],
        timeout: float,
    ) -> Any:
        """Await the first routable message from ``sysid`` satisfying ``predicate``.

        The subscription and future are always cleaned up, on success,
        timeout (:class:`~fleet_link.errors.ReplyTimeoutError`) or cancellation.
        """
        loop = asyncio.get_running_loop()
        fut: asyncio.Future = loop.create_future()

        def on_msg(msg: Any, _peer: Peer) -> None:
            if not fut.done() and predicate(msg):
                fut.set_result(msg)

        sub = self.subscribe(sysid, on_msg)
        try:
            return await asyncio.wait_for(fut, timeout)
        except TimeoutError:
            raise ReplyTimeoutError(f"no matching reply from sysid {sysid} in {timeout:g} s") from None
        finally:
            sub.close()
            if not fut.done():
                fut.cancel()

    async def wait_for_vehicle(
        self, sysid: int | None = None, timeout: float = 10.0
    ) -> VehicleInfo:
        """Await a heartbeat from vehicle ``sysid`` (None: any vehicle) and return its record.

        Raises :class:`~fleet_link.errors.VehicleNotFoundError` on timeout.
        """
        if sysid is not None:
            check_sysid(sysid)

        def found() -> VehicleInfo | None:
            if sysid is None:
                vehicles = self.registry.vehicles()
                return vehicles[0] if vehicles else None
            info = self.registry.vehicle_for(sysid)
            return info if info is not None and not info.lost else None

        info = found()
        if info is not None:
            return info
        try:
            await self.wait_for_message(
                sysid,
                lambda m: m.get_type() == "HEARTBEAT" and found() is not None,
                timeout,
            )
        except ReplyTimeoutError:
            what = "any vehicle" if sysid is None else f"sysid {sysid}"
            raise VehicleNotFoundError(f"no heartbeat from {what} within {timeout:g} s") from None
        info = found()
        assert info is not None
        return info

    def vehicles(self) -> Iterable[VehicleInfo]:
        """Live vehicles in the registry."""
        return self.registry.vehicles()


async def open_link(
    url: str | Endpoint,
    config: LinkConfig | None = None,
    *,
    now: Callable[[], float] = time.monotonic,
    tlog: TlogWriter | None = None,
    signing: SigningConfig | None = None,
) -> MavlinkLink:
    """Create and start a :class:`MavlinkLink` for a connection string (signed with
    ``signing``'s key if given)."""
    link = MavlinkLink(url, config, now=now, tlog=tlog, signing=signing)
    await link.start()
    return link
