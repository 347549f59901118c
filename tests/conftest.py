"""Session set-up shared by every test package."""

import pytest


@pytest.hookimpl(tryfirst=True)
def pytest_sessionstart(session):
    """Compile the sensing searches once, in the controlling process, before any test (or
    xdist worker, or a ``hazfleet`` process a test starts) needs it: on a fresh clone
    numba's cache is empty, and a process compiling it would spend seconds of a test's
    deadline on it. The workers and the processes the tests start load the cache."""
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller did it
        return
    from planner.routing.ils import warm_up as compile_ils
    from planner.routing.sisr import warm_up as compile_sisr

    compile_sisr()
    compile_ils()
