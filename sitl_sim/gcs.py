"""One ground-station port for the whole fleet: ``hazfleet sim --gcs udpout:HOST:PORT``.

A :class:`GcsLink` is one UDP socket the runtime opens towards one ground station (one
``--gcs`` address, a :class:`GcsSpec`), as mavlink-router's UDP client endpoint is:

* **Out.** Every packet every node sends also goes out of this socket, byte for byte
  (a signed packet keeps its signature), so the ground station hears the whole fleet
  from one address and its replies come back to one place. The vehicles send to it from
  the start (``udpout``): a ground station listening on 14550 (QGroundControl,
  ``mavproxy.py --master udpin:...``, MAVSDK's ``udpin://``) needs to send nothing first.
* **Back.** What the ground station sends is split into packets and each packet is
  routed by its target, as mavlink-router routes (:func:`route`): a message without a
  target, or with target system 0, goes to every node; one with target system N goes to
  node N if its target component is 0 or N's component; anything else is dropped and
  counted (``unroutable``). A routed packet is handed to its node unchanged, so the node
  checks its signature itself (signing holds on this port as on the vehicle's own).
* **Not a peer.** The ground station is a configured destination, not a peer learnt from
  what a node hears: a packet routed to a vehicle never makes the vehicle send to the
  ground station from its own socket (it would then hear every vehicle twice, from two
  addresses, and answer the wrong one).

The socket is connected to the ground station's address (the OS picks the local address
and port, and drops datagrams from anyone else). Traffic between two ground stations is not
forwarded (mavlink-router would); each one hears the fleet, and the fleet hears both.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from sitl_sim.errors import GcsLinkError, SimConfigError

__all__ = ["GcsCounters", "GcsLink", "GcsSpec", "route"]

log = logging.getLogger(__name__)

_SCHEME = "udpout:"


@dataclass(frozen=True)
class GcsSpec:
    """Where a ground station listens: ``udpout:HOST:PORT``."""

    host: str
    port: int

    def __post_init__(self) -> None:
        if not self.host:
            raise SimConfigError("a ground station needs a host")
        if not 1 <= self.port <= 65535:
            raise SimConfigError(f"a ground station's port must be 1..65535, got {self.port}")

    @classmethod
    def parse(cls, text: str) -> GcsSpec:
        """``udpout:HOST:PORT`` (the fleet sends to the ground station) as a spec; any
        other form is a :class:`~sitl_sim.errors.SimConfigError` saying what to write."""
        if not text.startswith(_SCHEME):
            raise SimConfigError(f"--gcs {text}: write udpout:HOST:PORT (the simulated fleet "
                                 "sends to the ground station, which listens there)")
        host, sep, port = text[len(_SCHEME):].removeprefix("//").rpartition(":")
        if not sep or not host or not port.isdigit():
            raise SimConfigError(f"--gcs {text}: write udpout:HOST:PORT, e.g. "
                                 "udpout:127.0.0.1:14550")
        return cls(host.strip("[]"), int(port))

    @property
    def url(self) -> str:
        return f"{_SCHEME}{self.host}:{self.port}"


@dataclass
class GcsCounters:
    """Traffic of one ground-station socket."""

    datagrams_in: int = 0
    packets_in: int = 0
    routed: int = 0  # packets handed to the one node they were addressed to
    broadcast: int = 0  # packets without a target (or to system 0), handed to every node
    unroutable: int = 0  # addressed to a system (or component) the fleet does not have
    parse_errors: int = 0  # bytes that are no MAVLink packet the fleet understands
    datagrams_out: int = 0
    send_errors: int = 0
    socket_errors: int = 0  # e.g. ICMP port unreachable while nobody listens yet

    def line(self) -> str:
        """``datagrams_in=3 packets_in=3 routed=2 ...``"""
        return " ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


def route(msg: Any, nodes: Mapping[int, int]) -> list[int]:
    """The sysids of ``nodes`` (sysid -> compid) that packet ``msg`` is for, by
    mavlink-router's rule: no target field or target system 0 -> every node; target
    system N -> [N] when the fleet has N and the target component is 0 or N's; else []."""
    names = msg.get_fieldnames()
    if "target_system" not in names or int(msg.target_system) == 0:
        return list(nodes)
    sysid = int(msg.target_system)
    compid = nodes.get(sysid)
    if compid is None:
        return []
    if "target_component" in names and int(msg.target_component) not in (0, compid):
        return []
    return [sysid]


