"""The journal's evidence: a hash chain over its rows, and its head kept outside the file.

**The chain.** Every ``sessions``, ``events`` and ``actions`` row of a journal (schema 2)
carries ``chain``, the hex digest of the chain value before it and the row's own content.
The rows are chained in the order they are written: a session's row, then each of that
session's events followed by the actions it caused (``idx`` order), then the next
session's row. The value before the first row, the genesis, is the digest of the whole
``meta`` table. The digest is SHA-256 (``meta`` ``chain`` = ``{"algorithm": "sha256"}``),
or, when the mission was started with a MAVLink signing key, HMAC-SHA-256 under a key
derived from it (``{"algorithm": "hmac-sha256", "key_fingerprint": ...}``, the signing
key's fingerprint): anyone can recompute a SHA-256 chain, so it shows accidents and edits
that do not recompute it; without the key nobody can recompute an HMAC chain. The chain
covers every event and action kind alike (its content is the row's columns, whatever the
kind).

**The head.** After every commit the writer records the chain's head (the last row it
wrote, the counts so far and its chain value) in a small file next to the journal,
``JOURNAL-head``, and syncs that file at every round's end (the journal's checkpoint). It
has two fixed slots written in turn, each one ``pwrite`` with its own checksum, so a
reader always finds the last complete record. A journal that ends before its recorded
head has lost its tail (a WAL truncated or damaged: SQLite then silently drops every
commit after the damage).

:func:`verify` walks the rows in that order and names the first one that breaks the chain
or the gap where rows are missing, then compares the end with the head.
"""

from __future__ import annotations

import fcntl
import hashlib
import hmac
import logging
import os
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["SHA256", "HMAC", "ChainKey", "Chainer", "chain_meta", "Head", "HeadWriter",
           "HeadInUse", "ChainWriter", "head_path", "head_in_use", "journal_files",
           "read_head", "Evidence", "verify"]

log = logging.getLogger(__name__)

SHA256 = "sha256"
HMAC = "hmac-sha256"
_ZERO = bytes(32)
_DERIVE = b"hazfleet journal chain v1"  # the HMAC key is derived, never the signing key itself
_SLOT = 512
_SLOT_TAG = b"HZH1"


class ChainKey:
    """The secret of an HMAC chain: derived from a MAVLink signing key. The ``repr``
    shows the signing key's fingerprint, never a key."""

    def __init__(self, signing_key: bytes, fingerprint: str) -> None:
        key = hmac.new(bytes(signing_key), _DERIVE, hashlib.sha256).digest()
        self._mac = hmac.new(key, digestmod=hashlib.sha256)  # keyed once, copied per row
        self.fingerprint = fingerprint

    def mac(self, data: bytes) -> bytes:
        mac = self._mac.copy()
        mac.update(data)
        return mac.digest()

    def __repr__(self) -> str:
        return f"ChainKey(fingerprint={self.fingerprint!r})"


def chain_meta(key: ChainKey | None) -> dict[str, str]:
    """The ``meta`` ``chain`` value of a new journal."""
    if key is None:
        return {"algorithm": SHA256}
    return {"algorithm": HMAC, "key_fingerprint": key.fingerprint}


_TAGS = {float: "f", int: "i", str: "s"}


def _content(table: str, values: Sequence[Any]) -> bytes:
    """A row's columns as bytes: each ``TYPE LENGTH:TEXT`` (float ``repr``, so it reads
    back to the same value), so that no two rows (nor a REAL and a TEXT) share them."""
    out = [f"s{len(table)}:{table}"]
    for value in values:
        text = repr(value) if type(value) is float else str(value)
        out.append(f"{_TAGS.get(type(value), 'x')}{len(text)}:{text}")
    return "".join(out).encode()


