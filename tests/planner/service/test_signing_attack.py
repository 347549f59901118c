"""The attacker on loopback, with MAVLink 2 signing on (issue 10's acceptance).

An attacker that can reach the vehicles' and the planner's UDP ports injects, mid-mission:

* to every simulated vehicle: MISSION_CLEAR_ALL, MISSION_COUNT, COMMAND_LONG RTL and
  COMMAND_LONG disarm (force), claiming the planner's sysid 255/190;
* to every planner link: a HZFLEET DEBUG_FLOAT_ARRAY reading claiming a UAV's sysid;

each unsigned and each signed with a wrong key, and, replayed, packets it sniffed on the
wire earlier in the mission (the planner's MISSION_COUNT / COMMAND_LONG to each vehicle,
the vehicles' readings and heartbeats to the planner; readings also into another link
of the planner). The mission comes out exactly as the same mission without the
attacker (termination round, every round's routes, readings, reports and beliefs, the
summary), and every attempt is counted by kind: the sim's nodes and the planner's links
drop exactly what was sent, and an unattacked run drops nothing.

Two set-ups: an in-process ``rehearse`` (the sniffer taps the planner's links), and
``hazfleet run`` against ``hazfleet sim`` in their own processes, the planner talking
to the sim through a relay standing in for the radio that everyone in range hears.
Every wait is on a condition with a generous deadline; nothing asserts a duration.
"""

from __future__ import annotations

import json
import selectors
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2

from fleet_link.endpoint import LinkConfig
from fleet_link.link import MavlinkLink
from fleet_link.readings import Reading, ReadingKind, encode_reading
from fleet_link.signing import SigningConfig, passphrase_key
from hazmodel.scenario import load_scenario
from planner.bus.endpoints import free_local_endpoint
from planner.experiment.headless import run_episode
from planner.mission.journal import JournalError, JournalReader
from tests.processes import stop

ROOT = Path(__file__).resolve().parents[3]
SC1 = ROOT / "missions" / "scenario1.toml"
SEED = 1
SPEEDUP = 500.0
PASSPHRASE = "field-team-secret"

MISSION_COUNT, MISSION_CLEAR_ALL, COMMAND_LONG = 44, 45, 76
HEARTBEAT, DEBUG_FLOAT_ARRAY = 0, 350

Addr = tuple[str, int]


def _msg_id(buf: bytes) -> int:
    return buf[7] | (buf[8] << 8) | (buf[9] << 16) if len(buf) > 10 and buf[0] == 0xFD else -1


def _src(buf: bytes) -> int:
    return buf[5]


