"""Frozen configurations of the simulator: vehicles, faults and links.

All times are sim seconds unless the name says "link" (link seconds: real
seconds under a :class:`~sitl_sim.clock.ScaledClock`, see :mod:`sitl_sim.clock`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from fleet_link.firmware import Flavor, VehicleKind
from sitl_sim.errors import SimConfigError
from sitl_sim.flavors import SIM_FLAVORS, SimFlavor

__all__ = [
    "FLAVOR_NAMES",
    "FlavorName",
    "LinkFaults",
    "VehicleConfig",
    "VehicleFaults",
    "make_flavor",
    "make_sim_flavor",
]

FlavorName = Literal["px4", "ardupilot"]
#: The firmware names a configuration may use (the keys of :data:`~sitl_sim.flavors.SIM_FLAVORS`).
FLAVOR_NAMES: tuple[str, ...] = tuple(SIM_FLAVORS)


def _sim_flavor_class(name: str) -> type[SimFlavor]:
    if name not in FLAVOR_NAMES:
        raise SimConfigError(f"unknown flavour {name!r} (use {' or '.join(FLAVOR_NAMES)})")
    return SIM_FLAVORS[name]


def make_flavor(name: str) -> Flavor:
    """The fleet_link firmware flavour object for ``"px4"`` / ``"ardupilot"``."""
    return _sim_flavor_class(name).firmware_class()


def make_sim_flavor(name: str, kind: VehicleKind) -> SimFlavor:
    """The simulator's firmware behaviour for ``"px4"`` / ``"ardupilot"`` and ``kind``."""
    return _sim_flavor_class(name)(kind)


