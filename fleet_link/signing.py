"""MAVLink 2 signing: the key, its configuration, and the receive-side checks.

**The key.** A key file (``--signing-key FILE``) or the environment variable
``HAZFLEET_SIGNING_KEY`` holds either 64 hex digits (the raw 32-byte key) or a
passphrase, hashed to the key exactly as MAVProxy's ``signing key PASS`` does:
``sha256(passphrase.encode("ascii")).digest()``. Trailing newlines (``\\n``,
``\\r\\n``) of a file or variable are stripped; nothing else is, so a passphrase
with a trailing space is another key (MAVProxy cannot even type one). A
passphrase that happens to be 64 hex digits is read as a raw key. One secret
thus serves MAVProxy, the vehicles and hazfleet.

**Never shown.** :class:`SigningConfig`'s ``repr`` shows where the key came from
(a file path or the variable's name) and a short fingerprint (the first 8 hex
digits of ``sha256(b"hazfleet key fingerprint" + key)``), never the key; errors
name the file or the variable, never their content. fleet_link never writes a
SETUP_SIGNING message (which carries a key in the clear) to a tlog.

**Timestamps.** A signature carries a 48-bit timestamp in 10 microsecond units
since 2015-01-01 00:00 UTC; a receiver rejects a packet whose timestamp is not
strictly newer than the last one of its stream (link id, sysid, compid), and a
new stream more than a minute behind its own clock. The outgoing timestamp
starts from an injected wall clock (:attr:`SigningConfig.wall_clock`; the
command line passes :func:`time.time`) and never lags it (every packet is
stamped ``max(last + 1, wall clock)``), so a sender restarted after a crash is
always ahead of what it sent before, with nothing to persist. It also moves up
to the newest authentic timestamp heard, as pymavlink and ArduPilot do.

**Receiving** (:class:`SigningSession`, one per link or simulated node): every
per-peer parser verifies with the session's key, and all the parsers of one
session share one stream timestamp table, so a captured packet replayed from
another source address is still a replay. Unlike pymavlink's own
``check_signature`` (which records a stream's timestamp *before* checking the
signature, so one forged packet with a far-future timestamp would make every
genuine packet of that stream look old), the signature is checked first, as
the MAVLink C library does. Each drop is counted by kind, per peer and in
total: ``unsigned_dropped``, ``bad_signature`` (wrong key or altered bytes),
``replayed`` (a timestamp not newer than its stream's, or a new stream over a
minute old); accepted packets count as ``signed_ok``, and RADIO_STATUS (109)
and RADIO (166), which MAVProxy and ArduPilot let through unsigned, as
``unsigned_allowed``.
"""

from __future__ import annotations

import hashlib
import hmac
import itertools
import os
import re
import struct
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.errors import (
    EmptySigningKeyError,
    NonAsciiPassphraseError,
    SigningKeyError,
    SigningKeyFileError,
)

__all__ = [
    "ENV_VAR",
    "SIGNING_EPOCH",
    "ALLOW_UNSIGNED",
    "SETUP_SIGNING_ID",
    "SigningConfig",
    "SigningCounters",
    "SigningSession",
    "key_from_text",
    "passphrase_key",
    "read_key_file",
    "load_signing_config",
    "wall_timestamp",
    "next_link_id",
    "REJECT_REASON",
]

#: the environment variable holding a key (hex or passphrase) when no file is given
ENV_VAR = "HAZFLEET_SIGNING_KEY"
#: 2015-01-01 00:00 UTC in Unix seconds: signing timestamps count from here
SIGNING_EPOCH = 1420070400
#: RADIO_STATUS and RADIO: let through unsigned, as MAVProxy and ArduPilot do
ALLOW_UNSIGNED = frozenset({109, 166})
#: SETUP_SIGNING: carries a key in the clear
SETUP_SIGNING_ID = 256
#: a new stream may start at most this far (10 us units: one minute) behind our clock
NEW_STREAM_WINDOW = 6000 * 1000
#: the reason pymavlink gives a packet the signing checks refused (a BAD_DATA's ``reason``)
REJECT_REASON = "Invalid signature"

