"""The journaled mission: the machine with its journal, rebuilt from it, and checked against it.

* :class:`JournaledMission` feeds one event at a time: the event is committed to
  the journal, then the machine handles it, then its actions are recorded.
* :func:`restore` rebuilds a machine from a journal by feeding it the recorded
  events (its state is then exactly the recorded one) -- ``hazfleet run --resume``.
* :func:`replay` does the same and checks that every recorded action (beliefs,
  routes, missions, everything) comes out the same -- ``hazfleet replay``.

Both first check the journal's evidence (:mod:`planner.mission.chain`): its hash chain,
and its end against the head recorded outside the file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hazmodel.scenario import Scenario
from planner.errors import MissionError
from planner.mission.chain import Chainer, ChainKey, Evidence, head_path, read_head, verify
from planner.mission.data import MissionConfig
from planner.mission.journal import (
    ActionRow,
    EventRow,
    Journal,
    JournalError,
    JournalEvidenceError,
    JournalReader,
    dumps,
)
from planner.mission.machine import MissionRun
from planner.mission.records import RecordError, from_record, to_record

__all__ = ["JournaledMission", "mission_meta", "machine_from_meta", "restore", "replay",
           "Restored", "ReplayResult", "Divergence", "rounds_summary", "NO_CHAIN"]

#: the note on a journal written before journals carried a hash chain
NO_CHAIN = ("it has no hash chain (written before hazfleet journals had one): its rows are "
            "not checked for edits or a lost tail")


def mission_meta(scenario: Scenario, positions_km: np.ndarray, config: MissionConfig,
                 **extra: Any) -> dict[str, Any]:
    """What a journal's ``meta`` table holds about the mission it records."""
    return {"scenario": scenario.model_dump(mode="json"), "config": config.as_dict(),
            "positions_km": np.asarray(positions_km, dtype=float).tolist(), **extra}


def machine_from_meta(meta: dict[str, Any]) -> MissionRun:
    """A fresh machine for the mission a journal recorded."""
    try:
        scenario = Scenario.model_validate(meta["scenario"])
        config = MissionConfig(**meta["config"])
        positions = np.asarray(meta["positions_km"], dtype=float)
    except Exception as error:  # pydantic, TypeError, KeyError: all mean a bad journal
        raise JournalError(f"the journal's mission description is unreadable: "
                           f"{str(error).splitlines()[0]}") from None
    return MissionRun(scenario, positions, config)


def _action_rows(round_before: int, actions: list[Any]) -> list[tuple[str, int, Any]]:
    """Journal rows of ``actions``: each with its own round, a publish's included (else the
    round the event arrived in)."""
    rows = []
    for action in actions:
        kind, body = to_record(action)
        r = getattr(action, "round", None)
        rows.append((kind, int(r) if isinstance(r, int) else round_before, body))
    return rows


#: the action row that records an event the machine refused (MissionError)
REJECTED = "rejected"


class JournaledMission:
    """A machine and (optionally) its journal: :meth:`step` commits, handles, records.

    An event the machine refuses (:class:`~planner.errors.MissionError`, a shell's
    bug) stays in the journal with a ``rejected`` action row naming the error, so that
    a replay or a resume refuses it again in the same place and goes on.
    """

    def __init__(self, machine: MissionRun, journal: Journal | None = None) -> None:
        self.machine = machine
        self.journal = journal

    def step(self, event: Any, now: float) -> list[Any]:
        kind, body = to_record(event)
        before = self.machine.round
        seq = None
        if self.journal is not None:
            seq = self.journal.record_event(now, kind, before, body)
        try:
            actions = self.machine.handle(event, now)
        except MissionError as error:
            if self.journal is not None and seq is not None:
                self.journal.record_actions(seq, [(REJECTED, before, {"error": str(error)})])
            raise
        if self.journal is not None and seq is not None:
            self.journal.record_actions(seq, _action_rows(before, actions))
        return actions


