"""The seed of one solve, and a solve's independent starts on threads.

A solve is a pure function of its problem, its solver's settings (a model of the
scenario's ``[routing.sensing]`` or ``[routing.cleaning]``, ``hazmodel/routing.py``) and a
seed: :class:`Seeded` carries the two (``planner/core.py`` seeds each solve by run,
round and phase). With ``starts`` above 1 a search runs from several seeds derived from
the solve's (:func:`start_seed`) on a shared thread pool (:func:`map_starts`, up to
:func:`solver_threads` threads): the searches release the GIL, and the routes are the
same whatever the number of threads.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from planner.errors import RoutingError

_T = TypeVar("_T")
_S = TypeVar("_S")


@dataclass(frozen=True)
class Seeded(Generic[_S]):
    """One solve's settings: the solver's model from the scenario and the solve's seed."""

    settings: _S
    seed: int = 0

    def updated(self, **changes: Any) -> Seeded[_S]:
        """The same solve with some of the solver's keys changed (validated again)."""
        model = type(self.settings)
        return Seeded(model.model_validate({**self.settings.model_dump(), **changes}),
                      self.seed)


def start_seed(seed: int, start: int) -> int:
    """The seed of search ``start`` of a solve seeded ``seed`` (0: ``seed`` itself)."""
    if start == 0:
        return seed
    ss = np.random.SeedSequence([seed, start])
    return int(ss.generate_state(1, np.uint32)[0] & 0x7FFFFFFF)


_pool_lock = threading.Lock()
_pool: tuple[int, ThreadPoolExecutor] | None = None


def solver_threads() -> int:
    """Threads for a solve's independent searches: ``HAZFLEET_SOLVER_THREADS``, or the
    machine's cores. Only the time changes with it, never the routes."""
    env = os.environ.get("HAZFLEET_SOLVER_THREADS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise RoutingError(f"HAZFLEET_SOLVER_THREADS must be an integer (got {env!r})") \
                from None
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def map_starts(search: Callable[[int], _T], starts: int) -> list[_T]:
    """``[search(0), ..., search(starts - 1)]``, on a shared thread pool when there are
    threads to spare (results in start order, whatever order they finish in)."""
    global _pool
    threads = min(solver_threads(), starts)
    if threads == 1 or threading.current_thread().name.startswith("hazfleet-solve"):
        return [search(j) for j in range(starts)]
    with _pool_lock:
        if _pool is None or _pool[0] != threads:
            if _pool is not None:
                _pool[1].shutdown(wait=False)
            _pool = (threads, ThreadPoolExecutor(threads, thread_name_prefix="hazfleet-solve"))
        pool = _pool[1]
    return list(pool.map(search, range(starts)))