def _opt_time(name: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise SimConfigError(f"{name} must be a non-negative sim time, got {value!r}")


@dataclass(frozen=True)
class VehicleFaults:
    """Seeded or scheduled vehicle faults (all sim times; ``None`` = never).

    * ``dies_at``: the vehicle dies (power loss): from then on it sends nothing,
      answers nothing and stops moving, for good.
    * ``silent_from`` / ``silent_until``: the radio fails (both directions) but
      the vehicle keeps flying; ``silent_until=None`` means for good.
    * ``battery_fails_at``: the battery drops to just below the failsafe level
      at this time (a failing cell), which triggers the battery failsafe.
    * ``no_gps_fix``: the GPS never gets a 3D fix (GPS_RAW_INT fix_type 1): the
      pre-arm check fails and arming is refused.
    * ``pack_pct``: the vehicle starts on a pack at this percent (not charged).
    """

    dies_at: float | None = None
    silent_from: float | None = None
    silent_until: float | None = None
    battery_fails_at: float | None = None
    no_gps_fix: bool = False
    pack_pct: float | None = None

    def __post_init__(self) -> None:
        if self.pack_pct is not None and not 0 <= self.pack_pct <= 100:
            raise SimConfigError(f"pack_pct must be in 0..100, got {self.pack_pct!r}")
        for name in ("dies_at", "silent_from", "silent_until", "battery_fails_at"):
            _opt_time(name, getattr(self, name))
        if self.silent_until is not None and (
            self.silent_from is None or self.silent_until < self.silent_from
        ):
            raise SimConfigError("silent_until needs silent_from <= silent_until")


@dataclass(frozen=True)
class VehicleConfig:
    """One simulated vehicle.

    Motion: ``cruise_speed_mps`` horizontally, ``climb_rate_mps`` up and
    ``descent_rate_mps`` down (copters). ``max_distance_m`` is the UAV's range
    (horizontal path length from arming, home to home; ``None`` = unlimited);
    ``range_policy`` "refuse" denies starting a mission whose remaining path is
    longer than what is left of the range, "rtl" accepts it and returns to
    launch before a leg it could not fly and still get home (both also apply
    the in-flight check). ``tank_capacity`` is the rover's cleaning load,
    refilled at each fresh mission start.

    Battery: 100 % lasts ``battery_endurance_s`` of moving (or hovering);
    armed and still on the ground drains ``battery_idle_fraction`` of that.
    At ``battery_failsafe_pct`` the vehicle returns to launch. With
    ``battery_swap_at_home`` the pack is swapped for a full one whenever the
    vehicle disarms on the ground within 5 m of home, as a field team does
    between sorties (a pack that failed by an injected fault is not: the
    vehicle stays grounded). ``battery_work_only`` (a scenario with packs,
    ``hazmodel/battery.py``): the pack drains only while the vehicle works (moving,
    in the air, or holding at a mission item), never armed and idle on the ground.

    Telemetry rates are in Hz of sim time. ``reached_repeats`` copies of each
    MISSION_ITEM_REACHED are sent ``reached_repeat_interval_s`` apart (``None``:
    the flavour's habit, 3 for PX4, 1 for ArduPilot). ``link_time_scale`` is
    the sim seconds per link second (the speedup), used for the mission
    protocol's retry timers.

    Fence: ``fence_action`` is the firmware's breach action parameter (PX4's
    GF_ACTION, ArduPilot's FENCE_ACTION; ``None``: its default, return), enforced
    once a fence is uploaded (:mod:`sitl_sim.fence`). ``track_period_s``: with a
    track listener, the vehicle's position at least this often (sim seconds).
    """

    sysid: int
    kind: VehicleKind
    flavor: FlavorName
    home: tuple[float, float, float]
    compid: int = 1
    cruise_speed_mps: float = 10.0
    climb_rate_mps: float = 3.0
    descent_rate_mps: float = 1.5
    takeoff_alt_m: float = 2.5
    max_distance_m: float | None = None
    range_policy: Literal["refuse", "rtl"] = "refuse"
    range_tolerance_m: float = 1.0
    tank_capacity: float = 0.0
    battery_endurance_s: float = 1800.0
    battery_swap_at_home: bool = False  # a fresh pack when disarmed at home (not after a fault)
    battery_idle_fraction: float = 0.05
    battery_failsafe_pct: float = 20.0
    battery_start_pct: float = 100.0
    battery_work_only: bool = False
    heartbeat_hz: float = 1.0
    position_hz: float = 10.0
    status_hz: float = 1.0
    mission_current_hz: float = 1.0
    reached_repeats: int | None = None
    reached_repeat_interval_s: float = 0.1
    reading_repeats: int = 1
    link_time_scale: float = 1.0
    fence_action: int | None = None
    track_period_s: float = 1.0
    faults: VehicleFaults = field(default_factory=VehicleFaults)

    def __post_init__(self) -> None:
        if not 1 <= self.sysid <= 255:
            raise SimConfigError(f"sysid must be 1..255, got {self.sysid}")
        if not 0 <= self.compid <= 255:
            raise SimConfigError(f"compid must be 0..255, got {self.compid}")
        if not isinstance(self.kind, VehicleKind):
            raise SimConfigError(f"kind must be a VehicleKind, got {self.kind!r}")
        if self.flavor not in FLAVOR_NAMES:
            raise SimConfigError(f"unknown flavour {self.flavor!r}")
        lat, lon, alt = self.home
        if not (-90 <= lat <= 90 and -180 <= lon <= 180 and math.isfinite(alt)):
            raise SimConfigError(f"bad home {self.home!r}")
        for name in ("cruise_speed_mps", "climb_rate_mps", "descent_rate_mps",
                     "battery_endurance_s", "heartbeat_hz", "link_time_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise SimConfigError(f"{name} must be positive, got {value!r}")
        for name in ("position_hz", "status_hz", "mission_current_hz", "takeoff_alt_m",
                     "tank_capacity", "battery_idle_fraction", "range_tolerance_m",
                     "reached_repeat_interval_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise SimConfigError(f"{name} must be >= 0, got {value!r}")
        if self.max_distance_m is not None and not self.max_distance_m > 0:
            raise SimConfigError("max_distance_m must be positive (or None)")
        if self.range_policy not in ("refuse", "rtl"):
            raise SimConfigError(f"range_policy must be refuse or rtl, got {self.range_policy!r}")
        if not 0 <= self.battery_failsafe_pct < 100 or not 0 < self.battery_start_pct <= 100:
            raise SimConfigError("battery percentages must be in 0..100")
        if self.reached_repeats is not None and self.reached_repeats < 1:
            raise SimConfigError("reached_repeats must be >= 1")
        if self.reading_repeats < 1:
            raise SimConfigError("reading_repeats must be >= 1")
        if not (math.isfinite(self.track_period_s) and self.track_period_s > 0):
            raise SimConfigError(f"track_period_s must be positive, got {self.track_period_s!r}")
        if self.fence_action is not None:
            flavor = self.sim_flavor()
            if self.fence_action not in flavor.fence_actions:
                values = ", ".join(f"{k} {v}" for k, v in flavor.fence_actions.items())
                raise SimConfigError(f"{flavor.fence_parameter} {self.fence_action} is not a "
                                     f"{self.flavor} fence action ({values})")

    @property
    def repeats_of_reached(self) -> int:
        """MISSION_ITEM_REACHED copies per item (PX4 repeats it, ArduPilot does not)."""
        if self.reached_repeats is not None:
            return self.reached_repeats
        return SIM_FLAVORS[self.flavor].reached_repeats

    def sim_flavor(self) -> SimFlavor:
        """A new :class:`~sitl_sim.flavors.SimFlavor` of this vehicle's firmware and kind."""
        return make_sim_flavor(self.flavor, self.kind)


@dataclass(frozen=True)
class LinkFaults:
    """Seeded packet loss and latency of one vehicle's link.

    ``loss_to_vehicle`` / ``loss_from_vehicle`` are drop probabilities per
    datagram; ``latency_s`` plus a uniform ``jitter_s`` (link seconds) delays
    every datagram in both directions (jitter reorders).
    """

    loss_to_vehicle: float = 0.0
    loss_from_vehicle: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss_to_vehicle", "loss_from_vehicle"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise SimConfigError(f"{name} must be in [0, 1), got {value!r}")
        for name in ("latency_s", "jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise SimConfigError(f"{name} must be >= 0, got {value!r}")

    @classmethod
    def symmetric(cls, loss: float, latency_s: float = 0.0, jitter_s: float = 0.0) -> LinkFaults:
        """The same loss both ways."""
        return cls(loss, loss, latency_s, jitter_s)

    @property
    def active(self) -> bool:
        return bool(self.loss_to_vehicle or self.loss_from_vehicle or self.latency_s
                    or self.jitter_s)
