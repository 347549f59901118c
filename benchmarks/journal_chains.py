"""The journal benchmark's hash chains (``benchmarks/journal.py --chains``): the previous
default, a journal without a chain (schema 1), written through today's
:class:`~planner.mission.journal.Journal`; today's SHA-256 chain; the HMAC chain of a
mission with a signing key; the write speed of each, and the chain's own parts, timed
apart from SQLite."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

from fleet_link.signing import SigningConfig, passphrase_key
from planner.mission.chain import ChainKey
from planner.mission.journal import Journal, dumps

#: the journal's hash chain: ``none`` (the previous default: schema 1, no chain, no head
#: file), ``sha256`` (the default), ``hmac`` (a mission with a signing key)
CHAINS = ("none", "sha256", "hmac")
_BENCH_KEY = SigningConfig(passphrase_key("journal benchmark"), time.time)

# the journal's tables before the hash chain (schema 1)
_SCHEMA_1 = """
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


def open_journal(path: Path, meta: dict, sync: str, chain: str) -> Journal:
    """A new journal at ``path`` written with ``chain`` (:data:`CHAINS`). ``none``: a
    schema-1 file (as hazfleet wrote them before the chain) opened with
    :meth:`Journal.append_to`, which writes its rows without a chain, as before."""
    meta = {k: v for k, v in meta.items() if k not in ("schema_version", "chain")}
    if chain == "none":
        with sqlite3.connect(path) as db:
            db.executescript(_SCHEMA_1)
            db.execute("PRAGMA application_id=1213875788")
            db.executemany("INSERT INTO meta(key, value) VALUES (?, ?)",
                           [(k, dumps(v)) for k, v in {"schema_version": 1, **meta}.items()])
            db.execute("INSERT INTO sessions(id, kind, started_at, first_event, argv) "
                       "VALUES (1, 'start', 0, 1, 'benchmark')")
        db.close()
        return Journal.append_to(path, sync=sync)
    key = ChainKey(_BENCH_KEY.key, _BENCH_KEY.fingerprint) if chain == "hmac" else None
    return Journal.create(path, meta, sync=sync, key=key)


def replay_key(chain: str) -> ChainKey | None:
    return ChainKey(_BENCH_KEY.key, _BENCH_KEY.fingerprint) if chain == "hmac" else None


def chain_parts(mix: list, path: Path, n: int = 20000) -> list[list[str]]:
    """The chain's own costs, apart from SQLite: one row's link (its content hashed after
    the value before it) for each digest, over the mix's event rows, and one record of the
    head file (a ``pwrite``, once per commit); best of 5 runs of ``n``."""
    from planner.mission.chain import Chainer, Head, HeadWriter

    rows = [(i + 1, 1, t, kind, rnd, dumps(body)) for i, (t, kind, rnd, body, _a)
            in enumerate(mix[:500])]

    def best(fn) -> float:
        out = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            fn()
            out = min(out, (time.perf_counter() - t0) / n)
        return out

    out = []
    for chain in ("sha256", "hmac"):
        key = replay_key(chain)
        spec = {"algorithm": "hmac-sha256" if key else "sha256",
                "key_fingerprint": key.fingerprint if key else ""}
        chainer = Chainer(spec, key)

        def links(chainer: Chainer = chainer) -> None:
            prev = bytes(32)
            for i in range(n):
                prev = chainer.link(prev, "events", rows[i % len(rows)])

        out.append([f"link a row ({chain})", f"{best(links) * 1e6:.2f}"])
    writer = HeadWriter(path)
    try:
        def heads() -> None:
            for i in range(n):
                writer.write(Head(i, "0" * 64, 1, i, i, "events", i, "f" * 64))

        out.append(["record the head (one pwrite)", f"{best(heads) * 1e6:.2f}"])
    finally:
        writer.close()
    return out


def write_speed(meta: dict, mix: list, sync: str, n: int, path: Path,
                chain: str = "sha256") -> float:
    """Seconds per event (record_event + record_actions, the mix cycled ``n`` times)."""
    journal = open_journal(path, meta, sync, chain)
    spent = 0.0
    try:
        for i in range(n):
            t, kind, rnd, body, actions = mix[i % len(mix)]
            t0 = time.perf_counter()
            seq = journal.record_event(t, kind, rnd, body)
            journal.record_actions(seq, actions)
            spent += time.perf_counter() - t0
    finally:
        journal.close()
    return spent / n


MICRO_BLOCKS = 4  # write-speed blocks: each chain in each block, so drift hits all alike


def versus(values: dict[tuple[str, str], float], key: tuple[str, str], scale: float,
            fmt: str) -> str:
    """``key``'s value minus that of the previous default (no chain) at the same sync."""
    base = values.get((key[0], "none"))
    if base is None or key[1] == "none":
        return "-"
    return f"{(values[key] - base) * scale:+{fmt}}"
