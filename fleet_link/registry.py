"""The vehicle registry: who is out there, learned from HEARTBEATs.

A pure class (no sockets, no clocks of its own): the link layer feeds it every
decoded message together with the peer address it came from and asks it
whether the message may reach a vehicle's state. Time comes from an injected
``now()`` callable, so link-loss detection is testable with virtual time.

Rules
-----
* Vehicles are keyed by ``(sysid, compid)``. A heartbeat's ``type`` gives the
  kind (2/13/14 multicopter, 10 ground rover, 0 generic -- MAVSDK's vehicle --
  anything else "other"); its ``autopilot`` gives the firmware (12 PX4,
  3 ArduPilot, anything else generic).
* Components that are not vehicles -- ground stations (type 6), onboard
  computers, gimbals, anything whose autopilot is MAV_AUTOPILOT_INVALID (8) --
  are recorded as :attr:`ComponentKind.OTHER` but are never vehicles.
* The first peer address that heartbeats a sysid owns that sysid. Another peer
  heartbeating the same sysid while the owner is alive is a *clash*: it is
  logged once per (sysid, peer), reported as a :class:`SysidClash` event and
  counted; its messages are dropped and never merged into the owner's state.
  At most :data:`MAX_CLASH_MEMORY` (sysid, peer) pairs are remembered (the
  oldest forgotten first), so spoofed heartbeats from ever new addresses cannot
  grow the registry without bound.
  If the owner has been lost (no heartbeat for ``link_loss_timeout``) a new
  peer takes the sysid over with a *fresh* record (event
  :class:`VehicleReturned` with ``peer_changed=True``).
* Messages whose sysid has no owner (no heartbeat yet) are "unknown source"
  and never reach any vehicle's state.
"""

from __future__ import annotations

import enum
import logging
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field, replace

from fleet_link.errors import InvalidSystemIdError
from fleet_link.firmware import VehicleKind

__all__ = [
    "ComponentKind",
    "Firmware",
    "VehicleInfo",
    "VehicleAppeared",
    "VehicleLost",
    "VehicleReturned",
    "SysidClash",
    "RegistryEvent",
    "RegistryCounters",
    "VehicleRegistry",
    "MAX_CLASH_MEMORY",
    "check_sysid",
    "check_compid",
    "kind_from_mav_type",
    "firmware_from_autopilot",
]

log = logging.getLogger(__name__)

Peer = Hashable  # normally a (host, port) tuple

#: how many (sysid, peer) clashes are remembered (each is logged and reported once)
MAX_CLASH_MEMORY = 1024

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8
_MULTICOPTER_TYPES = frozenset({2, 13, 14})
_ROVER_TYPES = frozenset({10})
_GENERIC_TYPES = frozenset({0})
# Types that are never vehicles even if they claim an autopilot.
_NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42})


class ComponentKind(enum.Enum):
    """What a heartbeating component is, from HEARTBEAT.type (and .autopilot)."""

    MULTICOPTER = "multicopter"
    ROVER = "rover"
    GENERIC = "generic"  # MAV_TYPE_GENERIC (0): e.g. a MAVSDK vehicle
    OTHER = "other"  # ground stations, gimbals, fixed wings, ... (not flown by us)


