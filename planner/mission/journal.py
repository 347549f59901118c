"""The mission journal: every event the mission machine received and every action it
emitted, in order, in one SQLite file (the standard library's ``sqlite3``, WAL).

Each event is committed in its own transaction *before* the machine acts on it;
the actions it caused are written in the next event's transaction (or when the
journal closes), so one commit covers one event. A planner killed at any point
leaves every event it acted on in the file; only the actions of the very last
event may be missing, and feeding the events to a fresh machine makes them again.
Every row also carries its link of a hash chain, and the chain's head is kept outside
the file after every commit (:mod:`planner.mission.chain`), so that an edited, removed or
lost row is found. The tables, columns and example queries are in ``docs/journal.md``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import sqlite3
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner.errors import PlannerError, one_line
from planner.mission.chain import (
    Chainer,
    ChainKey,
    ChainWriter,
    HeadInUse,
    chain_meta,
    head_in_use,
    journal_files,
)

log = logging.getLogger(__name__)

__all__ = ["SCHEMA_VERSION", "JournalError", "JournalEvidenceError", "Journal",
           "JournalReader", "EventRow", "ActionRow", "SessionRow", "dumps", "unused_journal"]

#: 2: every sessions, events and actions row carries ``chain``; 1: no chain (still read)
SCHEMA_VERSION = 2
_READABLE = (1, 2)
_MAGIC = b"SQLite format 3\x00"
_APPLICATION_ID = 0x485A464C  # "HZFL"

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY, kind TEXT NOT NULL, started_at REAL NOT NULL,
    first_event INTEGER NOT NULL, argv TEXT NOT NULL DEFAULT '', chain TEXT NOT NULL);
CREATE TABLE events (
    seq INTEGER PRIMARY KEY, session INTEGER NOT NULL REFERENCES sessions(id),
    t REAL NOT NULL, kind TEXT NOT NULL, round INTEGER NOT NULL, body TEXT NOT NULL,
    chain TEXT NOT NULL);
CREATE TABLE actions (
    seq INTEGER PRIMARY KEY, event_seq INTEGER NOT NULL REFERENCES events(seq),
    idx INTEGER NOT NULL, kind TEXT NOT NULL, round INTEGER NOT NULL, body TEXT NOT NULL,
    chain TEXT NOT NULL, UNIQUE (event_seq, idx));
"""
#: WAL pages before SQLite checkpoints on its own; the service also checkpoints between
#: rounds (:meth:`Journal.checkpoint`), so a round's commits do not pay for one
_AUTOCHECKPOINT_PAGES = 20000


class JournalError(PlannerError):
    """The file is not a hazfleet journal, is corrupt or truncated, or cannot be written."""


class JournalEvidenceError(JournalError):
    """The journal's rows are not what was written: its hash chain breaks, or it ends
    before the head recorded outside it (a lost tail)."""


def dumps(body: Any) -> str:
    """Canonical JSON of a record body. Floats round-trip exactly; a non-finite one is
    written as ``NaN`` / ``Infinity`` (Python's JSON extension) rather than refused, so
    that an event is never lost for its value."""
    return json.dumps(body, separators=(",", ":"), sort_keys=True)


@dataclass(frozen=True)
class SessionRow:
    id: int
    kind: str
    started_at: float
    first_event: int
    argv: str
    chain: str = ""  # "" in a journal without a chain (schema 1)


@dataclass(frozen=True)
class EventRow:
    seq: int
    session: int
    t: float
    kind: str
    round: int
    body: str
    chain: str = ""


@dataclass(frozen=True)
class ActionRow:
    seq: int
    event_seq: int
    idx: int
    kind: str
    round: int
    body: str
    chain: str = ""


def _check_header(path: Path) -> None:
    try:
        with path.open("rb") as fh:
            head = fh.read(100)
    except FileNotFoundError:
        raise JournalError(f"{path}: no such file") from None
    except OSError as error:
        raise JournalError(f"{path}: {error.strerror or error}") from None
    if len(head) < 100 or not head.startswith(_MAGIC):
        raise JournalError(f"{path}: not a hazfleet journal (not an SQLite database)")


