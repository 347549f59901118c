"""The thin asyncio adapter: UDP endpoints, MAVLink 2 coding, one clock-driven scheduler.

:class:`SimRuntime` runs any number of pure *nodes* (:class:`~sitl_sim.endpoint.SimNode`:
objects with ``system_id``, ``component_id``, ``receive(msg, now)``,
``handle_timer(now)``, ``next_timer()``, ``drain()`` --
:class:`~sitl_sim.vehicle.SimVehicle` and :class:`~sitl_sim.truth.WorldComponent`) in
one process, each on its own UDP socket:

* **Sockets.** A node binds ``EndpointSpec.host:port`` (port 0: OS-chosen) and,
  like PX4 SITL, waits for a ground station: it sends to every peer heard from
  in the last ``peer_timeout_s`` link seconds, plus the optional fixed
  ``remote`` address (udpout style, used by benchmarks).
* **Coding and signing.** Each node's :class:`~sitl_sim.endpoint.NodeEndpoint`:
  MAVLink 2 under the node's sysid/compid, one robust parser per peer, junk
  counted (:class:`~sitl_sim.endpoint.EndpointCounters`), never raised; with a
  :class:`~fleet_link.signing.SigningConfig` (``SimRuntime(signing=...)`` for every
  node, or ``add(..., signing=...)``) it signs what it sends and accepts only signed
  packets. SETUP_SIGNING never reaches the node. A node learns a ground station's
  address from the datagrams it sends; with a key, only from a datagram that carries a
  verified packet, so a sender it cannot verify gets nothing back (no telemetry to
  strangers, no traffic amplified), and only authentic packets reach it.
* **Scheduling.** One timer on the :class:`~sitl_sim.clock.SimClock` for the
  whole fleet: a heap of the nodes' ``next_timer()`` values. Due nodes run in
  order of their due sim time (``handle_timer(due)``), and every incoming
  datagram first catches the fleet up to ``now``, so events of different
  vehicles (two rovers cleaning one site) apply in sim-time order.
* **Ground stations.** :meth:`SimRuntime.add_gcs`: one socket per ground station
  (:class:`~sitl_sim.gcs.GcsLink`) that every node's packets also go out of, and whose
  incoming packets are routed to the nodes by target system, as mavlink-router does
  (:mod:`sitl_sim.gcs`). A routed packet does not make the ground station a peer.
* **Faults.** Per-node :class:`~sitl_sim.config.LinkFaults`: seeded loss and
  latency/jitter (link seconds) in both directions, from a
  ``numpy.random.Generator`` per node keyed by (seed, sysid).

With a :class:`~sitl_sim.clock.VirtualClock` nothing happens until the test
advances the clock (datagrams are still delivered as they arrive).
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import logging
from collections.abc import Callable, Iterable
from typing import Any, Literal

import numpy as np

from fleet_link.signing import REJECT_REASON, SETUP_SIGNING_ID, SigningConfig
from sitl_sim.clock import SimClock, TimerHandle
from sitl_sim.config import LinkFaults
from sitl_sim.endpoint import EndpointCounters, EndpointSpec, NodeEndpoint, Peer, SimNode
from sitl_sim.errors import SimConfigError, SimStateError
from sitl_sim.gcs import GcsLink, GcsSpec, route

__all__ = ["SimRuntime"]

log = logging.getLogger(__name__)

_LINK_STREAM = 0x4C_49_4E_4B  # "LINK"


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, runtime: SimRuntime, port: NodeEndpoint) -> None:
        self.runtime = runtime
        self.port = port

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.runtime._on_datagram(self.port, data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self.port.counters.socket_errors += 1


class SimRuntime:
    """Nodes on UDP driven by one sim clock (see the module docstring).

    Args:
        clock: the sim clock (:class:`ScaledClock` or :class:`VirtualClock`).
        seed: seeds every node's fault generator (with its sysid).
        peer_timeout_s: link seconds after which a silent ground station is forgotten.
        signing: every node's signing key and wall clock (None: unsigned, unless
            :meth:`add` gives a node its own).
        wall_clock: Unix seconds, for the signing timestamps of a node provisioned
            by SETUP_SIGNING while it had no key (default: ``signing``'s clock; with
            neither, the provisioning message's initial timestamp is the start).
    """

    def __init__(self, clock: SimClock, *, seed: int = 0, peer_timeout_s: float = 10.0,
                 signing: SigningConfig | None = None,
                 wall_clock: Callable[[], float] | None = None) -> None:
        self.clock = clock
        self.signing = signing
        self._wall_clock = wall_clock or (signing.wall_clock if signing is not None
                                          else (lambda: 0.0))
        self.seed = int(seed)
        self.peer_timeout_s = float(peer_timeout_s)
        self._ports: dict[int, NodeEndpoint] = {}
        self._gcs: list[GcsLink] = []
        self._compids: dict[int, int] = {}  # sysid -> compid, for routing
        self._heap: list[tuple[float, int, int]] = []
        self._counter = itertools.count()
        self._armed: TimerHandle | None = None
        self._armed_at: float | None = None
        self._delayed: set[TimerHandle] = set()
        self._started = False
        self._closed = False
        self._in_run = False

    # ------------------------------------------------------------- set-up
    def add(self, node: SimNode, spec: EndpointSpec | None = None,
            faults: LinkFaults | None = None, *,
            signing: SigningConfig | None | Literal["runtime"] = "runtime") -> None:
        """Register a node (before :meth:`start`); its sysid must be unique. ``signing``:
        the node's key (None: none, until a SETUP_SIGNING provisions one; default: the
        runtime's)."""
        if self._started:
            raise SimStateError("add nodes before start()")
        sysid = int(node.system_id)
        if sysid in self._ports:
            raise SimConfigError(f"two nodes with sysid {sysid}")
        rng = np.random.default_rng([self.seed, sysid, _LINK_STREAM])
        port = NodeEndpoint(node, spec or EndpointSpec(), faults or LinkFaults(), rng)
        port.set_signing(self.signing if signing == "runtime" else signing)
        self._ports[sysid] = port
        self._compids[sysid] = int(node.component_id)

    def add_gcs(self, spec: GcsSpec) -> GcsLink:
        """Forward every node's traffic to the ground station at ``spec`` and route what it
        sends back by target system (before :meth:`start`; see :mod:`sitl_sim.gcs`)."""
        if self._started:
            raise SimStateError("add ground stations before start()")
        if any(g.spec == spec for g in self._gcs):
            raise SimConfigError(f"ground station {spec.url} given twice")
        gcs = GcsLink(spec)
        self._gcs.append(gcs)
        return gcs

    async def start(self) -> None:
        """Bind every socket and start the scheduler. A failure closes what was opened."""
        if self._started:
            raise SimStateError("runtime already started")
        self._started = True
        loop = asyncio.get_running_loop()
        try:
            for port in self._ports.values():
                transport, _ = await loop.create_datagram_endpoint(
                    lambda port=port: _Protocol(self, port),
                    local_addr=(port.spec.host, port.spec.port),
                )
                port.transport = transport  # type: ignore[assignment]
                sock = transport.get_extra_info("sockname")
                port.address = (sock[0], sock[1])
            for gcs in self._gcs:
                await gcs.open(loop, self._on_gcs_datagram)
        except BaseException:
            await self.stop()
            raise
        for sysid in self._ports:
            self._reschedule(sysid)
        self._arm()
        log.info("sim runtime: %d nodes up", len(self._ports))

    async def stop(self) -> None:
        """Cancel timers and close every socket. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._armed is not None:
            self._armed.cancel()
            self._armed = None
        for handle in list(self._delayed):
            handle.cancel()
        self._delayed.clear()
        for port in self._ports.values():
            if port.transport is not None:
                port.transport.close()
                port.transport = None
        for gcs in self._gcs:
            if gcs.transport is not None:
                gcs.transport.close()
                gcs.transport = None
        await asyncio.sleep(0)  # let the transports finish closing

    async def __aenter__(self) -> SimRuntime:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    # ------------------------------------------------------------- queries
    @property
    def closed(self) -> bool:
        return self._closed

    def nodes(self) -> Iterable[SimNode]:
        return (p.node for p in self._ports.values())

    def node(self, sysid: int) -> SimNode:
        return self._port(sysid).node

    def address(self, sysid: int) -> Peer:
        """The (host, port) node ``sysid`` is bound to (after start)."""
        addr = self._port(sysid).address
        if addr is None:
            raise SimStateError(f"sysid {sysid} is not bound yet")
        return addr

    def counters(self, sysid: int) -> EndpointCounters:
        return self._port(sysid).counters

    def signing_of(self, sysid: int) -> SigningConfig | None:
        """Node ``sysid``'s signing configuration now (None: unsigned)."""
        session = self._port(sysid).signing
        return None if session is None else session.config

    def set_faults(self, sysid: int, faults: LinkFaults) -> None:
        """Change a node's link faults at run time."""
        self._port(sysid).faults = faults

    def poke(self, sysid: int | None = None) -> None:
        """Re-read ``next_timer()`` after a node was changed from outside (e.g. killed)."""
        for sid in ([sysid] if sysid is not None else list(self._ports)):
            self._flush(self._port(sid))
            self._reschedule(sid)
        self._arm()

    def gcs_links(self) -> list[GcsLink]:
        """The ground stations' sockets, in the order added."""
        return list(self._gcs)

    def catch_up(self) -> None:
        """Run every node timer due by now (before reading the nodes' state from outside)."""
        if self._started and not self._closed:
            self._run_due(self.clock.now())
            self._arm()

    def _port(self, sysid: int) -> NodeEndpoint:
        try:
            return self._ports[sysid]
        except KeyError:
            raise SimStateError(f"no node with sysid {sysid}") from None

    # ------------------------------------------------------------ scheduler
    def _reschedule(self, sysid: int) -> None:
        port = self._ports[sysid]
        due = port.node.next_timer()
        if due != port.scheduled:
            port.scheduled = due
            if due is not None:
                heapq.heappush(self._heap, (due, next(self._counter), sysid))

    def _top(self) -> float | None:
        heap = self._heap
        while heap:
            due, _, sysid = heap[0]
            if self._ports[sysid].scheduled == due:
                return due
            heapq.heappop(heap)  # stale
        return None

    def _arm(self) -> None:
        if self._closed or not self._started:
            return
        due = self._top()
        if due == self._armed_at and self._armed is not None:
            return
        if self._armed is not None:
            self._armed.cancel()
            self._armed = None
        self._armed_at = due
        if due is not None:
            self._armed = self.clock.call_at(due, self._on_timer)

    def _on_timer(self) -> None:
        self._armed = None
        self._armed_at = None
        if self._closed:
            return
        self._run_due(self.clock.now())
        self._arm()

    def _run_due(self, now: float) -> None:
        """Run every node whose timer is due by ``now``, earliest first."""
        if self._in_run:
            return
        self._in_run = True
        try:
            for _ in range(200_000):
                due = self._top()
                if due is None or due > now:
                    return
                _, _, sysid = heapq.heappop(self._heap)
                port = self._ports[sysid]
                port.scheduled = None
                try:
                    port.node.handle_timer(due)
                except Exception:
                    log.exception("sysid %d: handle_timer failed", sysid)
                self._flush(port)
                self._reschedule(sysid)
            log.error("sim runtime: too many timer events at t=%.3f; deferring", now)
        finally:
            self._in_run = False

    # ---------------------------------------------------------------- input
    def _link_now(self) -> float:
        return self.clock.now() / self.clock.scale

    def _on_gcs_datagram(self, gcs: GcsLink, data: bytes) -> None:
        """A ground station's datagram: each packet to the node(s) it is for, unchanged."""
        if self._closed or gcs.remote is None:
            return
        for raw, msg in gcs.packets(data):
            targets = route(msg, self._compids)
            if not targets:
                gcs.counters.unroutable += 1
                continue
            if len(targets) == 1:
                gcs.counters.routed += 1
            else:
                gcs.counters.broadcast += 1
            for sysid in targets:
                self._on_datagram(self._ports[sysid], raw, gcs.remote, learn=False)

    def _on_datagram(self, port: NodeEndpoint, data: bytes, peer: Peer, *,
                     learn: bool = True) -> None:
        if self._closed:
            return
        port.counters.datagrams_in += 1
        faults = port.faults
        if faults.loss_to_vehicle and port.rng.random() < faults.loss_to_vehicle:
            port.counters.lost_in += 1
            return
        delay = self._delay(port)
        if delay > 0:
            port.counters.delayed_in += 1
            self._later(delay, lambda: self._deliver(port, data, peer, learn))
        else:
            self._deliver(port, data, peer, learn)

    def _deliver(self, port: NodeEndpoint, data: bytes, peer: Peer, learn: bool = True) -> None:
        """``learn`` False: ``peer`` is a ground station's socket, a destination already
        (a packet routed from it must not make the node send to it from its own socket)."""
        if self._closed:
            return
        if not data:  # a zero-length datagram carries no packet: junk, counted
            port.counters.parse_errors += 1
            return
        parser = port.parser_for(peer)
        try:
            messages = parser.parse_buffer(bytes(data)) or []
        except Exception as exc:  # pymavlink may raise on pathological input
            port.counters.parse_errors += 1
            port.parsers.pop(peer, None)
            log.debug("sysid %d: parser error from %s: %s", port.node.system_id, peer, exc)
            return
        if parser.buf_len() > 0:  # a truncated packet at the end of the datagram
            port.counters.parse_errors += 1
            port.parsers.pop(peer, None)
        # a ground station is learnt from what it sends; with a key, only from a datagram
        # with a verified packet (a stranger's unsigned heartbeat gets nothing back)
        # (a packet routed from a ground-station port is never learnt: see ``learn``)
        if learn and (port.signing is None or any(m.get_signed() for m in messages)):
            port.peers[peer] = self._link_now()
        now = self.clock.now()
        self._run_due(now)
        for msg in messages:
            try:
                mtype = msg.get_type()
            except Exception:  # pragma: no cover - defensive
                port.counters.parse_errors += 1
                continue
            if mtype == "BAD_DATA" and port.signing is not None \
                    and getattr(msg, "reason", "") == REJECT_REASON:
                continue  # refused by the signing checks: counted by kind there
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
                port.counters.parse_errors += 1
                continue
            port.counters.messages_in += 1
            if msg.get_msgId() == SETUP_SIGNING_ID:
                port.setup_signing(msg, peer, self._wall_clock)
                continue
            try:
                port.node.receive(msg, now)
            except Exception:
                log.exception("sysid %d: receive failed", port.node.system_id)
        self._flush(port)
        self._reschedule(port.node.system_id)
        self._arm()

    # --------------------------------------------------------------- output
    def _destinations(self, port: NodeEndpoint) -> list[Peer]:
        dests: list[Peer] = [] if port.spec.remote is None else [port.spec.remote]
        if port.peers:
            cutoff = self._link_now() - self.peer_timeout_s
            for peer, heard in list(port.peers.items()):
                if heard < cutoff:
                    del port.peers[peer]
                elif peer not in dests:
                    dests.append(peer)
        return dests

    def _flush(self, port: NodeEndpoint) -> None:
        messages = port.node.drain()
        if not messages or port.transport is None:
            return
        dests = self._destinations(port)
        enc = port.encoder
        for msg in messages:
            try:
                if port.signing is not None:
                    port.signing.stamp()
                buf = msg.pack(enc)
            except Exception:
                log.exception("sysid %d: cannot pack %r", port.node.system_id, msg)
                port.counters.send_errors += 1
                continue
            enc.seq = (enc.seq + 1) % 256
            for dest in dests:
                self._send(port, buf, dest)
            for gcs in self._gcs:
                self._send(port, buf, gcs)

    def _send(self, port: NodeEndpoint, buf: bytes, dest: Peer | GcsLink) -> None:
        faults = port.faults
        if faults.loss_from_vehicle and port.rng.random() < faults.loss_from_vehicle:
            port.counters.lost_out += 1
            return
        delay = self._delay(port)
        if delay > 0:
            port.counters.delayed_out += 1
            self._later(delay, lambda: self._sendto(port, buf, dest))
        else:
            self._sendto(port, buf, dest)

    def _sendto(self, port: NodeEndpoint, buf: bytes, dest: Peer | GcsLink) -> None:
        """Out of the node's socket to a peer, or out of a ground station's socket."""
        if isinstance(dest, GcsLink):
            transport, addr, gcs = dest.transport, None, dest.counters
        else:
            transport, addr, gcs = port.transport, dest, None
        if transport is None:
            return
        try:
            transport.sendto(buf, addr)
            port.counters.datagrams_out += 1
            if gcs is not None:
                gcs.datagrams_out += 1
        except (OSError, ValueError) as exc:
            port.counters.send_errors += 1
            if gcs is not None:
                gcs.send_errors += 1
            log.debug("sysid %d: sendto %s failed: %s", port.node.system_id, dest, exc)

    # --------------------------------------------------------------- delays
    def _delay(self, port: NodeEndpoint) -> float:
        """A link delay (link seconds) for one datagram."""
        f = port.faults
        if not (f.latency_s or f.jitter_s):
            return 0.0
        return f.latency_s + (float(port.rng.uniform(0.0, f.jitter_s)) if f.jitter_s else 0.0)

    def _later(self, delay_link_s: float, callback: Any) -> None:
        holder: list[TimerHandle] = []

        def fire() -> None:
            self._delayed.discard(holder[0])
            if not self._closed:
                callback()

        handle = self.clock.call_at(self.clock.now() + delay_link_s * self.clock.scale, fire)
        holder.append(handle)
        self._delayed.add(handle)
