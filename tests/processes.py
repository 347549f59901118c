"""Stopping the processes a test starts, so that nothing outlives the test.

Tests that start a real process (a simulator, the planner service, a Dask scheduler)
stop it the same way: a signal, a generous grace period in which it exits and its pipes
are drained, and SIGKILL for one that does not (then reaped, so the test's assertions
see a return code of -9 rather than a process still running).
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Iterable


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, grace_s: float = 30.0):
    """Send ``sig`` to ``proc`` if it still runs, wait up to ``grace_s`` for it to exit,
    and kill it if it has not; return what it wrote since the test last read its pipes,
    as ``communicate()`` does (``(stdout, stderr)``, None for a pipe not captured)."""
    if proc.poll() is None:
        proc.send_signal(sig)
    return _reap(proc, grace_s)


def _reap(proc: subprocess.Popen, grace_s: float):
    try:
        return proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate()


def stop_all(procs: Iterable[subprocess.Popen], sig: int = signal.SIGTERM,
             grace_s: float = 30.0) -> None:
    """:func:`stop` for several processes at once: each is signalled before any is waited
    for, so they shut down side by side (a cluster's workers and its scheduler)."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(sig)
    for proc in procs:
        _reap(proc, grace_s)