class GcsLink:
    """One ground station's socket: where it is, its framing parser, its counters.

    The runtime (:class:`~sitl_sim.runtime.SimRuntime`) opens the transport, sends the
    nodes' packets out of it and hands each routed packet to its node.
    """

    def __init__(self, spec: GcsSpec) -> None:
        self.spec = spec
        self.counters = GcsCounters()
        self.transport: asyncio.DatagramTransport | None = None
        self.address: tuple[str, int] | None = None  # our end (OS-chosen)
        self.remote: tuple[str, int] | None = None  # the ground station's, resolved
        self._parser = self._new_parser()

    @staticmethod
    def _new_parser() -> mavlink2.MAVLink:
        # no key: signed packets are framed, not checked (the node they go to checks them)
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        return parser

    async def open(self, loop: asyncio.AbstractEventLoop,
                   on_datagram: Callable[[GcsLink, bytes], None]) -> None:
        """Open the socket, connected to the ground station; ``on_datagram(self, data)``
        gets what it sends. Raises :class:`~sitl_sim.errors.GcsLinkError`."""
        spec = self.spec
        try:
            transport, _ = await loop.create_datagram_endpoint(
                lambda: _GcsProtocol(self, on_datagram), remote_addr=(spec.host, spec.port))
        except OSError as exc:
            raise GcsLinkError(f"--gcs {spec.url}: cannot open a socket to it: {exc}") from exc
        self.transport = transport  # type: ignore[assignment]
        here, there = transport.get_extra_info("sockname"), transport.get_extra_info("peername")
        self.address, self.remote = (here[0], here[1]), (there[0], there[1])

    def packets(self, data: bytes) -> list[tuple[bytes, Any]]:
        """The whole packets of one datagram, each as (its bytes, the decoded message);
        junk and a truncated tail are counted and dropped."""
        self.counters.datagrams_in += 1
        try:
            messages = self._parser.parse_buffer(bytes(data)) or []
        except Exception as exc:  # pymavlink may raise on pathological input
            log.debug("gcs %s: parser error: %s", self.spec.url, exc)
            messages = []
            self.counters.parse_errors += 1
            self._parser = self._new_parser()
        if self._parser.buf_len() > 0:  # a datagram carries whole packets; the rest is junk
            self.counters.parse_errors += 1
            self._parser = self._new_parser()
        out = []
        for msg in messages:
            mtype = msg.get_type()
            if mtype == "BAD_DATA" or mtype.startswith("UNKNOWN"):
                self.counters.parse_errors += 1
                continue
            self.counters.packets_in += 1
            out.append((bytes(msg.get_msgbuf()), msg))
        return out

    def line(self) -> str:
        """``gcs=udpout:127.0.0.1:14550 from=127.0.0.1:40211``: what ``hazfleet sim`` prints."""
        here = "" if self.address is None else f" from={self.address[0]}:{self.address[1]}"
        return f"gcs={self.spec.url}{here}"


class _GcsProtocol(asyncio.DatagramProtocol):
    def __init__(self, gcs: GcsLink, on_datagram: Callable[[GcsLink, bytes], None]) -> None:
        self.gcs = gcs
        self.on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_datagram(self.gcs, data)

    def error_received(self, exc: Exception) -> None:  # nobody listens there (yet)
        self.gcs.counters.socket_errors += 1
