"""MAVLink commands (COMMAND_LONG / COMMAND_ACK) and mission progress, as pure machines.

:class:`CommandTransaction` has the same driving API as the mission machines
(``start``, ``receive``, ``handle_timer``, ``next_timer``, ``drain``, ``done``,
``result``): it sends COMMAND_LONG, resends it on silence with ``confirmation``
incremented (0, 1, 2, ...), and ends on the matching COMMAND_ACK (same command
id, from the target's sysid/compid). MAV_RESULT_IN_PROGRESS means "keep
waiting": resending stops and the machine waits up to ``in_progress_timeout``
after each progress report for the final ACK.

Builders: :func:`arm`, :func:`disarm`, :func:`set_mode` (the flavour's
AUTO/Mission mode), :func:`set_auto_mode`, :func:`mission_start`,
:func:`return_to_launch`, :func:`takeoff`, and :func:`start_mission_commands`
(the flavour's sequence to start a mission after arming).

:class:`MissionProgress` turns MISSION_CURRENT and MISSION_ITEM_REACHED into
de-duplicated :class:`MissionEvent` values (PX4 repeats ITEM_REACHED; a
MISSION_CURRENT seq equal to the mission count means finished).
"""

from __future__ import annotations

import enum
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from fleet_link.mission.machine import GroundMachine, check_table

if TYPE_CHECKING:
    from fleet_link.firmware import Flavor, VehicleKind

__all__ = [
    "COMMAND_TRANSITIONS",
    "CommandResult",
    "CommandStage",
    "CommandTransaction",
    "MissionEvent",
    "MissionProgress",
    "arm",
    "disarm",
    "mission_start",
    "result_name",
    "return_to_launch",
    "set_auto_mode",
    "set_mode",
    "start_mission_commands",
    "takeoff",
]

log = logging.getLogger(__name__)
_M = mavlink2

#: MAV_RESULT value -> name.
RESULT_NAMES: dict[int, str] = {v: e.name for v, e in mavlink2.enums["MAV_RESULT"].items()}
#: MAV_CMD value -> name.
COMMAND_NAMES: dict[int, str] = {v: e.name for v, e in mavlink2.enums["MAV_CMD"].items()}

#: param2 of COMPONENT_ARM_DISARM that forces arming/disarming.
FORCE_ARM_MAGIC = 21196.0


