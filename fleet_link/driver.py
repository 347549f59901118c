"""The asyncio adapter: drives a pure protocol machine (or feeds a collector) over a link.

Like aioquic's ``asyncio/protocol.py`` over ``QuicConnection``: for one vehicle,
:func:`run_machine` starts a machine, sends what it ``drain()``s, feeds it every
message the link routes for that vehicle, and arms a ``loop.call_later`` timer from
``next_timer()``; it returns the machine's ``result`` when ``done``. The subscription
and the timer are always removed, whether the machine finishes, the wait is cancelled
or sending fails; on cancellation the machine's ``cancel(now)`` is called (which tells
the vehicle, for a mission transfer) before the cancellation propagates.

The machines (:mod:`fleet_link.mission`, :mod:`fleet_link.commands`) run on the link's
injected clock ``now`` (monotonic seconds). :func:`attach_reading_collector` feeds a
link's readings to a :class:`~fleet_link.readings.ReadingCollector`.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from fleet_link.errors import FleetLinkError
from fleet_link.link import MavlinkLink, Subscription
from fleet_link.readings import ReadingCollector

__all__ = ["run_machine", "attach_reading_collector"]


async def run_machine(link: MavlinkLink, sysid: int, machine: Any) -> Any:
    """Drive ``machine`` to completion against vehicle ``sysid``; return ``machine.result``.

    Raises :class:`~fleet_link.errors.LinkError` if sending fails (e.g. the
    link closed). Always removes its subscription and timer.
    """
    loop = asyncio.get_running_loop()
    fut: asyncio.Future = loop.create_future()
    timer: asyncio.TimerHandle | None = None

    def flush() -> None:
        nonlocal timer
        if fut.done():
            return
        try:
            for msg in machine.drain():
                link.send_to_vehicle(sysid, msg)
        except FleetLinkError as exc:
            fut.set_exception(exc)
            return
        if timer is not None:
            timer.cancel()
            timer = None
        if machine.done:
            fut.set_result(machine.result)
            return
        due = machine.next_timer()
        if due is not None:
            timer = loop.call_later(max(0.0, due - link.now()), on_timer)

    def on_timer() -> None:
        nonlocal timer
        timer = None
        machine.handle_timer(link.now())
        flush()

    def on_msg(msg: Any, _peer: Any) -> None:
        if fut.done():
            return
        machine.receive(msg, link.now())
        flush()

    sub = link.subscribe(sysid, on_msg)
    try:
        machine.start(link.now())
        flush()
        return await fut
    except asyncio.CancelledError:
        cancel = getattr(machine, "cancel", None)
        if cancel is not None and not machine.done:
            cancel(link.now())
            with contextlib.suppress(FleetLinkError):
                for msg in machine.drain():
                    link.send_to_vehicle(sysid, msg)
        raise
    finally:
        sub.close()
        if timer is not None:
            timer.cancel()
        if not fut.done():
            fut.cancel()
        elif not fut.cancelled():
            fut.exception()  # mark retrieved


def attach_reading_collector(link: MavlinkLink, collector: ReadingCollector) -> Subscription:
    """Feed every routable DEBUG_FLOAT_ARRAY on ``link`` to ``collector``.

    The link only routes messages from the peer owning their sysid, and the
    collector attributes by that sysid, so a reading can never be credited to
    another vehicle. Close the returned subscription to stop.
    """

    def on_msg(msg: Any, _peer: Any) -> None:
        if msg.get_type() == "DEBUG_FLOAT_ARRAY":
            collector.accept_message(msg)

    return link.subscribe(None, on_msg)