_HEX_KEY = re.compile(r"[0-9a-fA-F]{64}")
_SIGN_TS = struct.Struct("<IH")
# each process starts at its own link id, so two hazfleet processes on one vehicle
# (``run`` and a ``mission download``) are two streams, not one that looks replayed
_link_ids = itertools.cycle(list(range(os.getpid() % 256, 256)) + list(range(os.getpid() % 256)))

Peer = tuple[str, int]


def next_link_id() -> int:
    """A link id for a new link of this process (0..255, then round again), as
    pymavlink's ``mavutil`` gives each connection its own."""
    return next(_link_ids)


def wall_timestamp(wall_clock: Callable[[], float]) -> int:
    """The signing timestamp (10 us units since 2015-01-01 UTC) of ``wall_clock()``."""
    return int((max(float(wall_clock()), SIGNING_EPOCH) - SIGNING_EPOCH) * 100_000)


def passphrase_key(passphrase: str) -> bytes:
    """MAVProxy's ``signing key PASS``: ``sha256(passphrase.encode("ascii")).digest()``."""
    try:
        raw = passphrase.encode("ascii")
    except UnicodeEncodeError:
        raise NonAsciiPassphraseError(
            "the signing passphrase has non-ASCII characters (MAVProxy hashes ASCII only)"
        ) from None
    return hashlib.sha256(raw).digest()


def key_from_text(text: str, *, what: str = "the signing key") -> bytes:
    """The 32-byte key from a file's or variable's text (64 hex digits, or a passphrase).

    ``what`` names the source in error messages (never the text itself).
    """
    body = text.rstrip("\r\n")
    if not body:
        raise EmptySigningKeyError(f"{what} is empty")
    if _HEX_KEY.fullmatch(body):
        return bytes.fromhex(body)
    try:
        return passphrase_key(body)
    except NonAsciiPassphraseError:
        raise NonAsciiPassphraseError(
            f"{what}: the passphrase has non-ASCII characters (MAVProxy hashes ASCII only)"
        ) from None


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The key in file ``path`` (see :func:`key_from_text`)."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as fh:
            data = fh.read(4096 + 1)
    except FileNotFoundError:
        raise SigningKeyFileError(f"signing key file {name}: no such file", name) from None
    except IsADirectoryError:
        raise SigningKeyFileError(f"signing key file {name}: is a directory", name) from None
    except OSError as exc:
        raise SigningKeyFileError(
            f"signing key file {name}: cannot read it ({exc.strerror or type(exc).__name__})",
            name) from None
    if len(data) > 4096:
        raise SigningKeyError(f"signing key file {name}: over 4096 bytes; not a key file")
    try:
        text = data.decode("ascii")
    except UnicodeDecodeError:
        raise NonAsciiPassphraseError(
            f"signing key file {name}: the passphrase has non-ASCII characters "
            "(MAVProxy hashes ASCII only)") from None
    return key_from_text(text, what=f"signing key file {name}")


