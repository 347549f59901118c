"""The mission machine's checks and guards around the flights, as a part of
:class:`planner.mission.machine.MissionRun` (a base class of it): the preflight check
and the geofence before round 1 (:class:`~planner.mission.preflight.Preflight`,
:class:`~planner.mission.fencing.Fencing`), a fence breach, and a pack's reading
(:class:`~planner.mission.battery.Packs`). Their state is in those parts; the stage
changes only through the machine's ``_move``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from planner.mission.events import BatteryIs, FenceBreach, FenceDone, Phase, PreflightDone
from planner.mission.fencing import NO_FENCE
from planner.mission.flights import FlightTrigger
from planner.mission.stages import Stage, StageTrigger

if TYPE_CHECKING:
    from planner.mission.battery import Packs
    from planner.mission.fencing import Fencing
    from planner.mission.phase import PhaseFlights
    from planner.mission.preflight import Preflight

__all__ = ["Checks"]

G = StageTrigger


class Checks:
    """The preflight, the geofence, the breaches and the packs (see the module docstring)."""

    preflight: Preflight
    fencing: Fencing
    packs: Packs
    flights: PhaseFlights
    planner: Any
    round: int
    phase: Phase
    vehicles: dict[str, Any]
    _now: float
    _stage: Stage

    if TYPE_CHECKING:  # the machine's own (planner/mission/machine.py)
        def _move(self, trigger: StageTrigger) -> Stage: ...
        def _end(self, finished: bool, reason: str, error: str = "") -> None: ...
        def _begin_round(self, t: int) -> None: ...
        def _advance(self) -> None: ...
        def _plan_now(self) -> None: ...
        def available(self, kind: Any) -> list[str]: ...

    @property
    def _kind(self) -> Literal["uav", "ugv"]:
        """The kind of vehicle the current phase flies."""
        return "uav" if self.phase is Phase.SENSING else "ugv"

    def _recheck(self, present: dict[str, Any]) -> None:
        """After a restart: the geofence checked again on every vehicle that answers, the
        swaps under way asked again, and the preflight questions not answered yet."""
        self.fencing.begin(present, check=True)  # do they still hold the geofence?
        self.packs.resumed(present)  # the team ignores a repeat of a swap under way
        if self._stage is Stage.PREFLIGHT:
            self.preflight.begin([n for n in present if n not in self.preflight.rows])

    def _open(self) -> None:
        """After discovery: the preflight check first (with one), then :meth:`_checked`."""
        if self.preflight.required:
            self._move(G.PREFLIGHT)
            self.preflight.begin(self.vehicles)
            return
        self._checked()

    def _on_preflight(self, ev: PreflightDone) -> None:
        self.preflight.done(ev, self.round)
        if self._stage is Stage.PREFLIGHT and not self.preflight.waiting:
            if self.preflight.failed() or not self.fencing.required:
                self.preflight.table()
            if not self._preflight_failed():
                self._checked()

    def _preflight_failed(self) -> bool:
        failed = self.preflight.failed()
        if failed:
            self._end(False, "the preflight check failed",
                      error=f"preflight failed: {', '.join(failed)} (nothing flown)")
        return bool(failed)

    def _checked(self) -> None:
        """Past the preflight check: the geofence, then round 1."""
        if self.fencing.required:  # on the team's ground: no vehicle flies without its fence
            self._move(G.FENCE)
            self.fencing.begin(self.vehicles)
            return
        self._begin_round(1)

    # ================================================================ the geofence

    def _on_fence(self, ev: FenceDone) -> None:
        self.fencing.done(ev, self.round)
        self._fenced()

    def _fenced(self) -> None:
        """Every vehicle answered the fence's upload: round 1, with those that hold it."""
        if self._stage is Stage.FENCING and not self.fencing.waiting:
            if self.preflight.required:
                self.preflight.fenced(self.fencing.fenced)
                self.preflight.table()
                if self._preflight_failed():
                    return
            if self.available("uav") and self.available("ugv"):
                self._begin_round(1)
            else:
                self._end(False, "no vehicle flies without its geofence", error=NO_FENCE)

    def _on_breach(self, ev: FenceBreach) -> None:
        """A breach ends the vehicle's flight; the leg it was on is planned no more."""
        leg = self.flights.breach(ev.vehicle, ev.text, self._now)
        if leg is not None and self.planner is not None and self.planner.ban_leg(*leg):
            self.fencing.banned(self.round, ev.vehicle, leg)
        self._advance()

    def _on_battery(self, ev: BatteryIs) -> None:
        """A pack's reading: a tripped failsafe ends the flight; a fresh pack a swap."""
        swapped = self.packs.reading(ev, self.round)
        if ev.critical and self.flights.breach(ev.vehicle, "battery failsafe", self._now,
                                               FlightTrigger.FAILSAFE) is not None:
            self._advance()
        if (swapped and self._stage is Stage.PACKS
                and not self.packs.begin_phase(self._kind, self.round, self._now)):
            self._plan_now()

