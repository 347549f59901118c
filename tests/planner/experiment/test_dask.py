"""``hazfleet experiment --dask``: the sweep on a real Dask distributed cluster (loopback)."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.processes import stop_all
from tests.waiting import wait_until

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[3]
SC1 = str(ROOT / "missions" / "scenario1.toml")
SWEEP = ["experiment", SC1, "--strategies", "bucb,random", "--seeds", "6"]


def _hazfleet(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "planner.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err[-3000:]
    return out


def _wait_for_a_stored_run(out: Path, proc: subprocess.Popen, deadline_s: float = 120.0) -> None:
    """Wait (a generous deadline, not a measured duration) until the first run is on disk."""
    wait_until(lambda: bool(list((out / "runs").glob("*.json"))), deadline_s,
               "the sweep's first stored run",
               alive=lambda: None if proc.poll() is None
               else f"the sweep ended first: {proc.stderr.read()[-3000:]}")


def _same_files(a: Path, b: Path) -> None:
    for name in ("runs.csv", "rounds.csv", "summary.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.fixture(scope="module")
def pool_run(tmp_path_factory) -> Path:
    """The reference: the same sweep in the process pool (2 workers)."""
    out = tmp_path_factory.mktemp("pool") / "out"
    _finish(_hazfleet(*SWEEP, "--workers", "2", "--out", str(out)))
    return out


@pytest.mark.timeout(300)
def test_dask_local_gives_the_process_pools_files(tmp_path, pool_run):
    """``--dask local`` (a LocalCluster of 2 worker processes) writes runs.csv, rounds.csv
    and summary.json byte-identical to ``--workers 2``."""
    out = tmp_path / "out"
    said = _finish(_hazfleet(*SWEEP, "--workers", "2", "--dask", "local", "--out", str(out)))
    assert "with Dask local" in said
    _same_files(out, pool_run)


@pytest.mark.timeout(300)
def test_a_worker_killed_mid_sweep_costs_only_its_runs(tmp_path, pool_run):
    """An existing cluster (scheduler and 2 workers on loopback); one worker is SIGKILLed
    once the first run is on disk. Dask runs the dead worker's runs again elsewhere: the
    sweep finishes with every run exactly once and the process pool's files."""
    from distributed import Client, LocalCluster

    out = tmp_path / "out"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      scheduler_port=0, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = client.run(os.getpid)
        proc = _hazfleet(*SWEEP, "--dask", cluster.scheduler_address, "--out", str(out))
        _wait_for_a_stored_run(out, proc)
        victim = sorted(pids.values())[0]
        os.kill(victim, signal.SIGKILL)
        _finish(proc)
        assert victim not in client.run(os.getpid).values()  # it died (and was replaced)
    _same_files(out, pool_run)
    rows = list(csv.DictReader((out / "runs.csv").open()))
    keys = [(r["strategy"], r["seed"]) for r in rows]
    assert len(keys) == len(set(keys)) == 12
    assert len(list((out / "runs").glob("*.json"))) == 12



@pytest.mark.timeout(300)
def test_a_cluster_started_with_dask_scheduler_and_dask_worker_gives_the_pools_files(
        tmp_path, pool_run):
    """A cluster as a field team starts one: ``dask scheduler`` and two ``dask worker``
    processes from the command line, on loopback at ports the OS picks (the address read
    from ``--scheduler-file``). ``--dask tcp://...`` against it writes the process pool's
    files byte for byte, and the cluster's processes are all stopped afterwards."""
    import json

    from distributed import Client

    sched_file = tmp_path / "scheduler.json"
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL, "cwd": ROOT}
    procs = [subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)], **quiet)]
    try:
        wait_until(lambda: sched_file.exists() and bool(sched_file.read_text().strip()), 120,
                   "dask scheduler's scheduler file",
                   alive=lambda: None if procs[0].poll() is None
                   else f"dask scheduler exited with {procs[0].returncode}")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        procs += [subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--host", "127.0.0.1",
             "--nthreads", "1", "--no-dashboard"], **quiet) for _ in range(2)]
        with Client(address, timeout="60s") as client:
            client.wait_for_workers(2, timeout=120)
        out = tmp_path / "out"
        said = _finish(_hazfleet(*SWEEP, "--dask", address, "--out", str(out)))
        assert address in said
        _same_files(out, pool_run)
    finally:
        stop_all(procs[::-1])  # workers first
    assert all(proc.returncode is not None for proc in procs)


def test_an_unreachable_scheduler_is_one_line_and_exit_1(tmp_path):
    """``--dask tcp://127.0.0.1:1`` (nothing listens): one line naming the address, exit 1."""
    proc = _hazfleet(*SWEEP, "--dask", "tcp://127.0.0.1:1", "--out", str(tmp_path / "o"))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "tcp://127.0.0.1:1" in lines[0], err