class Chainer:
    """Computes a journal's chain values (``spec``: its ``meta`` ``chain``).

    An HMAC chain without ``key`` can be described but not computed (:attr:`can_compute`
    False); a key whose fingerprint is not the journal's is refused (ValueError, a line).
    """

    def __init__(self, spec: Mapping[str, Any], key: ChainKey | None) -> None:
        self.algorithm = str(spec.get("algorithm", ""))
        self.fingerprint = str(spec.get("key_fingerprint", ""))
        if self.algorithm not in (SHA256, HMAC):
            raise ValueError(f"unknown chain algorithm {self.algorithm!r}")
        self._key = key if self.algorithm == HMAC else None
        if self._key is not None and key is not None and key.fingerprint != self.fingerprint:
            raise ValueError(f"the journal's chain is keyed with the signing key of fingerprint "
                             f"{self.fingerprint}; the key given has fingerprint "
                             f"{key.fingerprint}")

    @property
    def can_compute(self) -> bool:
        return self.algorithm == SHA256 or self._key is not None

    def describe(self) -> str:
        if self.algorithm == SHA256:
            return "sha256"
        return f"hmac-sha256, signing key fingerprint {self.fingerprint}"

    def _digest(self, data: bytes) -> bytes:
        if self._key is not None:
            return self._key.mac(data)
        return hashlib.sha256(data).digest()

    def genesis(self, meta_texts: Mapping[str, str]) -> bytes:
        """The value before the first row: the digest of every ``meta`` row as stored."""
        rows = [x for item in sorted(meta_texts.items()) for x in item]
        return self._digest(_ZERO + _content("meta", rows))

    def link(self, prev: bytes, table: str, values: Sequence[Any]) -> bytes:
        """The chain value of a row of ``table`` with ``values`` (its columns but chain)."""
        return self._digest(prev + _content(table, values))


# ----------------------------------------------------------------------------- the head


@dataclass(frozen=True)
class Head:
    """The chain's head as the writer recorded it: its last row, the counts, the value."""

    n: int  # the writer's record number (the newest slot wins)
    genesis: str
    sessions: int  # the last sessions.id
    events: int  # the last events.seq (0: none)
    actions: int  # the last actions.seq (0: none)
    table: str  # the last row written: sessions, events or actions
    seq: int
    chain: str

    def as_text(self) -> str:
        return (f"{self.n} {self.genesis} {self.sessions} {self.events} {self.actions} "
                f"{self.table} {self.seq} {self.chain}")


def head_path(journal: str | Path) -> Path:
    """``JOURNAL-head``, next to the journal (as SQLite's ``-wal`` and ``-shm``)."""
    journal = Path(journal)
    return journal.with_name(journal.name + "-head")


def _slot(head: Head) -> bytes:
    body = head.as_text().encode()
    line = b"%s %08x %s" % (_SLOT_TAG, zlib.crc32(body), body)
    return line.ljust(_SLOT - 1) + b"\n"  # exactly one slot


def _parse_slot(raw: bytes) -> Head | None:
    try:
        tag, check, body = raw.split(b" ", 2)
        body = body.rstrip(b" \n\0")
        if tag != _SLOT_TAG or int(check, 16) != zlib.crc32(body):
            return None
        n, genesis, sessions, events, actions, table, seq, chain = body.decode().split(" ")
        return Head(int(n), genesis, int(sessions), int(events), int(actions), table, int(seq),
                    chain)
    except (UnicodeDecodeError, ValueError):
        return None


class HeadInUse(OSError):
    """Another process holds the head file: it is writing the journal."""


