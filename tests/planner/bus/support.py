"""Helpers shared by the bus and monitor tests (no tests here): a fake mission on a PlannerBus."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from planner.bus.config import BusConfig
from planner.bus.endpoints import free_local_endpoint
from planner.bus.planner_side import PlannerBus
from planner.monitor.terminal import MonitorState
from tests.waiting import wait_until_async

MISSION = "scenario1"
N_SITES = 50
UAVS = ("uav1", "uav2")
UGVS = ("ugv1", "ugv2")

# a users file (--zenoh-auth) with an operator and a viewer
PASSWORDS = {"ops": "correct horse: battery staple", "viewer": "viewer-pw-123"}

USERS_TOML = f"""\
# who may connect to the planner, and as what
[users.ops]
password = "{PASSWORDS['ops']}"
role = "operator"

[users.viewer]
password = "{PASSWORDS['viewer']}"
role = "viewer"

[planner]
user = "planner"
password = "planner-own-pw"
"""


def private(path: Path, text: str) -> Path:
    """``text`` written to ``path``, readable by its owner only (as a users file must be)."""
    path.write_text(text, encoding="utf-8")
    path.chmod(0o600)
    return path


class FakeClock:
    """A settable clock for PlannerBus(now=...)."""

    def __init__(self, t: float = 1000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def planner_config(endpoint: str | None = None, mission: str = MISSION) -> BusConfig:
    return BusConfig(mission, "peer", listen=(endpoint or free_local_endpoint(),))


def monitor_config(planner: BusConfig, **kw) -> BusConfig:
    return BusConfig(planner.mission, "client", connect=planner.listen,
                     connect_timeout_s=kw.pop("connect_timeout_s", 2.0), **kw)


def beliefs(round_index: int, n: int = N_SITES) -> tuple[list[float], list[float], list[bool]]:
    """Deterministic per-round beliefs: site i has mu = i/10 + round, resolved when i < round."""
    mu = [i / 10 + round_index for i in range(n)]
    sigma = [1.0 / (1 + round_index) + i / 1000 for i in range(n)]
    resolved = [i < round_index for i in range(n)]
    return mu, sigma, resolved


def publish_round(bus: PlannerBus, clock: FakeClock, r: int) -> None:
    """What the planner service publishes in one round (sensing then cleaning)."""
    clock.advance(10)
    bus.publish_round(r, "sensing", total_rounds=10,
                      sensing={"objective": 10.0 + r, "feasible": True, "vehicles": list(UAVS)})
    bus.publish_event("round_started", f"round {r}")
    for k, uav in enumerate(UAVS):
        sites = [r + k, r + k + 2, r + k + 4]
        bus.publish_route(uav, r, "sensing", sites, 1.5 * r + k)
        bus.publish_vehicle(uav, sysid=1 + k, kind="uav", flavor="px4", status="active",
                            task=f"sensing round {r}", round_index=r, reached=2, total=5,
                            lat=47.0 + k / 100, lon=8.0, battery=90.0 - r)
    bus.publish_belief(r, *beliefs(r))
    clock.advance(10)
    bus.publish_round(r, "cleaning",
                      cleaning={"objective": 5.0 + r, "feasible": True, "vehicles": list(UGVS)})
    for k, ugv in enumerate(UGVS):
        sites = [r + 10 + k, r + 12 + k]
        bus.publish_route(ugv, r, "cleaning", sites, 2.0 * r + k, loads=[1.0, 0.5 * r])
        bus.publish_vehicle(ugv, sysid=11 + k, kind="ugv", flavor="ardupilot", status="active",
                            task=f"cleaning round {r}", round_index=r, reached=1, total=4)


def publish_mission(bus: PlannerBus, clock: FakeClock, rounds: range) -> None:
    for r in rounds:
        publish_round(bus, clock, r)
        for v in (*UAVS, *UGVS):
            bus.link_alive(v)


async def wait_for(predicate: Callable[[], bool], timeout: float = 2.0,
                   what: str = "condition") -> float:
    """Poll ``predicate`` on the loop; return the seconds it took, fail after ``timeout``."""
    return await wait_until_async(predicate, timeout, what)


async def follow(bus, state: MonitorState) -> None:
    """Apply every update of a MonitorBus to ``state`` until the bus closes."""
    async for update in bus.updates():
        state.apply(update)
