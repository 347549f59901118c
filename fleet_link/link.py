"""MAVLink 2 over asyncio UDP: :class:`MavlinkLink`, one socket to any number of vehicles.

A link is opened for a connection string (:mod:`fleet_link.endpoint`): ``udpin``
binds and learns peers from what arrives (:attr:`MavlinkLink.local_address` tells
which port), ``udpout`` sends to a fixed address. A vehicle on a ``udpin`` socket
sends nothing until it hears us, so our ground-station HEARTBEAT goes out at 1 Hz
from the moment the link opens.

Outgoing messages are encoded by a single ``MAVLink`` encoder with our
srcSystem/srcComponent (255/190 by default); incoming datagrams are decoded by
:class:`fleet_link.codec.PeerDecoder` (one parser per peer; junk never raises out of
:meth:`MavlinkLink.feed_datagram`, it is counted in
:attr:`~fleet_link.endpoint.LinkCounters.parse_errors`).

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
(:attr:`~fleet_link.endpoint.LinkCounters.signing_by_peer`) and in total
(``signed_ok``, ``unsigned_allowed``, ``unsigned_dropped``, ``bad_signature``,
``replayed``). RADIO_STATUS and RADIO pass unsigned. SETUP_SIGNING (which carries a
key) is never written to the tlog, sent or received.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import socket
import time
from collections.abc import Callable, Iterable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.codec import PeerDecoder
from fleet_link.endpoint import Endpoint, LinkConfig, LinkCounters, Peer, parse_connection_string
from fleet_link.errors import LinkClosedError, ReplyTimeoutError, VehicleNotFoundError
from fleet_link.registry import RegistryEvent, VehicleInfo, VehicleRegistry, check_sysid
from fleet_link.signing import SETUP_SIGNING_ID, SigningConfig, SigningSession
from fleet_link.tlog import TlogWriter

__all__ = ["MavlinkLink", "Subscription", "open_link"]

log = logging.getLogger(__name__)

MessageCallback = Callable[[Any, Peer], None]
EventCallback = Callable[[RegistryEvent], None]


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
        self.signing: SigningSession | None = None
        if signing is not None:
            self.signing = SigningSession(signing, self.counters, link_id=link_id,
                                          max_peers=self.config.max_peers)
            self.counters.signing_by_peer = self.signing.by_peer  # the same dict, kept live
            self.counters.signing_by_sysid = self.signing.by_sysid
            self.signing.attach_encoder(self._encoder)
        self._decoder = PeerDecoder(self.counters, max_peers=self.config.max_peers,
                                    signing=self.signing)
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
        if self.config.receive_buffer:
            sock = transport.get_extra_info("socket")
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.config.receive_buffer)
            except OSError as exc:  # a platform that refuses the size: its default
                log.warning("link %s: receive buffer of %d bytes refused (%s)",
                            self.endpoint, self.config.receive_buffer, exc)
            log.debug("link %s: receive buffer %d bytes", self.endpoint,
                      sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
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
        for msg in self._decoder.decode(data, peer):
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
