"""The mission journal: every event the mission machine received and every action it
emitted, in order, in one SQLite file (the standard library's ``sqlite3``, WAL).

Each event is committed in its own transaction *before* the machine acts on it;
the actions it caused are written in the next event's transaction (or when the
journal closes), so one commit covers one event. A planner killed at any point
leaves every event it acted on in the file; only the actions of the very last
event may be missing, and feeding the events to a fresh machine makes them again.
The tables, columns and example queries are in ``docs/journal.md``.
"""

from __future__ import annotations

import json
import logging
import math
import sqlite3
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner.errors import PlannerError

log = logging.getLogger(__name__)

__all__ = ["SCHEMA_VERSION", "JournalError", "Journal", "JournalReader", "EventRow",
           "ActionRow", "dumps"]

SCHEMA_VERSION = 1
_MAGIC = b"SQLite format 3\x00"
_APPLICATION_ID = 0x485A464C  # "HZFL"

_SCHEMA = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE sessions (
    id INTEGER PRIMARY KEY, kind TEXT NOT NULL, started_at REAL NOT NULL,
    first_event INTEGER NOT NULL, argv TEXT NOT NULL DEFAULT '');
CREATE TABLE events (
    seq INTEGER PRIMARY KEY, session INTEGER NOT NULL REFERENCES sessions(id),
    t REAL NOT NULL, kind TEXT NOT NULL, round INTEGER NOT NULL, body TEXT NOT NULL);
CREATE TABLE actions (
    seq INTEGER PRIMARY KEY, event_seq INTEGER NOT NULL REFERENCES events(seq),
    idx INTEGER NOT NULL, kind TEXT NOT NULL, round INTEGER NOT NULL, body TEXT NOT NULL,
    UNIQUE (event_seq, idx));