class Journal:
    """The writing side. :meth:`create` a new journal, or :meth:`append_to` one to resume.

    ``sync``: ``full`` (default: every commit reaches the disk, so a power loss keeps
    it) or ``normal`` (a killed process keeps every commit; a power loss may lose the
    last ones). ``key``: chain the rows with an HMAC under this key (else SHA-256).
    """

    def __init__(self, conn: sqlite3.Connection, path: Path, session: int,
                 chain: ChainWriter | None = None, *, created: bool = False) -> None:
        self._conn = conn
        self.path = path
        self.session = session
        self._pending: list[tuple[int, list[tuple[str, int, str]]]] = []
        self._closed = False
        self._created = created
        self._chain = chain
        self.events_written = 0

    # ------------------------------------------------------------------ opening

    @staticmethod
    def _connect(path: Path, sync: str) -> sqlite3.Connection:
        if sync not in ("full", "normal"):
            raise JournalError(f"journal sync must be full or normal, got {sync!r}")
        try:
            conn = sqlite3.connect(str(path), isolation_level=None, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute(f"PRAGMA synchronous={sync.upper()}")
            conn.execute(f"PRAGMA wal_autocheckpoint={_AUTOCHECKPOINT_PAGES}")
            conn.execute("PRAGMA foreign_keys=ON")
        except sqlite3.Error as error:
            raise JournalError(f"{path}: cannot open the journal: {one_line(error)}") from None
        return conn

    @classmethod
    def create(cls, path: str | Path, meta: Mapping[str, Any], *, argv: str = "",
               started_at: float = 0.0, sync: str = "full",
               key: ChainKey | None = None) -> Journal:
        """A new journal at ``path`` holding ``meta`` (JSON values). ``path`` must not
        hold a journal with events: one without any (a run that stopped before its fleet
        was found) is replaced, anything else is refused."""
        path = Path(path)
        if path.exists() and path.stat().st_size > 0:
            if not unused_journal(path):
                raise JournalError(f"{path}: a journal is already there (resume it with "
                                   "--resume, or choose another file)")
            log.info("%s: replacing a journal that holds no event", path)
        for stale in journal_files(path):  # an unused journal's, or a deleted one's head
            stale.unlink(missing_ok=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = {"schema_version": SCHEMA_VERSION, **meta, "chain": chain_meta(key)}
        try:
            texts = {k: dumps(v) for k, v in rows.items()}
        except (TypeError, ValueError) as error:
            raise JournalError(f"{path}: cannot create the journal: {one_line(error)}") from None
        chainer = Chainer(rows["chain"], key)
        genesis = chainer.genesis(texts)
        session = (1, "start", float(started_at), 1, argv)
        value = chainer.link(genesis, "sessions", session)
        try:
            chain = ChainWriter(chainer, genesis, genesis.hex(), path)  # locks the head
        except OSError as error:
            raise JournalError(f"{path}: cannot create the journal: {one_line(error)}") from None
        try:
            conn = cls._connect(path, sync)
        except JournalError:
            chain.close()
            raise
        try:
            conn.execute("BEGIN IMMEDIATE")
            for stmt in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
                conn.execute(stmt)
            conn.execute(f"PRAGMA application_id={_APPLICATION_ID}")
            conn.executemany("INSERT INTO meta(key, value) VALUES (?, ?)", list(texts.items()))
            conn.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv, chain) "
                         "VALUES (?, ?, ?, ?, ?, ?)", (*session, value.hex()))
            conn.execute("COMMIT")
        except sqlite3.Error as error:
            conn.close()
            chain.close()
            raise JournalError(f"{path}: cannot create the journal: {one_line(error)}") from None
        chain.advance([("sessions", 1, value)])
        return cls(conn, path, 1, chain, created=True)

    @classmethod
    def append_to(cls, path: str | Path, *, argv: str = "", started_at: float = 0.0,
                  sync: str = "full", key: ChainKey | None = None) -> Journal:
        """Open an existing journal to append a new (resume) session to it (its chain goes
        on from its last row; ``key``: the one a keyed chain was started with)."""
        path = Path(path)
        with JournalReader(path) as reader:  # a clear error if it is not a journal
            chain = None
            if reader.chained:
                try:
                    chainer = Chainer(reader.meta["chain"], key)
                    chain = ChainWriter.resume(chainer, reader.meta_texts,
                                               reader.last_chain_row(), reader.last_seqs(), path)
                except HeadInUse as error:
                    raise JournalError(str(error)) from None
                except (ValueError, OSError) as error:
                    raise JournalError(f"{path}: {one_line(error)}") from None
        conn = cls._connect(path, sync)
        try:
            conn.execute("BEGIN IMMEDIATE")
            (last_session,) = conn.execute("SELECT COALESCE(MAX(id), 0) FROM sessions").fetchone()
            (last_event,) = conn.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()
            session = (int(last_session) + 1, "resume", float(started_at), int(last_event) + 1,
                       argv)
            if chain is None:
                conn.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv) "
                             "VALUES (?, ?, ?, ?, ?)", session)
            else:
                value = chain.link("sessions", session)
                conn.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv, "
                             "chain) VALUES (?, ?, ?, ?, ?, ?)", (*session, value.hex()))
            conn.execute("COMMIT")
        except sqlite3.Error as error:
            conn.close()
            if chain is not None:
                chain.close()
            raise JournalError(f"{path}: cannot append to the journal: {one_line(error)}") \
                from None
        if chain is not None:
            chain.advance([("sessions", session[0], value)])
        return cls(conn, path, session[0], chain)

    # ------------------------------------------------------------------ writing

    def record_event(self, t: float, kind: str, round_index: int, body: Any) -> int:
        """Commit one event (with the previous event's actions); returns its seq."""
        if self._closed:
            raise JournalError(f"{self.path}: the journal is closed")
        if not math.isfinite(t):
            raise JournalError(f"event time must be finite, got {t}")
        text = dumps(body)
        try:
            self._conn.execute("BEGIN IMMEDIATE")
            links = self._write_pending()
            if self._chain is None:
                cur = self._conn.execute(
                    "INSERT INTO events(session, t, kind, round, body) VALUES (?, ?, ?, ?, ?)",
                    (self.session, float(t), kind, int(round_index), text))
                seq = int(cur.lastrowid)
            else:
                seq = self._chain.events + 1
                row = (seq, self.session, float(t), kind, int(round_index), text)
                value = self._chain.link("events", row, after=links)
                self._conn.execute("INSERT INTO events(seq, session, t, kind, round, body, chain) "
                                   "VALUES (?, ?, ?, ?, ?, ?, ?)", (*row, value.hex()))
                links.append(("events", seq, value))
            self._conn.execute("COMMIT")
        except sqlite3.Error as error:
            self._rollback()
            raise JournalError(f"{self.path}: cannot write an event: {one_line(error)}") \
                from None
        self._pending.clear()
        self._committed(links)
        self.events_written += 1
        return seq

    def record_actions(self, event_seq: int, actions: list[tuple[str, int, Any]]) -> None:
        """Queue the actions ``event_seq`` caused (written with the next event)."""
        if actions:
            self._pending.append((event_seq, [(k, int(r), dumps(b)) for k, r, b in actions]))

    def _write_pending(self) -> list[tuple[str, int, bytes]]:
        """Insert the queued actions (in the open transaction); their chain links."""
        links: list[tuple[str, int, bytes]] = []
        for event_seq, rows in self._pending:
            if self._chain is None:
                self._conn.executemany(
                    "INSERT INTO actions(event_seq, idx, kind, round, body) "
                    "VALUES (?, ?, ?, ?, ?)",
                    [(event_seq, i, k, r, b) for i, (k, r, b) in enumerate(rows)])
                continue
            values = []
            for i, (k, r, b) in enumerate(rows):
                seq = self._chain.actions + len(links) + 1
                row = (seq, event_seq, i, k, r, b)
                value = self._chain.link("actions", row, after=links)
                links.append(("actions", seq, value))
                values.append((*row, value.hex()))
            self._conn.executemany(
                "INSERT INTO actions(seq, event_seq, idx, kind, round, body, chain) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)", values)
        return links

    def _committed(self, links: list[tuple[str, int, bytes]]) -> None:
        if self._chain is not None and links:
            self._chain.advance(links)

    def _rollback(self) -> None:
        try:
            self._conn.execute("ROLLBACK")
        except sqlite3.Error:
            pass

    def flush(self) -> None:
        """Commit the queued actions now."""
        if self._closed or not self._pending:
            return
        try:
            self._conn.execute("BEGIN IMMEDIATE")
            links = self._write_pending()
            self._conn.execute("COMMIT")
        except sqlite3.Error as error:
            self._rollback()
            raise JournalError(f"{self.path}: cannot write actions: {one_line(error)}") from None
        self._pending.clear()
        self._committed(links)

    def checkpoint(self) -> None:
        """Write what is queued, sync the head file and move the WAL into the database
        file (a passive checkpoint: it never waits for readers). The service calls it
        between rounds."""
        self.flush()
        if self._closed:
            return
        try:
            if self._chain is not None:
                self._chain.sync()
            self._conn.execute("PRAGMA wal_checkpoint(PASSIVE)")
        except (sqlite3.Error, OSError) as error:
            log.warning("%s: checkpoint failed: %s", self.path, one_line(error))

    def close(self) -> None:
        """Write what is queued and close (idempotent)."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            self._conn.close()
            if self._chain is not None:
                self._chain.close()

    def discard_if_unused(self) -> bool:
        """Close, and remove the journal this object created if it holds no event (a run
        that stopped before its fleet was found leaves nothing that blocks a rerun)."""
        self.close()
        if not self._created or self.events_written:
            return False
        for path in journal_files(self.path):
            with contextlib.suppress(OSError):
                path.unlink(missing_ok=True)
        log.info("%s: removed (the mission never began)", self.path)
        return True

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def unused_journal(path: str | Path) -> bool:
    """``path`` is a hazfleet journal that holds no event (nothing to resume) and that no
    live process is writing."""
    if head_in_use(path):
        return False
    try:
        with JournalReader(path) as reader:
            return reader.last_seqs()[1:] == (0, 0)
    except JournalError:
        return False


class JournalReader:
    """The reading side: a consistent snapshot, read-only (safe while a mission writes)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        _check_header(self.path)
        try:
            self._conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                         isolation_level=None)
        except sqlite3.Error as error:
            raise JournalError(f"{self.path}: cannot open the journal ({one_line(error)})") \
                from None
        try:
            self._conn.execute("BEGIN")  # one snapshot for every read that follows
            tables = {r[0] for r in self._conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"meta", "sessions", "events", "actions"} <= tables:
                raise JournalError(f"{self.path}: not a hazfleet journal (tables missing)")
            self.meta_texts: dict[str, str] = dict(
                self._conn.execute("SELECT key, value FROM meta"))
            self.meta = {k: json.loads(v) for k, v in self.meta_texts.items()}
        except sqlite3.DatabaseError as error:
            self.close()
            raise JournalError(f"{self.path}: corrupt or truncated journal "
                               f"({one_line(error)})") from None
        except json.JSONDecodeError as error:
            self.close()
            raise JournalError(f"{self.path}: corrupt meta ({error})") from None
        except JournalError:
            self.close()
            raise
        self.version = self.meta.get("schema_version")
        if self.version not in _READABLE or (self.version == 2) != ("chain" in self.meta):
            self.close()
            raise JournalError(f"{self.path}: journal schema version {self.version!r}, this "
                               f"hazfleet reads versions {', '.join(map(str, _READABLE))}")
        #: the rows carry a hash chain (schema 2); older journals are read without one
        self.chained = self.version == 2
        self._chain_col = ", chain" if self.chained else ""

    def _query(self, sql: str, args: tuple = ()) -> Iterator[tuple]:
        try:
            yield from self._conn.execute(sql, args)
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: corrupt or truncated journal "
                               f"({one_line(error)})") from None

    def events(self) -> Iterator[EventRow]:
        for row in self._query(f"SELECT seq, session, t, kind, round, body{self._chain_col} "
                               "FROM events ORDER BY seq"):
            yield EventRow(*row)

    def actions(self) -> Iterator[ActionRow]:
        for row in self._query(f"SELECT seq, event_seq, idx, kind, round, body{self._chain_col}"
                               " FROM actions ORDER BY event_seq, idx"):
            yield ActionRow(*row)

    def sessions(self) -> list[tuple[int, str, float, int]]:
        return list(self._query("SELECT id, kind, started_at, first_event FROM sessions "
                                "ORDER BY id"))

    def session_rows(self) -> list[SessionRow]:
        return [SessionRow(*row) for row in self._query(
            f"SELECT id, kind, started_at, first_event, argv{self._chain_col} FROM sessions "
            "ORDER BY id")]

    def last_seqs(self) -> tuple[int, int, int]:
        """The last sessions.id, events.seq and actions.seq (0 for none)."""
        (row,) = self._query("SELECT (SELECT COALESCE(MAX(id), 0) FROM sessions), "
                             "(SELECT COALESCE(MAX(seq), 0) FROM events), "
                             "(SELECT COALESCE(MAX(seq), 0) FROM actions)")
        return int(row[0]), int(row[1]), int(row[2])

    def last_chain_row(self) -> str:
        """The chain value of the last row written ("" if none): the last action of the
        last event of the last session, or that event, or that session's row."""
        sessions, _events, _actions = self.last_seqs()
        found = list(self._query(
            "SELECT a.chain FROM actions a JOIN events e ON e.seq = a.event_seq "
            "WHERE e.seq = (SELECT MAX(seq) FROM events WHERE session = ?) "
            "ORDER BY a.idx DESC LIMIT 1", (sessions,)))
        found = found or list(self._query(
            "SELECT chain FROM events WHERE session = ? ORDER BY seq DESC LIMIT 1", (sessions,)))
        found = found or list(self._query("SELECT chain FROM sessions WHERE id = ?", (sessions,)))
        return str(found[0][0]) if found else ""

    def check(self) -> None:
        """SQLite's own quick check of the file (raises JournalError, one line)."""
        rows = list(self._query("PRAGMA quick_check"))
        if rows != [("ok",)]:
            text = one_line(" ".join(str(r[0]) for r in rows))
            raise JournalError(f"{self.path}: corrupt journal ({text})")

    def close(self) -> None:
        try:
            self._conn.close()
        except sqlite3.Error:
            pass

    def __enter__(self) -> JournalReader:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
