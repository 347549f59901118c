"""The monitors' side of the bus: :class:`MonitorBus` (asyncio), what it yields
(:data:`BusUpdate`), :func:`decode_sample`, mission discovery and :func:`send_control`
(an operator's client).

Threading: Zenoh runs callbacks on its own threads; :class:`MonitorBus` validates each
sample there and hands it to its asyncio loop with ``loop.call_soon_threadsafe``, and
never calls Zenoh from a callback.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from planner.bus.auth import Credentials
from planner.bus.config import BusConfig, open_session
from planner.bus.errors import BusClosedError, BusConfigError, BusError, BusRefusedError
from planner.bus.keys import KeySpace, Role, Topic
from planner.bus.messages import BusMessage, PayloadError, SnapshotMessage, parse_payload
from planner.bus.tls import BusTls

__all__ = ["CONTROL_ACTIONS", "BusUpdate", "LivelinessUpdate", "MessageUpdate", "MonitorBus",
           "MonitorStats", "RejectedUpdate", "SnapshotDone", "control_request", "decode_sample",
           "discover_missions", "may_control", "send_control"]

log = logging.getLogger("planner.bus")  # one logger name for the whole bus, as before the split




@dataclass(frozen=True)
class MessageUpdate:
    """A validated message from a data key (or the snapshot reply)."""

    key: str
    topic: Topic
    name: str | None
    message: BusMessage


@dataclass(frozen=True)
class LivelinessUpdate:
    """A liveliness token of the planner, a link or a monitor appeared or vanished."""

    key: str
    role: Role
    name: str
    alive: bool


@dataclass(frozen=True)
class RejectedUpdate:
    """A payload that did not validate (or a key outside the key space); ignored."""

    key: str
    reason: str


@dataclass(frozen=True)
class SnapshotDone:
    """The snapshot query finished; ``received`` tells whether a planner answered."""

    received: bool


BusUpdate = MessageUpdate | LivelinessUpdate | RejectedUpdate | SnapshotDone


@dataclass
class MonitorStats:
    received: int = 0
    rejected: int = 0
    dropped: int = 0
    snapshots: int = 0


def decode_sample(keys: KeySpace, key: str, payload: bytes) -> MessageUpdate | RejectedUpdate:
    """Validate one data sample of ``keys``'s mission (pure; used on Zenoh threads)."""
    where = keys.classify(key)
    if where is None:
        return RejectedUpdate(key, "not a key of the hazfleet key space")
    topic, name = where
    try:
        message = parse_payload(topic, payload)
    except PayloadError as error:
        return RejectedUpdate(key, str(error))
    vehicle = getattr(message, "vehicle", None)
    if name is not None and vehicle != name:
        return RejectedUpdate(key, f"payload is about {vehicle!r}, the key about {name!r}")
    if isinstance(message, SnapshotMessage) and message.mission != keys.mission:
        return RejectedUpdate(key, f"snapshot of mission {message.mission!r}")
    return MessageUpdate(key, topic, name, message)



