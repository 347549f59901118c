"""A deterministic virtual-time network for driving pure protocol machines in tests.

Every node is a machine with ``receive(msg, now)``, ``handle_timer(now)``,
``next_timer()`` and ``drain()``, plus the MAVLink ids it sends from. Outgoing
messages are really packed with pymavlink (MAVLink 2, the node's
srcSystem/srcComponent) and parsed again on delivery, so headers are real.
Packets are broadcast to every other node (like a shared radio link); the
machines must filter what is not for them.

Each directed packet copy gets, from one seeded ``random.Random``: a loss draw,
a duplication draw and a latency uniformly drawn in ``latency`` (so reordering
happens whenever latencies cross). The loop always advances to the earliest
pending event: a delivery or a machine timer. No sleeping, no wall clock.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2


@dataclass
class Node:
    """A machine on the network with its MAVLink source ids."""

    machine: Any
    system: int
    component: int
    name: str = ""
    codec: Any = None
    parser: Any = None

    def __post_init__(self) -> None:
        self.codec = mavlink2.MAVLink(None, srcSystem=self.system, srcComponent=self.component)
        self.parser = mavlink2.MAVLink(None)


@dataclass
class Link:
    """Impairments of packets *from* one node (applied per receiving node)."""

    loss: float = 0.0
    duplicate: float = 0.0
    latency: tuple[float, float] = (0.005, 0.05)
    #: Extra filter: ``drop(msg, now) -> bool`` drops matching packets deterministically.
    drop: Callable[[Any, float], bool] | None = None


@dataclass
class VirtualNet:
    """The network: nodes, per-sender link impairments, a seeded RNG and a clock."""

    seed: int = 0
    now: float = 0.0
    nodes: list[Node] = field(default_factory=list)
    links: dict[str, Link] = field(default_factory=dict)
    sent: list[tuple[float, str, Any]] = field(default_factory=list)
    delivered: int = 0

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        self._queue: list[tuple[float, int, int, bytes]] = []
        self._counter = 0

    def add(
        self, machine: Any, system: int, component: int, name: str, link: Link | None = None
    ) -> Node:
        """Attach ``machine`` sending as ``system``/``component``."""
        node = Node(machine, system, component, name)
        self.nodes.append(node)
        self.links[name] = link or Link()
        return node

    def replace(self, name: str, machine: Any) -> None:
        """Swap the machine of node ``name`` (e.g. the next ground transfer)."""
        for node in self.nodes:
            if node.name == name:
                node.machine = machine
                return
        raise KeyError(name)

    # ----------------------------------------------------------------- engine
    def _flush(self) -> None:
        for index, node in enumerate(self.nodes):
            link = self.links[node.name]
            for msg in node.machine.drain():
                self.sent.append((self.now, node.name, msg))
                data = bytes(msg.pack(node.codec))
                if link.drop is not None and link.drop(msg, self.now):
                    continue
                for dest, _other in enumerate(self.nodes):
                    if dest == index:
                        continue
                    copies = 1 + (self.rng.random() < link.duplicate)
                    for _ in range(copies):
                        if self.rng.random() < link.loss:
                            continue
                        at = self.now + self.rng.uniform(*link.latency)
                        self._counter += 1
                        heapq.heappush(self._queue, (at, self._counter, dest, data))

    def step(self) -> bool:
        """Advance to the earliest event and process it; False when nothing is pending."""
        self._flush()
        best: tuple[float, int] | None = None  # (time, -1 for packet / node index)
        if self._queue:
            best = (self._queue[0][0], -1)
        for index, node in enumerate(self.nodes):
            t = node.machine.next_timer()
            if t is not None and (best is None or t < best[0]):
                best = (t, index)
        if best is None:
            return False
        self.now = max(self.now, best[0])
        if best[1] == -1:
            _, _, dest, data = heapq.heappop(self._queue)
            node = self.nodes[dest]
            for msg in node.parser.parse_buffer(data) or []:
                self.delivered += 1
                node.machine.receive(msg, self.now)
        else:
            self.nodes[best[1]].machine.handle_timer(self.now)
        self._flush()
        return True

    def run(
        self,
        until: Callable[[], bool] | None = None,
        *,
        max_time: float = 1000.0,
        max_steps: int = 200_000,
    ) -> float:
        """Step until ``until()`` is true, nothing is pending, or the caps are hit.

        Returns the virtual time reached. Raises AssertionError on the step cap
        (a livelock is a test failure, not a hang).
        """
        for _ in range(max_steps):
            if until is not None and until():
                return self.now
            if self.now > max_time or not self.step():
                return self.now
        raise AssertionError("virtual network did not settle (step cap)")

    def settle(self, *, max_time: float | None = None) -> float:
        """Run until no packet or timer is pending (every machine idle)."""
        return self.run(None, max_time=max_time if max_time is not None else self.now + 1000.0)


def start_and_run(net: VirtualNet, name: str, machine: Any, *, settle: bool = True) -> float:
    """Put ``machine`` on node ``name``, start it now and run until it is done.

    With ``settle`` the network then runs until idle, so the vehicle's own
    timers (give-up, cancel ACKs) have played out. Returns the virtual time the
    machine took to finish.
    """
    net.replace(name, machine)
    t0 = net.now
    machine.start(net.now)
    net.run(lambda: machine.done)
    elapsed = net.now - t0
    if settle:
        net.settle()
    return elapsed


class Idle:
    """A placeholder machine that does nothing."""

    done = True

    def receive(self, msg: Any, now: float) -> None:
        """Ignore everything."""

    def handle_timer(self, now: float) -> None:
        """No timers."""

    def next_timer(self) -> None:
        """No timers."""
        return None

    def drain(self) -> list[Any]:
        """Nothing to send."""
        return []


def roundtrip(msg: Any, system: int, component: int) -> Any:
    """``msg`` packed as if sent by ``system``/``component`` and parsed back (real header)."""
    codec = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    parsed = mavlink2.MAVLink(None).parse_buffer(bytes(msg.pack(codec)))
    assert parsed and len(parsed) == 1
    return parsed[0]


GCS = (255, 190)


class MissionRig:
    """A ground station and one or more vehicle mission servers on a VirtualNet.

    ``rig.upload(items)`` / ``rig.download()`` / ``rig.clear()`` run one ground
    transfer to completion (then let the network settle) and return
    ``(result, elapsed)``.
    """

    def __init__(
        self,
        flavor: Any,
        *,
        seed: int = 0,
        up: Link | None = None,
        down: Link | None = None,
        sysid: int = 7,
        compid: int = 1,
        home: tuple[float, float, float] | None = (47.397742, 8.545594, 488.0),
        timeouts: Any = None,
    ) -> None:
        from fleet_link.mission.items import Timeouts
        from fleet_link.mission.vehicle import VehicleMissionServer

        self.net = VirtualNet(seed=seed)
        self.sysid, self.compid = sysid, compid
        self.flavor = flavor
        self.timeouts = timeouts or Timeouts()
        self.vehicle = VehicleMissionServer(sysid, compid, flavor, home=home)
        self.net.add(Idle(), *GCS, "gcs", up)
        self.net.add(self.vehicle, sysid, compid, "vehicle", down)

    def _run(self, machine: Any) -> tuple[Any, float]:
        elapsed = start_and_run(self.net, "gcs", machine)
        assert machine.done and machine.result is not None
        return machine.result, elapsed

    def upload(self, items: Any, **kw: Any) -> tuple[Any, float]:
        """Upload ``items`` as given (already shaped for the firmware)."""
        from fleet_link.mission.upload import MissionUpload

        return self._run(
            MissionUpload(self.sysid, self.compid, items, timeouts=self.timeouts, **kw)
        )

    def download(self, **kw: Any) -> tuple[Any, float]:
        """Download the vehicle's mission."""
        from fleet_link.mission.ground import MissionDownload

        return self._run(MissionDownload(self.sysid, self.compid, timeouts=self.timeouts, **kw))

    def clear(self, **kw: Any) -> tuple[Any, float]:
        """Clear the vehicle's mission."""
        from fleet_link.mission.ground import MissionClear

        return self._run(MissionClear(self.sysid, self.compid, timeouts=self.timeouts, **kw))