class Attacker:
    """Crafts the attack: unsigned and wrong-key packets, and replays of sniffed ones.
    ``expected`` counts, per receiver, what each kind of drop should come to."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.wrong = SigningConfig(passphrase_key("not-the-key"), time.time)
        self.expected: dict[Any, Counter] = {}
        self.sent = 0
        self.replayed_ids: Counter = Counter()  # message ids replayed

    def _encoders(self, sysid: int, compid: int) -> tuple[Any, Any]:
        plain = m2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        wrong = MavlinkLink("udpin:127.0.0.1:0",
                            LinkConfig(source_system=sysid, source_component=compid),
                            signing=self.wrong)
        return (lambda msg: msg.pack(plain)), wrong.encode

    def _send(self, who: Any, kind: str, buf: bytes, dest: Addr) -> None:
        self.sock.sendto(buf, dest)
        self.expected.setdefault(who, Counter())[kind] += 1
        self.sent += 1

    def hit_vehicle(self, sysid: int, dest: Addr) -> None:
        """The four commands, unsigned and with a wrong key, claiming to be the planner."""
        msgs = [m2.MAVLink_mission_clear_all_message(sysid, 1, 0),
                m2.MAVLink_mission_count_message(sysid, 1, 3, 0),
                m2.MAVLink_command_long_message(sysid, 1, 20, 0, 0, 0, 0, 0, 0, 0, 0),
                m2.MAVLink_command_long_message(sysid, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)]
        plain, wrong = self._encoders(255, 190)
        for msg in msgs:
            self._send(sysid, "unsigned_dropped", plain(msg), dest)
            self._send(sysid, "bad_signature", wrong(msg), dest)

    def hit_planner(self, link: Any, dest: Addr, uav: int) -> None:
        """A reading (site 0, a huge hazard) claiming to come from UAV ``uav``."""
        reading = encode_reading(Reading(ReadingKind.HAZARD, 1, 1, 0, 2, 999.0))
        plain, wrong = self._encoders(uav, 1)
        self._send(link, "unsigned_dropped", plain(reading), dest)
        self._send(link, "bad_signature", wrong(reading), dest)

    def replay(self, who: Any, buf: bytes, dest: Addr) -> None:
        self._send(who, "replayed", buf, dest)
        self.replayed_ids[_msg_id(buf)] += 1

    def check_coverage(self) -> None:
        """Every kind of packet the acceptance names was replayed."""
        for mid in (MISSION_COUNT, COMMAND_LONG, DEBUG_FLOAT_ARRAY, HEARTBEAT):
            assert self.replayed_ids[mid] > 0, (mid, self.replayed_ids)

    def close(self) -> None:
        self.sock.close()


def _pick(packets: list[bytes], ids: tuple[int, ...]) -> list[bytes]:
    """The last sniffed packet of each message id in ``ids`` (those that were seen)."""
    out = []
    for mid in ids:
        found = [b for b in packets if _msg_id(b) == mid]
        if found:
            out.append(found[-1])
    return out


def _counts(counters: Any) -> dict[str, int]:
    return {k: int(getattr(counters, k) if not isinstance(counters, dict) else counters[k])
            for k in ("unsigned_dropped", "bad_signature", "replayed")}


def _want(expected: Counter) -> dict[str, int]:
    return {k: int(expected.get(k, 0)) for k in ("unsigned_dropped", "bad_signature", "replayed")}


# ----------------------------------------------------------------------------- rehearsal


def _record_view(rec: Any) -> tuple:
    """A round as the planner saw it: routes, readings, reports and beliefs."""
    return (rec.round,
            tuple((r.vehicle, tuple(r.sites)) for r in rec.sensing_plan.routes),
            tuple((r.vehicle, tuple(r.sites)) for r in rec.cleaning_plan.routes),
            tuple((r.site, r.value) for r in rec.readings),
            tuple((r.site, bool(r.hazard_remains)) for r in rec.reports),
            tuple(np.asarray(rec.mu_before_reports).tolist()),
            tuple(np.asarray(rec.mu_after).tolist()),
            rec.mean_variance, rec.sites_resolved_belief, rec.remaining_belief)


async def _rehearse(signing: SigningConfig, attack: bool) -> tuple[Any, Attacker | None]:
    from planner.service.rehearsal import RehearsalOptions, rehearse

    attacker = Attacker() if attack else None
    state: dict[str, Any] = {}

    def on_start(service: Any, fleet: Any, _bus: Any) -> None:
        # the sniffer: every datagram the planner's links send and receive
        up: dict[int, list[bytes]] = {}  # sysid -> planner's packets to it
        down: dict[int, list[bytes]] = {}  # link index -> packets the link received
        by_addr = {fleet.address(info.sysid): info.sysid for info in fleet.endpoints()}
        for i, link in enumerate(service.links):
            inner_send, inner_feed = link._sendto, link.feed_datagram

            def sendto(buf: bytes, dest: Addr, inner=inner_send) -> None:
                inner(buf, dest)
                up.setdefault(by_addr.get(tuple(dest), -1), []).append(bytes(buf))

            def feed(data: bytes, peer: Addr, inner=inner_feed, i=i) -> list:
                routed = inner(data, peer)
                down.setdefault(i, []).append(bytes(data))
                return routed

            link._sendto = sendto
            link.feed_datagram = feed

        def on_event(kind: str, info: dict[str, Any]) -> None:
            if kind != "reading" or state.get("attacked") or attacker is None:
                return
            if service.machine.round < 2:
                return
            state["attacked"] = True  # round 2's UAVs fly: the attack
            uavs = [s for s, v in fleet.vehicles.items() if v.kind.name == "COPTER"]
            for sysid in fleet.vehicles:
                attacker.hit_vehicle(sysid, fleet.address(sysid))
                for buf in _pick(up.get(sysid, []), (MISSION_COUNT, COMMAND_LONG)):
                    attacker.replay(sysid, buf, fleet.address(sysid))
            links = service.links
            for i, link in enumerate(links):
                attacker.hit_planner("planner", link.local_address, uavs[0])
                heard = down.get(i, [])
                for buf in _pick(heard, (HEARTBEAT, DEBUG_FLOAT_ARRAY)):
                    attacker.replay("planner", buf, link.local_address)
                    if _msg_id(buf) == DEBUG_FLOAT_ARRAY:  # into another link too
                        other = links[(i + 1) % len(links)]
                        attacker.replay("planner", buf, other.local_address)

        service.add_listener(on_event)

    opts = RehearsalOptions(seed=SEED, speedup=SPEEDUP, signing=signing)
    result = await rehearse(load_scenario(SC1), opts, on_start=on_start)
    if attacker is not None:
        assert state.get("attacked"), "the mission ended before the attack"
        attacker.close()
    return result, attacker


@pytest.mark.asyncio
@pytest.mark.timeout(400)
async def test_rehearsal_attacker_changes_nothing_and_every_attempt_is_counted():
    signing = SigningConfig(passphrase_key(PASSPHRASE), time.time)
    ref, _ = await _rehearse(signing, attack=False)
    signing2 = SigningConfig(passphrase_key(PASSPHRASE), time.time)
    got, attacker = await _rehearse(signing2, attack=True)
    assert attacker is not None and attacker.sent > 0
    attacker.check_coverage()
    # nothing changed: the summary (but the counters of the attack and the wall time),
    # every round's routes, readings, reports and beliefs, the metrics
    strip = lambda s: {k: v for k, v in s.items() if k not in ("signing", "wall_seconds")}  # noqa: E731
    assert strip(got.summary) == strip(ref.summary)
    assert [_record_view(r) for r in got.outcome.rounds] == \
        [_record_view(r) for r in ref.outcome.rounds]
    assert got.rows == ref.rows
    headless = run_episode(load_scenario(SC1), "bucb", SEED)
    assert got.summary["termination_round"] == headless.metrics.termination_round
    # the unattacked mission dropped nothing; the attacked one exactly what was sent
    assert _counts(ref.summary["signing"]) == _want(Counter())
    for node in ref.summary["signing"]["sim"].values():
        assert _counts(node) == _want(Counter())
    assert _counts(got.summary["signing"]) == _want(attacker.expected["planner"])
    for sysid, node in got.summary["signing"]["sim"].items():
        assert _counts(node) == _want(attacker.expected.get(int(sysid), Counter())), sysid
    assert sum(attacker.expected["planner"].values()) > 0
    assert all(attacker.expected[s]["replayed"] > 0 for s in attacker.expected)


# ----------------------------------------------------------------------------- run + sim


def _hazfleet(*args: str, env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


class Radio:
    """A UDP relay between the planner and the sim's nodes, standing in for the radio:
    it forwards both ways and everyone in range (the attacker) hears every packet."""

    def __init__(self, targets: list[Addr]) -> None:
        self.sel = selectors.DefaultSelector()
        self.fronts: list[socket.socket] = []
        self.planner: dict[int, Addr] = {}  # index -> the planner's address (sniffed)
        self.up: dict[int, list[bytes]] = {}  # planner -> node
        self.down: dict[int, list[bytes]] = {}  # node -> planner
        self.lock = threading.Lock()
        for i, target in enumerate(targets):
            front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            front.bind(("127.0.0.1", 0))
            back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            back.bind(("127.0.0.1", 0))
            for s in (front, back):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
                s.setblocking(False)
            self.sel.register(front, selectors.EVENT_READ, ("front", i, back, target))
            self.sel.register(back, selectors.EVENT_READ, ("back", i, front, None))
            self.fronts.append(front)
        self._stop = False
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def connects(self) -> list[str]:
        return [f"udpout:127.0.0.1:{s.getsockname()[1]}" for s in self.fronts]

    def _loop(self) -> None:
        while not self._stop:
            for key, _ in self.sel.select(0.05):
                side, i, other, target = key.data
                while True:
                    try:
                        data, addr = key.fileobj.recvfrom(65535)
                    except (BlockingIOError, OSError):
                        break
                    with self.lock:
                        if side == "front":
                            self.planner[i] = addr
                            other.sendto(data, target)
                            self.up.setdefault(i, []).append(data)
                        elif i in self.planner:
                            other.sendto(data, self.planner[i])
                            self.down.setdefault(i, []).append(data)

    def close(self) -> None:
        self._stop = True
        self.thread.join(5)
        for key in list(self.sel.get_map().values()):
            key.fileobj.close()
        self.sel.close()


class Sim:
    """``hazfleet sim --signing-key`` in its own process."""

    def __init__(self, key: Path) -> None:
        self.proc = _hazfleet("sim", str(SC1), "--base-port", "0", "--speedup", f"{SPEEDUP:g}",
                              "--seed", str(SEED), "--telemetry-hz", "10", "--signing-key",
                              str(key))
        lines = [self.proc.stdout.readline().strip() for _ in range(5)]
        self.nodes = [(int(ln.split()[0].split("=")[1]), ln.split("connect=")[1])
                      for ln in lines if "connect=" in ln]
        assert len(self.nodes) == 5, lines

    def address(self, i: int) -> Addr:
        _, url = self.nodes[i]
        host, port = url.split(":")[1:]
        return host, int(port)

    def stop(self) -> dict[int, dict[str, int]]:
        """Stop it; each node's signing counters, as it printed them on exit."""
        out, err = stop(self.proc)
        counts = {}
        for line in out.splitlines():
            if line.startswith("signing sysid="):
                parts = dict(kv.split("=") for kv in line.split()[1:])
                counts[int(parts.pop("sysid"))] = {k: int(v) for k, v in parts.items()}
        return counts