"""
#: WAL pages before SQLite checkpoints on its own; the service also checkpoints between
#: rounds (:meth:`Journal.checkpoint`), so a round's commits do not pay for one
_AUTOCHECKPOINT_PAGES = 20000


class JournalError(PlannerError):
    """The file is not a hazfleet journal, is corrupt or truncated, or cannot be written."""


def dumps(body: Any) -> str:
    """Canonical JSON of a record body. Floats round-trip exactly; a non-finite one is
    written as ``NaN`` / ``Infinity`` (Python's JSON extension) rather than refused, so
    that an event is never lost for its value."""
    return json.dumps(body, separators=(",", ":"), sort_keys=True)


@dataclass(frozen=True)
class EventRow:
    seq: int
    session: int
    t: float
    kind: str
    round: int
    body: str


@dataclass(frozen=True)
class ActionRow:
    seq: int
    event_seq: int
    idx: int
    kind: str
    round: int
    body: str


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
    last ones).
    """

    def __init__(self, conn: sqlite3.Connection, path: Path, session: int) -> None:
        self._conn = conn
        self.path = path
        self.session = session
        self._pending: list[tuple[int, list[tuple[str, int, str]]]] = []
        self._closed = False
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
            raise JournalError(f"{path}: cannot open the journal: {error}") from None
        return conn

    @classmethod
    def create(cls, path: str | Path, meta: Mapping[str, Any], *, argv: str = "",
               started_at: float = 0.0, sync: str = "full") -> Journal:
        """A new journal at ``path`` (it must not exist) holding ``meta`` (JSON values)."""
        path = Path(path)
        if path.exists() and path.stat().st_size > 0:
            raise JournalError(f"{path}: a journal is already there (resume it with --resume, "
                               "or choose another file)")
        path.parent.mkdir(parents=True, exist_ok=True)
        conn = cls._connect(path, sync)
        try:
            conn.execute("BEGIN IMMEDIATE")
            for stmt in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
                conn.execute(stmt)
            conn.execute(f"PRAGMA application_id={_APPLICATION_ID}")
            rows = {"schema_version": SCHEMA_VERSION, **meta}
            conn.executemany("INSERT INTO meta(key, value) VALUES (?, ?)",
                             [(k, dumps(v)) for k, v in rows.items()])
            conn.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv) "
                         "VALUES (1, 'start', ?, 1, ?)", (started_at, argv))
            conn.execute("COMMIT")
        except (sqlite3.Error, TypeError, ValueError) as error:
            conn.close()
            raise JournalError(f"{path}: cannot create the journal: {error}") from None
        return cls(conn, path, 1)

    @classmethod
    def append_to(cls, path: str | Path, *, argv: str = "", started_at: float = 0.0,
                  sync: str = "full") -> Journal:
        """Open an existing journal to append a new (resume) session to it."""
        path = Path(path)
        JournalReader(path).close()  # a clear error if it is not a journal
        conn = cls._connect(path, sync)
        try:
            conn.execute("BEGIN IMMEDIATE")
            (last_session,) = conn.execute("SELECT COALESCE(MAX(id), 0) FROM sessions").fetchone()
            (last_event,) = conn.execute("SELECT COALESCE(MAX(seq), 0) FROM events").fetchone()
            session = int(last_session) + 1
            conn.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv) "
                         "VALUES (?, 'resume', ?, ?, ?)",
                         (session, started_at, int(last_event) + 1, argv))
            conn.execute("COMMIT")
        except sqlite3.Error as error:
            conn.close()
            raise JournalError(f"{path}: cannot append to the journal: {error}") from None
        return cls(conn, path, session)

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
            self._write_pending()
            cur = self._conn.execute(
                "INSERT INTO events(session, t, kind, round, body) VALUES (?, ?, ?, ?, ?)",
                (self.session, float(t), kind, int(round_index), text))
            self._conn.execute("COMMIT")
        except sqlite3.Error as error:
            self._rollback()
            raise JournalError(f"{self.path}: cannot write an event: {error}") from None
        self.events_written += 1
        return int(cur.lastrowid)

    def record_actions(self, event_seq: int, actions: list[tuple[str, int, Any]]) -> None:
        """Queue the actions ``event_seq`` caused (written with the next event)."""
        if actions:
            self._pending.append((event_seq, [(k, int(r), dumps(b)) for k, r, b in actions]))

    def _write_pending(self) -> None:
        for event_seq, rows in self._pending:
            self._conn.executemany(
                "INSERT INTO actions(event_seq, idx, kind, round, body) VALUES (?, ?, ?, ?, ?)",
                [(event_seq, i, k, r, b) for i, (k, r, b) in enumerate(rows)])
        self._pending.clear()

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
            self._write_pending()
            self._conn.execute("COMMIT")
        except sqlite3.Error as error:
            self._rollback()
            raise JournalError(f"{self.path}: cannot write actions: {error}") from None

    def checkpoint(self) -> None:
        """Write what is queued and move the WAL into the database file (a passive
        checkpoint: it never waits for readers). The service calls it between rounds."""
        self.flush()
        if self._closed:
            return
        try:
            self._conn.execute("PRAGMA wal_checkpoint(PASSIVE)")
        except sqlite3.Error as error:
            log.warning("%s: checkpoint failed: %s", self.path, error)

    def close(self) -> None:
        """Write what is queued and close (idempotent)."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            self._conn.close()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class JournalReader:
    """The reading side: a consistent snapshot, read-only (safe while a mission writes)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        _check_header(self.path)
        try:
            self._conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                         isolation_level=None)
            self._conn.execute("BEGIN")  # one snapshot for every read that follows
            tables = {r[0] for r in self._conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            if not {"meta", "sessions", "events", "actions"} <= tables:
                raise JournalError(f"{self.path}: not a hazfleet journal (tables missing)")
            self.meta = {k: json.loads(v) for k, v in
                         self._conn.execute("SELECT key, value FROM meta")}
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: corrupt or truncated journal ({error})") from None
        except json.JSONDecodeError as error:
            raise JournalError(f"{self.path}: corrupt meta ({error})") from None
        version = self.meta.get("schema_version")
        if version != SCHEMA_VERSION:
            raise JournalError(f"{self.path}: journal schema version {version!r}, this hazfleet "
                               f"reads version {SCHEMA_VERSION}")

    def _query(self, sql: str, args: tuple = ()) -> Iterator[tuple]:
        try:
            yield from self._conn.execute(sql, args)
        except sqlite3.DatabaseError as error:
            raise JournalError(f"{self.path}: corrupt or truncated journal ({error})") from None

    def events(self) -> Iterator[EventRow]:
        for row in self._query("SELECT seq, session, t, kind, round, body FROM events "
                               "ORDER BY seq"):
            yield EventRow(*row)

    def actions(self) -> Iterator[ActionRow]:
        for row in self._query("SELECT seq, event_seq, idx, kind, round, body FROM actions "
                               "ORDER BY event_seq, idx"):
            yield ActionRow(*row)

    def sessions(self) -> list[tuple[int, str, float, int]]:
        return list(self._query("SELECT id, kind, started_at, first_event FROM sessions "
                                "ORDER BY id"))

    def check(self) -> None:
        """SQLite's own quick check of the file (raises JournalError)."""
        rows = list(self._query("PRAGMA quick_check"))
        if rows != [("ok",)]:
            raise JournalError(f"{self.path}: corrupt journal ({rows[0][0]})")

    def close(self) -> None:
        try:
            self._conn.close()
        except sqlite3.Error:
            pass

    def __enter__(self) -> JournalReader:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