@dataclass(frozen=True, repr=False)
class SigningConfig:
    """How a link (or a simulated node) signs: the key, the wall clock, what passes unsigned.

    ``wall_clock`` returns Unix seconds; the outgoing timestamp starts from it
    and never lags it (see the module docstring). ``source`` says where the key
    came from (a file path, the variable's name), for messages; it is safe to
    show. The ``repr`` never shows the key.
    """

    key: bytes
    wall_clock: Callable[[], float] = field(compare=False)
    allow_unsigned: frozenset[int] = ALLOW_UNSIGNED
    source: str = ""
    #: the stream timestamp table of every link made with this config (one receiver's
    #: memory: the links of one planner share it, so a packet heard on one link and
    #: replayed into another is still a replay)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise SigningKeyError("a MAVLink 2 signing key is exactly 32 bytes")
        object.__setattr__(self, "key", bytes(self.key))
        object.__setattr__(self, "allow_unsigned", frozenset(int(m) for m in self.allow_unsigned))
        if mavlink2.MAVLINK_MSG_ID_HEARTBEAT in self.allow_unsigned:
            # a heartbeat makes its sender a peer (a vehicle of a link, a ground station of
            # a simulated node): only a verified one may
            raise SigningKeyError("HEARTBEAT cannot pass unsigned: with signing on only a "
                                  "verified packet makes its sender a peer")
        if not callable(self.wall_clock):
            raise TypeError("wall_clock must be a callable returning Unix seconds")

    @property
    def fingerprint(self) -> str:
        """8 hex digits identifying the key (not revealing it): compare keys without showing them."""
        return hashlib.sha256(b"hazfleet key fingerprint" + self.key).hexdigest()[:8]

    def describe(self) -> str:
        """``key from FILE (fingerprint 1a2b3c4d)``: what the commands print."""
        where = f"from {self.source} " if self.source else ""
        return f"key {where}(fingerprint {self.fingerprint})"

    def __repr__(self) -> str:
        return (f"SigningConfig(source={self.source!r}, fingerprint={self.fingerprint!r}, "
                f"allow_unsigned={sorted(self.allow_unsigned)!r})")

    __str__ = __repr__

    def with_key(self, key: bytes, source: str) -> SigningConfig:
        """The same settings with another key (a SETUP_SIGNING provisioned one)."""
        return SigningConfig(key, self.wall_clock, self.allow_unsigned, source)


def load_signing_config(
    path: str | os.PathLike[str] | None,
    *,
    env: Mapping[str, str] | None,
    wall_clock: Callable[[], float],
    allow_unsigned: frozenset[int] = ALLOW_UNSIGNED,
) -> SigningConfig | None:
    """The signing configuration of a command: the key file ``path`` if given, else
    ``env[HAZFLEET_SIGNING_KEY]`` if set (the command line passes ``os.environ``), else
    None (signing off). Raises a :class:`~fleet_link.errors.SigningKeyError`."""
    if path is not None:
        name = os.fspath(path)
        return SigningConfig(read_key_file(name), wall_clock, allow_unsigned, f"file {name}")
    if env is not None and ENV_VAR in env:
        key = key_from_text(env[ENV_VAR], what=f"${ENV_VAR}")
        return SigningConfig(key, wall_clock, allow_unsigned, f"${ENV_VAR}")
    return None


@dataclass
class SigningCounters:
    """Signed traffic received, by outcome (one peer's, or a link's totals)."""

    signed_ok: int = 0
    unsigned_allowed: int = 0  # RADIO_STATUS / RADIO let through without a valid signature
    unsigned_dropped: int = 0
    bad_signature: int = 0  # wrong key, altered bytes
    replayed: int = 0  # timestamp not newer than its stream's, or a new stream too old

    @property
    def dropped(self) -> int:
        """Every packet the signing checks refused."""
        return self.unsigned_dropped + self.bad_signature + self.replayed

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


KINDS = tuple(f.name for f in fields(SigningCounters))


class _SignedParser(mavlink2.MAVLink):
    """A per-peer parser whose signature checks are its session's (see the module docstring)."""

    def __init__(self, session: SigningSession, peer: Peer) -> None:
        super().__init__(None)
        self.robust_parsing = True
        self._session = session
        self._peer = peer
        self._pending: str | None = None
        self._src = 0  # the source sysid of the packet being decoded
        s = self.signing
        # what pymavlink's mavfile.setup_signing does, receive side only
        s.secret_key = session.config.key
        s.sign_outgoing = False
        s.link_id = session.link_id
        s.timestamp = session.timestamp
        s.allow_unsigned_callback = self._allow_unsigned
        s.stream_timestamps = session.stream_timestamps  # one table per session

    def decode(self, msgbuf: bytearray) -> Any:
        # the header's source sysid, for the counters of a packet refused unsigned
        # (MAVLink 2: byte 5, MAVLink 1: byte 3)
        self._src = msgbuf[5 if msgbuf[0] == 0xFD else 3] if len(msgbuf) > 5 else 0
        return super().decode(msgbuf)

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        reason = self._session.verify(msgbuf, srcSystem, srcComponent)
        if reason is None:
            self._session.count(self._peer, "signed_ok", srcSystem)
            return True
        self._pending = reason
        return False

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        reason = self._pending or "unsigned_dropped"
        self._pending = None
        if msg_id in self._session.config.allow_unsigned:
            self._session.count(self._peer, "unsigned_allowed", self._src)
            return True
        self._session.count(self._peer, reason, self._src)
        return False


