"""Waiting on a condition in real time, for tests over real sockets and processes.

Tests assert outcomes, never durations: where a test must wait for something real (a
vehicle's mission, a reading, a process's file), it polls the condition with a generous
deadline, and the deadline only turns a hang into a failure that says what is missing.
"""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable

Describe = str | Callable[[], str]


def _text(what: Describe) -> str:
    return what() if callable(what) else what


def wait_until(predicate: Callable[[], bool], deadline_s: float, what: Describe, *,
               interval: float = 0.05, alive: Callable[[], str | None] | None = None) -> float:
    """Poll ``predicate`` (blocking) until it holds; return the seconds it took.

    Fails (AssertionError) after ``deadline_s`` naming ``what`` (a string, or a callable
    giving one at that moment: what is missing), or as soon as ``alive`` returns a reason
    why it never will (a process that exited, say)."""
    start = time.monotonic()
    while not predicate():
        if alive is not None and (reason := alive()) is not None:
            raise AssertionError(f"waiting for {_text(what)}: {reason}")
        if time.monotonic() - start > deadline_s:
            raise AssertionError(f"timed out after {deadline_s:g} s waiting for {_text(what)}")
        time.sleep(interval)
    return time.monotonic() - start


async def wait_until_async(predicate: Callable[[], bool], deadline_s: float, what: Describe, *,
                           interval: float = 0.005) -> float:
    """:func:`wait_until` on the running event loop (polls without blocking it)."""
    start = time.monotonic()
    while not predicate():
        if time.monotonic() - start > deadline_s:
            raise AssertionError(f"timed out after {deadline_s:g} s waiting for {_text(what)}")
        await asyncio.sleep(interval)
    return time.monotonic() - start


def pending_datagrams(sock: socket.socket) -> list[bytes]:
    """Every datagram waiting on the non-blocking ``sock`` now (to check that none came)."""
    got = []
    while True:
        try:
            got.append(sock.recv(65536))
        except BlockingIOError:
            return got
