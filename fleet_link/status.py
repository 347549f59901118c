"""STATUSTEXT: the vehicle's own words for what it did or refused (pure, no I/O).

MAVLink 2 splits a text longer than 50 characters over several STATUSTEXT
messages sharing a non-zero ``id``, numbered by ``chunk_seq``; the last chunk
is the one shorter than 50 characters (NUL-padded). ``id == 0`` marks a text
that fits in one message. :class:`StatusTextAssembler` turns the stream into
whole :class:`StatusText` lines, and keeps at most ``max_pending`` partial texts
so a vehicle that never sends a last chunk cannot grow it without bound.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

__all__ = ["StatusText", "StatusTextAssembler", "SEVERITY_NAMES"]

_CHUNK = 50  # characters in one STATUSTEXT.text
_ERROR = 3  # MAV_SEVERITY_ERROR
_WARNING = 4  # MAV_SEVERITY_WARNING

SEVERITY_NAMES = ("EMERGENCY", "ALERT", "CRITICAL", "ERROR", "WARNING", "NOTICE", "INFO", "DEBUG")


@dataclass(frozen=True)
class StatusText:
    """One whole status line from a vehicle (``severity``: MAV_SEVERITY, 0 = emergency)."""

    severity: int
    text: str

    @property
    def is_warning(self) -> bool:
        """MAV_SEVERITY_WARNING (4) or worse: worth a person's attention."""
        return self.severity <= _WARNING

    @property
    def is_error(self) -> bool:
        """MAV_SEVERITY_ERROR (3) or worse."""
        return self.severity <= _ERROR

    @property
    def severity_name(self) -> str:
        return SEVERITY_NAMES[self.severity] if 0 <= self.severity < len(SEVERITY_NAMES) else str(self.severity)


def _text_of(raw: Any) -> str:
    if isinstance(raw, (bytes, bytearray)):
        raw = bytes(raw).decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


class StatusTextAssembler:
    """Feed STATUSTEXT messages with :meth:`receive`; it returns completed lines."""

    def __init__(self, max_pending: int = 8) -> None:
        self._max_pending = max_pending
        self._pending: OrderedDict[int, tuple[int, dict[int, str]]] = OrderedDict()

    def receive(self, msg: Any) -> StatusText | None:
        """The completed line this message ends, or ``None`` (a middle chunk)."""
        text = _text_of(getattr(msg, "text", ""))
        severity = int(getattr(msg, "severity", 6))
        text_id = int(getattr(msg, "id", 0) or 0)
        if text_id == 0:
            return StatusText(severity, text)
        _, chunks = self._pending.setdefault(text_id, (severity, {}))
        chunks[int(getattr(msg, "chunk_seq", 0) or 0)] = text
        if len(text) >= _CHUNK:  # more to come
            while len(self._pending) > self._max_pending:
                self._pending.popitem(last=False)
            return None
        severity, chunks = self._pending.pop(text_id)
        return StatusText(severity, "".join(chunks[k] for k in sorted(chunks)))
