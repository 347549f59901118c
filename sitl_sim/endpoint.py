"""One simulated node's UDP endpoint: what the runtime drives, where it binds, its codec, signing and counters.

:class:`SimNode` is what :class:`sitl_sim.runtime.SimRuntime` drives (a
:class:`~sitl_sim.vehicle.SimVehicle` or a :class:`~sitl_sim.truth.WorldComponent`);
:class:`EndpointSpec` says where its socket binds; :class:`NodeEndpoint` holds the rest
of its side of the link (the transport the runtime opened for it, its peers, fault
generator, codec, signing and counters; the runtime does the sending and the timing):

* **Coding.** Outgoing messages are packed with pymavlink's MAVLink 2 encoder under
  the node's sysid/compid; incoming bytes go to one robust parser per peer address
  (at most 64). Junk, bad CRCs and truncated packets are counted
  (:class:`EndpointCounters`), never raised.
* **Signing.** A node with a :class:`~fleet_link.signing.SigningConfig` signs
  everything it sends and accepts only packets signed with its key (RADIO_STATUS and
  RADIO pass unsigned), like ArduPilot with a key set; each node keeps its own stream
  timestamp table, as each real vehicle does, and counts ``signed_ok``,
  ``unsigned_allowed``, ``unsigned_dropped``, ``bad_signature`` and ``replayed`` in
  :class:`EndpointCounters`. A SETUP_SIGNING (256) addressed to the node is honoured
  from a ground station it trusts (:meth:`NodeEndpoint.setup_signing`): signed with its
  current key, or anything while it has no key (so MAVProxy's ``signing setup PASS``
  provisions it, as it provisions a vehicle); an all-zero key with timestamp 0 turns
  signing off. It logs that a key was provisioned and its fingerprint, never the key.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.signing import SigningConfig, SigningSession
from sitl_sim.config import LinkFaults
from sitl_sim.errors import SimConfigError

__all__ = ["Peer", "SimNode", "EndpointSpec", "EndpointCounters", "NodeEndpoint"]

log = logging.getLogger("sitl_sim.runtime")  # the runtime's logger, as before the split

Peer = tuple[str, int]


class SimNode(Protocol):
    """What the runtime drives (see sitl_sim/runtime.py)."""

    system_id: int
    component_id: int

    def receive(self, msg: Any, now: float) -> None: ...

    def handle_timer(self, now: float) -> None: ...

    def next_timer(self) -> float | None: ...

    def drain(self) -> list[Any]: ...


@dataclass(frozen=True)
class EndpointSpec:
    """Where a node's socket binds, and an optional fixed destination."""

    host: str = "127.0.0.1"
    port: int = 0
    remote: Peer | None = None

    def __post_init__(self) -> None:
        if not 0 <= self.port <= 65535:
            raise SimConfigError(f"port must be 0..65535, got {self.port}")


@dataclass
class EndpointCounters:
    """Traffic of one node's socket."""

    datagrams_in: int = 0
    messages_in: int = 0
    parse_errors: int = 0
    lost_in: int = 0  # dropped by the loss fault, towards the vehicle
    delayed_in: int = 0  # held back by the latency fault, towards the vehicle
    datagrams_out: int = 0
    lost_out: int = 0  # dropped by the loss fault, from the vehicle
    delayed_out: int = 0  # held back by the latency fault, from the vehicle
    send_errors: int = 0
    socket_errors: int = 0
    # signing (all zero without a key): see fleet_link.signing
    signed_ok: int = 0
    unsigned_allowed: int = 0
    unsigned_dropped: int = 0
    bad_signature: int = 0
    replayed: int = 0
    keys_provisioned: int = 0  # SETUP_SIGNING honoured
    setup_signing_ignored: int = 0  # SETUP_SIGNING addressed to another system or component

    @property
    def signing_dropped(self) -> int:
        """Every packet the signing checks refused."""
        return self.unsigned_dropped + self.bad_signature + self.replayed


class NodeEndpoint:
    """One node's socket transport, codec, signing, peers, fault generator and counters."""

    def __init__(self, node: SimNode, spec: EndpointSpec, faults: LinkFaults,
                 rng: np.random.Generator) -> None:
        self.node = node
        self.spec = spec
        self.faults = faults
        self.rng = rng
        self.counters = EndpointCounters()
        self.encoder = mavlink2.MAVLink(None, srcSystem=node.system_id,
                                        srcComponent=node.component_id)
        self.parsers: dict[Peer, mavlink2.MAVLink] = {}
        self.signing: SigningSession | None = None
        self.peers: dict[Peer, float] = {}  # peer -> link time last heard
        self.transport: asyncio.DatagramTransport | None = None
        self.address: Peer | None = None
        self.scheduled: float | None = None

    def parser_for(self, peer: Peer) -> mavlink2.MAVLink:
        parser = self.parsers.get(peer)
        if parser is None:
            if len(self.parsers) >= 64:
                self.parsers.pop(next(iter(self.parsers)))
            if self.signing is not None:
                parser = self.signing.new_parser(peer)
            else:
                parser = mavlink2.MAVLink(None)
                parser.robust_parsing = True
            self.parsers[peer] = parser
        return parser

    def set_signing(self, config: SigningConfig | None) -> None:
        """Sign with ``config``'s key from now on (None: signing off); the counters stay."""
        if config is None:
            self.signing = None
            self.encoder.signing.secret_key = None
            self.encoder.signing.sign_outgoing = False
        elif self.signing is None:
            self.signing = SigningSession(config, self.counters, max_peers=64, streams={})
            self.signing.attach_encoder(self.encoder)
        else:
            self.signing.rekey(config)
        self.parsers.clear()  # made with the old key
        if config is not None:
            self.peers.clear()  # learnt unverified, or verified with the old key

    def setup_signing(self, msg: Any, peer: Peer, wall_clock: Callable[[], float]) -> None:
        """SETUP_SIGNING: honoured when addressed to the node and from a trusted ground
        station (signed with the node's key, or anything while it has none). ``wall_clock``:
        Unix seconds, for the timestamps of a key provisioned while the node had none."""
        node = self.node
        sysid = node.system_id
        if msg.target_system != sysid or msg.target_component not in (0, node.component_id):
            self.counters.setup_signing_ignored += 1
            return
        if self.signing is not None and not getattr(msg, "_signed", False):
            # only reachable if SETUP_SIGNING was allowed unsigned: never trust it
            self.counters.setup_signing_ignored += 1
            log.warning("sysid %d: unsigned SETUP_SIGNING from %s:%d ignored", sysid, *peer)
            return
        key = bytes(msg.secret_key).ljust(32, b"\0")[:32]
        if not any(key) and not msg.initial_timestamp:
            self.set_signing(None)
            self.counters.keys_provisioned += 1
            log.info("sysid %d: signing turned off by SETUP_SIGNING from %s:%d", sysid, *peer)
            return
        source = f"SETUP_SIGNING from {peer[0]}:{peer[1]}"
        if self.signing is not None:
            config = self.signing.config.with_key(key, source)
        else:
            config = SigningConfig(key, wall_clock, source=source)
        self.set_signing(config)
        assert self.signing is not None
        self.signing.advance_to(int(msg.initial_timestamp))
        self.counters.keys_provisioned += 1
        log.info("sysid %d: signing key provisioned by %s:%d (fingerprint %s)", sysid, *peer,
                 config.fingerprint)