class MonitorBus:
    """A monitor's side of the bus (asyncio).

    ``async with MonitorBus(cfg) as bus:`` opens a client session (raises
    :class:`BusConnectError` when no planner listens within
    ``cfg.connect_timeout_s``), declares ``hazfleet/M/alive/monitors/<id>``,
    subscribes to ``hazfleet/M/**`` and ``hazfleet/M/alive/**`` (with history)
    and asks the snapshot queryable once. ``async for update in bus.updates()``
    then yields :data:`BusUpdate` items in arrival order: the snapshot reply, a
    :class:`SnapshotDone`, live messages, liveliness changes and rejected
    payloads. When the planner's token reappears after vanishing (a restart,
    or a link Zenoh closed) the snapshot is asked again.

    Payloads are validated on Zenoh's threads and handed to the loop; at most
    ``queue_size`` updates wait, newer ones are dropped and counted in
    ``stats.dropped``. Nothing here ever publishes to the planner's keys, so
    joining and leaving cannot disturb it.
    """

    def __init__(self, cfg: BusConfig, *, snapshot_timeout_s: float = 2.0,
                 queue_size: int = 10_000) -> None:
        if cfg.mode != "client":
            raise BusConfigError("a monitor's bus must be a client session (mode='client')")
        self.cfg = cfg
        self.keys = cfg.keys
        self.snapshot_timeout_s = snapshot_timeout_s
        self.queue_size = queue_size
        self.stats = MonitorStats()
        self.monitor_id = ""
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._queue: asyncio.Queue[BusUpdate | None] = asyncio.Queue()
        self._closed = False
        self._planner_alive: bool | None = None

    async def __aenter__(self) -> MonitorBus:
        if self._closed or self._session is not None:
            raise BusClosedError("a MonitorBus opens once")
        self._loop = asyncio.get_running_loop()
        self._session = await open_session(self.cfg)
        try:
            session = self._session
            self.monitor_id = str(session.zid())
            self._entities.append(session.declare_subscriber(self.keys.all, self._on_sample))
            self._entities.append(session.liveliness().declare_subscriber(
                self.keys.alive_all, self._on_alive, history=True))
            self._entities.append(
                session.liveliness().declare_token(self.keys.alive_monitor(self.monitor_id)))
            self.request_snapshot()
        except BaseException:
            self.close()
            raise
        log.info("monitor %s joined mission %s (%s)", self.monitor_id, self.cfg.mission,
                 self.cfg.describe())
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session (idempotent); ends ``updates()``."""
        if self._closed:
            return
        self._closed = True
        session, self._session = self._session, None
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception as error:
                log.debug("undeclare failed: %s", error)
        self._entities.clear()
        if session is not None:
            session.close()
        self._queue.put_nowait(None)

    def request_snapshot(self) -> None:
        """Ask the snapshot queryable; the reply and a :class:`SnapshotDone` arrive as updates."""
        if self._session is None:
            raise BusClosedError("the monitor bus is not open")
        received = [False]

        def on_reply(reply: zenoh.Reply) -> None:
            sample = reply.ok
            if sample is None:
                self._hand(RejectedUpdate(self.keys.snapshot, f"query error: {reply.err}"))
                return
            update = decode_sample(self.keys, str(sample.key_expr), sample.payload.to_bytes())
            if isinstance(update, MessageUpdate) and update.topic == "snapshot":
                received[0] = True
            self._hand(update)

        def on_done() -> None:
            self._hand(SnapshotDone(received[0]))

        self._session.get(self.keys.snapshot, zenoh.handlers.Callback(on_reply, on_done),
                          timeout=self.snapshot_timeout_s)

    async def may_control(self, timeout_s: float = 2.0) -> bool:
        """Whether this monitor's credentials may control the mission (:func:`may_control`)."""
        if self._session is None:
            raise BusClosedError("the monitor bus is not open")
        return await may_control(self._session, self.keys, timeout_s)

    async def send_control(self, action: str, vehicle: str | None = None, *, who: str = "",
                           timeout_s: float = 5.0) -> dict[str, Any]:
        """An operator's control request on this monitor's session: the request
        ``hazfleet control`` sends, with the same acknowledgement and errors
        (:func:`control_request`)."""
        if self._session is None:
            raise BusClosedError("the monitor bus is not open")
        return await control_request(self._session, self.cfg, action, vehicle, who=who,
                                     timeout_s=timeout_s, planner_seen=self._planner_alive)

    def pending(self) -> list[BusUpdate]:
        """Take the updates already waiting, without blocking."""
        taken: list[BusUpdate] = []
        while not self._queue.empty():
            update = self._queue.get_nowait()
            if update is None:  # closed: keep the end marker for updates()
                self._queue.put_nowait(None)
                break
            taken.append(update)
        return taken

    async def updates(self) -> AsyncIterator[BusUpdate]:
        """Yield updates until the bus is closed."""
        while True:
            update = await self._queue.get()
            if update is None:
                return
            yield update

    # -- Zenoh threads

    def _hand(self, update: BusUpdate) -> None:
        loop = self._loop
        if loop is None or self._closed:
            return
        try:
            loop.call_soon_threadsafe(self._enqueue, update)
        except RuntimeError:  # the loop is closed: we are shutting down
            pass

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            if sample.kind != zenoh.SampleKind.PUT:
                return
            self._hand(decode_sample(self.keys, key, sample.payload.to_bytes()))
        except Exception:
            log.exception("monitor sample callback failed")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            key = str(sample.key_expr)
            where = self.keys.classify_alive(key)
            if where is None:
                self._hand(RejectedUpdate(key, "not a liveliness key of the key space"))
                return
            self._hand(LivelinessUpdate(key, where[0], where[1],
                                        sample.kind == zenoh.SampleKind.PUT))
        except Exception:
            log.exception("monitor liveliness callback failed")

    # -- loop thread

    def _enqueue(self, update: BusUpdate) -> None:
        if self._closed:
            return
        if isinstance(update, RejectedUpdate):
            self.stats.rejected += 1
            log.debug("rejected payload on %s: %s", update.key, update.reason)
        elif isinstance(update, MessageUpdate):
            self.stats.received += 1
            if update.topic == "snapshot":
                self.stats.snapshots += 1
        elif isinstance(update, LivelinessUpdate) and update.role == "planner":
            came_back = update.alive and self._planner_alive is False
            self._planner_alive = update.alive
            if came_back:
                log.info("planner of %s is back: asking the snapshot again", self.cfg.mission)
                try:
                    self.request_snapshot()
                except (BusClosedError, zenoh.ZError) as error:
                    log.warning("cannot ask the snapshot again: %s", error)
        if self._queue.qsize() >= self.queue_size:
            self.stats.dropped += 1
            if self.stats.dropped == 1:
                log.warning("monitor is falling behind: dropping updates")
            return
        self._queue.put_nowait(update)


