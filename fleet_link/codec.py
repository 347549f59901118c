"""Datagrams to MAVLink 2 messages with pymavlink's codec, one parser per peer (no I/O).

:class:`PeerDecoder` keeps one parser per peer address (robust parsing; the
``max_peers`` most recent, LRU beyond), so an interleaving of two peers' streams can
never splice their packets. UDP carries whole packets, so bytes left over at the end of
a datagram (a truncated packet) are counted and dropped rather than allowed to swallow
the start of the next datagram. Corrupt, truncated or random bytes never raise out of
:meth:`PeerDecoder.decode`; they are counted in
:attr:`~fleet_link.endpoint.LinkCounters.parse_errors`. Valid packets of messages
outside the common dialect are counted in ``unknown_messages``; SETUP_SIGNING (which
carries a key) is counted and never returned.

With a :class:`~fleet_link.signing.SigningSession` every parser checks signatures
against it (one stream timestamp table for all peers); packets the checks refuse are
counted there by kind, not as parse errors. Without one, signed packets are taken
unverified (as pymavlink and MAVProxy do) and counted, by source sysid, in
``signed_unverified``: their senders sign, and drop what this link sends unsigned.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Iterator
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.endpoint import LinkCounters, Peer
from fleet_link.signing import REJECT_REASON, SETUP_SIGNING_ID, SigningSession

__all__ = ["PeerDecoder"]

_SIGNED = mavlink2.MAVLINK_IFLAG_SIGNED  # the header's incompat flag of a signed packet

log = logging.getLogger(__name__)


class PeerDecoder:
    """Decodes each peer's datagrams with that peer's parser, counting in ``counters``."""

    def __init__(self, counters: LinkCounters, *, max_peers: int = 256,
                 signing: SigningSession | None = None) -> None:
        self.counters = counters
        self.max_peers = max_peers
        self.signing = signing
        self._parsers: OrderedDict[Peer, mavlink2.MAVLink] = OrderedDict()

    def decode(self, data: bytes, peer: Peer) -> Iterator[Any]:
        """The messages ``data`` from ``peer`` carries, one by one. Never raises."""
        self.counters.datagrams_received += 1
        self.counters.bytes_received += len(data)
        if not data:  # a zero-length datagram carries no packet: junk, counted
            self.counters.parse_errors += 1
            return
        parser = self._parser_for(peer)
        try:
            messages = parser.parse_buffer(bytes(data)) or []
        except Exception as exc:  # pymavlink may raise on pathological input
            self.counters.parse_errors += 1
            log.debug("parser error from %s: %s", peer, exc)
            self._parsers.pop(peer, None)
            return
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
            if self.signing is None and msg.get_header().incompat_flags & _SIGNED:
                self._count_unverified(msg.get_srcSystem())
            if msg.get_msgId() == SETUP_SIGNING_ID:
                continue  # a key in the clear: never logged, never routed
            yield msg

    def _count_unverified(self, sysid: int) -> None:
        """A signed packet on a link without a key: taken, but verified by nobody."""
        c = self.counters
        c.signed_unverified += 1
        c.signed_unverified_by_sysid[sysid] = c.signed_unverified_by_sysid.get(sysid, 0) + 1

    def _parser_for(self, peer: Peer) -> mavlink2.MAVLink:
        parser = self._parsers.get(peer)
        if parser is None:
            if self.signing is not None:
                parser = self.signing.new_parser(peer)
            else:
                parser = mavlink2.MAVLink(None)
                parser.robust_parsing = True
            self._parsers[peer] = parser
            while len(self._parsers) > self.max_peers:
                self._parsers.popitem(last=False)
        else:
            self._parsers.move_to_end(peer)
        return parser