class SigningSession:
    """One link's (or simulated node's) signing state: the encoder's key and timestamp,
    the stream timestamp table its parsers share, and the counters.

    ``totals`` is any object with the :class:`SigningCounters` attributes
    (:class:`~fleet_link.endpoint.LinkCounters`, the simulator's endpoint counters);
    ``by_peer`` keeps a :class:`SigningCounters` for each of the last ``max_peers``
    source addresses, ``by_sysid`` one for each source sysid the packets' headers claim
    (what says which vehicles sign with another key, or do not sign). ``streams``: the stream timestamp table (default: the
    config's, shared by every session of that config; a simulated vehicle gets
    its own, as each real vehicle has its own).
    """

    def __init__(self, config: SigningConfig, totals: Any, *, link_id: int | None = None,
                 max_peers: int = 256,
                 streams: dict[tuple[int, int, int], int] | None = None) -> None:
        self.config = config
        self.totals = totals
        self.link_id = next_link_id() if link_id is None else int(link_id)
        if not 0 <= self.link_id <= 255:
            raise ValueError("link_id must be 0..255")
        self.max_peers = max_peers
        self.stream_timestamps = config.streams if streams is None else streams
        self.by_peer: OrderedDict[Peer, SigningCounters] = OrderedDict()
        self.by_sysid: dict[int, SigningCounters] = {}  # at most 256: a sysid is one byte
        self._timestamp = wall_timestamp(config.wall_clock)
        self._encoder: mavlink2.MAVLink | None = None

    # --------------------------------------------------------------- sending
    def attach_encoder(self, mav: mavlink2.MAVLink) -> None:
        """Sign everything ``mav`` packs from now on."""
        s = mav.signing
        s.secret_key = self.config.key
        s.sign_outgoing = True
        s.link_id = self.link_id
        s.timestamp = max(s.timestamp, self._timestamp)
        s.allow_unsigned_callback = None
        self._encoder = mav

    @property
    def timestamp(self) -> int:
        """Our current signing timestamp (the next packet's, at least)."""
        if self._encoder is not None:
            return max(self._encoder.signing.timestamp, self._timestamp)
        return self._timestamp

    def advance_to(self, timestamp: int) -> None:
        """Never sign with a timestamp below ``timestamp`` (SETUP_SIGNING's initial one)."""
        if timestamp > self.timestamp:
            self._timestamp = int(timestamp)
            if self._encoder is not None:
                self._encoder.signing.timestamp = int(timestamp)

    def stamp(self) -> None:
        """Before packing: never lag the wall clock (a restarted sender stays ahead)."""
        ts = max(self.timestamp, wall_timestamp(self.config.wall_clock))
        self._timestamp = ts
        if self._encoder is not None:
            self._encoder.signing.timestamp = ts

    def rekey(self, config: SigningConfig) -> None:
        """Sign and verify with another key from now on (a provisioned one); the
        timestamps go on, the counters stay. Parsers made before must be dropped."""
        self.config = config
        self.stream_timestamps.clear()  # streams of the old key mean nothing now
        if self._encoder is not None:
            self._encoder.signing.secret_key = config.key

    # ------------------------------------------------------------- receiving
    def new_parser(self, peer: Peer) -> mavlink2.MAVLink:
        """A robust parser for ``peer`` checking signatures with this session."""
        return _SignedParser(self, peer)

    def verify(self, msgbuf: bytearray | bytes, src_system: int, src_component: int) -> str | None:
        """None if the signed packet ``msgbuf`` is authentic and new, else the drop kind
        (``"bad_signature"`` or ``"replayed"``). The signature is checked first."""
        if len(msgbuf) < 13:
            return "bad_signature"
        want = hashlib.sha256(self.config.key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(want, bytes(msgbuf[-6:])):
            return "bad_signature"
        link_id = msgbuf[-13]
        low, high = _SIGN_TS.unpack(bytes(msgbuf[-12:-6]))
        ts = low + (high << 32)
        stream = (link_id, src_system, src_component)
        last = self.stream_timestamps.get(stream)
        if last is not None:
            if ts <= last:
                return "replayed"
        elif ts + NEW_STREAM_WINDOW < self.timestamp:
            return "replayed"  # a new stream over a minute old: a recording
        self.stream_timestamps[stream] = ts
        if ts > self.timestamp:  # adopt the newest authentic time, as pymavlink does
            self._timestamp = ts
            if self._encoder is not None:
                self._encoder.signing.timestamp = ts
        return None

    def count(self, peer: Peer, kind: str, sysid: int = 0) -> None:
        """Count one packet of ``kind`` (a :class:`SigningCounters` field) from ``peer``,
        whose header claims source ``sysid``."""
        setattr(self.totals, kind, getattr(self.totals, kind) + 1)
        by_sysid = self.by_sysid.get(sysid)
        if by_sysid is None:
            by_sysid = self.by_sysid[sysid] = SigningCounters()
        setattr(by_sysid, kind, getattr(by_sysid, kind) + 1)
        mine = self.by_peer.get(peer)
        if mine is None:
            mine = self.by_peer[peer] = SigningCounters()
            while len(self.by_peer) > self.max_peers:
                self.by_peer.popitem(last=False)
        else:
            self.by_peer.move_to_end(peer)
        setattr(mine, kind, getattr(mine, kind) + 1)


def totals_dict(counters: Any) -> dict[str, int]:
    """The :class:`SigningCounters` fields of ``counters`` (totals) as a dict."""
    return {k: int(getattr(counters, k)) for k in KINDS}


__all__ += ["KINDS", "totals_dict"]


# ----------------------------------------------------------------- command lines
# The commands' helpers (`hazfleet mission`, `run`, `rehearse`, `sim`): the command
# line layer is where the real wall clock and environment come in.

SIGNING_KEY_HELP = (
    "MAVLink 2 signing key file: 64 hex digits (the raw key) or a passphrase, hashed as "
    f"MAVProxy's `signing key` does; ${ENV_VAR} may hold the same instead. With a key, "
    "everything sent is signed and unsigned, wrongly signed and replayed packets are dropped")


def add_signing_argument(parser: Any) -> None:
    """Add ``--signing-key FILE`` to an argparse parser."""
    parser.add_argument("--signing-key", metavar="FILE", default=None, help=SIGNING_KEY_HELP)


def signing_config_from_args(
    args: Any,
    *,
    env: Mapping[str, str] | None = None,
    wall_clock: Callable[[], float] | None = None,
) -> SigningConfig | None:
    """``--signing-key FILE`` (else ``$HAZFLEET_SIGNING_KEY``) as a config; defaults:
    ``os.environ`` and :func:`time.time`. Raises a :class:`SigningKeyError`."""
    import time

    return load_signing_config(getattr(args, "signing_key", None),
                               env=os.environ if env is None else env,
                               wall_clock=wall_clock or time.time)


def signing_line(counters: Any) -> str:
    """``signing: 12 signed ok, 3 dropped (1 unsigned, 1 bad signature, 1 replayed)``."""
    c = totals_dict(counters)
    dropped = c["unsigned_dropped"] + c["bad_signature"] + c["replayed"]
    allowed = f", {c['unsigned_allowed']} radio unsigned" if c["unsigned_allowed"] else ""
    return (f"signing: {c['signed_ok']} signed ok{allowed}, {dropped} dropped "
            f"({c['unsigned_dropped']} unsigned, {c['bad_signature']} bad signature, "
            f"{c['replayed']} replayed)")


__all__ += ["SIGNING_KEY_HELP", "add_signing_argument", "signing_config_from_args",
            "signing_line"]