@dataclass(frozen=True)
class Divergence:
    """Where a replay first differs from the journal."""

    row: int  # the action row (0: an action the journal lacks)
    event_row: int
    round: int
    recorded: str
    replayed: str

    def describe(self) -> str:
        where = f"actions row {self.row}" if self.row else "an action the journal lacks"
        return (f"{where} (caused by events row {self.event_row}, round {self.round}): "
                f"recorded {self.recorded[:300]}; replay gives {self.replayed[:300]}")


@dataclass
class ReplayResult:
    machine: MissionRun
    events: int
    actions_checked: int
    divergence: Divergence | None = None
    unrecorded_tail: list[int] = field(default_factory=list)  # events whose actions are missing
    evidence: Evidence = field(default_factory=lambda: Evidence(False, False))

    @property
    def ok(self) -> bool:
        return self.divergence is None and not self.evidence.error

    def problem(self) -> str:
        """The one line of what is wrong ("" when nothing): the evidence's error first,
        then the divergence (an edited row gives both)."""
        parts = [self.evidence.error] if self.evidence.error else []
        if self.divergence is not None:
            parts.append(f"diverges: {self.divergence.describe()}")
        return "; ".join(parts)


@dataclass(frozen=True)
class Restored:
    """A journal's machine in its recorded state, its meta, and what its evidence showed."""

    machine: MissionRun
    meta: dict[str, Any]
    evidence: Evidence


def _row_text(kind: str, body: str) -> str:
    return f"{kind} {body}"


def _evidence(reader: JournalReader, events: list[EventRow], actions: list[ActionRow],
              head_read: tuple[Any, str], key: ChainKey | None) -> Evidence:
    """The journal's hash chain checked and its end compared with the recorded head."""
    if not reader.chained:
        return Evidence(False, False, note=NO_CHAIN)
    head, problem = head_read
    if problem:
        return Evidence(True, False, error=problem)
    try:
        chainer = Chainer(reader.meta["chain"], key)
    except ValueError as error:
        raise JournalError(f"{reader.path}: {error}") from None
    where = str(head_path(reader.path))
    evidence = verify(reader.meta_texts, reader.session_rows(), events, actions, chainer,
                      head, where)
    if evidence.checked and evidence.head is None and not evidence.error:
        return Evidence(True, True, evidence.algorithm, evidence.rows,
                        note=f"no head file {where} (a copy?): a lost tail cannot be told")
    return evidence


def _read(path: str | Path, key: ChainKey | None) -> tuple[ReplayResult, dict[str, Any]]:
    head = read_head(path)  # before the snapshot: the head is never newer than what it sees
    with JournalReader(path) as reader:
        reader.check()
        events, actions = list(reader.events()), list(reader.actions())
        evidence = _evidence(reader, events, actions, head, key)
        result = _run(reader, events, actions)
        result.evidence = evidence
        return result, dict(reader.meta)


