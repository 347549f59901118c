"""The paper's experiment: many headless runs in parallel, written to CSV and JSON.

Every (scenario, strategy, seed, rho_max[, baseline score scale]) is one task, run by
:func:`planner.experiment.headless.run_episode` in a worker process (spawn start method;
forked children of a process with a Zenoh session hang). A task is plain data: a
strategy's name, and for a parameter set of the model policy (an ablation's) the frozen
parameters with it (:attr:`Task.policy`), so it pickles to a worker or a Dask cluster. Results are written
in task order, so the files do not depend on which worker finished first. Every run
is also kept on disk as it finishes (:class:`RunStore`), so an interrupted sweep
resumes where it stopped.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import multiprocessing
import os
import signal
import statistics
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from hazmodel.errors import ScenarioError
from hazmodel.scenario import Scenario, scenario_from_stored
from planner.errors import PlannerError
from planner.experiment.headless import EpisodeResult, run_episode
from planner.metrics import (
    EpisodeMetrics,
    RoundTrace,
    estimate_header,
    name_columns,
    truth_columns,
)
from planner.report.paper import paper_termination
from planner.routing.starts import solver_threads
from planner.strategies.model import PolicyParams

log = logging.getLogger(__name__)

# the baselines' score scale is the last column (the first ones are the paper's keys)
RUN_COLUMNS = ["scenario", "strategy", "seed", "rho_max"] + [
    f.name for f in fields(EpisodeMetrics)
] + ["baseline_score_scale"]
ROUND_COLUMNS = ["scenario", "strategy", "seed", "rho_max"] + [
    f.name for f in fields(RoundTrace)
] + ["baseline_score_scale"]
#: rounds.csv's columns of a sweep with named sites (the team's file): routes by name
NAME_COLUMNS = ["sensing_route_names", "cleaning_route_names"]
METRICS = ("termination_round", "cumulative_hazard", "cleaning_rate", "final_mae",
           "final_mae_before_cleaning")


@dataclass(frozen=True)
class Task:
    scenario: Scenario
    strategy: str
    seed: int
    rho_max: float | None  # None: the scenario's own growth_rate_max
    # the baselines' score scale of a scale sweep (the scenario already carries it); None:
    # the scenario's own, and the run's key does not name it
    score_scale: float | None = None
    # the model policy's parameters, run under the name ``strategy`` (an ablation's
    # parameter set, benchmarks/ablation.py); None: the registered strategy of that name
    policy: PolicyParams | None = None
    # the world's values of a truth sweep (--truth-set; the scenario already carries them
    # in its [truth]) as (key, value) pairs; None: the scenario's own, unnamed in the key
    truth: tuple[tuple[str, Any], ...] | None = None


#: strategies whose scores the baseline score scale does not touch (a scale sweep runs
#: them once per scenario, rho_max and seed, at the scenario's own scale)
SCALE_FREE = frozenset({"bucb", "oracle"})


def make_tasks(
    scenarios: Sequence[Scenario], strategies: Sequence[str], seeds: Sequence[int],
    rho_max: Sequence[float | None] = (None,),
    score_scales: Sequence[float | None] = (None,),
    policies: Mapping[str, PolicyParams] | None = None,
    truths: Sequence[Mapping[str, Any] | None] = (None,),
) -> list[Task]:
    """Every run of a sweep, in the order the files list them: scenario, truth, rho_max,
    score scale, strategy, seed. With ``truths`` (a truth sweep), each scenario runs once
    per truth, its ``[truth]`` overridden with it (the planner's ``[hazard]`` unchanged).
    With ``score_scales`` (a scale sweep), each baseline runs at every scale, each
    scenario overridden with ``scoring.baseline_score_scale``; BUCB and the Oracle
    (:data:`SCALE_FREE`) run once, at the scenario's own scale. A strategy
    named in ``policies`` is the model policy with those parameters (:attr:`Task.policy`)."""
    policies = policies or {}
    tasks: list[Task] = []
    scaled = list(score_scales) != [None]
    for base in scenarios:
        for truth in truths:
            sc = base if truth is None else base.with_overrides(truth=dict(truth))
            named = None if truth is None else tuple(truth.items())
            variants = {s: sc if s is None else sc.with_overrides(
                scoring={"baseline_score_scale": float(s)}) for s in score_scales}
            for rho in rho_max:
                if scaled:
                    for strategy in strategies:
                        if strategy in SCALE_FREE:
                            tasks.extend(Task(sc, strategy, seed, rho,
                                              policy=policies.get(strategy), truth=named)
                                         for seed in seeds)
                for scale in score_scales:
                    for strategy in strategies:
                        if scaled and strategy in SCALE_FREE:
                            continue
                        tasks.extend(Task(variants[scale], strategy, seed, rho, scale,
                                          policies.get(strategy), named) for seed in seeds)
    return tasks


def _key_value(value: Any) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    return str(value).lower()


def task_key(task: Task) -> str:
    """A file-safe name of one run: ``scenario1__bucb__rho-default__seed7`` (in a score-scale
    sweep ``scenario1__random__rho-default__scale-10.0__seed7``, in a truth sweep
    ``scenario1__bucb__truth-noise_std-10.0__rho-default__seed7``)."""
    rho = "default" if task.rho_max is None else repr(float(task.rho_max))
    scale = "" if task.score_scale is None else f"__scale-{float(task.score_scale)!r}"
    truth = "" if task.truth is None else "__truth-" + "-".join(
        f"{k}-{_key_value(v)}" for k, v in task.truth)
    return f"{task.scenario.name}__{task.strategy}{truth}__rho-{rho}{scale}__seed{task.seed}"


@dataclass(frozen=True)
class SweepResult(EpisodeResult):
    """One run of a sweep: the episode and the baselines' score scale it ran with."""

    baseline_score_scale: float = 1.0

    def run_row(self) -> dict:
        return {**super().run_row(), "baseline_score_scale": self.baseline_score_scale}

    def round_rows(self) -> list[dict]:
        return [{**row, "baseline_score_scale": self.baseline_score_scale}
                for row in super().round_rows()]


def _sweep_result(task: Task, result: EpisodeResult) -> SweepResult:
    if isinstance(result, SweepResult):
        return result
    return SweepResult(scenario=result.scenario, strategy=result.strategy, seed=result.seed,
                       rho_max=result.rho_max, metrics=result.metrics, rounds=result.rounds,
                       truth=result.truth, estimates=result.estimates,
                       baseline_score_scale=float(task.scenario.scoring.baseline_score_scale))


class StoreError(PlannerError):
    """A finished run on disk that does not belong to the sweep being resumed."""


class RunStore:
    """Every finished run on disk as it finishes: ``DIR/runs/<task key>.json``, written
    atomically (a temporary file renamed), with the scenario it ran (and the policy
    parameters of a parameter set, under ``policy``), so that an interrupted sweep resumes
    with the runs it has (:meth:`load`), a different sweep is told apart, and the report
    can run a stored run again. Floats go through JSON exactly, so resumed outputs are
    byte-identical.
    """

    def __init__(self, out: Path) -> None:
        self.dir = Path(out) / "runs"

    def clear(self) -> None:
        if self.dir.is_dir():
            for path in self.dir.glob("*.json"):
                path.unlink()

    def save(self, task: Task, result: EpisodeResult) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        stored = asdict(result)
        for key in ("truth", "estimates"):  # a run without is stored as before they existed
            if not stored.get(key):
                stored.pop(key, None)
        body = {"scenario": task.scenario.model_dump(mode="json"), "result": stored}
        if task.policy is not None:
            body["policy"] = asdict(task.policy)
        path = self.dir / f"{task_key(task)}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(body) + "\n", encoding="utf-8")
        os.replace(tmp, path)

    def load(self, task: Task) -> EpisodeResult | None:
        """The stored result of ``task``, or None. Raises StoreError if the stored run is of
        another scenario (same name, other contents) or unreadable."""
        path = self.dir / f"{task_key(task)}.json"
        if not path.exists():
            return None
        try:
            body = json.loads(path.read_text(encoding="utf-8"))
            if _stored_scenario(body["scenario"], path) != task.scenario:
                raise StoreError(f"{path}: was run with another {task.scenario.name} "
                                 "(scenario file or options changed); use a new --out")
            if body.get("policy") != (None if task.policy is None else asdict(task.policy)):
                raise StoreError(f"{path}: was run with other parameters of "
                                 f"{task.strategy}; use a new --out")
            r = body["result"]
            return _sweep_result(task, EpisodeResult(
                scenario=r["scenario"], strategy=r["strategy"], seed=r["seed"],
                rho_max=r["rho_max"], metrics=EpisodeMetrics(**r["metrics"]),
                rounds=tuple(RoundTrace(**t) for t in r["rounds"]),
                truth=tuple(tuple(t) for t in r.get("truth", ())),
                estimates=tuple(dict(e) for e in r.get("estimates", ()))))
        except StoreError:
            raise
        except (ValueError, KeyError, TypeError) as error:
            raise StoreError(f"{path}: unreadable stored run ({error}); delete it to run it "
                             "again") from None


def _stored_scenario(data: object, path: Path) -> Scenario:
    """The scenario a run was stored with, validated (not compared as stored: a run stored
    with the flat routing keys of before issue 23 is the same scenario nested)."""
    try:
        return scenario_from_stored(data, "its scenario")
    except ScenarioError as error:
        raise StoreError(f"{path}: was run with a scenario this version cannot read "
                         f"({error}); use a new --out") from None


def _run(task: Task) -> SweepResult:
    return _sweep_result(task, run_episode(task.scenario, task.strategy, task.seed,
                                           task.rho_max, policy=task.policy))


def _quiet_worker(threads: int | None = None) -> None:
    """Workers report through pickled results only; silence their stdout. With
    ``threads``, each solve's searches share that many threads (the machine's
    cores split between the workers; the routes do not depend on it).

    HiGHS (the cleaning MIP) now and then prints a debug line with a raw
    printf that no option turns off; in a worker it would cut into the
    progress bar and the summary table.
    """
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)
    # Ctrl-C reaches the whole process group: the parent alone decides what stops
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if threads is not None:
        os.environ.setdefault("HAZFLEET_SOLVER_THREADS", str(threads))


