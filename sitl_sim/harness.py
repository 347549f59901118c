"""A simulated fleet for other people's tests: vehicles on loopback, run in a thread of their own.

:class:`FleetHarness` is what the ``sitl_fleet`` pytest fixture (:mod:`sitl_sim.testing`)
hands out, and it works without pytest too (``with FleetHarness(uavs=2) as fleet:``).
It starts ``uavs`` multicopters (sysids 1..U, named ``uav1``..) and ``ugvs`` rovers
(U+1..U+R, ``ugv1``..) as :class:`~sitl_sim.vehicle.SimVehicle` machines on a
:class:`~sitl_sim.runtime.SimRuntime`, each on a 127.0.0.1 port the OS picks, with no
world component and no hazard world (no readings): autopilots only, flying what a ground
station uploads, ``speedup`` sim seconds per real second.

* **A thread of its own.** The fleet runs on an asyncio loop in a daemon thread, so a
  plain (blocking) test, a pytest-asyncio test and a MAVSDK ground station in the test's
  own process all talk to it while it keeps time. :meth:`FleetHarness.stop` closes every
  socket, stops the loop and joins the thread; nothing is left behind.
* **The vehicle's own state.** :class:`~sitl_sim.harness_vehicle.HarnessVehicle`'s ``mode``, ``armed``,
  ``position()``, ``battery_pct``, ``mission_items()``, ``reached()`` read the simulated
  autopilot itself, not its telemetry, on the fleet's thread (so one read sees one
  instant), after running what was due.
* **Waiting.** :meth:`FleetHarness.wait_for` / :meth:`FleetHarness.wait_for_async` poll a
  predicate (on the fleet's thread, so all it reads is one instant) until it holds, and
  fail with what was awaited and every vehicle's state at the deadline.
* **Faults.** :meth:`FleetHarness.inject`: ``kill``, ``battery``, ``link_loss``,
  ``latency``, ``gps_loss`` now (:mod:`sitl_sim.injection`); scheduled ones through
  ``faults={vehicle: VehicleFaults(...) or LinkFaults(...)}``.
* **Signing.** ``signing_key`` (a passphrase as MAVProxy hashes it, 64 hex digits or 32
  bytes): every vehicle signs and accepts only packets signed with it.
* **One ground-station port.** ``gcs=["udpout:127.0.0.1:14550"]``: the whole fleet's
  traffic also goes there from one socket, replies routed by target (:mod:`sitl_sim.gcs`).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import inspect
import itertools
import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from fleet_link.firmware import VehicleKind
from fleet_link.signing import SigningConfig, key_from_text
from hazmodel.scenario import FleetConfig, HomeConfig
from sitl_sim.clock import ScaledClock
from sitl_sim.config import FLAVOR_NAMES, LinkFaults, VehicleConfig, VehicleFaults
from sitl_sim.endpoint import EndpointCounters, EndpointSpec
from sitl_sim.errors import SimConfigError, SimStateError
from sitl_sim.gcs import GcsCounters, GcsSpec
from sitl_sim.harness_vehicle import HarnessVehicle
from sitl_sim.injection import FaultInjector, check_fault
from sitl_sim.runtime import SimRuntime
from sitl_sim.vehicle import SimVehicle

__all__ = ["DEFAULT_HOME", "FleetHarness"]

log = logging.getLogger(__name__)

T = TypeVar("T")
VehicleKey = int | str
FaultSpec = VehicleFaults | LinkFaults | Iterable[VehicleFaults | LinkFaults]

_HOME = HomeConfig()
#: PX4 SITL's default home (Zurich), the scenarios' default depot: (lat, lon, alt AMSL)
DEFAULT_HOME = (_HOME.lat, _HOME.lon, _HOME.alt)
_FLEET = FleetConfig()  # the scenarios' default speeds and firmwares (PX4 UAVs, ArduPilot UGVs)
MAX_PER_KIND = 64  # as a scenario; sysids stay clear of the ground stations' 245 and 255
ROVER_ENDURANCE_S = 4 * 3600.0  # as SimFleet's rovers
CALL_TIMEOUT_S = 30.0  # a read or a fault on the fleet's thread; start and stop
_numbers = itertools.count(1)


class FleetHarness:
    """A fleet of simulated vehicles on loopback, in a thread of its own (module docstring).

    Args:
        uavs, ugvs: how many multicopters and rovers (0..64 each, at least one vehicle).
        uav_flavor, ugv_flavor: ``"px4"`` or ``"ardupilot"``.
        speedup: sim seconds per real second, 1..1000.
        home: (lat, lon, alt AMSL) where every vehicle boots.
        faults: per vehicle (name or sysid), scheduled :class:`VehicleFaults` (sim times)
            and/or :class:`LinkFaults`, e.g. ``{"uav1": VehicleFaults(dies_at=60)}``.
        signing_key: MAVLink 2 signing of every vehicle (passphrase, 64 hex digits, or 32
            bytes; None: unsigned, but a SETUP_SIGNING provisions a vehicle).
        gcs: ground stations (``"udpout:HOST:PORT"``) given the whole fleet on one port.
        seed: seeds the link faults' loss and jitter.
    """

    def __init__(self, *, uavs: int = 1, ugvs: int = 0, uav_flavor: str = _FLEET.uav_flavor,
                 ugv_flavor: str = _FLEET.ugv_flavor, speedup: float = 10.0,
                 home: tuple[float, float, float] = DEFAULT_HOME,
                 faults: Mapping[VehicleKey, FaultSpec] | None = None,
                 signing_key: str | bytes | None = None,
                 gcs: Iterable[str | GcsSpec] = (), seed: int = 0) -> None:
        for what, n in (("uavs", uavs), ("ugvs", ugvs)):
            if not isinstance(n, int) or not 0 <= n <= MAX_PER_KIND:
                raise SimConfigError(f"{what} must be an integer 0..{MAX_PER_KIND}, got {n!r}")
        if uavs + ugvs == 0:
            raise SimConfigError("a fleet needs at least one vehicle (uavs or ugvs)")
        for what, flavor in (("uav_flavor", uav_flavor), ("ugv_flavor", ugv_flavor)):
            if flavor not in FLAVOR_NAMES:
                raise SimConfigError(f"{what} must be {' or '.join(FLAVOR_NAMES)}, got {flavor!r}")
        if not 1.0 <= float(speedup) <= ScaledClock.MAX_SPEEDUP:
            raise SimConfigError(f"speedup must be in 1..{ScaledClock.MAX_SPEEDUP:g}, got {speedup!r}")
        self.host = "127.0.0.1"
        self.speedup = float(speedup)
        self.seed = int(seed)
        self.signing = _signing(signing_key)
        self.gcs_specs = tuple(g if isinstance(g, GcsSpec) else GcsSpec.parse(g) for g in gcs)
        names = [f"uav{i + 1}" for i in range(uavs)] + [f"ugv{j + 1}" for j in range(ugvs)]
        scheduled, self._link_faults = self._resolve_faults(faults or {}, names)
        self.vehicles: list[HarnessVehicle] = []
        for i, name in enumerate(names):
            sysid = i + 1
            copter = i < uavs
            cfg = VehicleConfig(
                sysid=sysid, kind=VehicleKind.COPTER if copter else VehicleKind.ROVER,
                flavor=uav_flavor if copter else ugv_flavor, home=tuple(home),  # type: ignore[arg-type]
                cruise_speed_mps=_FLEET.uav_speed_mps if copter else _FLEET.ugv_speed_mps,
                battery_endurance_s=1800.0 if copter else ROVER_ENDURANCE_S,
                battery_swap_at_home=True, link_time_scale=self.speedup,
                faults=scheduled.get(sysid, VehicleFaults()))
            self.vehicles.append(HarnessVehicle(self, cfg, name))
        self._sims: dict[int, SimVehicle] = {}
        self._runtime: SimRuntime | None = None
        self._clock: ScaledClock | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._injector: FaultInjector | None = None
        self._state = "new"  # new -> running -> stopped

    @staticmethod
    def _resolve_faults(faults: Mapping[VehicleKey, FaultSpec], names: list[str]
                        ) -> tuple[dict[int, VehicleFaults], dict[int, LinkFaults]]:
        scheduled: dict[int, VehicleFaults] = {}
        links: dict[int, LinkFaults] = {}
        for key, spec in faults.items():
            sysid = _sysid_of(key, names)
            items = [spec] if isinstance(spec, VehicleFaults | LinkFaults) else list(spec)
            for item in items:
                table: dict[int, Any] = scheduled if isinstance(item, VehicleFaults) else links
                if not isinstance(item, VehicleFaults | LinkFaults) or sysid in table:
                    raise SimConfigError(f"faults[{key!r}]: give at most one VehicleFaults and "
                                         f"one LinkFaults, got {spec!r}")
                table[sysid] = item
        return scheduled, links

    # ------------------------------------------------------------ lifecycle
    def start(self) -> FleetHarness:
        """Bind every vehicle's socket and start the clock, in the fleet's own thread."""
        if self._state != "new":
            raise SimStateError("a fleet starts once")
        self._state = "running"
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._thread = threading.Thread(target=_run_loop, args=(loop,), daemon=True,
                                        name=f"sitl-fleet-{next(_numbers)}")
        self._thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self._start(), loop).result(CALL_TIMEOUT_S)
        except BaseException:
            self.stop()
            raise
        log.info("sitl fleet: %s", ", ".join(f"{v.name}={v.url}" for v in self.vehicles))
        return self

    async def _start(self) -> None:
        self._clock = clock = ScaledClock(self.speedup)
        runtime = SimRuntime(clock, seed=self.seed, signing=self.signing)
        for hv in self.vehicles:
            sim = SimVehicle(hv.config, None, start=clock.now())
            self._sims[hv.sysid] = sim
            runtime.add(sim, EndpointSpec(self.host, 0), self._link_faults.get(hv.sysid))
        for spec in self.gcs_specs:
            runtime.add_gcs(spec)
        self._runtime = runtime
        self._injector = FaultInjector(runtime, self._sims, clock, self._link_faults)
        await runtime.start()
        for hv in self.vehicles:
            hv.port = runtime.address(hv.sysid)[1]

    def stop(self) -> None:
        """Close every socket, stop the loop, join the thread. Idempotent; the vehicles'
        state stays readable."""
        if self._state != "running":
            self._state = "stopped"
            return
        loop, thread = self._loop, self._thread
        assert loop is not None and thread is not None
        if threading.get_ident() == thread.ident:
            raise SimStateError("stop the fleet from the test, not from its own thread")
        try:
            if self._runtime is not None and thread.is_alive():
                asyncio.run_coroutine_threadsafe(self._stop(), loop).result(CALL_TIMEOUT_S)
        finally:
            self._state = "stopped"
            if thread.is_alive():
                loop.call_soon_threadsafe(loop.stop)
                thread.join(CALL_TIMEOUT_S)

    async def _stop(self) -> None:
        if self._injector is not None:
            self._injector.cancel()
        assert self._runtime is not None
        await self._runtime.stop()

    @property
    def running(self) -> bool:
        return self._state == "running"

    def __enter__(self) -> FleetHarness:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -------------------------------------------------------------- queries
    def vehicle(self, key: VehicleKey | HarnessVehicle) -> HarnessVehicle:
        """A vehicle by name (``"uav1"``), sysid, or itself."""
        if isinstance(key, HarnessVehicle):
            if key._fleet is not self:
                raise SimConfigError(f"{key.name} is a vehicle of another fleet")
            return key
        return self.vehicles[_sysid_of(key, [v.name for v in self.vehicles]) - 1]

    def gcs_counters(self) -> list[GcsCounters]:
        """A copy of each ground-station socket's counters (``gcs=``), in order."""
        return self._call(lambda: [dataclasses.replace(g.counters)
                                   for g in self._rt().gcs_links()])

    def gcs_addresses(self) -> list[tuple[str, int]]:
        """Our end of each ground-station socket: where the ground station hears the fleet from."""
        return self._call(lambda: [g.address for g in self._rt().gcs_links()
                                   if g.address is not None])

    def describe(self) -> str:
        """Every vehicle's state, one line each."""
        return "\n".join(v.state() for v in self.vehicles)

    # -------------------------------------------------------------- waiting
    def wait_for(self, predicate: Callable[[], T], timeout: float = 30.0, *,
                 what: str | None = None, interval: float = 0.02) -> T:
        """Poll ``predicate`` (run on the fleet's thread) until it returns something true,
        and return that; after ``timeout`` real seconds (or once the fleet is stopped)
        fail with an AssertionError naming ``what`` (default: the predicate's source) and
        every vehicle's state. Blocks: in a coroutine use :meth:`wait_for_async`."""
        deadline = time.monotonic() + timeout
        while not (got := self._poll(predicate, deadline, timeout, what))[0]:
            time.sleep(interval)
        return got[1]

    async def wait_for_async(self, predicate: Callable[[], T], timeout: float = 30.0, *,
                             what: str | None = None, interval: float = 0.02) -> T:
        """:meth:`wait_for` for a coroutine: sleeps on the caller's event loop."""
        deadline = time.monotonic() + timeout
        while not (got := self._poll(predicate, deadline, timeout, what))[0]:
            await asyncio.sleep(interval)
        return got[1]

    def _poll(self, predicate: Callable[[], T], deadline: float, timeout: float,
              what: str | None) -> tuple[bool, T]:
        """(True, value) once the predicate holds; raises past the deadline."""
        value = self._call(predicate)
        if value:
            return True, value
        if time.monotonic() >= deadline or not self.running:
            raise AssertionError(self._missing(predicate, what, timeout, value))
        return False, value

    def _missing(self, predicate: Callable[[], Any], what: str | None, timeout: float,
                 value: Any) -> str:
        why = f"timed out after {timeout:g} s" if self.running else "the fleet is stopped"
        return (f"sitl_fleet: {why} waiting for {what or _source(predicate)} (last: {value!r})"
                f"; the vehicles:\n{self.describe()}")

    # --------------------------------------------------------------- faults
    def inject(self, vehicle: VehicleKey | HarnessVehicle, fault: str, **params: Any) -> None:
        """Do ``fault`` to ``vehicle`` now: ``"kill"``, ``"battery"``, ``"link_loss"``
        (``loss=1.0``, ``duration_s=None``), ``"latency"`` (``latency_s=``, ``jitter_s=``,
        ``duration_s=None``) or ``"gps_loss"`` (``duration_s=None``); durations in sim
        seconds. See :class:`~sitl_sim.injection.FaultInjector`."""
        hv = self.vehicle(vehicle)
        check_fault(fault, **params)
        if not self.running or self._injector is None:
            raise SimStateError(f"inject {fault} into {hv.name}: the fleet is not running")
        injector = self._injector
        self._call(lambda: injector.apply(fault, hv.sysid, **params))

    # ------------------------------------------------------ the fleet's thread
    def _rt(self) -> SimRuntime:
        if self._runtime is None:
            raise SimStateError("the fleet is not started")
        return self._runtime

    def _now(self) -> float:
        assert self._clock is not None
        return self._clock.now()

    def _runtime_counters(self, sysid: int) -> EndpointCounters:
        return self._rt().counters(sysid)

    def _read(self, sysid: int, fn: Callable[[SimVehicle], T]) -> T:
        def run() -> T:
            sim = self._sims.get(sysid)
            if sim is None:
                raise SimStateError("the fleet is not started")
            if self.running:  # what was due first, then this vehicle up to now
                rt = self._rt()
                rt.catch_up()
                sim.advance(self._now())
                rt.poke(sysid)
            return fn(sim)
        return self._call(run)

    def _call(self, fn: Callable[[], T]) -> T:
        """``fn()`` on the fleet's thread (directly when not running or already there)."""
        loop, thread = self._loop, self._thread
        if (not self.running or loop is None or thread is None
                or threading.get_ident() == thread.ident):
            return fn()
        future: concurrent.futures.Future[T] = concurrent.futures.Future()

        def run() -> None:
            try:
                future.set_result(fn())
            except BaseException as exc:
                future.set_exception(exc)
        loop.call_soon_threadsafe(run)
        return future.result(CALL_TIMEOUT_S)


