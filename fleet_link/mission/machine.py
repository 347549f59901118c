"""The base of every protocol machine: stages as an enum, transitions as data, named timers.

In the style of h11's ``_state.py`` and aioquic's connection:

* A machine's stages are a :class:`enum.StrEnum` (so ``machine.stage == "count"``
  still reads naturally and ``f"{stage}"`` is the plain name).
* Its legal moves are a table, ``TRANSITIONS: {stage: frozenset(next stages)}``.
  Every stage change goes through :meth:`ProtocolMachine._move`, which checks
  the table and raises :class:`~fleet_link.errors.ProtocolStateError` on an
  illegal move. A stage may list itself when staying put is a legitimate
  outcome of an event (e.g. ``ITEMS -> ITEMS`` on the next request).
* Each timer is a named attribute (``TIMERS`` lists the names; each is a float
  deadline or ``None``) and :meth:`ProtocolMachine.next_timer` is their
  minimum. Nothing reads a clock: every entry point takes ``now``.
* ``receive`` and ``handle_timer`` never raise. :class:`GroundMachine` wraps
  them: any exception (an illegal move included) becomes a failed result; the
  vehicle side turns it into an abandoned transfer (see
  :class:`fleet_link.mission.vehicle.VehicleMissionServer`).

:class:`GroundMachine` is the one base of the ground-side transactions: the
mission upload, download and clear (:mod:`fleet_link.mission.upload`,
:mod:`fleet_link.mission.ground`) and
COMMAND_LONG (:class:`fleet_link.commands.CommandTransaction`). It holds what
they share: ``start`` once, peer filtering (the target's sysid/compid, the
ground station's own ids when given), the outbox, the timer dispatch, the
never-raise wrappers, ``cancel`` and the terminal stages.
"""

from __future__ import annotations

import enum
import logging
from collections import Counter
from collections.abc import Mapping
from typing import Any, ClassVar

from fleet_link.errors import ProtocolStateError

__all__ = ["GroundMachine", "ProtocolMachine", "check_table"]

log = logging.getLogger(__name__)


def check_table(
    stages: type[enum.Enum],
    transitions: Mapping[Any, frozenset[Any]],
    initial: Any,
    terminal: frozenset[Any] = frozenset(),
    *,
    always: frozenset[Any] = frozenset(),
) -> None:
    """Check a transition table is well formed; raises ProtocolStateError otherwise.

    Every stage is a key, every target a stage, every stage reachable from
    ``initial``, terminal stages have no way out, and every stage but those and
    ``initial`` (nothing happens before ``start``) can move to each of ``always`` (e.g. FAILED and CANCELLED). Called once per machine
    class at import time, so a typo in a table fails loudly and at once rather
    than as a ProtocolStateError in the field.
    """
    name = stages.__name__

    def require(ok: bool, what: str) -> None:
        if not ok:
            raise ProtocolStateError(f"{name} transition table: {what}")

    require(set(transitions) == set(stages), "its keys are not the stages")
    for src, targets in transitions.items():
        require(targets <= set(stages), f"{src} -> an unknown stage")
        if src in terminal:
            require(not targets, f"terminal {src} has moves")
        elif src is not initial:
            require(always <= targets, f"{src} cannot move to {set(always - targets)}")
    seen, todo = {initial}, [initial]
    while todo:
        for nxt in transitions[todo.pop()]:
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    require(seen == set(stages), f"unreachable {set(stages) - seen}")


class ProtocolMachine:
    """Stages, a transition table, named timers and an outbox.

    Subclasses set ``INITIAL``, ``TRANSITIONS`` (``{stage: frozenset(stages)}``),
    ``TERMINAL`` (stages after which nothing happens) and ``TIMERS`` (the names
    of their deadline attributes).
    """

    kind: ClassVar[str] = "machine"
    INITIAL: ClassVar[enum.Enum]
    TRANSITIONS: ClassVar[Mapping[Any, frozenset[Any]]]
    TERMINAL: ClassVar[frozenset[Any]] = frozenset()
    TIMERS: ClassVar[tuple[str, ...]] = ()

    def __init__(self) -> None:
        self._stage: Any = self.INITIAL
        for name in self.TIMERS:
            setattr(self, name, None)
        self._outbox: list[Any] = []
        #: Messages ignored or refused, by reason (hostile or stale input is counted).
        self.ignored: Counter[str] = Counter()

    # ----------------------------------------------------------------- stages
    @property
    def stage(self) -> Any:
        """The current stage (a member of the machine's stage enum; compares to its name)."""
        return self._stage

    def _move(self, stage: Any) -> None:
        """Change stage to ``stage``; the only place a stage changes.

        Raises:
            ProtocolStateError: the move is not in ``TRANSITIONS``.
        """
        if stage not in self.TRANSITIONS[self._stage]:
            raise ProtocolStateError(f"{self.kind}: illegal move {self._stage} -> {stage}")
        if stage is not self._stage:
            log.debug("%s: %s -> %s", self.kind, self._stage, stage)
        self._stage = stage

    @property
    def done(self) -> bool:
        """True once the machine is in a terminal stage."""
        return self._stage in self.TERMINAL

    # ----------------------------------------------------------------- timers
    def next_timer(self) -> float | None:
        """The earliest armed timer (the minimum of the named ones), or ``None``."""
        if self._stage in self.TERMINAL:
            return None
        armed = [t for t in (getattr(self, name) for name in self.TIMERS) if t is not None]
        return min(armed) if armed else None

    def timers(self) -> dict[str, float | None]:
        """Every named timer and its deadline (``None``: not armed), for logs and tests."""
        return {name: getattr(self, name) for name in self.TIMERS}

    def _stop_timers(self) -> None:
        for name in self.TIMERS:
            setattr(self, name, None)

    def _due(self, name: str, now: float) -> bool:
        deadline = getattr(self, name)
        return deadline is not None and now >= deadline

    # ----------------------------------------------------------------- outbox
    def drain(self) -> list[Any]:
        """Outgoing pymavlink messages queued since the last call, in order."""
        out, self._outbox = self._outbox, []
        return out

    def _send(self, msg: Any) -> None:
        self._outbox.append(msg)