class Interrupted(Exception):  # noqa: N818 (it is a stop, not an error)
    """The sweep was stopped (Ctrl-C, SIGTERM): ``done`` holds the runs that finished,
    in task order."""

    def __init__(self, signum: int, done: list[EpisodeResult]) -> None:
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum
        self.done = done


def run_tasks(
    tasks: Sequence[Task], workers: int = 1,
    on_done: Callable[[EpisodeResult], None] | None = None,
    store: RunStore | None = None,
    dask: str | None = None,
) -> list[EpisodeResult]:
    """Run every task; results come back in task order, whoever ran them and in whatever
    order they finished.

    By default in ``workers`` spawned processes; with ``dask`` on a Dask distributed
    cluster (``tcp://HOST:8786``, or ``local`` for a LocalCluster of ``workers``
    processes), where a worker that dies costs only its runs, which Dask runs again
    elsewhere. With a ``store``, runs it already holds are taken from it and every run
    that finishes is saved to it at once. SIGINT or SIGTERM stops the sweep at once and
    raises :class:`Interrupted` with the runs that finished (stored ones included).
    """
    results: list[EpisodeResult | None] = [None] * len(tasks)
    if store is not None:
        for i, task in enumerate(tasks):
            results[i] = store.load(task)
    todo = [i for i, r in enumerate(results) if r is None]

    stop: list[int] = []
    # A signal that lands while a finished run is being recorded waits until it is
    # recorded whole (in ``results`` and on disk), so what is counted is what is stored.
    recording = [False]

    def finished(i: int, result: EpisodeResult) -> None:
        recording[0] = True
        try:
            if store is not None:
                store.save(tasks[i], result)
            results[i] = result
            if on_done:
                on_done(result)
        finally:
            recording[0] = False
        if stop:
            raise KeyboardInterrupt

    def on_signal(signum: int, _frame: object) -> None:
        stop.append(signum)
        if not recording[0]:
            raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        if todo and dask is None:
            _run_in_pool(tasks, todo, workers, finished)
        elif todo:
            _run_on_dask(tasks, todo, dask, workers, finished)
    except KeyboardInterrupt:
        raise Interrupted(stop[0] if stop else signal.SIGINT,
                          [r for r in results if r is not None]) from None
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return results  # type: ignore[return-value]


