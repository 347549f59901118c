"""Where a link goes and how it behaves: connection strings, link settings, link counters.

Connection strings follow pymavlink:

* ``udpin:HOST:PORT`` -- bind HOST:PORT and learn peers from what arrives
  (port 0 lets the OS choose);
* ``udpout:HOST:PORT`` -- send to HOST:PORT from an OS-chosen local port.

``udp:`` means udpin, as in pymavlink, and ``udpin://HOST:PORT`` (MAVSDK style) is
accepted too. :class:`LinkCounters` is what went through one
:class:`fleet_link.link.MavlinkLink`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fleet_link.errors import ConnectionStringError
from fleet_link.registry import check_compid, check_sysid
from fleet_link.signing import SigningCounters, totals_dict

__all__ = ["Endpoint", "LinkConfig", "LinkCounters", "Peer", "parse_connection_string"]

Peer = tuple[str, int]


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
    # the socket's receive buffer asked of the kernel, in bytes (Linux grants at most
    # net.core.rmem_max; 0 = the system's default, about 208 KiB on Linux): one socket
    # takes every vehicle's stream, and 80 simulated vehicles at 1000x overflowed the
    # default while a round was being planned (docs/scale.md)
    receive_buffer: int = 4 * 1024 * 1024

    def __post_init__(self) -> None:
        check_sysid(self.source_system)
        check_compid(self.source_component)
        if self.heartbeat_interval <= 0 or self.housekeeping_interval <= 0:
            raise ValueError("intervals must be positive")
        if self.max_peers < 1:
            raise ValueError("max_peers must be >= 1")
        if self.receive_buffer < 0:
            raise ValueError("receive_buffer must be >= 0 (0: the system's default)")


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
    #: the same counters by the source sysid the packets claim (a keyed link's)
    signing_by_sysid: dict[int, SigningCounters] = field(default_factory=dict)
    #: a link without a key: signed packets it took without being able to verify them,
    #: in total and by source sysid (vehicles that sign, and drop what it sends unsigned)
    signed_unverified: int = 0
    signed_unverified_by_sysid: dict[int, int] = field(default_factory=dict)

    @property
    def signing_dropped(self) -> int:
        """Every packet the signing checks refused."""
        return self.unsigned_dropped + self.bad_signature + self.replayed

    def signing_dict(self) -> dict[str, Any]:
        """The signing totals and, under ``by_peer``, each peer's (``"HOST:PORT"`` keys)."""
        return {**totals_dict(self),
                "by_peer": {f"{h}:{p}": c.as_dict() for (h, p), c in self.signing_by_peer.items()}}