async def discover_missions(connect: Sequence[str], *, timeout_s: float = 3.0,
                            multicast_scouting: bool = False,
                            credentials: Credentials | None = None,
                            tls: BusTls | None = None) -> list[str]:
    """The missions whose planner is alive behind ``connect`` (liveliness query).

    Raises :class:`BusConnectError` if nothing listens there (:class:`BusAuthError` if
    it does not let these credentials in).
    """
    cfg = BusConfig(mission="discovery", mode="client", connect=tuple(connect),
                    multicast_scouting=multicast_scouting, connect_timeout_s=timeout_s,
                    credentials=credentials, tls=tls)
    session = await open_session(cfg)
    try:
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()
        found: set[str] = set()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                mission = KeySpace.mission_of_planner(str(reply.ok.key_expr))
                if mission:
                    found.add(mission)

        def on_done() -> None:
            try:
                loop.call_soon_threadsafe(lambda: done.done() or done.set_result(None))
            except RuntimeError:
                pass

        session.liveliness().get(KeySpace.PLANNERS,
                                 zenoh.handlers.Callback(on_reply, on_done), timeout=timeout_s)
        await asyncio.wait_for(done, timeout_s + 1.0)
        return sorted(found)
    finally:
        session.close()


CONTROL_ACTIONS = ("pause", "resume", "abort", "recall")


async def _planner_alive(session: zenoh.Session, keys: KeySpace, timeout_s: float) -> bool:
    """Whether the mission's planner token answers a liveliness query (off the loop)."""

    def ask() -> bool:
        replies = session.liveliness().get(keys.alive_planner, timeout=timeout_s)
        return any(r.ok is not None for r in replies)

    try:
        return await asyncio.to_thread(ask)
    except zenoh.ZError:
        return False


