"""``hazfleet monitor``: a terminal dashboard of a running mission, over the Zenoh bus.

Three layers:

- :class:`MonitorState`: pure state (no I/O, no clock), the one reducer
  :class:`planner.bus.state.MissionState` (the planner's snapshot and the web
  map use it too): ``apply`` takes the updates of :class:`planner.bus.monitor_side.MonitorBus`
  and keeps the latest round, belief, routes, vehicle states, the last events and
  who is alive, by each message's ``seq`` and ``run``.
- :func:`render`: the state as a rich renderable (50 sites fit in a compact
  multi-column table), with a character map of the area once the planner has
  published it: :func:`site_cells` places the sites with the area's one projection
  (:class:`hazmodel.projection.AreaProjection`, as the web map and the figures do).
- :func:`run_monitor`: the asyncio app: a rich ``Live`` view until cancelled,
  or ``once`` to print one snapshot and return 0 (1 if no planner answered).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely
from rich import box
from rich.console import Console, Group, RenderableType
from rich.panel import Panel
from rich.table import Table
from rich.text import Text
from shapely.geometry import Polygon

from planner.bus.config import BusConfig
from planner.bus.errors import BusAuthError, BusConnectError
from planner.bus.messages import (
    BeliefMessage,
    EventMessage,
    PlanSummary,
    RoundMessage,
    RouteMessage,
    WorldEstimates,
)
from planner.bus.monitor_side import MonitorBus, SnapshotDone
from planner.bus.state import MissionState

log = logging.getLogger(__name__)

__all__ = ["MonitorState", "render", "run_monitor", "site_cells", "area_map", "estimates_text"]


@dataclass
class MonitorState(MissionState):
    """What the terminal monitor knows about one mission: the shared reducer's state
    (:class:`planner.bus.state.MissionState`, mutate only through ``apply``) plus
    the connection line the dashboard shows."""

    connection: str = ""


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
    if r is not None and r.estimates is not None and r.estimates.parameters:
        lines.append(estimates_text(r.estimates))
    if state.connection:
        lines.append(Text(state.connection, style="yellow"))
    return Group(*lines)


def estimates_text(estimates: WorldEstimates) -> Text:
    """A learning strategy's estimates of the world, one short line: ``estimates after
    round 3: growth_rate_max 0.12±0.01 (configured 0.1), ...``."""
    text = Text(f"estimates after round {estimates.round}: ", style="dim")
    for i, p in enumerate(estimates.parameters):
        if i:
            text.append(", ", style="dim")
        text.append(f"{p.name} ")
        text.append(f"{p.mean:.3g}±{p.std:.2g}", style="bold")
        text.append(f" ({p.prior:.3g})", style="dim")
    return text


def _num(x: float) -> str:
    return f"{x:.1f}" if abs(x) >= 10 else f"{x:.2f}"


def _sites_table(belief: BeliefMessage | None, width: int,
                 names: dict[int, str] | None = None) -> RenderableType:
    if belief is None or not belief.sites:
        return Text("no belief yet", style="dim")
    names = names or {}
    named = any(names.values())
    groups = max(1, min(8, (width - 4) // (30 if named else 18)))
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
            label = f"{site.id} {names[site.id][:12]}" if names.get(site.id) else f"{site.id}"
            cells += [Text(label, style=style), Text(_num(site.mu), style=style),
                      Text(_num(site.sigma), style="dim")]
        table.add_row(*cells)
    return table


def _bar(progress: float, width: int = 8) -> str:
    filled = round(max(0.0, min(1.0, progress)) * width)
    return "#" * filled + "." * (width - filled)


def _route_text(route: RouteMessage | None, current: RoundMessage | None,
                names: dict[int, str] | None = None) -> str:
    if route is None:
        return "-"
    names = names or {}
    sep = ", " if any(names.get(s) for s in route.sites) else " "
    stops = sep.join(names.get(s) or str(s) for s in route.sites) or "home"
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
    labels = state.site_names()
    for name in names:
        v = state.vehicles.get(name)
        link = state.links.get(name)
        link_text = {True: Text("up", style="green"), False: Text("lost", style="red"),
                     None: Text("-", style="dim")}[link]
        if v is None:
            table.add_row(name, link_text, "-", "", "", "",
                          _route_text(state.routes.get(name), state.round, labels))
            continue
        label = Text(name, style="bold")
        label.append(f" #{v.sysid}", style="dim")
        progress = f"{_bar(v.progress)} {v.reached}/{v.total}" if v.total else _bar(v.progress)
        battery = "-" if v.battery is None else f"{v.battery:.0f}%"
        battery += f" {v.pack}" if v.pack else ""
        table.add_row(label, link_text, Text(v.status, style=_STATUS_STYLE.get(v.status, "")),
                      v.task, progress, battery,
                      _route_text(state.routes.get(name), state.round, labels))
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


#: the terminal's character map: its width, and the terminal width from which it goes
#: beside the sites' table
MAP_COLS = 36
MAP_BESIDE_WIDTH = 110


def site_cells(state: MissionState, cols: int, rows: int) -> dict[int, tuple[int, int]]:
    """Each site's (column, row) on a ``cols`` x ``rows`` character map, row 0 on top:
    :meth:`hazmodel.projection.AreaProjection.to_grid` of the area's one projection
    (empty until the planner published the area)."""
    projection = state.projection()
    positions = state.site_positions_km()
    if projection is None or not positions:
        return {}
    ids = list(positions)
    cells = projection.to_grid([positions[i] for i in ids], cols, rows)
    return {i: (int(c), int(r)) for i, (c, r) in zip(ids, cells)}


def zone_cells(state: MissionState, cols: int, rows: int) -> list[tuple[int, int]]:
    """The (column, row) cells of the character map whose centre lies in a no-go zone."""
    projection = state.projection()
    if projection is None or state.area is None or not state.area.zones:
        return []
    x_min, x_max, y_min, y_max = projection.extent_km
    xs = x_min + (np.arange(cols) + 0.5) * (x_max - x_min) / cols
    ys = y_max - (np.arange(rows) + 0.5) * (y_max - y_min) / rows
    gx, gy = np.meshgrid(xs, ys)
    inside = np.zeros(gx.shape, dtype=bool)
    for zone in state.area.zones:
        inside |= shapely.contains_xy(Polygon(zone.outline), gx, gy)
    return [(int(c), int(r)) for r, c in zip(*np.nonzero(inside))]


def _hazard_style(mu: float, scale: float) -> str:
    level = mu / scale if scale > 0 else 0.0
    return "red" if level > 2 / 3 else "yellow" if level > 1 / 3 else "green"


def area_map(state: MissionState, cols: int = 40, rows: int = 20) -> RenderableType:
    """The area as characters: ``o`` a site coloured by believed hazard (green, yellow,
    red of the largest mean seen), ``x`` a resolved one, ``H`` home, ``A``/``G`` a UAV or
    UGV; placed by :func:`site_cells` (the web map's and the figures' projection)."""
    projection = state.projection()
    if projection is None:
        return Text("no area yet", style="dim")
    grid: list[list[tuple[str, str]]] = [[(" ", "")] * cols for _ in range(rows)]
    for c, r in zone_cells(state, cols, rows):
        grid[r][c] = ("#", "red")
    beliefs = {s.id: s for s in state.belief.sites} if state.belief is not None else {}
    for site, (c, r) in site_cells(state, cols, rows).items():
        b = beliefs.get(site)
        if b is None:
            grid[r][c] = ("o", "dim")
        elif b.resolved:
            grid[r][c] = ("x", "dim")
        elif grid[r][c][0] != "o" or grid[r][c][1] != "red":  # the worst site of a cell shows
            grid[r][c] = ("o", _hazard_style(b.mu, state.mu_scale))
    hc, hr = (int(v) for v in projection.to_grid((0.0, 0.0), cols, rows))
    grid[hr][hc] = ("H", "bold")
    for name, v in sorted(state.vehicles.items()):
        xy = state.vehicle_position_km(name)
        if xy is not None:
            vc, vr = (int(v_) for v_ in projection.to_grid(xy, cols, rows))
            grid[vr][vc] = ("A" if v.kind == "uav" else "G",
                            "bold cyan" if v.kind == "uav" else "bold magenta")
    text = Text()
    hw = state.area.half_width_km if state.area is not None else 0.0
    text.append(f"area {2 * hw:g} x {2 * hw:g} km, north up\n", style="dim")
    text.append("o site (hazard: ", style="dim")
    for word, style in (("low", "green"), ("mid", "yellow"), ("high", "red")):
        text.append(word + (" " if word != "high" else ""), style=style)
    text.append(") x resolved\nH home  A UAV  G UGV" + ("  # no-go zone" if state.area.zones
                                                       else "") + "\n", style="dim")
    text.append("+" + "-" * cols + "+\n", style="dim")
    for row in grid:
        text.append("|", style="dim")
        for ch, style in row:
            text.append(ch, style=style)
        text.append("|\n", style="dim")
    text.append("+" + "-" * cols + "+", style="dim")
    return text


def render(state: MonitorState, *, width: int = 100, events: int = 10) -> RenderableType:
    """The dashboard of ``state`` for a terminal ``width`` columns wide (with the area's
    character map once it is known)."""
    sites: RenderableType = _sites_table(state.belief, width, state.site_names())
    if state.area is not None:
        # beside the sites' table when there is room, else above it; a character is
        # about twice as tall as wide, so the square area takes half as many rows
        if width >= MAP_BESIDE_WIDTH:
            cols = MAP_COLS
            grid = Table.grid(padding=(0, 2))
            grid.add_column(width=cols + 2)
            grid.add_column()
            grid.add_row(area_map(state, cols, cols // 2),
                         _sites_table(state.belief, width - cols - 8, state.site_names()))
            sites = grid
        else:
            cols = max(10, min(MAP_COLS, width - 8))
            sites = Group(area_map(state, cols, cols // 2), Text(""), sites)
    return Panel(
        Group(_header(state), Text(""), sites, Text(""),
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