class Firmware(enum.Enum):
    """Autopilot firmware family, from HEARTBEAT.autopilot."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"
    GENERIC = "generic"


def kind_from_mav_type(mav_type: int) -> ComponentKind:
    """Map HEARTBEAT.type to a :class:`ComponentKind`.

    Multicopter: 2 quad, 13 hexa, 14 octo (and the other rotorcraft
    :meth:`fleet_link.firmware.VehicleKind.from_mav_type` counts: 3, 4, 15);
    rover: 10; generic: 0; anything else: other.
    """
    fk = VehicleKind.from_mav_type(mav_type)
    if fk is VehicleKind.COPTER or mav_type in _MULTICOPTER_TYPES:
        return ComponentKind.MULTICOPTER
    if fk is VehicleKind.ROVER or mav_type in _ROVER_TYPES:
        return ComponentKind.ROVER
    if mav_type in _GENERIC_TYPES:
        return ComponentKind.GENERIC
    return ComponentKind.OTHER


def firmware_from_autopilot(autopilot: int) -> Firmware:
    """Map HEARTBEAT.autopilot to a :class:`Firmware` (12 PX4, 3 ArduPilot)."""
    if autopilot == 12:
        return Firmware.PX4
    if autopilot == 3:
        return Firmware.ARDUPILOT
    return Firmware.GENERIC


def check_sysid(sysid: int) -> int:
    """Return ``sysid`` if it is a valid MAVLink system id (1..255), else raise."""
    if isinstance(sysid, bool) or not isinstance(sysid, int):
        raise InvalidSystemIdError(f"system id must be an integer, got {sysid!r}")
    if not 1 <= sysid <= 255:
        raise InvalidSystemIdError(f"system id {sysid} is outside 1..255")
    return sysid


def check_compid(compid: int) -> int:
    """Return ``compid`` if it is a valid MAVLink component id (0..255), else raise."""
    if isinstance(compid, bool) or not isinstance(compid, int):
        raise InvalidSystemIdError(f"component id must be an integer, got {compid!r}")
    if not 0 <= compid <= 255:
        raise InvalidSystemIdError(f"component id {compid} is outside 0..255")
    return compid


@dataclass(frozen=True)
class VehicleInfo:
    """Immutable snapshot of what the registry knows about one component."""

    sysid: int
    compid: int
    peer: Peer
    mav_type: int
    autopilot: int
    kind: VehicleKind
    firmware: Firmware
    base_mode: int
    custom_mode: int
    system_status: int
    first_seen: float
    last_heartbeat: float
    lost: bool = False

    @property
    def is_vehicle(self) -> bool:
        """True for components we fly (multicopter, rover or generic autopilot)."""
        return self.kind is not ComponentKind.OTHER

    @property
    def vehicle_kind(self) -> VehicleKind | None:
        """The :class:`fleet_link.firmware.VehicleKind` (COPTER/ROVER) for flavours, or None.

        A generic autopilot (MAVSDK's type 0) gives None: the caller picks.
        """
        if self.kind is ComponentKind.MULTICOPTER:
            return VehicleKind.COPTER
        if self.kind is ComponentKind.ROVER:
            return VehicleKind.ROVER
        return None

    @property
    def armed(self) -> bool:
        """MAV_MODE_FLAG_SAFETY_ARMED (128) set in the last heartbeat's base_mode."""
        return bool(self.base_mode & 128)


@dataclass(frozen=True)
class VehicleAppeared:
    """First heartbeat of a vehicle component."""

    info: VehicleInfo


@dataclass(frozen=True)
class VehicleLost:
    """No heartbeat from a vehicle for ``link_loss_timeout`` seconds."""

    info: VehicleInfo
    silent_for: float


@dataclass(frozen=True)
class VehicleReturned:
    """Heartbeats resumed after a loss (``peer_changed``: from a new address, fresh record)."""

    info: VehicleInfo
    peer_changed: bool = False


@dataclass(frozen=True)
class SysidClash:
    """A second peer address claims a sysid already owned by a live peer."""

    sysid: int
    compid: int
    owner_peer: Peer
    other_peer: Peer


RegistryEvent = VehicleAppeared | VehicleLost | VehicleReturned | SysidClash


@dataclass
class RegistryCounters:
    """Counters the link reports (mutable, owned by the registry)."""

    heartbeats: int = 0
    clashes: int = 0  # distinct (sysid, peer) clash detections
    clash_messages_dropped: int = 0
    unknown_source_dropped: int = 0
    invalid_sysid_dropped: int = 0


@dataclass
class _Owner:
    peer: Peer
    compids: set[int] = field(default_factory=set)


class VehicleRegistry:
    """Registry of heartbeating components keyed by (sysid, compid).

    ``now`` is a zero-argument callable returning seconds (monotonic); every
    method that needs the time calls it, so tests inject a fake clock.
    """

    def __init__(self, now: Callable[[], float], link_loss_timeout: float = 3.0) -> None:
        if link_loss_timeout <= 0:
            raise ValueError("link_loss_timeout must be positive")
        self._now = now
        self.link_loss_timeout = float(link_loss_timeout)
        self._components: dict[tuple[int, int], VehicleInfo] = {}
        self._owners: dict[int, _Owner] = {}
        self._clash_seen: OrderedDict[tuple[int, Peer], None] = OrderedDict()
        self.counters = RegistryCounters()

    # ------------------------------------------------------------------ queries
    def get(self, sysid: int, compid: int = 1) -> VehicleInfo | None:
        """The record for (sysid, compid), or None."""
        return self._components.get((sysid, compid))

    def vehicles(self, include_lost: bool = False) -> list[VehicleInfo]:
        """All vehicle components (not ground stations etc.), sorted by (sysid, compid)."""
        return [
            v
            for _, v in sorted(self._components.items())
            if v.is_vehicle and (include_lost or not v.lost)
        ]

    def owner_peer(self, sysid: int) -> Peer | None:
        """The peer address that owns ``sysid``, or None."""
        owner = self._owners.get(sysid)
        return owner.peer if owner else None

    def vehicle_for(self, sysid: int) -> VehicleInfo | None:
        """The autopilot record of ``sysid``: compid 1 if present, else the lowest vehicle compid."""
        if (sysid, 1) in self._components and self._components[(sysid, 1)].is_vehicle:
            return self._components[(sysid, 1)]
        for (s, _c), info in sorted(self._components.items()):
            if s == sysid and info.is_vehicle:
                return info
        return None

    # ---------------------------------------------------------------- ingestion
    def accept(self, msg, peer: Peer) -> tuple[bool, list[RegistryEvent]]:
        """Process one decoded message from ``peer``.

        Returns ``(routable, events)``: ``routable`` is True when the message
        comes from the owner of its sysid and may be delivered to that
        vehicle's listeners; ``events`` lists registry events it caused.
        """
        sysid = msg.get_srcSystem()
        compid = msg.get_srcComponent()
        if not 1 <= sysid <= 255:
            self.counters.invalid_sysid_dropped += 1
            return False, []
        events: list[RegistryEvent] = []
        if msg.get_type() == "HEARTBEAT":
            events = self._on_heartbeat(msg, sysid, compid, peer)
        owner = self._owners.get(sysid)
        if owner is None:
            self.counters.unknown_source_dropped += 1
            return False, events
        if owner.peer != peer:
            self.counters.clash_messages_dropped += 1
            return False, events
        return True, events

    def _on_heartbeat(self, msg, sysid: int, compid: int, peer: Peer) -> list[RegistryEvent]:
        self.counters.heartbeats += 1
        now = self._now()
        owner = self._owners.get(sysid)
        events: list[RegistryEvent] = []
        peer_changed = False
        if owner is not None and owner.peer != peer:
            if self._owner_alive(sysid):
                key = (sysid, peer)
                if key not in self._clash_seen:
                    self._clash_seen[key] = None
                    while len(self._clash_seen) > MAX_CLASH_MEMORY:
                        self._clash_seen.popitem(last=False)
                    self.counters.clashes += 1
                    log.warning(
                        "sysid %d clash: peer %s claims it but %s owns it; ignoring %s",
                        sysid,
                        peer,
                        owner.peer,
                        peer,
                    )
                    events.append(SysidClash(sysid, compid, owner.peer, peer))
                return events
            # Owner is gone: a new peer takes the sysid over with fresh records.
            log.warning("sysid %d moved from lost peer %s to %s", sysid, owner.peer, peer)
            for c in owner.compids:
                self._components.pop((sysid, c), None)
            for k in [k for k in self._clash_seen if k[0] == sysid]:
                del self._clash_seen[k]
            owner = None
            peer_changed = True
        if owner is None:
            owner = _Owner(peer)
            self._owners[sysid] = owner
        owner.compids.add(compid)
        previous = self._components.get((sysid, compid))
        info = VehicleInfo(
            sysid=sysid,
            compid=compid,
            peer=peer,
            mav_type=int(msg.type),
            autopilot=int(msg.autopilot),
            kind=kind_from_mav_type(int(msg.type))
            if int(msg.autopilot) != MAV_AUTOPILOT_INVALID and int(msg.type) not in _NON_VEHICLE_TYPES
            else ComponentKind.OTHER,
            firmware=firmware_from_autopilot(int(msg.autopilot)),
            base_mode=int(msg.base_mode),
            custom_mode=int(msg.custom_mode),
            system_status=int(msg.system_status),
            first_seen=previous.first_seen if previous else now,
            last_heartbeat=now,
            lost=False,
        )
        self._components[(sysid, compid)] = info
        if previous is None:
            if peer_changed and info.is_vehicle:
                log.info("vehicle %d/%d returned from new peer %s", sysid, compid, peer)
                events.append(VehicleReturned(info, peer_changed=True))
            elif info.is_vehicle:
                log.info(
                    "vehicle %d/%d appeared at %s (%s, %s)",
                    sysid,
                    compid,
                    peer,
                    info.kind.value,
                    info.firmware.value,
                )
                events.append(VehicleAppeared(info))
        elif previous.lost and info.is_vehicle:
            log.info("vehicle %d/%d returned", sysid, compid)
            events.append(VehicleReturned(info))
        return events

    def _owner_alive(self, sysid: int) -> bool:
        owner = self._owners[sysid]
        return any(
            not self._components[(sysid, c)].lost
            and self._now() - self._components[(sysid, c)].last_heartbeat <= self.link_loss_timeout
            for c in owner.compids
            if (sysid, c) in self._components
        )

    def check_timeouts(self) -> list[RegistryEvent]:
        """Mark components silent for longer than ``link_loss_timeout`` as lost."""
        now = self._now()
        events: list[RegistryEvent] = []
        for key, info in list(self._components.items()):
            silent = now - info.last_heartbeat
            if not info.lost and silent > self.link_loss_timeout:
                lost = replace(info, lost=True)
                self._components[key] = lost
                if info.is_vehicle:
                    log.warning("vehicle %d/%d lost (silent %.1f s)", key[0], key[1], silent)
                    events.append(VehicleLost(lost, silent))
        return events