def result_name(result: int | None) -> str:
    """MAV_RESULT name of ``result`` (``"none"`` for ``None``)."""
    if result is None:
        return "none"
    return RESULT_NAMES.get(result, f"MAV_RESULT({result})")


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a command.

    Attributes:
        ok: the vehicle answered MAV_RESULT_ACCEPTED.
        result: the final MAV_RESULT, or ``None`` on timeout.
        error: ``None`` on success, else a one-line reason.
        retries: resends of COMMAND_LONG (== the last confirmation value).
        progress: the last progress percentage reported with IN_PROGRESS, if any.
        result_param2: the ACK's result_param2 (command specific).
    """

    ok: bool
    result: int | None
    error: str | None
    retries: int
    progress: int | None = None
    result_param2: int = 0

    @property
    def result_name(self) -> str:
        """``result`` as a MAV_RESULT name."""
        return result_name(self.result)


class CommandStage(enum.StrEnum):
    """Stages of :class:`CommandTransaction`."""

    IDLE = "idle"  #: not started
    SENDING = "sending"  #: COMMAND_LONG sent (resent with confirmation + 1 on silence)
    IN_PROGRESS = "in_progress"  #: the vehicle answered IN_PROGRESS; waiting, not resending
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


_S = CommandStage
COMMAND_TRANSITIONS: dict[CommandStage, frozenset[CommandStage]] = {
    _S.IDLE: frozenset({_S.SENDING}),
    _S.SENDING: frozenset({_S.IN_PROGRESS, _S.DONE, _S.FAILED, _S.CANCELLED}),
    _S.IN_PROGRESS: frozenset({_S.IN_PROGRESS, _S.DONE, _S.FAILED, _S.CANCELLED}),
    _S.DONE: frozenset(),
    _S.FAILED: frozenset(),
    _S.CANCELLED: frozenset(),
}
check_table(
    CommandStage,
    COMMAND_TRANSITIONS,
    _S.IDLE,
    frozenset({_S.DONE, _S.FAILED, _S.CANCELLED}),
    always=frozenset({_S.FAILED, _S.CANCELLED}),
)


class CommandTransaction(GroundMachine):
    """Send one COMMAND_LONG until its COMMAND_ACK, as a pure state machine.

    A state table like the mission machines' (:data:`COMMAND_TRANSITIONS`:
    IDLE -> SENDING -> [IN_PROGRESS ->] DONE, any live stage -> FAILED |
    CANCELLED) with two named timers: ``resend_at`` (SENDING: resend with
    confirmation + 1, or give up) and ``progress_deadline`` (IN_PROGRESS: the
    final ACK is due). ACKs of other commands or from elsewhere are counted in
    ``ignored``.

    Args:
        target_system, target_component: the vehicle (ACKs from elsewhere are ignored;
            target_component 0 accepts any component of the system).
        command: MAV_CMD value.
        params: up to 7 floats (param1..param7), padded with 0.
        timeout: seconds before resending.
        retries: resends allowed (so at most ``retries + 1`` sends).
        in_progress_timeout: seconds to wait for the next ACK after IN_PROGRESS.
        gcs_system, gcs_component: when given, ACKs addressed to another ground
            station (non-zero target fields that differ) are ignored.
    """

    INITIAL = CommandStage.IDLE
    TRANSITIONS = COMMAND_TRANSITIONS
    TERMINAL = frozenset({_S.DONE, _S.FAILED, _S.CANCELLED})
    TIMERS = ("resend_at", "progress_deadline")

    def __init__(
        self,
        target_system: int,
        target_component: int,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout: float = 1.0,
        retries: int = 5,
        in_progress_timeout: float = 5.0,
        gcs_system: int | None = None,
        gcs_component: int | None = None,
    ) -> None:
        params = tuple(float(p) for p in params)
        if len(params) > 7:
            raise ValueError("COMMAND_LONG has 7 params")
        if timeout <= 0 or retries < 0 or in_progress_timeout <= 0:
            raise ValueError("timeout/in_progress_timeout must be > 0 and retries >= 0")
        super().__init__(
            target_system, target_component, gcs_system=gcs_system, gcs_component=gcs_component
        )
        self.command = command
        self.kind = self.name
        self.params = params + (0.0,) * (7 - len(params))
        self.timeout = timeout
        self.retries = retries
        self.in_progress_timeout = in_progress_timeout
        self.result: CommandResult | None = None
        self.confirmation = 0
        #: SENDING: when to resend (or give up).
        self.resend_at: float | None = None
        #: IN_PROGRESS: when the final ACK is overdue.
        self.progress_deadline: float | None = None
        self._progress: int | None = None

    @property
    def name(self) -> str:
        """The command's MAV_CMD name."""
        return COMMAND_NAMES.get(self.command, f"MAV_CMD({self.command})")

    def _start(self, now: float) -> None:
        self._move(_S.SENDING)
        self._send_command()
        self.resend_at = now + self.timeout

    def _send_command(self) -> None:
        self._send(
            _M.MAVLink_command_long_message(
                self.target_system,
                self.target_component,
                self.command,
                self.confirmation,
                *self.params,
            )
        )

    def _ignore_reason(self, msg: Any) -> str | None:
        if msg.get_type() != "COMMAND_ACK":
            return "not_command_ack"
        if int(msg.command) != self.command:
            return "other_command"
        return super()._ignore_reason(msg)

    def _receive(self, msg: Any, now: float) -> None:
        result = int(msg.result)
        if result == _M.MAV_RESULT_IN_PROGRESS:
            self._move(_S.IN_PROGRESS)
            progress = int(getattr(msg, "progress", 0) or 0)
            self._progress = progress if progress <= 100 else None
            self.resend_at = None
            self.progress_deadline = now + self.in_progress_timeout
            return
        param2 = int(getattr(msg, "result_param2", 0) or 0)
        if result == _M.MAV_RESULT_ACCEPTED:
            self._conclude(_S.DONE, result, None, param2)
        else:
            self._conclude(
                _S.FAILED, result, f"{self.name}: vehicle answered {result_name(result)}", param2
            )

    def _on_timer(self, now: float) -> None:
        if self._due("progress_deadline", now):
            self._fail(f"{self.name}: no final COMMAND_ACK after IN_PROGRESS")
            return
        if self.confirmation >= self.retries:
            self._fail(f"{self.name}: no COMMAND_ACK after {self.confirmation + 1} sends")
            return
        self.confirmation = min(self.confirmation + 1, 255)
        self._send_command()
        self.resend_at = now + self.timeout

    def _fail(self, error: str) -> None:
        self._conclude(_S.FAILED, None, error)

    def _on_cancel(self, now: float) -> None:
        self._conclude(_S.CANCELLED, None, f"{self.name}: cancelled by the ground station")

    def _conclude(
        self, stage: CommandStage, result: int | None, error: str | None, param2: int = 0
    ) -> None:
        ok = stage is _S.DONE
        self._end(
            stage,
            CommandResult(
                ok=ok,
                result=result,
                error=error,
                retries=self.confirmation,
                progress=self._progress,
                result_param2=param2,
            ),
        )
        if ok:
            log.info("%s to %d accepted", self.name, self.target_system)
        else:
            log.warning("%s to %d failed: %s", self.name, self.target_system, error)


