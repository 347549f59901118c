"""The planner's side of the bus: :class:`PlannerBus` (publishers, liveliness tokens, the
snapshot and control queryables).

It keeps the mission's current state in a :class:`planner.bus.state.MissionState`
(the one reducer the monitors use too), behind a lock: Zenoh runs the queryables'
callbacks on its own threads.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import zenoh
from pydantic import ValidationError

from planner.bus.config import BusConfig, open_zenoh
from planner.bus.errors import BusClosedError, BusConfigError, BusMessageError
from planner.bus.messages import (
    SCHEMA_VERSION,
    AreaMessage,
    BeliefMessage,
    BusMessage,
    EventLevel,
    EventMessage,
    Phase,
    PlanSummary,
    RoundMessage,
    RouteMessage,
    RoutePhase,
    SiteBelief,
    SitePosition,
    SnapshotMessage,
    VehicleKind,
    VehicleMessage,
    VehicleStatus,
    WorldEstimates,
)
from planner.bus.state import MissionState

__all__ = ["PlannerBus"]

log = logging.getLogger("planner.bus")  # one logger name for the whole bus, as before the split


def _one_line(error: ValidationError, what: str) -> str:
    first = error.errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or what
    return f"{what}: {where}: {first.get('msg', 'invalid')}"


class PlannerBus:
    """The planner's side of the bus: publishers, liveliness tokens, the snapshot queryable.

    ``with PlannerBus(cfg) as bus:`` opens a Zenoh peer session (raises
    :class:`BusConnectError` if it cannot listen). Each ``publish_*`` method
    validates its content into the payload model (raising
    :class:`BusMessageError` if it does not fit), stores it in the in-memory
    snapshot, puts its JSON (``congestion_control=BLOCK``) and returns the
    message. Puts take microseconds on loopback, so the asyncio service may call
    these from its event loop; a stalled monitor can block one put for at most
    ``cfg.block_timeout_s`` before Zenoh drops that monitor's link. Methods are
    thread-safe.

    Puts are not delayed until a subscriber matches: a monitor declares its
    subscriber before it queries the snapshot, so a put it missed while its
    declaration was in flight is already in the snapshot it gets.

    ``now`` gives the ``time`` field of every message (wall clock by default;
    inject a simulated clock in SITL and tests). ``events_kept`` is how many
    recent events the snapshot carries.
    """

    def __init__(self, cfg: BusConfig, *, now: Callable[[], float] = time.time,
                 events_kept: int = 50) -> None:
        if cfg.mode != "peer":
            raise BusConfigError("the planner's bus must be a peer session (mode='peer')")
        if events_kept < 1:
            raise BusConfigError(f"events_kept must be >= 1 (got {events_kept})")
        self.cfg = cfg
        self.keys = cfg.keys
        self._now = now
        self._lock = threading.RLock()
        self._session: zenoh.Session | None = None
        self._closed = False
        self._run = ""
        self._seq = 0
        self._publishers: dict[str, zenoh.Publisher] = {}
        self._link_tokens: dict[str, zenoh.LivelinessToken] = {}
        self._links_seen: set[str] = set()
        self._planner_token: zenoh.LivelinessToken | None = None
        self._queryable: zenoh.Queryable | None = None
        self._control: zenoh.Queryable | None = None
        self._control_check: zenoh.Queryable | None = None
        # the mission's current state, by the reducer every monitor uses
        self._state = MissionState(cfg.mission, events_kept=events_kept)
        self.queries_answered = 0

    # -- lifecycle

    def open(self) -> PlannerBus:
        with self._lock:
            if self._closed:
                raise BusClosedError("this PlannerBus was closed; make a new one")
            if self._session is not None:
                return self
            session = open_zenoh(self.cfg)  # BusConnectError if it cannot listen
            self._session = session
            try:
                self._run = str(session.zid())
                self._planner_token = session.liveliness().declare_token(self.keys.alive_planner)
                self._queryable = session.declare_queryable(
                    self.keys.snapshot, self._on_query, complete=True)
            except BaseException:
                self.close()
                raise
        log.info("bus open: mission %s, %s, run %s", self.cfg.mission, self.cfg.describe(),
                 self._run)
        return self

    def close(self) -> None:
        """Undeclare every token, publisher and queryable and close the session (idempotent)."""
        with self._lock:
            self._closed = True
            session, self._session = self._session, None
            if session is None:
                return
            entities: list[Any] = [*self._link_tokens.values(), *self._publishers.values()]
            if self._planner_token is not None:
                entities.append(self._planner_token)
            if self._queryable is not None:
                entities.append(self._queryable)
            for queryable in (self._control, self._control_check):
                if queryable is not None:
                    entities.append(queryable)
            self._control = self._control_check = None
            self._link_tokens.clear()
            self._publishers.clear()
            self._planner_token = self._queryable = None
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as error:  # a broken entity must not keep the session open
                log.debug("undeclare failed: %s", error)
        session.close()
        log.info("bus closed: mission %s", self.cfg.mission)

    def __enter__(self) -> PlannerBus:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    @property
    def run(self) -> str:
        """This run's id (the session's Zenoh id), as in every message's ``run``."""
        return self._run

    @property
    def seq(self) -> int:
        """The ``seq`` of the last message published."""
        return self._seq

    # -- publishing

    def _session_or_raise(self) -> zenoh.Session:
        if self._session is None:
            raise BusClosedError("the planner bus is not open" if not self._closed
                                 else "the planner bus is closed")
        return self._session

    def _publisher(self, key: str) -> zenoh.Publisher:
        publisher = self._publishers.get(key)
        if publisher is None:
            publisher = self._session_or_raise().declare_publisher(
                key, encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[key] = publisher
        return publisher

    def _publish(self, key: str, model: type[BusMessage], fields: dict[str, Any]) -> Any:
        with self._lock:
            self._session_or_raise()
            seq = self._seq + 1
            try:
                message = model(schema=SCHEMA_VERSION, seq=seq, run=self._run,
                                time=float(self._now()), **fields)
            except ValidationError as error:
                raise BusMessageError(_one_line(error, key)) from None
            self._seq = seq
            self._state.apply(message)
            self._publisher(key).put(message.to_json())
        return message

    def publish_round(
        self, round_index: int, phase: Phase, *,
        started_at: float | None = None, phase_started_at: float | None = None,
        total_rounds: int | None = None,
        sensing: PlanSummary | Mapping[str, Any] | None = None,
        cleaning: PlanSummary | Mapping[str, Any] | None = None,
        estimates: WorldEstimates | Mapping[str, Any] | None = None,
    ) -> RoundMessage:
        """Publish ``hazfleet/M/round``.

        ``started_at`` defaults to the previous message's if the round is the
        same, else now; ``phase_started_at`` likewise per (round, phase). A
        plan summary left out is carried over from the previous message of the
        same round (so publishing the cleaning phase keeps the sensing plan);
        ``estimates`` (a learning strategy's, of the round they were made after) left
        out are carried over from the previous message of any round.
        """
        now = float(self._now())
        with self._lock:
            last = self._state.round
            same_round = last is not None and last.round == round_index
            same_phase = same_round and last.phase == phase
            fields = dict(
                round=round_index, phase=phase,
                started_at=started_at if started_at is not None
                else (last.started_at if same_round else now),
                phase_started_at=phase_started_at if phase_started_at is not None
                else (last.phase_started_at if same_phase else now),
                total_rounds=total_rounds if total_rounds is not None
                else (last.total_rounds if last is not None else None),
                sensing=sensing if sensing is not None
                else (last.sensing if same_round else None),
                cleaning=cleaning if cleaning is not None
                else (last.cleaning if same_round else None),
                estimates=estimates if estimates is not None
                else (last.estimates if last is not None else None),
            )
            return self._publish(self.keys.round, RoundMessage, fields)

    def publish_belief(
        self, round_index: int, mu: Sequence[float], sigma: Sequence[float],
        resolved: Sequence[bool], *, site_ids: Sequence[int] | None = None,
    ) -> BeliefMessage:
        """Publish ``hazfleet/M/belief`` from per-site arrays (numpy arrays are fine).

        Site ids default to the array index; ``remaining`` is computed (sum of
        mu over unresolved sites).
        """
        mu_list = [float(x) for x in mu]
        sigma_list = [float(x) for x in sigma]
        resolved_list = [bool(x) for x in resolved]
        ids = list(range(len(mu_list))) if site_ids is None else [int(i) for i in site_ids]
        if not len(mu_list) == len(sigma_list) == len(resolved_list) == len(ids):
            raise BusMessageError(
                f"{self.keys.belief}: mu, sigma, resolved and site_ids differ in length "
                f"({len(mu_list)}, {len(sigma_list)}, {len(resolved_list)}, {len(ids)})")
        try:
            sites = tuple(SiteBelief(id=i, mu=m, sigma=s, resolved=r)
                          for i, m, s, r in zip(ids, mu_list, sigma_list, resolved_list))
        except ValidationError as error:
            raise BusMessageError(_one_line(error, self.keys.belief)) from None
        remaining = math.fsum(s.mu for s in sites if not s.resolved)
        return self._publish(self.keys.belief, BeliefMessage,
                             dict(round=round_index, sites=sites, remaining=remaining))

    def publish_route(
        self, vehicle: str, round_index: int, phase: RoutePhase, sites: Sequence[int],
        distance_km: float, *, loads: Sequence[float] | None = None,
        path: Sequence[Sequence[float]] | None = None,
    ) -> RouteMessage:
        """Publish ``hazfleet/M/routes/<vehicle>``: the ordered site ids (depot excluded);
        ``path``: the route as flown around no-go zones (km, depot to depot)."""
        key = self._key(self.keys.route, vehicle)
        fields = dict(vehicle=vehicle, round=round_index, phase=phase,
                      sites=tuple(int(s) for s in sites), distance_km=float(distance_km),
                      loads=None if loads is None else tuple(float(x) for x in loads))
        if path is not None:
            fields["path"] = tuple((float(p[0]), float(p[1])) for p in path)
        return self._publish(key, RouteMessage, fields)

    def publish_vehicle(
        self, vehicle: str, *, sysid: int, kind: VehicleKind, status: VehicleStatus,
        flavor: str = "", task: str = "", round_index: int | None = None,
        progress: float | None = None, reached: int = 0, total: int = 0,
        lat: float | None = None, lon: float | None = None, battery: float | None = None,
        pack: str = "",
    ) -> VehicleMessage:
        """Publish ``hazfleet/M/vehicles/<vehicle>/state``.

        ``progress`` defaults to ``reached / total`` (0 when total is 0).
        """
        key = self._key(self.keys.vehicle_state, vehicle)
        if progress is None:
            progress = reached / total if total > 0 else 0.0
        fields = dict(vehicle=vehicle, sysid=sysid, kind=kind, flavor=flavor, status=status,
                      task=task, round=round_index, progress=float(progress), reached=reached,
                      total=total, lat=lat, lon=lon, battery=battery, pack=pack)
        return self._publish(key, VehicleMessage, fields)

    def publish_event(
        self, kind: str, message: str = "", *, level: EventLevel = "info",
        round_index: int | None = None, vehicle: str | None = None,
    ) -> EventMessage:
        """Publish on ``hazfleet/M/events``; ``round_index`` defaults to the current round."""
        with self._lock:
            if round_index is None and self._state.round is not None:
                round_index = self._state.round.round
            fields = dict(kind=kind, message=message, level=level, round=round_index,
                          vehicle=vehicle)
            return self._publish(self.keys.events, EventMessage, fields)

    def publish_area(
        self, half_width_km: float, positions_km: Sequence[Sequence[float]], *,
        home: tuple[float, float, float] | Mapping[str, float],
        site_ids: Sequence[int] | None = None, names: Sequence[str] | None = None,
        ground: Mapping[str, Any] | None = None,
    ) -> AreaMessage:
        """Publish ``hazfleet/M/area``: the sites' positions (km east, north of home, rows
        of ``positions_km``; ids default to the row index) and ``names``, home (lat, lon,
        alt), the area's half width and, on the team's ground, ``ground``: the
        ``boundary``, ``zones`` and ``rally`` fields of :class:`AreaMessage`. Call it once,
        before the first round."""
        rows = [(float(p[0]), float(p[1])) for p in positions_km]
        ids = list(range(len(rows))) if site_ids is None else [int(i) for i in site_ids]
        if len(ids) != len(rows):
            raise BusMessageError(f"{self.keys.area}: {len(ids)} site ids for {len(rows)} "
                                  "positions")
        if not isinstance(home, Mapping):
            lat, lon, alt = home
            home = {"lat": lat, "lon": lon, "alt": alt}
        labels = list(names) if names is not None else [""] * len(rows)
        try:
            sites = tuple(SitePosition(id=i, x_km=x, y_km=y, name=n)
                          for i, (x, y), n in zip(ids, rows, labels, strict=True))
        except (ValidationError, ValueError) as error:
            raise BusMessageError(_one_line(error, self.keys.area)
                                  if isinstance(error, ValidationError)
                                  else f"{self.keys.area}: {error}") from None
        return self._publish(self.keys.area, AreaMessage,
                             dict(half_width_km=float(half_width_km), home=dict(home),
                                  sites=sites, **(ground or {})))

    def _key(self, make: Callable[[str], str], vehicle: str) -> str:
        try:
            return make(vehicle)
        except BusConfigError as error:
            raise BusMessageError(str(error)) from None

    # -- liveliness

    def link_alive(self, vehicle: str) -> None:
        """Declare ``hazfleet/M/alive/links/<vehicle>`` (no-op if already declared)."""
        key = self._key(self.keys.alive_link, vehicle)
        with self._lock:
            if vehicle not in self._link_tokens:
                self._link_tokens[vehicle] = \
                    self._session_or_raise().liveliness().declare_token(key)
                self._links_seen.add(vehicle)

    def link_lost(self, vehicle: str) -> None:
        """Undeclare the vehicle's link token (no-op if it has none)."""
        with self._lock:
            token = self._link_tokens.pop(vehicle, None)
        if token is not None:
            token.undeclare()

    @property
    def links(self) -> dict[str, bool]:
        """Every vehicle whose link was declared: whether its token is declared now."""
        with self._lock:
            return {v: v in self._link_tokens for v in sorted(self._links_seen)}

    # -- snapshot

    def snapshot(self) -> SnapshotMessage:
        """The current state as the snapshot queryable replies it."""
        with self._lock:
            return self._state.snapshot(run=self._run, now=float(self._now()),
                                        links=self.links, seq=self._seq)

    @property
    def state(self) -> MissionState:
        """The mission's state as published so far (read it under no lock only from the
        thread that publishes)."""
        return self._state

    # -- operator control

    def serve_control(self, handler: Callable[[str, str | None, str], str | None], *,
                      on_malformed: Callable[[str], None] | None = None) -> None:
        """Answer control queries: ``handler(action, vehicle, who)`` returns None to accept
        (it must only queue the command: it runs on a Zenoh thread) or a refusal reason.
        A payload that is not a control request is refused here and reported to
        ``on_malformed(reason)`` (to journal it). The reply is ``{"accepted": bool,
        "action", "vehicle", "reason"}``. Texts from the request are cut to printable
        characters (``action`` 32, ``vehicle`` and ``who`` 64).

        Who may ask is access control's business (:func:`access_control`): with users
        configured only operators' queries reach this handler; ``who`` is what the
        operator's client says (its Zenoh user name by default).

        Beside it, ``hazfleet/M/control/check`` answers ``{"control": true}`` to whoever
        access control lets ask (an operator; anyone on an open bus) and nothing else: a
        monitor learns there whether to offer controls, without a request that the
        mission would journal."""
        keys = self.keys

        def text(value: object, limit: int) -> str:
            return "".join(c for c in str(value) if c.isprintable())[:limit]

        def on_query(query: zenoh.Query) -> None:
            with query:
                reason: str | None
                action, vehicle = "", None
                try:
                    raw = query.payload.to_bytes() if query.payload is not None else b""
                    body = json.loads(raw or b"{}")
                    if not isinstance(body, dict):
                        raise ValueError("not a JSON object")
                    action = text(body.get("action", ""), 32)
                    raw_vehicle = body.get("vehicle")
                    vehicle = None if raw_vehicle in (None, "") else text(raw_vehicle, 64)
                    reason = handler(action, vehicle, text(body.get("who", ""), 64))
                except ValueError as error:  # UnicodeDecodeError is one
                    reason = f"not a control request: {text(error, 200)}"
                    if on_malformed is not None:
                        try:
                            on_malformed(reason)
                        except Exception:
                            log.exception("control on_malformed failed")
                except Exception as error:  # the handler's own failure is a refusal
                    log.exception("control handler failed")
                    reason = f"planner error: {error}"
                reply = {"accepted": reason is None, "action": action, "vehicle": vehicle,
                         "reason": reason or ""}
                try:
                    query.reply(keys.control, json.dumps(reply),
                                encoding=zenoh.Encoding.APPLICATION_JSON)
                except Exception:
                    log.exception("control reply failed")

        def on_check(query: zenoh.Query) -> None:
            with query:
                try:
                    query.reply(keys.control_check, json.dumps({"control": True}),
                                encoding=zenoh.Encoding.APPLICATION_JSON)
                except Exception:
                    log.exception("control check reply failed")

        with self._lock:
            session = self._session_or_raise()
            self._control = session.declare_queryable(keys.control, on_query, complete=True)
            self._control_check = session.declare_queryable(keys.control_check, on_check,
                                                            complete=True)

    def _on_query(self, query: zenoh.Query) -> None:
        # on a Zenoh thread: build under the lock, serialize and reply outside it
        with query:
            try:
                payload = self.snapshot().to_json()
                query.reply(self.keys.snapshot, payload,
                            encoding=zenoh.Encoding.APPLICATION_JSON)
                self.queries_answered += 1
            except Exception:
                log.exception("snapshot query failed")
