"""Ground-station operations on vehicles over a :class:`~fleet_link.link.MavlinkLink`.

:class:`VehicleClient` offers the operations a ground station needs on one
vehicle: mission upload / download / clear / upload-and-verify, arm, AUTO
mode, mission start, return to launch, and telemetry (progress events,
position, battery: :class:`fleet_link.telemetry.Telemetry`). Each operation runs
one of fleet_link's pure protocol machines through
:func:`fleet_link.driver.run_machine`, on the link's injected clock.
(:class:`fleet_link.fleet_client.FleetClient` fans uploads out over many vehicles.)
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from fleet_link.commands import (
    CommandResult,
    MissionProgress,
    arm,
    return_to_launch,
    set_auto_mode,
    start_mission_commands,
)
from fleet_link.driver import run_machine
from fleet_link.errors import RouteError, VehicleNotFoundError
from fleet_link.firmware import Flavor, PX4Flavor, VehicleKind, flavor_for_autopilot
from fleet_link.link import MavlinkLink, Subscription
from fleet_link.mission.ground import MissionClear, MissionDownload
from fleet_link.mission.items import MissionItem, MissionResult, Timeouts, missions_equal
from fleet_link.mission.upload import MissionUpload
from fleet_link.readings import ReadingCollector
from fleet_link.registry import VehicleInfo, check_sysid
from fleet_link.routes import RouteMission
from fleet_link.status import StatusText, StatusTextAssembler
from fleet_link.telemetry import Battery, Position, Telemetry

__all__ = ["ClientConfig", "VerifyResult", "StartResult", "VehicleClient"]

log = logging.getLogger(__name__)

_DENIED = 14  # MAV_MISSION_DENIED: the vehicle is busy with another transfer


@dataclass(frozen=True)
class ClientConfig:
    """Timeouts and retry budgets of the client.

    ``mission`` are the mission protocol's timeouts (spec defaults);
    ``command_timeout``/``command_retries`` the COMMAND_LONG resend period and
    budget; ``heartbeat_timeout`` how long :meth:`VehicleClient.connect` waits;
    ``default_kind`` the kind assumed for a generic (type 0) autopilot;
    ``confirm_attempts`` how many downloads may confirm an upload whose final
    ACK was lost; ``confirm_busy_wait`` how long to wait before the next one
    when the vehicle answered DENIED (still busy with the transfer: ArduPilot
    gives up on an unfinished upload only after 8 s); ``status_grace`` how long
    a refused start waits for the vehicle's STATUSTEXT reason if none came
    with the refusal.
    """

    mission: Timeouts = field(default_factory=Timeouts)
    command_timeout: float = 1.0
    command_retries: int = 3
    heartbeat_timeout: float = 10.0
    default_kind: VehicleKind = VehicleKind.COPTER
    confirm_attempts: int = 4
    confirm_busy_wait: float = 3.0
    status_grace: float = 0.25


@dataclass(frozen=True)
class VerifyResult:
    """Upload followed by a download-and-compare."""

    ok: bool
    upload: MissionResult
    download: MissionResult | None
    error: str | None


@dataclass(frozen=True)
class StartResult:
    """Outcome of starting a mission: the commands run, in order, with their results.

    ``status_texts`` are the vehicle's STATUSTEXT lines of severity WARNING or
    worse heard while starting (e.g. PX4's "Arming denied: ..." or a range
    refusal); on a refusal ``error`` ends with them.
    """

    ok: bool
    steps: tuple[tuple[str, CommandResult], ...]
    error: str | None
    status_texts: tuple[StatusText, ...] = ()


class VehicleClient:
    """Operations on one vehicle over a shared link.

    ``flavor``/``kind`` default to what the vehicle's HEARTBEAT says (PX4
    behaviour for a generic autopilot such as MAVSDK's). Mission transfers on
    one vehicle are serialised by a lock (the protocol has one transfer at a
    time per vehicle). Telemetry is tracked from construction until
    :meth:`close`.
    """

    def __init__(
        self,
        link: MavlinkLink,
        sysid: int,
        *,
        compid: int = 1,
        flavor: Flavor | None = None,
        kind: VehicleKind | None = None,
        config: ClientConfig | None = None,
    ) -> None:
        self.link = link
        self.sysid = check_sysid(sysid)
        self.compid = compid
        self.config = config or ClientConfig()
        self._flavor = flavor
        self._kind = kind
        self._lock = asyncio.Lock()
        self.telemetry = Telemetry(self.sysid, compid)
        self._listeners: dict[int, Callable[[Any], None]] = {}
        self._next_listener = 0
        self._telemetry: Subscription | None = link.subscribe(sysid, self._on_telemetry)

    # -------------------------------------------------------------- identity
    @property
    def info(self) -> VehicleInfo | None:
        """The registry record of this vehicle (None before its first heartbeat)."""
        return self.link.registry.get(self.sysid, self.compid)

    @property
    def flavor(self) -> Flavor:
        """The firmware flavour (explicit, else from HEARTBEAT.autopilot, else PX4)."""
        if self._flavor is not None:
            return self._flavor
        info = self.info
        autopilot = info.autopilot if info is not None else 0
        return flavor_for_autopilot(autopilot, default=PX4Flavor())

    @property
    def kind(self) -> VehicleKind:
        """COPTER or ROVER (explicit, else from HEARTBEAT.type, else the configured default)."""
        if self._kind is not None:
            return self._kind
        info = self.info
        if info is not None and info.vehicle_kind is not None:
            return info.vehicle_kind
        return self.config.default_kind

    async def connect(self, timeout: float | None = None) -> VehicleInfo:
        """Wait for this vehicle's heartbeat (raises VehicleNotFoundError on timeout)."""
        t = self.config.heartbeat_timeout if timeout is None else timeout
        info = await self.link.wait_for_vehicle(self.sysid, timeout=t)
        if info.compid != self.compid:
            raise VehicleNotFoundError(
                f"sysid {self.sysid} heartbeats from compid {info.compid}, not {self.compid}"
            )
        return info

    def close(self) -> None:
        """Stop tracking telemetry. Idempotent."""
        if self._telemetry is not None:
            self._telemetry.close()
            self._telemetry = None
        self._listeners.clear()

    # ------------------------------------------------------------- telemetry
    def add_listener(self, callback: Callable[[Any], None]) -> Subscription:
        """Call ``callback(event)`` for MissionEvent, ArmedState, Position and Battery updates."""
        self._next_listener += 1
        key = self._next_listener
        self._listeners[key] = callback
        return Subscription(lambda: self._listeners.pop(key, None))

    def _emit(self, event: Any) -> None:
        for cb in list(self._listeners.values()):
            try:
                cb(event)
            except Exception:
                log.exception("vehicle %d listener failed", self.sysid)

    def _on_telemetry(self, msg: Any, _peer: Any) -> None:
        for event in self.telemetry.receive(msg, self.link.now()):
            self._emit(event)

    @property
    def progress(self) -> MissionProgress:
        """The vehicle's mission progress (:class:`~fleet_link.commands.MissionProgress`)."""
        return self.telemetry.progress

    @property
    def position(self) -> Position | None:
        """The last GLOBAL_POSITION_INT (None before one)."""
        return self.telemetry.position

    @property
    def battery(self) -> Battery | None:
        """The last SYS_STATUS battery state (None before one)."""
        return self.telemetry.battery

    # --------------------------------------------------------------- mission
    def _gcs(self) -> dict[str, int]:
        return {
            "gcs_system": self.link.config.source_system,
            "gcs_component": self.link.config.source_component,
        }

    async def upload_mission(
        self,
        items: Sequence[MissionItem],
        *,
        home: tuple[float, float, float] | None = None,
        prepare: bool = True,
        mission_type: int = 0,
        confirm_unacked: bool = True,
    ) -> MissionResult:
        """Upload user-level ``items`` (shaped by the flavour unless ``prepare=False``).

        When every item went out but the vehicle's final MISSION_ACK never
        arrived (``stage == "ack"``: on a lossy link the single ACK is easily
        lost), the vehicle may or may not hold the new mission. With
        ``confirm_unacked`` (default) the client then downloads the mission:
        if it is exactly what was sent, the result is success with
        ``ack=None`` and ``stage="verified"``; otherwise the original failure
        is returned.
        """
        shaped = self.flavor.prepare_upload(items, home) if prepare else tuple(items)
        machine = MissionUpload(
            self.sysid,
            self.compid,
            shaped,
            mission_type=mission_type,
            timeouts=self.config.mission,
            **self._gcs(),
        )
        async with self._lock:
            result = await run_machine(self.link, self.sysid, machine)
            if not result.ok and result.stage == "ack" and confirm_unacked:
                result = await self._confirm_by_download(result, shaped, mission_type)
        if result.ok and mission_type == 0:
            self.progress.set_count(len(shaped))
        return result

    async def _confirm_by_download(
        self, failed: MissionResult, shaped: Sequence[MissionItem], mission_type: int
    ) -> MissionResult:
        """After an un-ACKed upload: success iff the vehicle now holds exactly ``shaped``.

        Up to ``config.confirm_attempts`` downloads are tried (a download can
        itself run out of retries on a very lossy link, or be DENIED while the
        vehicle still waits for the upload's last item); a download that
        completes and differs ends the attempts at once. Missions are compared
        in user terms (ArduPilot's seq 0 is the vehicle's own home).
        """
        retries = failed.retries
        sent = tuple(self.flavor.strip_download(tuple(shaped)))
        for _ in range(self.config.confirm_attempts):

            machine = MissionDownload(
                self.sysid,
                self.compid,
                mission_type=mission_type,
                timeouts=self.config.mission,
                **self._gcs(),
            )
            down = await run_machine(self.link, self.sysid, machine)
            retries += down.retries
            if not down.ok or down.items is None:
                if down.ack == _DENIED:
                    await asyncio.sleep(self.config.confirm_busy_wait)
                continue
            if missions_equal(sent, tuple(self.flavor.strip_download(down.items))):
                log.info("vehicle %d: upload un-ACKed but confirmed by download", self.sysid)
                return replace(
                    failed,
                    ok=True,
                    error=None,
                    items=tuple(shaped),
                    stage="verified",
                    retries=retries,
                )
            break
        return failed

    async def download_mission(self, *, strip: bool = True, mission_type: int = 0) -> MissionResult:
        """Download the mission; ``strip`` returns it in user terms (no ArduPilot home)."""
        machine = MissionDownload(
            self.sysid,
            self.compid,
            mission_type=mission_type,
            timeouts=self.config.mission,
            **self._gcs(),
        )
        async with self._lock:
            result = await run_machine(self.link, self.sysid, machine)
        if result.ok and strip and result.items is not None:
            result = replace(result, items=self.flavor.strip_download(result.items))
        return result

    async def clear_mission(self, *, mission_type: int = 0) -> MissionResult:
        """MISSION_CLEAR_ALL until ACKed."""
        machine = MissionClear(
            self.sysid,
            self.compid,
            mission_type=mission_type,
            timeouts=self.config.mission,
            **self._gcs(),
        )
        async with self._lock:
            return await run_machine(self.link, self.sysid, machine)

    async def upload_and_verify(
        self, items: Sequence[MissionItem], *, home: tuple[float, float, float] | None = None,
        mission_type: int = 0,
    ) -> VerifyResult:
        """Upload, then download and compare with the items (in user terms); a fence or
        rally mission with ``mission_type`` 1 or 2."""
        up = await self.upload_mission(items, home=home, mission_type=mission_type)
        if not up.ok:
            return VerifyResult(False, up, None, up.error)
        down = await self.download_mission(mission_type=mission_type)
        if not down.ok or down.items is None:
            return VerifyResult(False, up, down, f"verify download failed: {down.error}")
        user = tuple(items)
        if not missions_equal(user, down.items):
            return VerifyResult(
                False,
                up,
                down,
                f"vehicle holds {len(down.items)} items that differ from the {len(user)} uploaded",
            )
        return VerifyResult(True, up, down, None)

    async def upload_route(
        self,
        route: RouteMission,
        *,
        collector: ReadingCollector | None = None,
        verify: bool = True,
    ) -> MissionResult | VerifyResult:
        """Upload a route's mission and, on success, register it with ``collector``.

        The route must have been built for this vehicle's firmware
        (``route_to_mission(..., flavor=client.flavor)``) so that its seq -> site
        map matches what the vehicle will report; otherwise RouteError.
        """
        shaped = tuple(self.flavor.prepare_upload(route.items, route.home_tuple))
        if shaped != tuple(route.upload_items):
            raise RouteError(
                f"route was built for another firmware than vehicle {self.sysid}'s "
                f"({self.flavor.name}); rebuild it with flavor=client.flavor"
            )
        if verify:
            result: MissionResult | VerifyResult = await self.upload_and_verify(
                route.items, home=route.home_tuple
            )
        else:
            result = await self.upload_mission(route.items, home=route.home_tuple)
        if result.ok and collector is not None:
            collector.register_mission(self.sysid, route.mission_id, route.seq_to_site)
        return result

    # -------------------------------------------------------------- commands
    def _cmd_kw(self) -> dict[str, Any]:
        return {
            "timeout": self.config.command_timeout,
            "retries": self.config.command_retries,
            **self._gcs(),
        }

    async def _command(self, machine: Any) -> CommandResult:
        return await run_machine(self.link, self.sysid, machine)

    async def arm(self, *, force: bool = False) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM (arm)."""
        return await self._command(arm(self.sysid, self.compid, force=force, **self._cmd_kw()))

    async def set_mode_auto(self) -> CommandResult:
        """MAV_CMD_DO_SET_MODE to the firmware's AUTO/Mission mode for this vehicle kind."""
        return await self._command(
            set_auto_mode(self.sysid, self.compid, self.flavor, self.kind, **self._cmd_kw())
        )

    async def return_to_launch(self) -> CommandResult:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return await self._command(return_to_launch(self.sysid, self.compid, **self._cmd_kw()))

    async def start_mission(self, *, arm_first: bool = True) -> StartResult:
        """Arm (unless ``arm_first=False``), then the flavour's start steps.

        PX4/generic: set AUTO.MISSION; ArduPilot Copter: AUTO then
        MISSION_START; ArduPilot Rover: AUTO. Stops at the first refusal.
        The arm command is sent even when the last heartbeat said armed: that
        heartbeat may predate a landing's disarm (a heartbeat a second at 1x), and a
        start without it would be acknowledged while the vehicle stays on the ground;
        an armed autopilot accepts it (PX4, ArduPilot and the simulator).
        """
        texts: list[StatusText] = []
        heard = asyncio.Event()
        assembler = StatusTextAssembler()

        def on_msg(msg: Any, _peer: Any) -> None:
            if msg.get_type() != "STATUSTEXT":
                return
            line = assembler.receive(msg)
            if line is not None and line.is_warning:
                texts.append(line)
                heard.set()

        with self.link.subscribe(self.sysid, on_msg):
            ok, steps, error = await self._start_steps(arm_first)
            refused = bool(steps) and steps[-1][1].result is not None  # answered, not timed out
            if not ok and refused and not texts and self.config.status_grace > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(heard.wait(), self.config.status_grace)
        if not ok and texts:
            said = "; ".join(f'"{t.text}"' for t in texts)
            error = f"{error}; vehicle says {said}"
        return StartResult(ok, steps, error, tuple(texts))

    async def _start_steps(
        self, arm_first: bool
    ) -> tuple[bool, tuple[tuple[str, CommandResult], ...], str | None]:
        steps: list[tuple[str, CommandResult]] = []
        if arm_first:
            res = await self.arm()
            steps.append(("arm", res))
            if not res.ok:
                return False, tuple(steps), res.error
        for machine in start_mission_commands(
            self.sysid, self.compid, self.flavor, self.kind, **self._cmd_kw()
        ):
            res = await self._command(machine)
            steps.append((machine.name, res))
            if not res.ok:
                return False, tuple(steps), res.error
        return True, tuple(steps), None
