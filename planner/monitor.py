"""``hazfleet monitor``: a terminal dashboard of a running mission, over the Zenoh bus.

Three layers:

- :class:`MonitorState`: pure state (no I/O, no clock). :meth:`MonitorState.apply`
  takes the updates of :class:`planner.bus.MonitorBus` and keeps the latest
  round, belief, routes, vehicle states, the last events and who is alive. It
  uses each message's ``seq`` so a snapshot older than a live update it crossed
  on the way changes nothing, and each message's ``run`` so a restarted
  planner's state replaces the old one.
- :func:`render`: the state as a rich renderable (50 sites fit in a compact
  multi-column table).
- :func:`run_monitor`: the asyncio app: a rich ``Live`` view until cancelled,
  or ``once`` to print one snapshot and return 0 (1 if no planner answered).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from rich import box
from rich.console import Console, Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from planner.bus import (
    BusAuthError,
    BusConfig,
    BusConnectError,
    BusUpdate,
    LivelinessUpdate,
    MessageUpdate,
    MonitorBus,
    RejectedUpdate,
    SnapshotDone,
)
from planner.bus_messages import (
    BeliefMessage,
    BusMessage,
    EventMessage,
    PlanSummary,
    RoundMessage,
    RouteMessage,
    SnapshotMessage,
    VehicleMessage,
)

log = logging.getLogger(__name__)

EVENTS_KEPT = 20


@dataclass
class MonitorState:
    """What a monitor knows about one mission; mutate only through :meth:`apply`."""

    mission: str
    events_kept: int = EVENTS_KEPT
    run: str | None = None
    round: RoundMessage | None = None
    belief: BeliefMessage | None = None
    routes: dict[str, RouteMessage] = field(default_factory=dict)
    vehicles: dict[str, VehicleMessage] = field(default_factory=dict)
    events: list[EventMessage] = field(default_factory=list)
    planner_alive: bool | None = None
    links: dict[str, bool] = field(default_factory=dict)
    monitors: set[str] = field(default_factory=set)
    snapshot_received: bool = False
    snapshot_done: bool = False
    received: int = 0
    rejected: int = 0
    stale: int = 0
    last_rejection: str | None = None
    connection: str = ""
    _seqs: dict[str, int] = field(default_factory=dict, repr=False)

    # -- applying updates

    def apply(self, update: BusUpdate) -> bool:
        """Apply one bus update; return whether anything shown changed."""
        if isinstance(update, MessageUpdate):
            self.received += 1
            return self._apply_message(update.message)
        if isinstance(update, LivelinessUpdate):
            return self._apply_alive(update)
        if isinstance(update, RejectedUpdate):
            self.rejected += 1
            self.last_rejection = f"{update.key}: {update.reason}"
            return True
        if isinstance(update, SnapshotDone):
            self.snapshot_done = True
            return False
        raise TypeError(f"not a bus update: {update!r}")

    def _reset_content(self) -> None:
        self.round = self.belief = None
        self.routes.clear()
        self.vehicles.clear()
        self.events.clear()
        self._seqs.clear()

    def _newer(self, slot: str, message: BusMessage) -> bool:
        if message.seq <= self._seqs.get(slot, -1):
            self.stale += 1
            return False
        self._seqs[slot] = message.seq
        return True

    def _apply_message(self, message: BusMessage) -> bool:
        if message.run != self.run:
            if self.run is not None:
                log.info("planner run changed (%s -> %s): state reset", self.run, message.run)
                self._reset_content()
            self.run = message.run
        if isinstance(message, SnapshotMessage):
            return self._apply_snapshot(message)
        if isinstance(message, RoundMessage):
            if self._newer("round", message):
                self.round = message
                return True
        elif isinstance(message, BeliefMessage):
            if self._newer("belief", message):
                self.belief = message
                return True
        elif isinstance(message, RouteMessage):
            if self._newer(f"route/{message.vehicle}", message):
                self.routes[message.vehicle] = message
                return True
        elif isinstance(message, VehicleMessage):
            if self._newer(f"vehicle/{message.vehicle}", message):
                self.vehicles[message.vehicle] = message
                return True
        elif isinstance(message, EventMessage):
            return self._add_event(message)
        return False

    def _add_event(self, event: EventMessage) -> bool:
        if any(e.seq == event.seq for e in self.events):
            self.stale += 1
            return False
        self.events.append(event)
        self.events.sort(key=lambda e: e.seq)
        del self.events[:-self.events_kept]
        return True

    def _apply_snapshot(self, snap: SnapshotMessage) -> bool:
        self.snapshot_received = True
        if self.planner_alive is None:
            self.planner_alive = True
        for vehicle, alive in snap.links.items():  # liveliness updates take precedence
            self.links.setdefault(vehicle, alive)
        parts: list[BusMessage] = [*snap.routes.values(), *snap.vehicles.values(), *snap.events]
        if snap.round is not None:
            parts.append(snap.round)
        if snap.belief is not None:
            parts.append(snap.belief)
        for part in parts:
            self._apply_message(part)
        return True

    def _apply_alive(self, update: LivelinessUpdate) -> bool:
        if update.role == "planner":
            self.planner_alive = update.alive
            if not update.alive:  # its link tokens went with it
                for vehicle in self.links:
                    self.links[vehicle] = False
        elif update.role == "link":
            self.links[update.name] = update.alive
        elif update.alive:
            self.monitors.add(update.name)
        else:
            self.monitors.discard(update.name)
        return True

    # -- derived

    @property
    def remaining(self) -> float | None:
        return None if self.belief is None else self.belief.remaining


# ----------------------------------------------------------------------------- rendering

_STATUS_STYLE = {
    "idle": "dim", "uploading": "cyan", "arming": "cyan", "active": "green",
    "returning": "yellow", "lost": "bold red", "done": "blue",
}
_LEVEL_STYLE = {"debug": "dim", "info": "", "warning": "yellow", "error": "bold red"}


def _clock(t: float) -> str:
    """A planner time: HH:MM:SS (UTC) for wall-clock epochs, else seconds."""
    if t > 1e8:
        seconds = int(t) % 86400
        return f"{seconds // 3600:02d}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"
    return f"{t:.1f}s"


def _plan_text(name: str, plan: PlanSummary | None) -> Text:
    if plan is None:
        return Text(f"{name}: -", style="dim")
    text = Text(f"{name}: ")
    text.append("feasible" if plan.feasible else "INFEASIBLE",
                style="green" if plan.feasible else "bold red")
    if plan.objective is not None:
        text.append(f", objective {plan.objective:.3g}")
    if plan.vehicles:
        text.append(f", {', '.join(plan.vehicles)}")
    if plan.solve_seconds is not None:
        text.append(f", solved in {plan.solve_seconds:.2f} s")
    return text


def _header(state: MonitorState) -> RenderableType:
    dot = ("  ·  ", "dim")
    planner = {True: ("alive", "green"), False: ("GONE", "bold red"),
               None: ("unknown", "dim")}[state.planner_alive]
    line1 = Text.assemble(("mission ", "dim"), (state.mission, "bold"), dot,
                          ("planner ", "dim"), planner)
    if state.run:
        line1.append(f" (run {state.run[:8]})", style="dim")
    r = state.round
    line1.append_text(Text.assemble(dot))
    if r is None:
        line1.append("round -", style="dim")
    else:
        total = f"/{r.total_rounds}" if r.total_rounds else ""
        line1.append_text(Text.assemble(("round ", "dim"), (f"{r.round}{total}", "bold"), dot,
                                        (r.phase, "bold cyan"), (" since ", "dim"),
                                        _clock(r.phase_started_at)))
    remaining = state.remaining
    line2 = Text.assemble(("remaining belief ", "dim"),
                          ("-" if remaining is None else f"{remaining:.2f}", "bold"))
    if state.belief is not None:
        sites = state.belief.sites
        line2.append_text(Text.assemble(
            dot, (f"{sum(s.resolved for s in sites)}/{len(sites)} sites resolved", "dim")))
    line2.append_text(Text.assemble(
        dot, (f"links {sum(state.links.values())}/{len(state.links)} up", "dim"),
        dot, (f"monitors {len(state.monitors)}", "dim"),
        dot, (f"bad payloads {state.rejected}", "yellow" if state.rejected else "dim")))
    lines: list[RenderableType] = [line1, line2]
    if r is not None and (r.sensing or r.cleaning):
        lines.append(_plan_text("sensing", r.sensing))
        lines.append(_plan_text("cleaning", r.cleaning))
    if state.connection:
        lines.append(Text(state.connection, style="yellow"))
    return Group(*lines)


def _num(x: float) -> str:
    return f"{x:.1f}" if abs(x) >= 10 else f"{x:.2f}"


def _sites_table(belief: BeliefMessage | None, width: int) -> RenderableType:
    if belief is None or not belief.sites:
        return Text("no belief yet", style="dim")
    groups = max(1, min(8, (width - 4) // 18))
    rows = -(-len(belief.sites) // groups)
    groups = -(-len(belief.sites) // rows)
    table = Table(box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False, show_edge=False,
                  title=f"belief after round {belief.round}: mean (mu) and sd per site, "
                  "cleared sites struck out", title_justify="left")
    for _ in range(groups):
        table.add_column("#", justify="right", style="bold")
        table.add_column("mu", justify="right")
        table.add_column("sd", justify="right", style="dim")
    for row in range(rows):
        cells: list[RenderableType] = []
        for g in range(groups):
            index = g * rows + row
            if index >= len(belief.sites):
                cells += ["", "", ""]
                continue
            site = belief.sites[index]
            style = "dim strike" if site.resolved else ""
            cells += [Text(f"{site.id}", style=style), Text(_num(site.mu), style=style),
                      Text(_num(site.sigma), style="dim")]
        table.add_row(*cells)
    return table


def _bar(progress: float, width: int = 8) -> str:
    filled = round(max(0.0, min(1.0, progress)) * width)
    return "#" * filled + "." * (width - filled)


def _route_text(route: RouteMessage | None, current: RoundMessage | None) -> str:
    if route is None:
        return "-"
    stops = " ".join(str(s) for s in route.sites) or "home"
    old = "" if current is not None and current.round == route.round else f"r{route.round} "
    return f"{old}{stops} ({route.distance_km:.1f} km)"


def _vehicles_table(state: MonitorState) -> RenderableType:
    names = sorted(set(state.vehicles) | set(state.routes) | set(state.links))
    if not names:
        return Text("no vehicles yet", style="dim")
    table = Table(box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False, show_edge=False,
                  title="vehicles", title_justify="left")
    for name in ("vehicle", "link", "status", "task", "progress", "batt", "route (sites)"):
        table.add_column(name, overflow="fold" if name in ("task", "route (sites)") else "ellipsis")
    for name in names:
        v = state.vehicles.get(name)
        link = state.links.get(name)
        link_text = {True: Text("up", style="green"), False: Text("lost", style="red"),
                     None: Text("-", style="dim")}[link]
        if v is None:
            table.add_row(name, link_text, "-", "", "", "",
                          _route_text(state.routes.get(name), state.round))
            continue
        label = Text(name, style="bold")
        label.append(f" #{v.sysid}", style="dim")
        progress = f"{_bar(v.progress)} {v.reached}/{v.total}" if v.total else _bar(v.progress)
        battery = "-" if v.battery is None else f"{v.battery:.0f}%"
        table.add_row(label, link_text, Text(v.status, style=_STATUS_STYLE.get(v.status, "")),
                      v.task, progress, battery, _route_text(state.routes.get(name), state.round))
    return table


def _events_table(events: list[EventMessage], limit: int) -> RenderableType:
    if not events:
        return Text("no events yet", style="dim")
    table = Table(box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False, show_edge=False,
                  title="recent events", title_justify="left")
    for name in ("time", "round", "kind", "vehicle", "message"):
        table.add_column(name, overflow="fold" if name == "message" else "ellipsis")
    for e in events[-limit:]:
        style = _LEVEL_STYLE.get(e.level, "")
        table.add_row(_clock(e.time), "-" if e.round is None else str(e.round),
                      Text(e.kind, style=style), e.vehicle or "", Text(e.message, style=style))
    return table


def render(state: MonitorState, *, width: int = 100, events: int = 10) -> RenderableType:
    """The dashboard of ``state`` for a terminal ``width`` columns wide."""
    return Panel(
        Group(_header(state), Text(""), _sites_table(state.belief, width), Text(""),
              _vehicles_table(state), Text(""), _events_table(state.events, events)),
        title="hazfleet monitor", title_align="left", box=box.ROUNDED, padding=(0, 1),
    )


# ----------------------------------------------------------------------------- the app


async def _snapshot_once(cfg: BusConfig, state: MonitorState, timeout_s: float) -> bool:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    async with MonitorBus(cfg, snapshot_timeout_s=timeout_s) as bus:
        try:
            async with asyncio.timeout_at(deadline):
                async for update in bus.updates():
                    state.apply(update)
                    if isinstance(update, SnapshotDone):
                        break
        except TimeoutError:
            pass
        # liveliness history (links, monitors) arrives with the join; let it land
        if state.snapshot_received:
            await asyncio.sleep(0.05)
            for update in bus.pending():
                state.apply(update)
    return state.snapshot_received


async def run_monitor(
    cfg: BusConfig, *, once: bool = False, timeout_s: float = 3.0,
    console: Console | None = None, refresh_s: float = 0.25,
    on_state: Callable[[MonitorState], None] | None = None,
) -> int:
    """Run the dashboard for ``cfg.mission``.

    ``once``: print one snapshot and return 0, or return 1 if no planner
    answered within ``timeout_s``. Otherwise show a live view until cancelled
    (Ctrl-C), retrying while no planner listens; returns 0.
    ``on_state`` (tests) is called after every applied update.
    """
    console = console or Console()
    state = MonitorState(cfg.mission)
    if once:
        cfg = _with_timeout(cfg, timeout_s)
        try:
            ok = await _snapshot_once(cfg, state, timeout_s)
        except BusAuthError as error:  # it listens but does not let us in: say so
            console.print(f"hazfleet monitor: {error}", style="red", highlight=False)
            return 1
        except BusConnectError as error:
            log.info("%s", error)
            ok = False
        if not ok:
            console.print(f"hazfleet monitor: no planner of mission {cfg.mission!r} answered at "
                          f"{', '.join(cfg.connect)} within {timeout_s:g} s", style="red",
                          highlight=False)
            return 1
        console.print(render(state, width=console.width))
        return 0

    from rich.live import Live

    with Live(render(state, width=console.width), console=console, auto_refresh=False,
              screen=False, transient=False) as live:
        dirty = asyncio.Event()

        async def refresher() -> None:
            while True:
                await dirty.wait()
                dirty.clear()
                live.update(render(state, width=console.width), refresh=True)
                await asyncio.sleep(refresh_s)

        refresh_task = asyncio.create_task(refresher())
        try:
            while True:
                try:
                    async with MonitorBus(cfg) as bus:
                        state.connection = ""
                        dirty.set()
                        async for update in bus.updates():
                            if state.apply(update) or isinstance(update, SnapshotDone):
                                dirty.set()
                            if on_state is not None:
                                on_state(state)
                except BusAuthError as error:
                    state.connection = f"{error} (retrying; Ctrl-C to quit)"
                    dirty.set()
                    await asyncio.sleep(1.0)
                except BusConnectError:
                    state.connection = (f"waiting for a planner at {', '.join(cfg.connect)} "
                                        "(Ctrl-C to quit)")
                    dirty.set()
                    await asyncio.sleep(1.0)
        finally:
            refresh_task.cancel()
            try:
                await refresh_task
            except asyncio.CancelledError:
                pass
    return 0  # pragma: no cover - the loop above ends by cancellation


def _with_timeout(cfg: BusConfig, timeout_s: float) -> BusConfig:
    from dataclasses import replace

    return replace(cfg, connect_timeout_s=timeout_s)
