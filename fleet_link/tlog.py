"""Telemetry logs (.tlog) in the standard format.

Each MAVLink packet is preceded by a big-endian unsigned 64-bit integer: the
time in microseconds since the Unix epoch. pymavlink's
``mavutil.mavlink_connection(path)``, mavlogdump and MAVExplorer read it.

The clock is injected (``now`` returns seconds since the epoch), so logs can
be produced deterministically in tests. One record is written per packet:
callers hand in single packets (``msg.get_msgbuf()``), never raw datagrams
that might hold several packets or garbage.
"""

from __future__ import annotations

import logging
import os
import struct
import time
from collections.abc import Callable
from typing import BinaryIO

__all__ = ["TlogWriter", "pack_record"]

log = logging.getLogger(__name__)

_TS = struct.Struct(">Q")


def pack_record(packet: bytes, t_seconds: float) -> bytes:
    """One .tlog record: the big-endian uint64 microsecond timestamp, then ``packet``."""
    return _TS.pack(int(round(t_seconds * 1_000_000))) + bytes(packet)


class TlogWriter:
    """Append MAVLink packets with timestamps to a .tlog file.

    ``target`` is a path or an open binary file. ``now`` defaults to
    :func:`time.time` (the format needs wall-clock epoch time); pass a fake
    clock in tests. Writes are buffered; :meth:`close` flushes.
    """

    def __init__(
        self, target: str | os.PathLike | BinaryIO, now: Callable[[], float] = time.time
    ) -> None:
        self._now = now
        if isinstance(target, str | os.PathLike):
            self._file: BinaryIO = open(target, "ab")  # noqa: SIM115 - closed in close()
            self._owns = True
        else:
            self._file = target
            self._owns = False
        self.records = 0
        self.closed = False

    def write(self, packet: bytes, t_seconds: float | None = None) -> None:
        """Write one packet, stamped with ``t_seconds`` (default: the injected clock)."""
        if self.closed:
            return
        stamp = self._now() if t_seconds is None else t_seconds
        try:
            self._file.write(pack_record(packet, stamp))
        except (OSError, ValueError) as exc:  # disk full, closed file: never break the link
            log.error("tlog write failed: %s", exc)
            return
        self.records += 1

    def flush(self) -> None:
        """Flush buffered records to the file."""
        if not self.closed:
            try:
                self._file.flush()
            except (OSError, ValueError) as exc:
                log.error("tlog flush failed: %s", exc)

    def close(self) -> None:
        """Flush and (if we opened it) close the file. Idempotent."""
        if self.closed:
            return
        self.flush()
        self.closed = True
        if self._owns:
            self._file.close()

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