def _run_in_pool(tasks: Sequence[Task], todo: list[int], workers: int,
                 finished: Callable[[int, EpisodeResult], None]) -> None:
    ctx = multiprocessing.get_context("spawn")
    workers = max(1, workers)
    threads = max(1, solver_threads() // workers)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                               initializer=_quiet_worker, initargs=(threads,))
    try:
        futures = {pool.submit(_run, tasks[i]): i for i in todo}
        for future in as_completed(futures):
            finished(futures[future], future.result())
    except KeyboardInterrupt:
        processes = list(getattr(pool, "_processes", {}).values())
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()
        for proc in processes:
            proc.join(5)
        # shutdown(wait=False) lets go of the pool's manager thread, which closes its
        # wake-up pipe when it ends; CPython 3.11's exit hook writes to that pipe without
        # its lock, and if the thread is still closing it then, the exit prints an
        # OSError traceback (EBADF) after our last line. Let it end first.
        if manager is not None:
            manager.join(10)
        raise
    finally:
        pool.shutdown(wait=True)


def _quiet_stdout() -> None:
    """A Dask worker's stdout goes nowhere (the HiGHS lines of :func:`_quiet_worker`)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.close(devnull)


def _run_on_dask(tasks: Sequence[Task], todo: list[int], address: str, workers: int,
                 finished: Callable[[int, EpisodeResult], None]) -> None:
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_completed
    except ImportError:
        raise PlannerError("--dask needs Dask: pip install -e '.[dask]'") from None
    cluster = None
    try:
        if address == "local":
            cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1,
                                   processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
        else:
            client = Client(address, timeout=10)
    except (OSError, TimeoutError) as error:
        if cluster is not None:
            cluster.close()
        raise PlannerError(f"--dask {address}: no Dask scheduler answers ({error})") from None
    futures: dict = {}
    try:
        client.run(_quiet_stdout)
        # one key per run: a rerun of the same sweep is the same work (pure), and a task on
        # a worker that died is run again elsewhere (retries)
        futures = {client.submit(_run, tasks[i], key=f"hazfleet-{task_key(tasks[i])}",
                                 retries=3): i for i in todo}
        for future in dask_completed(list(futures)):
            finished(futures[future], future.result())
    except KeyboardInterrupt:
        client.cancel(list(futures))
        raise
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _stats(values: list[float]) -> dict[str, float]:
    return {
        "median": float(statistics.median(values)),
        "mean": float(statistics.fmean(values)),
        "std": float(statistics.stdev(values)) if len(values) > 1 else 0.0,
    }


def _scale(result: EpisodeResult) -> float:
    return float(getattr(result, "baseline_score_scale", 1.0))


def summarise(results: Sequence[EpisodeResult]) -> list[dict]:
    """One entry per (scenario, strategy, rho_max, baseline score scale, truth), in
    first-seen order; a run with a ``[truth]`` has its ``truth_KEY`` and ``assumed_KEY``."""
    groups: dict[tuple, list[EpisodeResult]] = {}
    for r in results:
        groups.setdefault((r.scenario, r.strategy, r.rho_max, _scale(r), r.truth), []).append(r)
    summary = []
    for (scenario, strategy, rho, scale, truth), runs in groups.items():
        entry = {"scenario": scenario, "strategy": strategy, "rho_max": rho,
                 "baseline_score_scale": scale, **truth_columns(truth), "n": len(runs),
                 "cleared_fraction": sum(r.metrics.cleared for r in runs) / len(runs)}
        for name in METRICS:
            entry[name] = _stats([float(getattr(r.metrics, name)) for r in runs])
        summary.append(entry)
    return summary


def _csv_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    return value


def write_outputs(out: Path, results: Sequence[EpisodeResult],
                  names: Mapping[str, Sequence[str]] | None = None) -> list[dict]:
    """Write runs.csv, rounds.csv and summary.json into ``out``; return the summary.
    ``names``: each scenario's site names (:meth:`Scenario.site_names`); when a scenario
    has named sites, rounds.csv also has the routes by name."""
    named = {k: v for k, v in (names or {}).items() if any(v)}
    # a sweep with a [truth]: its keys' columns, the world's and the planner's, at the end
    truth = list(dict.fromkeys(k for r in results for k in r.truth_columns()))
    # a learning strategy's estimates (est_ columns), empty in the rows of the others
    est = estimate_header(k for r in results for e in r.estimates for k in e)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "runs.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, RUN_COLUMNS + truth, restval="")
        w.writeheader()
        for r in results:
            w.writerow({k: _csv_value(v) for k, v in r.run_row().items()})
    with (out / "rounds.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, ROUND_COLUMNS + (NAME_COLUMNS if named else []) + truth + est,
                           restval="")
        w.writeheader()
        for r in results:
            for row in r.round_rows():
                if named:
                    row = {**row, **name_columns(row, named.get(r.scenario, ()))}
                w.writerow({k: _csv_value(v) for k, v in row.items()})
    summary = summarise(results)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def format_summary(summary: Sequence[dict]) -> str:
    """The summary in the paper's form, median (mean +- std), beside the paper's numbers."""
    cols = [("scenario", 10), ("strategy", 15), ("rho_max", 7), ("scale", 5), ("n", 4),
            ("cleared", 7),
            ("termination round", 22), ("paper", 20), ("cum. hazard", 11),
            ("cleaning rate", 13), ("final MAE", 9)]

    def row(values) -> str:
        return "  ".join(f"{v:<{w}}" for v, (_, w) in zip(values, cols)).rstrip()

    truth = any(k.startswith("truth_") for e in summary for k in e)
    if truth:  # the world's values beside the planner's (in brackets)
        cols.append(("truth (assumed)", 15))
    lines = [row(name for name, _ in cols)]
    lines.append("-" * len(lines[0]))
    for e in summary:
        t = e["termination_round"]
        told = [" ".join(f"{k[6:]}={e[k]!s} ({e['assumed_' + k[6:]]!s})" for k in e
                         if k.startswith("truth_"))] if truth else []
        lines.append(row([
            e["scenario"], e["strategy"], f"{e['rho_max']:g}",
            f"{e.get('baseline_score_scale', 1.0):g}", e["n"],
            f"{100 * e['cleared_fraction']:.0f}%",
            f"{t['median']:g} ({t['mean']:.2f} +- {t['std']:.2f})",
            paper_termination(e["scenario"], e["strategy"], e["rho_max"]),
            f"{e['cumulative_hazard']['mean']:.0f}", f"{e['cleaning_rate']['mean']:.2f}",
            f"{e['final_mae']['mean']:.3f}", *told,
        ]))
    return "\n".join(lines)
