"""``hazfleet sim --record FILE``: what the simulated fleet really did, one JSON object a line.

:class:`FleetRecord` follows a running :class:`~sitl_sim.fleet.SimFleet` and writes, as
they happen:

* ``{"kind": "position", "time", "sysid", "lat", "lon", "alt", "east_m", "north_m"}``:
  every vehicle's position at every turning point of its track (a segment's start and
  end, a stop, a push) and at least once per simulated second; motion is straight
  between turning points, so consecutive positions of a vehicle bound its whole track
  (``alt`` metres above home; east/north metres of home);
* ``{"kind": "fence_breach", "time", "sysid", "east_m", "north_m", "action"}``: every
  geofence breach and the fence action the vehicle took;

and, when it is closed, every reading and cleaning the world produced (``kind``
"reading" or "cleaning": time, sysid, site, round, and the value / the removal), the
record the crash tests use to prove no site was cleaned twice in a round.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from typing import IO, TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sitl_sim.fleet import SimFleet
    from sitl_sim.vehicle import VehicleEvent

__all__ = ["FleetRecord"]


class FleetRecord:
    """The record of one fleet run, written to ``path`` (see the module docstring)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._file: IO[str] | None = open(path, "w", encoding="utf-8")  # noqa: SIM115
        self.positions = 0
        self.breaches = 0

    def _write(self, body: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(body) + "\n")

    def attach(self, fleet: SimFleet) -> None:
        """Follow every vehicle of the (started) ``fleet``."""
        for vehicle in fleet.vehicles.values():
            vehicle.follow_track(self._position)
        fleet.on_vehicle_event(self._event)

    def _position(self, t: float, sysid: int, pos: tuple, geo: tuple) -> None:
        self.positions += 1
        self._write({"kind": "position", "time": t, "sysid": sysid, "lat": geo[0],
                     "lon": geo[1], "alt": pos[2], "east_m": pos[0], "north_m": pos[1]})

    def _event(self, sysid: int, event: VehicleEvent) -> None:
        if event.what == "fence_breach":
            self.breaches += 1
            east, north, action = event.detail
            self._write({"kind": "fence_breach", "time": event.time, "sysid": sysid,
                         "east_m": east, "north_m": north, "action": action})

    def close(self, fleet: SimFleet) -> None:
        """Write the world's readings and cleanings and close the file (idempotent)."""
        if self._file is None:
            return
        for rec in fleet.world.readings:
            self._write({"kind": "reading", **asdict(rec)})
        for rec in fleet.world.cleanings:
            self._write({"kind": "cleaning", **asdict(rec)})
        self._file.close()
        self._file = None
