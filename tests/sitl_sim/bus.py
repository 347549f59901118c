"""An in-memory lockstep bus for the pure machines (no sockets, no clock, no sleeps).

Nodes are objects with ``receive(msg, now)``, ``handle_timer(now)``,
``next_timer()`` and ``drain()``; messages are really packed with pymavlink
(MAVLink 2, the sender's sysid/compid) and parsed again, so headers are real.
Every message goes to every other node. :meth:`Bus.run_until` always advances
to the earliest pending event.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as m2


@dataclass
class Node:
    machine: Any
    sysid: int
    compid: int
    log: list[tuple[float, Any]] = field(default_factory=list)  # (time, msg) received

    def __post_init__(self) -> None:
        self.encoder = m2.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
        self.parser = m2.MAVLink(None)


class Bus:
    def __init__(self, now: float = 0.0) -> None:
        self.now = now
        self.nodes: list[Node] = []

    def add(self, machine: Any, sysid: int, compid: int) -> Node:
        node = Node(machine, sysid, compid)
        self.nodes.append(node)
        return node

    def _pump(self, src: Node) -> None:
        for msg in src.machine.drain():
            self.send(src, msg)

    def send(self, src: Node, msg: Any) -> None:
        """Inject ``msg`` from ``src`` now (then deliver what it triggers)."""
        buf = msg.pack(src.encoder)
        src.encoder.seq = (src.encoder.seq + 1) % 256
        for dst in self.nodes:
            if dst is src:
                continue
            for got in dst.parser.parse_buffer(buf) or []:
                dst.log.append((self.now, got))
                if hasattr(dst.machine, "receive"):
                    dst.machine.receive(got, self.now)
            self._pump(dst)

    def run_until(self, t: float, stop=None) -> None:
        """Advance to sim time ``t`` (or until ``stop()`` is true), event by event."""
        for node in self.nodes:
            self._pump(node)
        while True:
            if stop is not None and stop():
                return
            dues = [(n.machine.next_timer(), i) for i, n in enumerate(self.nodes)
                    if hasattr(n.machine, "next_timer") and n.machine.next_timer() is not None]
            if not dues:
                self.now = max(self.now, t)
                return
            due, i = min(dues)
            if due > t:
                self.now = t
                return
            self.now = max(self.now, due)
            node = self.nodes[i]
            node.machine.handle_timer(self.now)
            self._pump(node)


class Ground:
    """A passive ground station node: collects messages, sends what the test injects."""

    def drain(self) -> list:
        return []


def of_type(node: Node, *types: str) -> list[tuple[float, Any]]:
    return [(t, m) for t, m in node.log if m.get_type() in types]
