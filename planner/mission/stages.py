"""The mission machine's stages and their transition table, and the rule every table of the
mission's states obeys (:func:`check_table`, also applied to the flights' table in
:mod:`planner.mission.flights`).

:class:`planner.mission.machine.MissionRun` is in one :class:`Stage` at a time and changes it
only through :data:`STAGE_TRANSITIONS` (``(stage, trigger) -> stage``): its one method
``_move`` looks the pair up and raises :class:`~planner.errors.MissionError` for a pair the
table does not have. The table is checked when this module is imported, as the protocol
machines' tables are (:func:`fleet_link.mission.machine.check_table`).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping

from planner.errors import MissionError

__all__ = ["Stage", "StageTrigger", "STAGE_TRANSITIONS", "check_table"]


class Stage(enum.StrEnum):
    DISCOVERING = "discovering"
    PREFLIGHT = "preflight"  # before round 1: every vehicle checked
    FENCING = "fencing"  # before round 1: every vehicle given the geofence
    PACKS = "packs"  # a phase waits for the packs being swapped
    TRUTH = "truth"  # waiting for the true hazards
    FLYING = "flying"
    VERDICT = "verdict"
    PAUSED = "paused"  # between rounds, on an operator's pause
    WORLD = "world"  # waiting for the world's round signal
    ENDED = "ended"


class StageTrigger(enum.StrEnum):
    """What moves the mission from one stage to the next."""

    PREFLIGHT = "preflight"  # the fleet found: every vehicle checked first
    FENCE = "fence"  # the fleet found (checked), on the team's ground: the geofence first
    WAIT_PACKS = "wait_packs"  # a phase to plan waits for packs being swapped
    ASK_TRUTH = "ask_truth"  # a phase is to be planned with the true hazards: asked for
    FLY = "fly"  # a phase is planned: its flights begin
    ASK_VERDICT = "ask_verdict"  # a round closed under the external stop rule
    HOLD = "hold"  # a round closed while the operator's pause holds
    SIGNAL_WORLD = "signal_world"  # the next round waits for the world's round signal
    END = "end"  # finished, at the horizon, aborted, or the world did not step


_S, _T = Stage, StageTrigger
#: where round 1 begins (no swap was begun before it, so none is waited for)
_FIRST = {_T.ASK_TRUTH: _S.TRUTH, _T.FLY: _S.FLYING}
#: where a later round (or a phase) begins: from the end of a round or a phase
_BEGIN = {**_FIRST, _T.WAIT_PACKS: _S.PACKS}
#: where a closed round goes when the mission goes on
_BETWEEN = {**_BEGIN, _T.HOLD: _S.PAUSED, _T.SIGNAL_WORLD: _S.WORLD}

#: (stage, trigger) -> next stage; any other pair is a bug (MissionError)
STAGE_TRANSITIONS: dict[tuple[Stage, StageTrigger], Stage] = {
    **{(_S.DISCOVERING, t): s for t, s in _FIRST.items()},  # the fleet found: round 1
    (_S.DISCOVERING, _T.FENCE): _S.FENCING,  # ... or first the geofence
    (_S.DISCOVERING, _T.PREFLIGHT): _S.PREFLIGHT,  # ... or first the preflight check
    **{(_S.PREFLIGHT, t): s for t, s in _FIRST.items()},  # every vehicle passed: round 1
    (_S.PREFLIGHT, _T.FENCE): _S.FENCING,  # ... or the geofence
    **{(_S.PACKS, t): s for t, s in _FIRST.items()},  # the packs swapped (or waited out)
    **{(_S.FENCING, t): s for t, s in _FIRST.items()},  # every vehicle answered: round 1
    (_S.TRUTH, _T.FLY): _S.FLYING,  # the truth came: the phase is planned
    # a phase closed: the cleaning phase, or the next round (belief stop rule)
    **{(_S.FLYING, t): s for t, s in _BETWEEN.items()},
    (_S.FLYING, _T.ASK_VERDICT): _S.VERDICT,
    **{(_S.VERDICT, t): s for t, s in _BETWEEN.items()},  # not done: the next round
    # the operator resumed: the next round (after the world's signal, with one)
    **{(_S.PAUSED, t): s for t, s in _BEGIN.items()},
    (_S.PAUSED, _T.SIGNAL_WORLD): _S.WORLD,
    **{(_S.WORLD, t): s for t, s in _BEGIN.items()},  # the world stepped: the next round
    **{(s, _T.END): _S.ENDED for s in Stage if s is not _S.ENDED},
}


def check_table(name: str, table: Mapping[tuple[enum.Enum, enum.Enum], enum.Enum],
                states: Iterable[enum.Enum], triggers: Iterable[enum.Enum], initial: enum.Enum,
                terminal: Iterable[enum.Enum], *, always: Iterable[enum.Enum] = ()) -> None:
    """Check a ``(state, trigger) -> state`` table; raises MissionError if it is malformed.

    Every key is a (state, trigger) of the given enums and every target a state; every
    state is reachable from ``initial``; a terminal state has no way out and every other
    state has one; every state but the terminal ones moves on each trigger of ``always``.
    Called when the table's module is imported, so a typo fails at once and loudly.
    """
    states, triggers, terminal = set(states), set(triggers), set(terminal)

    def require(ok: bool, what: str) -> None:
        if not ok:
            raise MissionError(f"{name} transition table: {what}")

    for (state, trigger), target in table.items():
        require(state in states and trigger in triggers, f"({state}, {trigger}) is not a key")
        require(target in states, f"({state}, {trigger}) -> {target}, not a state")
        require(state not in terminal, f"terminal {state} has a move")
    sources = {state for state, _ in table}
    require(states - terminal <= sources, f"{sorted(states - terminal - sources)} have no move")
    for state in states - terminal:
        missing = [t for t in always if (state, t) not in table]
        require(not missing, f"{state} cannot move on {missing}")
    seen, todo = {initial}, [initial]
    while todo:
        here = todo.pop()
        for (state, _), target in table.items():
            if state is here and target not in seen:
                seen.add(target)
                todo.append(target)
    require(seen == states, f"{sorted(states - seen)} unreachable from {initial}")


check_table("Stage", STAGE_TRANSITIONS, Stage, StageTrigger, Stage.DISCOVERING, {Stage.ENDED},
            always=(StageTrigger.END,))