async def send_control(cfg: BusConfig, action: str, vehicle: str | None = None, *,
                       who: str = "", timeout_s: float = 5.0) -> dict[str, Any]:
    """Ask the planner of ``cfg.mission`` to ``action`` (a control query) from a session of
    its own; returns its acknowledgement ``{"accepted", "action", "vehicle", "reason"}``.

    ``who`` defaults to ``cfg.credentials.user``. Raises :class:`BusAuthError` if the
    endpoint does not let these credentials in, :class:`BusConnectError` if nothing
    listens, :class:`BusRefusedError` if the planner is alive but the request got no
    answer (access control dropped it: not an operator), :class:`BusError` if no
    planner of that mission answers within ``timeout_s``.
    """
    session = await open_session(cfg)
    try:
        return await control_request(session, cfg, action, vehicle, who=who,
                                     timeout_s=timeout_s)
    finally:
        session.close()


async def _ask(session: zenoh.Session, key: str, payload: str | None,
               timeout_s: float) -> Any:
    """One query on ``key``: the first reply's JSON (a dict, else an ``unreadable`` marker),
    or None when no reply came (nobody serves it, or access control dropped it)."""
    loop = asyncio.get_running_loop()
    done: asyncio.Future[dict[str, Any] | None] = loop.create_future()

    def settle(value: dict[str, Any] | None) -> None:
        try:
            loop.call_soon_threadsafe(lambda: done.done() or done.set_result(value))
        except RuntimeError:
            pass

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            try:
                answer = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                answer = None
            settle(answer if isinstance(answer, dict) else {"unreadable": True})

    if payload is None:
        session.get(key, zenoh.handlers.Callback(on_reply, lambda: settle(None)),
                    timeout=timeout_s)
    else:
        session.get(key, zenoh.handlers.Callback(on_reply, lambda: settle(None)),
                    payload=payload, timeout=timeout_s)
    return await asyncio.wait_for(done, timeout_s + 1.0)


async def control_request(session: zenoh.Session, cfg: BusConfig, action: str,
                          vehicle: str | None = None, *, who: str = "",
                          timeout_s: float = 5.0,
                          planner_seen: bool | None = None) -> dict[str, Any]:
    """:func:`send_control` on an open ``session`` of ``cfg`` (a monitor's): the same
    request, the same acknowledgement, the same errors. ``planner_seen``: what the
    session's own liveliness subscriber last saw of the planner's token (a monitor's),
    taken before a liveliness query when the request gets no answer."""
    if not who and cfg.credentials is not None:
        who = cfg.credentials.user
    body = json.dumps({"action": action, "vehicle": vehicle, "who": who})
    ack = await _ask(session, cfg.keys.control, body, timeout_s)
    if ack is not None and ack.get("unreadable"):
        return {"accepted": False, "reason": "unreadable acknowledgement"}
    if ack is None:
        # a query access control drops gets no reply, like one nobody serves: the
        # planner's token (which viewers may see) tells the two apart
        as_user = f" for user {cfg.credentials.user!r}" if cfg.credentials else ""
        if planner_seen or await _planner_alive(session, cfg.keys, min(timeout_s, 2.0)):
            if cfg.credentials is None:  # an open bus: no access control to blame
                raise BusError(f"the planner of mission {cfg.mission} is alive but did "
                               "not answer the control request (it does not take control "
                               "yet?)")
            raise BusRefusedError(
                f"refused: no permission{as_user} to control mission {cfg.mission}: its "
                "planner is alive but the control request got no answer (a viewer's "
                "credentials? or the planner does not take control yet)")
        raise BusError(f"no planner of mission {cfg.mission} answered the control request "
                       f"(none is running there, or no permission{as_user})")
    return ack


async def may_control(session: zenoh.Session, keys: KeySpace, timeout_s: float = 2.0) -> bool:
    """Whether this session may control the mission: the planner's control check
    (``hazfleet/M/control/check``) answers an operator, or anyone on an open bus, and
    access control drops a viewer's query. Nothing reaches the mission or its journal.
    False too when no planner (or one that takes no control) answers."""
    answer = await _ask(session, keys.control_check, None, timeout_s)
    return answer is not None and answer.get("control") is True
