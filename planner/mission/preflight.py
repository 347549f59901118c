"""The preflight check before round 1, as a pilot's checklist: :class:`Preflight`.

A part of :class:`planner.mission.machine.MissionRun` (with ``MissionConfig.preflight``;
``hazfleet run`` and ``rehearse`` set it unless ``--skip-preflight``). After discovery the
machine is ``preflight``: every vehicle gets a
:class:`~planner.mission.events.CheckPreflight`, answered by a journaled
:class:`~planner.mission.events.PreflightDone`. Each vehicle passes when

* ``heartbeat``: it heartbeats;
* ``armable``: its pre-arm check passes (SYS_STATUS's MAV_SYS_STATUS_PREARM_CHECK health);
* ``gps``: GPS_RAW_INT says a 3D fix (fix type 3 or better);
* ``battery``: its pack is at :data:`START_PCT` % or more (a charged pack);
* ``home``: its home position lies within :data:`HOME_TOLERANCE_M` of the scenario's;
* ``fence``: on the team's ground, it was given the geofence and rally points and they
  were verified by download (the fencing stage that follows; ``-`` until then).

A failure of the first five ends the mission before anything is uploaded; a fence that
failed ends it after the fencing stage, before any route. Either way the machine emits a
:class:`~planner.mission.events.PreflightTable` (one row per vehicle, one column per
check, each cell ``ok`` or why not) and the mission ends, unflown, with an error.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from planner.mission.data import VehicleState
from planner.mission.events import CheckPreflight, PreflightDone, PreflightTable
from planner.mission.outbox import Outbox
from planner.mission.publish import EventKind

__all__ = ["COLUMNS", "HOME_TOLERANCE_M", "START_PCT", "Preflight"]

#: a pack must be charged to this percent to start
START_PCT = 90
#: a vehicle's home may lie this far from the scenario's
HOME_TOLERANCE_M = 50.0
COLUMNS = ("heartbeat", "armable", "gps", "battery", "home", "fence")


def cells(ev: PreflightDone) -> list[str]:
    """The first five cells of a vehicle's row: ``ok`` or why not."""
    if not ev.heard:
        return ["no heartbeat"] + ["-"] * 4
    pct, home = ev.battery_pct, ev.home_m
    return ["ok", "ok" if ev.armable else "pre-arm check fails",
            "ok" if ev.gps_fix >= 3 else f"fix type {ev.gps_fix}",
            "no reading" if pct is None else ("ok" if pct >= START_PCT else f"{pct} %"),
            "not set" if home is None else ("ok" if home <= HOME_TOLERANCE_M
                                            else f"{home:.0f} m off")]


class Preflight:
    """Every vehicle's check (see the module docstring)."""

    def __init__(self, required: bool, vehicles: Mapping[str, VehicleState],
                 out: Outbox) -> None:
        self.required = required
        self.vehicles = vehicles
        self.out = out
        self.rows: dict[str, list[str]] = {}
        self._asked: set[str] = set()

    @property
    def waiting(self) -> bool:
        return bool(self._asked)

    def begin(self, names: Iterable[str]) -> None:
        for name in names:
            self._asked.add(name)
            self.out.emit(CheckPreflight(name))

    def done(self, ev: PreflightDone, round_index: int) -> None:
        if ev.vehicle not in self._asked:
            return  # not asked, or answered already
        self._asked.discard(ev.vehicle)
        self.rows[ev.vehicle] = cells(ev) + ["-"]
        bad = [f"{c}: {x}" for c, x in zip(COLUMNS, self.rows[ev.vehicle]) if x not in ("ok", "-")]
        self.out.event(round_index, EventKind.PREFLIGHT, "preflight: " + ("; ".join(bad) or "ok"),
                       level="warning" if bad else "info", vehicle=ev.vehicle)

    def fenced(self, fenced: set[str] | None) -> None:
        """The fence column: who holds the geofence (None: the scenario has none)."""
        for name, row in self.rows.items():
            row[-1] = "ok" if fenced is None or name in fenced else "upload failed"

    def failed(self) -> list[str]:
        """The vehicles with a failed check."""
        return [n for n, row in self.rows.items() if any(x not in ("ok", "-") for x in row)]

    def table(self) -> PreflightTable:
        """The table as it stands (emitted)."""
        rows = tuple((n, *self.rows[n]) for n in self.vehicles if n in self.rows)
        table = PreflightTable(not self.failed(), COLUMNS, rows)
        self.out.emit(table)
        return table