class GroundMachine(ProtocolMachine):
    """The base of the ground-side transactions (mission upload/download/clear, commands).

    Subclasses define ``_start(now)``, ``_receive(msg, now)``, ``_on_timer(now)``
    (called when ``now >= next_timer()``; it checks which named timer is due),
    ``_fail(error)`` (end with a failed result) and ``_on_cancel(now)``; and a
    stage enum with at least ``IDLE`` (initial), ``DONE``, ``FAILED`` and
    ``CANCELLED`` (the terminal stages, every non-terminal stage able to move
    to ``FAILED`` and ``CANCELLED``).
    """

    def __init__(
        self,
        target_system: int,
        target_component: int,
        *,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        super().__init__()
        self.target_system = target_system
        self.target_component = target_component
        self.gcs_system = gcs_system
        self.gcs_component = gcs_component
        #: The outcome, set when ``done`` becomes True.
        self.result: Any = None
        self._started = False

    # ------------------------------------------------------------- public API
    def start(self, now: float) -> None:
        """Begin at time ``now`` (queues the first message).

        Raises:
            ProtocolStateError: when called twice.
        """
        if self._started:
            raise ProtocolStateError(f"{self.kind} already started")
        self._started = True
        self._start(now)

    def receive(self, msg: Any, now: float) -> None:
        """Feed one decoded incoming message. Never raises."""
        if self.done or not self._started:
            return
        try:
            reason = self._ignore_reason(msg)
            if reason is not None:
                self.ignored[reason] += 1
                return
            self._receive(msg, now)
        except Exception as exc:  # a malformed message or an illegal move must not escape
            log.exception("%s: error handling %r", self.kind, msg)
            self._crash(f"{self._stage}: internal error on {msg!r}: {exc}")

    def handle_timer(self, now: float) -> None:
        """Process the due timer(s) (``now >= next_timer()``); a no-op otherwise. Never raises."""
        due = self.next_timer()
        if due is None or now < due:
            return
        try:
            self._on_timer(now)
        except Exception as exc:
            log.exception("%s: error handling timer", self.kind)
            self._crash(f"{self._stage}: internal error on timer: {exc}")

    def cancel(self, now: float) -> None:
        """Abandon the transaction (a failed result with stage ``"cancelled"``)."""
        if self.done or not self._started:
            return
        self._on_cancel(now)

    # ---------------------------------------------------------------- helpers
    def _crash(self, error: str) -> None:
        """An exception escaped a handler: end with a failed result (never re-raises)."""
        if self.done:
            return
        try:
            self._fail(error)
        except Exception:  # pragma: no cover - a broken _fail must not escape either
            log.exception("%s: error while failing", self.kind)
            self._stop_timers()
            self._move(type(self.INITIAL).FAILED)  # legal from every live stage (check_table)

    def _ignore_reason(self, msg: Any) -> str | None:
        """Why ``msg`` is not for this transaction (``None``: it is). Counted in ``ignored``."""
        if msg.get_srcSystem() != self.target_system:
            return "other_system"
        if self.target_component != 0 and msg.get_srcComponent() != self.target_component:
            return "other_component"
        if self.gcs_system is not None and getattr(msg, "target_system", 0) not in (
            0,
            self.gcs_system,
        ):
            return "other_ground_station"
        if self.gcs_component is not None and getattr(msg, "target_component", 0) not in (
            0,
            self.gcs_component,
        ):
            return "other_ground_station"
        return None

    def _end(self, stage: Any, result: Any) -> None:
        """Move to terminal ``stage`` with ``result``; every timer stops."""
        self._move(stage)
        self._stop_timers()
        self.result = result

    # ------------------------------------------------------------ subclass API
    def _start(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _receive(self, msg: Any, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _on_timer(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _fail(self, error: str) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _on_cancel(self, now: float) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