# ---------------------------------------------------------------- builders
def arm(
    target_system: int, target_component: int = 1, *, force: bool = False, **kw: Any
) -> CommandTransaction:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=1 (param2=21196 forces it)."""
    return CommandTransaction(
        target_system,
        target_component,
        _M.MAV_CMD_COMPONENT_ARM_DISARM,
        (1.0, FORCE_ARM_MAGIC if force else 0.0),
        **kw,
    )


def disarm(
    target_system: int, target_component: int = 1, *, force: bool = False, **kw: Any
) -> CommandTransaction:
    """MAV_CMD_COMPONENT_ARM_DISARM param1=0."""
    return CommandTransaction(
        target_system,
        target_component,
        _M.MAV_CMD_COMPONENT_ARM_DISARM,
        (0.0, FORCE_ARM_MAGIC if force else 0.0),
        **kw,
    )


def set_mode(
    target_system: int,
    target_component: int,
    base_mode: float,
    custom_mode: float = 0.0,
    custom_sub_mode: float = 0.0,
    **kw: Any,
) -> CommandTransaction:
    """MAV_CMD_DO_SET_MODE with explicit params (mode, custom mode, custom sub mode)."""
    return CommandTransaction(
        target_system,
        target_component,
        _M.MAV_CMD_DO_SET_MODE,
        (base_mode, custom_mode, custom_sub_mode),
        **kw,
    )


def set_auto_mode(
    target_system: int, target_component: int, flavor: Flavor, kind: VehicleKind, **kw: Any
) -> CommandTransaction:
    """MAV_CMD_DO_SET_MODE to the flavour's AUTO/Mission mode for ``kind``.

    PX4: (1, 4, 4) = custom, main AUTO, sub MISSION. ArduPilot: (1, 3) Copter
    AUTO, (1, 10) Rover AUTO.
    """
    return set_mode(target_system, target_component, *flavor.set_mode_params(kind), **kw)


def mission_start(
    target_system: int, target_component: int = 1, *, first: int = 0, last: int = 0, **kw: Any
) -> CommandTransaction:
    """MAV_CMD_MISSION_START (param1 first item, param2 last item; 0/0 = whole mission)."""
    return CommandTransaction(
        target_system, target_component, _M.MAV_CMD_MISSION_START, (first, last), **kw
    )


def return_to_launch(
    target_system: int, target_component: int = 1, **kw: Any
) -> CommandTransaction:
    """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
    return CommandTransaction(
        target_system, target_component, _M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), **kw
    )


def takeoff(
    target_system: int,
    target_component: int,
    altitude: float,
    *,
    yaw: float = math.nan,
    lat: float = math.nan,
    lon: float = math.nan,
    **kw: Any,
) -> CommandTransaction:
    """MAV_CMD_NAV_TAKEOFF to ``altitude`` m (param7); NaN yaw/lat/lon = current."""
    return CommandTransaction(
        target_system,
        target_component,
        _M.MAV_CMD_NAV_TAKEOFF,
        (0.0, 0.0, 0.0, yaw, lat, lon, altitude),
        **kw,
    )