class HeadWriter:
    """Writes the head file: record ``n`` goes to slot ``n % 2`` in one ``pwrite``. It holds
    an exclusive lock on the file while it is open (one writer per journal; the lock goes
    with the process, so a killed writer leaves none): :class:`HeadInUse` if another has it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._fd)
            raise HeadInUse(f"{path}: another process is writing this journal") from None

    def write(self, head: Head) -> None:
        os.pwrite(self._fd, _slot(head), (head.n % 2) * _SLOT)

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            try:
                os.fsync(self._fd)
            finally:
                os.close(self._fd)
                self._fd = -1


def journal_files(journal: str | Path) -> list[Path]:
    """The journal and the files that go with it: ``-wal``, ``-shm`` and ``-head``."""
    journal = Path(journal)
    return [journal.with_name(journal.name + s) for s in ("", "-wal", "-shm", "-head")]


def head_in_use(journal: str | Path) -> bool:
    """A live process writes ``journal`` (it holds the lock on its head file)."""
    try:
        fd = os.open(head_path(journal), os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # (and with it a lock it took)
    return False


def read_head(journal: str | Path) -> tuple[Head | None, str]:
    """The newest complete head record of ``journal`` (None if there is no head file or
    it holds none yet) and, when the file is there but unreadable, why."""
    path = head_path(journal)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None, ""
    except OSError as error:
        return None, f"{path}: cannot read the journal's head ({error.strerror or error})"
    slots = [data[i:i + _SLOT] for i in range(0, min(len(data), 2 * _SLOT), _SLOT)]
    heads = [h for h in map(_parse_slot, slots) if h is not None]
    if heads:
        return max(heads, key=lambda h: h.n), ""
    if data.strip(b"\0 \n"):
        return None, f"{path}: the journal's head file is unreadable (no complete record)"
    return None, ""


class ChainWriter:
    """The writer's side of the chain (:class:`~planner.mission.journal.Journal`'s): the last
    value, the counts, and the head file it records them in after every commit."""

    def __init__(self, chainer: Chainer, prev: bytes, genesis: str, path: Path, *,
                 sessions: int = 0, events: int = 0, actions: int = 0, n: int = 0) -> None:
        if not chainer.can_compute:
            raise ValueError(f"the journal's hash chain is keyed ({chainer.describe()}): "
                             "pass the --signing-key it was started with")
        self.chainer = chainer
        self.prev = prev
        self.genesis = genesis
        self.sessions, self.events, self.actions = sessions, events, actions
        self.n = n
        self.head = HeadWriter(head_path(path))

    @classmethod
    def resume(cls, chainer: Chainer, meta_texts: Mapping[str, str], last: str,
               seqs: tuple[int, int, int], path: Path) -> ChainWriter:
        """Go on from the journal's last row (``last``: its chain value, "" for none;
        ``seqs``: the last sessions.id, events.seq and actions.seq)."""
        genesis = chainer.genesis(meta_texts)
        head, _problem = read_head(path)
        sessions, events, actions = seqs
        prev = bytes.fromhex(last) if last else genesis
        return cls(chainer, prev, genesis.hex(), path, sessions=sessions, events=events,
                   actions=actions, n=head.n if head is not None else 0)

    def link(self, table: str, values: tuple,
             after: Sequence[tuple[str, int, bytes]] = ()) -> bytes:
        """The value of a row written after the committed ones and ``after``."""
        prev = after[-1][2] if after else self.prev
        return self.chainer.link(prev, table, values)

    def advance(self, links: list[tuple[str, int, bytes]]) -> None:
        """Rows committed: move the head on and record it."""
        for table, seq, _value in links:
            if table == "sessions":
                self.sessions = seq
            elif table == "events":
                self.events = seq
            else:
                self.actions = seq
        table, seq, value = links[-1]
        self.prev = value
        self.n += 1
        try:
            self.head.write(Head(self.n, self.genesis, self.sessions, self.events, self.actions,
                                 table, seq, value.hex()))
        except OSError as error:  # the journal itself is written: say so, go on
            log.warning("%s: cannot record the journal's head: %s", self.head.path, error)

    def sync(self) -> None:
        self.head.sync()

    def close(self) -> None:
        try:
            self.head.close()
        except OSError as error:
            log.warning("%s: cannot close the journal's head: %s", self.head.path, error)


# ----------------------------------------------------------------------------- checking


@dataclass(frozen=True)
class Evidence:
    """What :func:`verify` found. ``error``: the first break, or the lost tail (one line,
    empty when none); ``lost_tail`` says the error is only a lost tail."""

    chained: bool  # the journal has a chain (schema 2)
    checked: bool  # its chain was recomputed (False: no chain, or keyed and no key given)
    algorithm: str = ""
    rows: int = 0  # rows checked
    head: Head | None = None
    error: str = ""
    lost_tail: bool = False
    note: str = ""  # one line for the user when something could not be checked

    def summary(self) -> str:
        """``chain verified (sha256, 412 rows; head at event 134)`` and the like."""
        if not self.chained:
            return "no hash chain"
        if not self.checked:
            return "chain not checked"
        head = f"; head at event {self.head.events}" if self.head is not None else \
            "; no head recorded"
        return f"chain verified ({self.algorithm}, {self.rows} rows{head})"


def _gap(table: str, want: int, got: int) -> str:
    missing = f"row {want}" if got == want + 1 else f"rows {want}-{got - 1}"
    return f"{table} {missing} missing (the hash chain breaks at {table} row {got})"


def verify(meta_texts: Mapping[str, str], sessions: Sequence[Sequence[Any]],
           events: Sequence[Any], actions: Sequence[Any], chainer: Chainer,
           head: Head | None, where: str) -> Evidence:
    """Recompute the chain of a journal's rows and compare the end with ``head``.

    ``sessions``, ``events`` and ``actions``: rows with the columns of their tables as
    attributes (:class:`~planner.mission.journal.SessionRow` and its siblings), ``chain``
    included. ``where`` names the
    head file in messages.
    """
    algorithm = chainer.describe()
    if not chainer.can_compute:
        return Evidence(True, False, algorithm, head=head,
                        note=f"its hash chain is keyed ({algorithm}): pass --signing-key to "
                        "check it")
    prev = chainer.genesis(meta_texts)
    genesis = prev.hex()
    if head is not None and head.genesis != genesis:
        return Evidence(True, True, algorithm, head=head,
                        error=f"{where} records the head of another journal")
    by_session: dict[int, list[Any]] = {}
    for ev in events:
        by_session.setdefault(ev.session, []).append(ev)
    by_event: dict[int, list[Any]] = {}
    for act in actions:
        by_event.setdefault(act.event_seq, []).append(act)
    rows = 0
    seen_head = head is None
    last_event = last_action = last_session = 0

    def step(table: str, seq: int, values: Sequence[Any], stored: str) -> str:
        nonlocal prev, rows, seen_head
        value = chainer.link(prev, table, values)
        if stored != value.hex():
            return (f"{table} row {seq} breaks the hash chain (it, or a row before it, "
                    "was changed after it was written)")
        prev = value
        rows += 1
        if head is not None and (table, seq) == (head.table, head.seq):
            if head.chain != value.hex():
                return (f"{table} row {seq} is not the head {where} recorded (the journal "
                        "was rewritten from there)")
            seen_head = True
        return ""

    for srow in sessions:
        sid = srow.id
        if sid != last_session + 1:
            return Evidence(True, True, algorithm, rows, head, _gap("sessions", last_session + 1,
                                                                    sid))
        error = step("sessions", sid, (sid, srow.kind, srow.started_at, srow.first_event,
                                       srow.argv), srow.chain)
        if error:
            return Evidence(True, True, algorithm, rows, head, error)
        last_session = sid
        for ev in by_session.pop(sid, []):
            if ev.seq != last_event + 1:
                return Evidence(True, True, algorithm, rows, head,
                                _gap("events", last_event + 1, ev.seq))
            error = step("events", ev.seq, (ev.seq, ev.session, ev.t, ev.kind, ev.round,
                                             ev.body), ev.chain)
            if error:
                return Evidence(True, True, algorithm, rows, head, error)
            last_event = ev.seq
            for act in by_event.pop(ev.seq, []):
                if act.seq != last_action + 1:
                    return Evidence(True, True, algorithm, rows, head,
                                    _gap("actions", last_action + 1, act.seq))
                error = step("actions", act.seq, (act.seq, act.event_seq, act.idx, act.kind,
                                                  act.round, act.body), act.chain)
                if error:
                    return Evidence(True, True, algorithm, rows, head, error)
                last_action = act.seq
    for table, rest in (("events", by_session), ("actions", by_event)):
        if rest:
            seq = min(r.seq for rs in rest.values() for r in rs)
            owner = "session" if table == "events" else "event"
            return Evidence(True, True, algorithm, rows, head,
                            f"{table} row {seq} is outside the hash chain (its {owner} is "
                            "missing)")
    if not seen_head:
        assert head is not None
        return Evidence(True, True, algorithm, rows, head,
                        _lost(head, last_session, last_event, last_action, where),
                        lost_tail=True)
    return Evidence(True, True, algorithm, rows, head)


def _lost(head: Head, sessions: int, events: int, actions: int, where: str) -> str:
    """``the journal ends at event 114, its head was recorded at event 134 (...): 20
    events and 31 actions are missing``."""
    missing = [f"{n} {what}" for n, what in ((head.events - events, "events"),
                                              (head.actions - actions, "actions"),
                                              (head.sessions - sessions, "sessions")) if n > 0]
    if head.events > events:
        ends = f"event {events}, its head was recorded at event {head.events}"
    elif head.actions > actions:
        ends = f"actions row {actions}, its head was recorded at actions row {head.actions}"
    else:
        ends = f"session {sessions}, its head was recorded at session {head.sessions}"
    lost = " and ".join(missing) if missing else f"{head.table} row {head.seq}"
    return f"the journal ends at {ends} ({where}): {lost} missing"