def _run_loop(loop: asyncio.AbstractEventLoop) -> None:
    asyncio.set_event_loop(loop)
    try:
        loop.run_forever()
    finally:
        try:
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            loop.close()


def _sysid_of(key: VehicleKey, names: list[str]) -> int:
    if isinstance(key, bool) or not isinstance(key, int | str):
        raise SimConfigError(f"name a vehicle by name or sysid, not {key!r}")
    if isinstance(key, int):
        if not 1 <= key <= len(names):
            raise SimConfigError(f"no vehicle with sysid {key} (1..{len(names)})")
        return key
    if key not in names:
        raise SimConfigError(f"no vehicle named {key!r} (the fleet has {', '.join(names)})")
    return names.index(key) + 1


def _signing(key: str | bytes | None) -> SigningConfig | None:
    if key is None:
        return None
    if isinstance(key, str):
        raw = key_from_text(key, what="signing_key")
    elif isinstance(key, bytes | bytearray) and len(key) == 32:
        raw = bytes(key)
    else:
        raise SimConfigError("signing_key is a passphrase, 64 hex digits or 32 bytes")
    return SigningConfig(raw, time.time, source="signing_key")


def _source(predicate: Callable[[], Any]) -> str:
    """The predicate's source line (``lambda: v.reached() == [1, 2]``), else its name."""
    try:
        text = inspect.getsource(predicate).strip()
    except (OSError, TypeError):
        return predicate.__qualname__ if inspect.isfunction(predicate) else repr(predicate)
    start = text.find("lambda")
    if start < 0:
        return text.splitlines()[0]
    depth = 0
    for end in range(start, len(text)):  # up to the comma or bracket that ends the lambda
        ch = text[end]
        if ch in "([{":
            depth += 1
        elif ch in ")]}" or (ch == "," and depth == 0):
            if depth == 0:
                return text[start:end].strip()
            depth -= 1
    return text[start:].strip()