def start_mission_commands(
    target_system: int, target_component: int, flavor: Flavor, kind: VehicleKind, **kw: Any
) -> list[CommandTransaction]:
    """The commands that start an uploaded mission on this firmware, to run in order
    after arming: PX4 -> [set AUTO.MISSION]; ArduPilot Copter -> [set AUTO,
    MISSION_START]; ArduPilot Rover -> [set AUTO]."""
    out = []
    for step in flavor.mission_start_steps(kind):
        if step == "set_mode":
            out.append(set_auto_mode(target_system, target_component, flavor, kind, **kw))
        elif step == "mission_start":
            out.append(mission_start(target_system, target_component, **kw))
        else:  # pragma: no cover - flavours only use the two steps
            raise ValueError(f"unknown mission start step {step!r}")
    return out


# ---------------------------------------------------------------- progress
@dataclass(frozen=True)
class MissionEvent:
    """A mission progress event.

    ``kind`` is ``"current"`` (the vehicle now flies towards ``seq``),
    ``"reached"`` (item ``seq`` reached, reported once per pass) or
    ``"finished"`` (the mission is complete; ``seq`` is the count or last seq).
    """

    kind: str
    seq: int
    time: float


class MissionProgress:
    """De-duplicating tracker of MISSION_CURRENT and MISSION_ITEM_REACHED for one vehicle.

    Args:
        target_system, target_component: the vehicle (others are ignored;
            component ``None`` accepts any).
        count: the mission's item count, if known (else MISSION_CURRENT.total is used).

    ``receive(msg, now)`` returns the new events (often none). A seq is
    "reached" once until the vehicle's current item moves back before it
    (a DO_JUMP or restart), after which it can be reached again.
    """

    def __init__(
        self, target_system: int, target_component: int | None = None, *, count: int | None = None
    ) -> None:
        self.target_system = target_system
        self.target_component = target_component
        self.count = count
        self.current: int | None = None
        self.reached: set[int] = set()
        self.finished = False

    def set_count(self, count: int) -> None:
        """Set the mission's count (e.g. after an upload); resets progress."""
        self.count = count
        self.current = None
        self.reached.clear()
        self.finished = False

    def receive(self, msg: Any, now: float) -> list[MissionEvent]:
        """Consume one message; return the events it produces. Never raises."""
        try:
            if msg.get_srcSystem() != self.target_system:
                return []
            if (
                self.target_component is not None
                and msg.get_srcComponent() != self.target_component
            ):
                return []
            mtype = msg.get_type()
            if mtype == "MISSION_CURRENT":
                return self._on_current(msg, now)
            if mtype == "MISSION_ITEM_REACHED":
                return self._on_reached(int(msg.seq), now)
        except Exception:
            log.exception("progress: error handling %r", msg)
        return []

    def _count(self, msg: Any | None = None) -> int | None:
        if self.count is not None:
            return self.count
        total = int(getattr(msg, "total", 0) or 0) if msg is not None else 0
        return total if 0 < total < 65535 else None

    def _on_current(self, msg: Any, now: float) -> list[MissionEvent]:
        seq = int(msg.seq)
        events: list[MissionEvent] = []
        count = self._count(msg)
        state = int(getattr(msg, "mission_state", 0) or 0)
        if seq != self.current:
            if self.current is not None and seq < self.current:
                self.reached = {s for s in self.reached if s < seq}
                self.finished = False
            self.current = seq
            if count is None or seq < count:
                events.append(MissionEvent("current", seq, now))
        if not self.finished and (
            (count is not None and count > 0 and seq >= count) or state == _M.MISSION_STATE_COMPLETE
        ):
            self.finished = True
            events.append(MissionEvent("finished", seq, now))
        return events

    def _on_reached(self, seq: int, now: float) -> list[MissionEvent]:
        if seq in self.reached:
            return []
        self.reached.add(seq)
        events = [MissionEvent("reached", seq, now)]
        count = self._count()
        if not self.finished and count is not None and seq == count - 1:
            self.finished = True
            events.append(MissionEvent("finished", seq, now))
        return events
