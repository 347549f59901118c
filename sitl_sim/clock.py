"""Sim clocks: where the simulator's ``now`` (sim seconds) comes from.

The pure machines never read a clock; the asyncio runtime asks a :class:`SimClock`
for ``now()`` and schedules its single timer with :meth:`SimClock.call_at`.

* :class:`ScaledClock` -- real time x ``speedup`` (1x .. 1000x). Sim time
  ``t`` happens at monotonic time ``t0 + (t - start) / speedup``; timers are
  ``loop.call_at`` handles.
* :class:`VirtualClock` -- lockstep: time moves only when the test calls
  :meth:`VirtualClock.advance` / :meth:`VirtualClock.advance_to`, which runs
  every due callback in time order with ``now()`` equal to its due time.
  No sleeping, no wall clock.

``scale`` is the number of sim seconds per *link* second: the mission
protocol's retry timers and injected link latency are in link seconds, because
the ground station on the other end of the socket runs in real time. For a
:class:`ScaledClock` it is the speedup; for a :class:`VirtualClock` it is 1.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections.abc import Callable
from typing import Protocol

from sitl_sim.errors import ClockError

__all__ = ["SimClock", "TimerHandle", "ScaledClock", "VirtualClock"]


class TimerHandle(Protocol):
    """What :meth:`SimClock.call_at` returns."""

    def cancel(self) -> None: ...


class SimClock(Protocol):
    """Sim time source and timer scheduler used by the runtime."""

    @property
    def scale(self) -> float: ...

    def now(self) -> float: ...

    def call_at(self, when: float, callback: Callable[[], None]) -> TimerHandle: ...


class ScaledClock:
    """Real (monotonic) time multiplied by ``speedup``, starting at sim time ``start``.

    Must be used from a running asyncio loop whose ``time()`` is ``monotonic``
    (the default loop uses :func:`time.monotonic`).
    """

    MAX_SPEEDUP = 1000.0

    def __init__(
        self,
        speedup: float = 1.0,
        *,
        start: float = 0.0,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (1.0 <= speedup <= self.MAX_SPEEDUP):
            raise ClockError(f"speedup must be in 1..{self.MAX_SPEEDUP:g}, got {speedup!r}")
        self.speedup = float(speedup)
        self.start = float(start)
        self._monotonic = monotonic
        self._t0 = monotonic()

    @property
    def scale(self) -> float:
        return self.speedup

    def now(self) -> float:
        """Sim seconds since the clock was created (plus ``start``)."""
        return self.start + (self._monotonic() - self._t0) * self.speedup

    def real_time_of(self, when: float) -> float:
        """The monotonic time at which sim time ``when`` happens."""
        return self._t0 + (when - self.start) / self.speedup

    def call_at(self, when: float, callback: Callable[[], None]) -> asyncio.TimerHandle:
        """Run ``callback`` on the running loop at sim time ``when``."""
        loop = asyncio.get_running_loop()
        return loop.call_at(self.real_time_of(when), callback)


class _VirtualHandle:
    __slots__ = ("when", "callback", "cancelled")

    def __init__(self, when: float, callback: Callable[[], None]) -> None:
        self.when = when
        self.callback = callback
        self.cancelled = False

    def cancel(self) -> None:
        self.cancelled = True


class VirtualClock:
    """Lockstep time for tests: it moves only when told to."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = float(start)
        self._heap: list[tuple[float, int, _VirtualHandle]] = []
        self._counter = itertools.count()

    @property
    def scale(self) -> float:
        return 1.0

    def now(self) -> float:
        return self._now

    def call_at(self, when: float, callback: Callable[[], None]) -> _VirtualHandle:
        handle = _VirtualHandle(float(when), callback)
        heapq.heappush(self._heap, (handle.when, next(self._counter), handle))
        return handle

    def pending(self) -> int:
        """Number of scheduled, not cancelled callbacks."""
        return sum(1 for _, _, h in self._heap if not h.cancelled)

    def advance_to(self, when: float) -> int:
        """Run every callback due up to ``when`` in time order; return how many ran."""
        when = float(when)
        if when < self._now:
            raise ClockError(f"virtual time cannot go back from {self._now} to {when}")
        ran = 0
        while self._heap and self._heap[0][0] <= when:
            due, _, handle = heapq.heappop(self._heap)
            if handle.cancelled:
                continue
            self._now = max(self._now, due)
            handle.callback()
            ran += 1
        self._now = when
        return ran

    def advance(self, dt: float) -> int:
        """Advance by ``dt`` sim seconds (see :meth:`advance_to`)."""
        if dt < 0:
            raise ClockError(f"cannot advance by a negative time {dt}")
        return self.advance_to(self._now + dt)