def _journal_rows(path: Path, sql: str) -> list[tuple]:
    try:
        with JournalReader(path) as reader:
            return list(reader._query(sql, ()))
    except JournalError:
        return []


def _wait(what: str, cond, proc: subprocess.Popen, deadline_s: float = 180.0) -> Any:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        got = cond()
        if got:
            return got
        if proc.poll() is not None:
            raise AssertionError(f"{what}: the planner exited ({proc.returncode}): "
                                 f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _mission(tmp: Path, name: str, key: Path, attack: bool) -> tuple[dict, dict, dict, Any]:
    """One ``hazfleet run`` against a fresh ``hazfleet sim``; with ``attack``, the attacker
    strikes once round 2's UAVs report. Returns (summary, replay --json, the sim's
    signing counters, the attacker)."""
    sim = Sim(key)
    radio = Radio([sim.address(i) for i in range(len(sim.nodes))])
    attacker = Attacker() if attack else None
    out = tmp / name
    journal = out / "journal.sqlite"
    try:
        args = [a for c in radio.connects() for a in ("--connect", c)]
        run = _hazfleet("run", str(SC1), "--seed", str(SEED), *args, "--time-scale",
                        f"{SPEEDUP:g}", "--zenoh-listen", free_local_endpoint(), "--out",
                        str(out), "--signing-key", str(key))
        if attacker is not None:
            _wait("a reading in round 2", lambda: _journal_rows(
                journal, "SELECT seq FROM events WHERE kind = 'reading' AND round = 2"), run)
            with radio.lock:
                up = {i: list(v) for i, v in radio.up.items()}
                down = {i: list(v) for i, v in radio.down.items()}
                planner = dict(radio.planner)
            sysids = [s for s, _ in sim.nodes]
            uav = 1
            for i, sysid in enumerate(sysids):
                dest = sim.address(i)
                if sysid != 250:
                    attacker.hit_vehicle(sysid, dest)
                for buf in _pick(up.get(i, []), (MISSION_COUNT, COMMAND_LONG)):
                    attacker.replay(sysid, buf, dest)
            for i in range(len(sysids)):
                attacker.hit_planner("planner", planner[i], uav)
                for buf in _pick(down.get(i, []), (HEARTBEAT, DEBUG_FLOAT_ARRAY)):
                    attacker.replay("planner", buf, planner[i])
                    if _msg_id(buf) == DEBUG_FLOAT_ARRAY:
                        attacker.replay("planner", buf, planner[(i + 1) % len(sysids)])
        try:
            _out, err = run.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            run.kill()
            _out, err = run.communicate()
            raise AssertionError(f"the planner did not finish: {err[-2000:]}") from None
        assert run.returncode == 0, err[-2000:]
        assert "signing: " in _out
    finally:
        sim_counts = sim.stop()
        radio.close()
        if attacker is not None:
            attacker.close()
    summary = json.loads((out / "summary.json").read_text())
    replayed = subprocess.run([sys.executable, "-m", "planner.cli", "replay", str(journal),
                               "--json"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert replayed.returncode == 0, replayed.stderr[-2000:]
    # the key is nowhere in the journal: the command line records the file's path
    blob = journal.read_bytes()
    k = passphrase_key(PASSPHRASE)
    assert k not in blob and k.hex().encode() not in blob and PASSPHRASE.encode() not in blob
    argv = _journal_rows(journal, "SELECT argv FROM sessions")
    assert argv and str(key) in argv[0][0]
    return summary, json.loads(replayed.stdout), sim_counts, attacker


@pytest.mark.timeout(600)
def test_run_against_sim_attacker_changes_nothing_and_every_attempt_is_counted(tmp_path):
    key = tmp_path / "fleet.key"
    key.write_text(PASSPHRASE + "\n")
    ref_summary, ref_rounds, ref_sim, _ = _mission(tmp_path, "ref", key, attack=False)
    summary, rounds, sim_counts, attacker = _mission(tmp_path, "attacked", key, attack=True)
    assert attacker is not None and attacker.sent > 0
    attacker.check_coverage()
    strip = lambda s: {k: v for k, v in s.items()  # noqa: E731
                       if k not in ("signing", "wall_seconds", "journal")}
    assert strip(summary) == strip(ref_summary)
    # what the mission did, round by round (the journal's event count varies with timing)
    for k in ("rounds", "last_closed_round", "finished", "ok"):
        assert rounds[k] == ref_rounds[k], k
    assert summary["finished"] is True
    headless = run_episode(load_scenario(SC1), "bucb", SEED)
    assert summary["termination_round"] == headless.metrics.termination_round
    want_routes = [(r.sensing_routes, r.cleaning_routes) for r in headless.rounds]
    have_routes = [("|".join(f"{v}:{'-'.join(map(str, s))}" for v, s in r["sensing_routes"].items()),
                    "|".join(f"{v}:{'-'.join(map(str, s))}" for v, s in r["cleaning_routes"].items()))
                   for r in rounds["rounds"]]
    assert have_routes == want_routes
    # counted: nothing dropped without the attacker; exactly the attack with it
    assert _counts(ref_summary["signing"]) == _want(Counter())
    assert all(_counts(c) == _want(Counter()) for c in ref_sim.values()), ref_sim
    assert _counts(summary["signing"]) == _want(attacker.expected["planner"])
    assert set(sim_counts) == set(ref_sim) and len(sim_counts) == 5
    for sysid, c in sim_counts.items():
        assert _counts(c) == _want(attacker.expected.get(sysid, Counter())), (sysid, c)
    assert all(attacker.expected[s]["replayed"] > 0 for s in attacker.expected if s != 250)
