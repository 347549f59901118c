"""Benchmark: how many simulated vehicles one core carries, and how fast 10 of them can run.

1. **CPU share at 1x.** 50 vehicles (25 UAVs, 25 rovers) heartbeat at 1 Hz and
   stream GLOBAL_POSITION_INT at 10 Hz of sim time (plus SYS_STATUS,
   EXTENDED_SYS_STATE and MISSION_CURRENT at 1 Hz), all sent to one ground
   socket. The simulator runs in a child process; its ``time.process_time``
   over a fixed window, divided by the window, is the share of one core.
2. **Highest speedup keeping the rates.** 10 vehicles at increasing speedups;
   at a ground-side socket (this process) each vehicle must deliver >= 90 % of
   ``10 Hz x speedup`` positions and ``1 Hz x speedup`` heartbeats. The
   highest passing speedup is reported (the search stops at the first failure).

Everything stops by itself: every child has a hard timeout and the whole run a
deadline. Run: ``.venv/bin/python benchmarks/sim_scale.py [--window 3]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEARTBEAT, GLOBAL_POSITION_INT = 0, 33
SPEEDUPS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)


# ------------------------------------------------------------------ child side
async def _child(vehicles: int, speedup: float, window: float, port: int) -> None:
    from hazmodel.scenario import parse_scenario
    from sitl_sim.fleet import FleetOptions, SimFleet

    uavs = vehicles // 2
    sc = parse_scenario(f'name = "bench"\n[fleet]\nuavs = {uavs}\nugvs = {vehicles - uavs}\n')
    opts = FleetOptions(speedup=speedup, remote=("127.0.0.1", port), position_hz=10.0)
    async with SimFleet(sc, opts):
        await asyncio.sleep(0.5)  # warm-up
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        cpu0, wall0 = time.process_time(), time.monotonic()
        await asyncio.sleep(window)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
    sys.stdout.write(json.dumps({"cpu": cpu, "wall": wall}) + "\n")
    sys.stdout.flush()


# ----------------------------------------------------------------- parent side
def _ground_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    return sock


def _run(vehicles: int, speedup: float, window: float, deadline: float) -> dict:
    """One child run; count (sysid, msgid) arriving during its measurement window."""
    sock = _ground_socket()
    port = sock.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, __file__, "--child", str(vehicles), str(speedup), str(window), str(port)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            env=env, cwd=ROOT)
    counts: Counter = Counter()
    try:
        os.set_blocking(proc.stdout.fileno(), False)
        buf = ""
        t_ready = None
        hard_stop = min(deadline, time.monotonic() + window + 30.0)
        result = None
        while time.monotonic() < hard_stop:
            try:
                data = sock.recv(2048)
                if t_ready is not None and time.monotonic() - t_ready <= window:
                    # one MAVLink 2 packet per datagram: sysid at [5], msgid at [7:10]
                    if len(data) >= 10 and data[0] == 0xFD:
                        counts[(data[5], int.from_bytes(data[7:10], "little"))] += 1
            except TimeoutError:
                pass
            chunk = proc.stdout.read()
            if chunk:
                buf += chunk.decode()
            if t_ready is None and "ready\n" in buf:
                t_ready = time.monotonic()
            if "\n{" in buf or buf.startswith("{"):
                line = buf[buf.index("{"):].split("\n", 1)[0]
                if line.endswith("}"):
                    result = json.loads(line)
                    break
        if result is None:
            raise TimeoutError(f"child run ({vehicles} vehicles, {speedup}x) did not finish")
        return {"cpu": result["cpu"], "wall": result["wall"], "counts": counts,
                "window": window}
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        sock.close()


def _rates(run: dict, vehicles: int) -> tuple[float, float]:
    """Worst per-vehicle positions/s and heartbeats/s at the ground."""
    w = run["window"]
    pos = [run["counts"][(s, GLOBAL_POSITION_INT)] / w for s in range(1, vehicles + 1)]
    hb = [run["counts"][(s, HEARTBEAT)] / w for s in range(1, vehicles + 1)]
    return min(pos), min(hb)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--window", type=float, default=3.0, help="measurement window, s (default 3)")
    p.add_argument("--vehicles", type=int, default=50, help="vehicles for the CPU test")
    p.add_argument("--rate-vehicles", type=int, default=10, help="vehicles for the speedup test")
    p.add_argument("--budget", type=float, default=150.0, help="stop everything after S seconds")
    p.add_argument("--child", nargs=4, metavar=("N", "X", "W", "PORT"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        n, x, w, port = args.child
        asyncio.run(_child(int(n), float(x), float(w), int(port)))
        return 0
    deadline = time.monotonic() + args.budget

    run = _run(args.vehicles, 1.0, args.window, deadline)
    share = run["cpu"] / run["wall"]
    total = sum(run["counts"].values()) / run["window"]
    pos, hb = _rates(run, args.vehicles)
    print(f"{args.vehicles} vehicles at 1x: {100 * share:.1f} % of one core "
          f"(process_time {run['cpu']:.2f} s over {run['wall']:.2f} s); "
          f"ground got {total:.0f} msg/s, worst vehicle {pos:.1f} pos/s, {hb:.2f} hb/s")

    best = None
    for speedup in SPEEDUPS:
        if time.monotonic() > deadline - 10:
            print("(budget exhausted; stopping the search)")
            break
        window = max(1.0, args.window / 2)
        try:
            run = _run(args.rate_vehicles, float(speedup), window, deadline)
        except TimeoutError as exc:
            print(f"{speedup:>5}x: {exc}")
            break
        pos, hb = _rates(run, args.rate_vehicles)
        ok = pos >= 0.9 * 10 * speedup and hb >= 0.9 * speedup
        print(f"{speedup:>5}x: worst vehicle {pos:8.1f} pos/s (want {10 * speedup}), "
              f"{hb:7.1f} hb/s (want {speedup}), sim CPU {100 * run['cpu'] / run['wall']:.0f} % "
              f"-> {'ok' if ok else 'falls behind'}")
        if not ok:
            break
        best = speedup
    print(f"highest speedup at which {args.rate_vehicles} vehicles keep their telemetry rates: "
          f"{best}x" if best else "no speedup kept the rates")
    return 0


if __name__ == "__main__":
    sys.exit(main())
