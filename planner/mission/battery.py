"""The packs' part of the mission: what each vehicle's battery allows, and its swaps:
:class:`Packs`.

A part of :class:`planner.mission.machine.MissionRun` with state of its own, for a
scenario that sets a kind's endurance (``[fleet] uav_endurance_min`` /
``ugv_endurance_min``, ``hazmodel/battery.py``); a kind without one plans as before.

* Each vehicle's last reported pack (:class:`~planner.mission.events.BatteryIs`:
  percent, time left, whether its failsafe tripped) is kept; a vehicle not heard yet
  counts as a fresh pack.
* A phase of a kind is planned with each of its vehicles' percent
  (:meth:`Packs.percents`; :func:`planner.packs.sensing_within` and
  :func:`~planner.packs.trim_within` keep every route within it).
* When a phase of a kind closes, and again before one is planned, a vehicle whose pack
  is no longer worth a sortie (:meth:`hazmodel.battery.PackModel.useful`; or whose
  failsafe tripped) is sent to have it swapped (:class:`~planner.mission.events.SwapPack`,
  with ``battery_swap_min``), and is not planned until it reports a fresh pack
  (:data:`hazmodel.battery.FRESH_PCT`). Without swaps it flies on what it has.
* A phase waits (stage ``packs``) for the swaps begun before it, up to twice
  ``battery_swap_min`` (on the events' clock) plus the protocol slack: the round flies
  the fleet it would have had with instant swaps (as the headless engine's), and a swap
  not reported by then leaves its vehicle out until it is.
* A tripped failsafe ends the vehicle's flight at once (its readings kept).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Literal

from hazmodel.battery import FRESH_PCT, PackModel, pack_model
from hazmodel.scenario import Scenario
from planner.mission.data import MissionConfig, MissionCounters, VehicleState
from planner.mission.events import BatteryIs, SwapPack
from planner.mission.outbox import Outbox
from planner.mission.publish import EventKind

__all__ = ["Packs"]

Kind = Literal["uav", "ugv"]


class Packs:
    """Each vehicle's pack and its swaps (see the module docstring)."""

    def __init__(self, scenario: Scenario, config: MissionConfig,
                 vehicles: Mapping[str, VehicleState], counters: MissionCounters,
                 out: Outbox) -> None:
        self.models: dict[str, PackModel | None] = {k: pack_model(scenario, k)
                                                    for k in ("uav", "ugv")}
        swap_min = scenario.fleet.battery_swap_min
        self.swap_s = None if swap_min is None else swap_min * 60.0
        self.config = config
        self.vehicles = vehicles
        self.counters = counters
        self.out = out
        self.last: dict[str, BatteryIs] = {}
        self.swapping: dict[str, int] = {}  # vehicle -> the phase count its swap began at
        self.waited_out: set[str] = set()  # swaps a phase stopped waiting for
        self.phases = 0  # phases planned so far
        self.hold_until: float | None = None

    # ================================================================ what it shows

    def model(self, kind: Kind) -> PackModel | None:
        return self.models[kind]

    def pct(self, vehicle: str) -> float:
        """The vehicle's last reported percent (100: not heard yet)."""
        got = self.last.get(vehicle)
        return 100.0 if got is None else float(got.pct)

    def allowed(self, vehicle: str) -> bool:
        """Not waiting for a swap."""
        return vehicle not in self.swapping

    def percents(self, kind: Kind, names: Iterable[str]) -> dict[str, float] | None:
        """Each vehicle's percent to plan with (None: the kind has no pack model)."""
        if self.models[kind] is None:
            return None
        return {n: self.pct(n) for n in names}

    def state(self, vehicle: str) -> tuple[float | None, float | None, bool]:
        """(percent, seconds left, swapping) as last heard (None: not heard)."""
        got = self.last.get(vehicle)
        if got is None:
            return None, None, vehicle in self.swapping
        return float(got.pct), got.time_left_s, vehicle in self.swapping

    def text(self, vehicle: str) -> str:
        """The pack's state in a few words for the monitors: ``swapping``, ``failsafe``,
        the time left (``m:ss left``) or nothing."""
        got = self.last.get(vehicle)
        if vehicle in self.swapping:
            return "swapping"
        if got is None:
            return ""
        if got.critical:
            return "failsafe"
        left = got.time_left_s
        return "" if left is None else f"{int(left) // 60}:{int(left) % 60:02d} left"

    def summary(self) -> tuple:
        return (sorted((v, b.pct, b.time_left_s, b.critical) for v, b in self.last.items()),
                sorted(self.swapping.items()), sorted(self.waited_out), self.phases,
                self.hold_until)

    # ================================================================ readings

    def reading(self, ev: BatteryIs, round_index: int) -> bool:
        """Keep a vehicle's reading; True when it ends a swap (a fresh pack)."""
        if ev.vehicle not in self.vehicles:
            return False
        self.last[ev.vehicle] = ev
        if ev.vehicle in self.swapping and ev.pct >= FRESH_PCT and not ev.critical:
            del self.swapping[ev.vehicle]
            self.waited_out.discard(ev.vehicle)
            self.out.event(round_index, EventKind.BATTERY, f"fresh pack ({ev.pct} %): "
                           "planned again", vehicle=ev.vehicle)
            return True
        return False

    def critical(self, vehicle: str) -> bool:
        got = self.last.get(vehicle)
        return got is not None and got.critical

    # ================================================================ swaps

    def _spent(self, v: VehicleState) -> bool:
        model = self.models[v.kind]
        return model is not None and (self.critical(v.name) or not model.useful(self.pct(v.name)))

    def swap_spent(self, kind: Kind, round_index: int) -> None:
        """Send every vehicle of ``kind`` whose pack is spent to have it swapped."""
        if self.swap_s is None:
            return
        for v in self.vehicles.values():
            if (v.kind == kind and v.alive and v.name not in self.swapping
                    and self._spent(v)):
                self.swapping[v.name] = self.phases
                self.counters.pack_swaps += 1
                self.out.emit(SwapPack(v.name))
                self.out.event(round_index, EventKind.BATTERY, f"pack at {self.pct(v.name):g} %,"
                               " not worth a sortie: sent to have it swapped", level="warning",
                               vehicle=v.name)

    def begin_phase(self, kind: Kind, round_index: int, now: float) -> bool:
        """Before a phase of ``kind`` is planned: swap the spent packs; True when it must
        first wait for swaps begun before it (:attr:`hold_until` set)."""
        self.swap_spent(kind, round_index)
        waiting = self._waiting(kind)
        if not waiting:
            self.hold_until = None
            return False
        if self.hold_until is None:
            assert self.swap_s is not None
            self.hold_until = (now + 2.0 * self.swap_s / self.config.time_scale
                               + self.config.protocol_slack_s)
            self.out.event(round_index, EventKind.BATTERY, f"waiting for the swap of "
                           f"{', '.join(waiting)}")
        return True

    def _waiting(self, kind: Kind) -> list[str]:
        return [n for n, began in self.swapping.items()
                if self.vehicles[n].kind == kind and self.vehicles[n].alive
                and began < self.phases and n not in self.waited_out]

    def planned(self) -> None:
        """A phase was planned."""
        self.phases += 1
        self.hold_until = None

    def resumed(self, present: Iterable[str]) -> None:
        """After a restart: every swap under way of a vehicle that answers, asked again."""
        for name in present:
            if name in self.swapping:
                self.out.emit(SwapPack(name))

    def next_timer(self) -> float | None:
        return self.hold_until

    def timer_due(self, kind: Kind, now: float, round_index: int) -> bool:
        """The wait is over (True): the swaps not reported are planned without."""
        if self.hold_until is None or now < self.hold_until:
            return False
        late = self._waiting(kind)
        self.waited_out.update(late)
        self.hold_until = None
        self.out.event(round_index, EventKind.BATTERY, f"no fresh pack reported by "
                       f"{', '.join(late)}: planned without", level="warning")
        return True
