"""One vehicle of a :class:`~sitl_sim.harness.FleetHarness`: where to connect, and its own state.

The state is read from the simulated autopilot itself (not its telemetry), on the
fleet's thread, after running what was due, through the fleet's ``_read``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

from fleet_link.firmware import VehicleKind
from sitl_sim.config import VehicleConfig
from sitl_sim.endpoint import EndpointCounters
from sitl_sim.errors import SimConfigError, SimStateError
from sitl_sim.modes import SimMode
from sitl_sim.vehicle import SimVehicle

if TYPE_CHECKING:
    from sitl_sim.harness import FleetHarness

__all__ = ["HarnessVehicle"]

T = TypeVar("T")


class HarnessVehicle:
    """One simulated vehicle of a :class:`FleetHarness`: where to connect, and its own state.

    ``url`` is a pymavlink connection string (``udpout:127.0.0.1:PORT``), ``mavsdk_url``
    MAVSDK's (``udpout://127.0.0.1:PORT``); the vehicle, like PX4 SITL, sends nothing
    until a ground station has sent it a packet. The state is read from the simulated
    autopilot, on the fleet's thread, after running what was due.
    """

    def __init__(self, fleet: FleetHarness, config: VehicleConfig, name: str) -> None:
        self._fleet = fleet
        self.config = config
        self.name = name
        self.sysid = config.sysid
        self.kind = "uav" if config.kind is VehicleKind.COPTER else "ugv"
        self.flavor = config.flavor
        self.port: int | None = None  # once started

    def __repr__(self) -> str:
        return f"<HarnessVehicle {self.name} sysid={self.sysid} {self.flavor} {self.kind}>"

    @property
    def address(self) -> tuple[str, int]:
        """``("127.0.0.1", PORT)``: for a plain UDP socket's ``sendto``."""
        return self._fleet.host, self._bound_port()

    @property
    def url(self) -> str:
        """``udpout:127.0.0.1:PORT``: pymavlink's ``mavlink_connection``, MAVProxy's ``--master``."""
        return f"udpout:{self._fleet.host}:{self._bound_port()}"

    @property
    def mavsdk_url(self) -> str:
        """``udpout://127.0.0.1:PORT``: MAVSDK's ``add_any_connection``."""
        return f"udpout://{self._fleet.host}:{self._bound_port()}"

    def _bound_port(self) -> int:
        if self.port is None:
            raise SimStateError(f"{self.name}: the fleet is not started")
        return self.port

    def _read(self, fn: Callable[[SimVehicle], T]) -> T:
        return self._fleet._read(self.sysid, fn)

    @property
    def mode(self) -> str:
        """The flight mode as the firmware names it (``AUTO.MISSION``, ``AUTO``, ``RTL``...)."""
        return self._read(lambda v: v.sim_flavor.modes.name(v.mode))

    @property
    def sim_mode(self) -> SimMode:
        """The mode as the simulator thinks of it, the same for both firmwares."""
        return self._read(lambda v: v.mode)

    @property
    def armed(self) -> bool:
        return self._read(lambda v: bool(v.armed))

    @property
    def in_air(self) -> bool:
        return self._read(lambda v: bool(v.in_air))

    @property
    def battery_pct(self) -> float:
        return self._read(lambda v: float(v.battery_pct))

    @property
    def gps_ok(self) -> bool:
        return self._read(lambda v: bool(v.gps_ok))

    @property
    def alive(self) -> bool:
        """False once killed (``inject(v, "kill")`` or ``VehicleFaults(dies_at=...)``)."""
        return self._read(lambda v: not v.dead)

    def position(self) -> tuple[float, float, float]:
        """(lat, lon in degrees, alt in metres AMSL) now."""
        return self._read(lambda v: tuple(float(x) for x in v.position_geodetic))

    def mission_items(self, mission_type: int = 0) -> tuple[tuple[int, int, int, int, int, float], ...]:
        """What the vehicle holds (0 mission, 1 fence, 2 rally) as ``(seq, frame, command,
        x, y, z)``, x and y 1e7 integers for lat/lon as on the wire; an ArduPilot mission
        starts with its home at seq 0, as a download shows it."""
        if mission_type not in (0, 1, 2):
            raise SimConfigError(f"mission_type must be 0, 1 or 2, got {mission_type!r}")
        return self._read(lambda v: tuple(
            (it.seq, it.frame, it.command, it.x, it.y, float(it.z))
            for it in v.server.items(mission_type)))

    def reached(self) -> list[int]:
        """The seqs of the mission items reached since the fleet started, in order (once
        each time an item is reached: PX4's repeated MISSION_ITEM_REACHED count once)."""
        return self._read(_reached)

    def counters(self) -> EndpointCounters:
        """A copy of the vehicle socket's traffic and signing counters."""
        return self._fleet._call(lambda: dataclasses.replace(self._fleet._runtime_counters(
            self.sysid)))

    def state(self) -> str:
        """One line: ``uav1 sysid=1 px4 uav: mode=AUTO.MISSION armed in_air ... reached=[1]``."""
        def line(v: SimVehicle) -> str:
            lat, lon, alt = v.position_geodetic
            flags = " ".join(f for f, on in (("armed", v.armed), ("in_air", v.in_air),
                                             ("dead", v.dead), ("no_gps", not v.gps_ok)) if on)
            return (f"{self.name} sysid={self.sysid} {self.flavor} {self.kind}: mode="
                    f"{v.sim_flavor.modes.name(v.mode)} {flags or 'disarmed'} battery="
                    f"{v.battery_pct:.1f}% at=({lat:.7f}, {lon:.7f}, {alt:.1f}) "
                    f"items={len(v.server.items())} reached={_reached(v)}")
        return self._read(line)


def _reached(v: SimVehicle) -> list[int]:
    return [int(e.detail) for e in v.events if e.what == "reached"]