def _run(reader: JournalReader, events: list[EventRow], actions: list[ActionRow]) -> ReplayResult:
    machine = machine_from_meta(reader.meta)
    recorded: dict[int, list] = {}
    for row in actions:
        recorded.setdefault(row.event_seq, []).append(row)
    sessions = reader.sessions()
    last_of_session = set()
    firsts = [s[3] for s in sessions]
    seqs = [e.seq for e in events]
    for nxt in firsts[1:]:
        before = [s for s in seqs if s < nxt]
        if before:
            last_of_session.add(before[-1])
    if seqs:
        last_of_session.add(seqs[-1])
    result = ReplayResult(machine, 0, 0)
    for ev in events:
        try:
            event = from_record(ev.kind, json.loads(ev.body))
        except (RecordError, json.JSONDecodeError) as error:
            raise JournalError(f"{reader.path}: events row {ev.seq}: {error}") from None
        want = recorded.get(ev.seq, [])
        before = machine.round
        try:
            actions = machine.handle(event, ev.t)
        except MissionError as error:
            body = dumps({"error": str(error)})
            if [(w.kind, w.body) for w in want] == [(REJECTED, body)]:
                result.events += 1  # refused then, refused now: the same machine
                result.actions_checked += 1
                continue
            if not want and ev.seq in last_of_session:
                result.events += 1  # refused, and the planner stopped before writing it
                result.unrecorded_tail.append(ev.seq)
                continue
            result.divergence = Divergence(want[0].seq if want else 0, ev.seq, before,
                                           _row_text(want[0].kind, want[0].body) if want
                                           else "nothing", f"the machine refuses: {error}")
            return result
        except Exception as error:  # an event the recording machine took, this one breaks on
            result.divergence = Divergence(want[0].seq if want else 0, ev.seq, before,
                                           _row_text(want[0].kind, want[0].body) if want
                                           else "nothing",
                                           f"the machine fails: {type(error).__name__}: {error}")
            return result
        result.events += 1
        got = [(k, dumps(b)) for k, _, b in _action_rows(before, actions)]
        if not want and got and ev.seq in last_of_session:
            result.unrecorded_tail.append(ev.seq)  # the planner stopped before writing them
            continue
        for i in range(max(len(got), len(want))):
            g = _row_text(*got[i]) if i < len(got) else "nothing"
            if i < len(want):
                w = want[i]
                if (w.kind, w.body) == (got[i] if i < len(got) else None):
                    result.actions_checked += 1
                    continue
                result.divergence = Divergence(w.seq, ev.seq, before,
                                               _row_text(w.kind, w.body), g)
            else:
                result.divergence = Divergence(0, ev.seq, before, "nothing", g)
            return result
    return result


def restore(path: str | Path, *, key: ChainKey | None = None,
            accept_lost_tail: bool = False) -> Restored:
    """The machine in the state the journal recorded (every event fed again), its meta and
    its evidence. Raises :class:`JournalEvidenceError` if the hash chain breaks or the
    journal ends before its recorded head (unless ``accept_lost_tail``), JournalError if the
    file is no journal or does not replay. ``key``: a keyed chain's."""
    result, meta = _read(path, key)
    evidence = result.evidence
    if evidence.error and not (evidence.lost_tail and accept_lost_tail):
        hint = "; resume what is left with --accept-lost-tail" if evidence.lost_tail else ""
        more = f"; it also diverges: {result.divergence.describe()}" \
            if result.divergence is not None else ""
        raise JournalEvidenceError(f"{path}: {evidence.error}{hint}{more}")
    if result.divergence is not None:
        raise JournalError(f"{path}: the journal does not replay: "
                           f"{result.divergence.describe()}")
    return Restored(result.machine, meta, evidence)


def replay(path: str | Path, *, key: ChainKey | None = None) -> ReplayResult:
    """Check the journal's evidence, feed the recorded events to a fresh machine and
    compare every action."""
    return _read(path, key)[0]


def rounds_summary(machine: MissionRun) -> dict[str, Any]:
    """``hazfleet replay --json``: per round what was read, reported and planned (and what
    a learning strategy estimated of the world)."""
    rounds = []
    for rec in machine.records:
        rounds.append({
            "round": rec.round,
            "readings": [[r.site, r.value] for r in rec.readings],
            "reports": [[r.site, bool(r.hazard_remains)] for r in rec.reports],
            "remaining_belief": rec.remaining_belief,
            "sensing_routes": {r.vehicle: list(r.sites) for r in rec.sensing_plan.routes},
            "cleaning_routes": {r.vehicle: list(r.sites) for r in rec.cleaning_plan.routes},
            # a learning strategy's estimates of the world after the round (else none)
            **({} if rec.estimates is None else {"estimates": rec.estimates.as_dict()}),
        })
    return {"rounds": rounds,
            "last_closed_round": machine.records[-1].round if machine.records else 0,
            "finished": bool(machine.ended is not None and machine.ended.finished)}
