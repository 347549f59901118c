"""The README cannot go stale: its tour runs, its commands parse, the paths it names exist.

The README's tour marks each command block with ``<!-- tour: NAME -->`` right before a
fenced ``sh`` block. The tests here run every such block as real processes, as a user
types them, with short settings: few seeds and rounds, the largest speedups,
``--monitor none``, output folders under the test's ``tmp_path`` (every argument that
starts with ``out/``) and ports the OS picks (the README's ``tcp/127.0.0.1:7447`` and the
simulator's fixed ports are replaced). Processes left running (a simulator, a monitor, a
slow rehearsal) are stopped at the end with :mod:`tests.processes`.

The static checks: ``README.md`` stays within 300 lines, every ``hazfleet`` command of
its ``sh`` blocks parses with the real argument parser, the first two lines' commands are
the ones ``.ci/run`` runs, and every code path, module and object the README and
``docs/`` name exists (a path under one of the repository's folders, a dotted name under
one of its packages, a relative link).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import re
import shlex
import signal
import subprocess
import sys
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from planner.bus.endpoints import free_local_endpoint
from tests.processes import stop
from tests.waiting import wait_until

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
MAX_LINES = 300

_TOUR = re.compile(r"<!--\s*tour:\s*([a-z][a-z-]*)\s*-->\s*\n```sh\n(.*?)```", re.S)
_SH_BLOCK = re.compile(r"```sh\n(.*?)```", re.S)
# the tour, in the README's order (tests below pick their blocks by name)
TOUR = ("rehearse", "watch", "vehicles", "replay", "experiment", "report")
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
SIM_BASE_PORT = 14540  # hazfleet sim's default --base-port: vehicle N on P + N, the world on P
WORLD_SYSID = 250


# ----------------------------------------------------------------------------- parsing


def _commands(body: str) -> list[list[str]]:
    """The commands of an ``sh`` block: one per line (``\\`` continues a line), comments
    dropped."""
    return [argv for line in body.replace("\\\n", " ").splitlines()
            if (argv := shlex.split(line, comments=True))]


def tour() -> dict[str, list[list[str]]]:
    """Each marked block of the README's tour: its name and its commands."""
    return {name: _commands(body) for name, body in _TOUR.findall(README.read_text("utf-8"))}


def _block(name: str) -> list[list[str]]:
    blocks = tour()
    assert name in blocks, f"README.md: no tour block marked <!-- tour: {name} -->"
    return blocks[name]


# ----------------------------------------------------------------------------- short settings


def _with(argv: list[str], option: str, value: str | None = None) -> list[str]:
    """``argv`` with ``option`` set to ``value`` (replaced where given, else added); a flag
    when ``value`` is None."""
    out = list(argv)
    if option in out:
        i = out.index(option)
        if value is not None:
            out[i + 1] = value
        return out
    return out + ([option] if value is None else [option, value])


def _value(argv: list[str], option: str) -> str:
    return argv[argv.index(option) + 1]


def _shorten(argv: list[str], tmp: Path, endpoint: str) -> list[str]:
    """A README command as the test runs it: ``hazfleet`` as this interpreter's
    ``planner.cli``, output under ``tmp``, the bus on ``endpoint``, short settings."""
    assert argv[0] == "hazfleet", f"a tour command starts with hazfleet: {argv}"
    args = [str(tmp / a) if a.startswith("out/") else a for a in argv[1:]]
    args = [endpoint if a == DEFAULT_ENDPOINT else a for a in args]
    command = args[0]
    if command == "rehearse":
        # the README's rehearsals use the default endpoint (where a plain monitor looks);
        # the test gives them one the OS picked
        args = _with(_with(args, "--monitor", "none"), "--zenoh-listen", endpoint)
    elif command == "monitor":
        args = _with(args, "--zenoh-connect", endpoint)
        if "--web" in args:
            args = _with(args, "--port", "0")
    elif command == "experiment":
        args = _with(_with(args, "--seeds", "1"), "--workers", "1")
        args += ["--set", "run.max_rounds=3"]
    elif command == "sim":
        args = _with(_with(args, "--base-port", "0"), "--speedup", "500")
        args = _with(args, "--telemetry-hz", "10")
    elif command == "run":
        args = _with(_with(args, "--time-scale", "500"), "--zenoh-listen", endpoint)
    return [sys.executable, "-m", "planner.cli", *args]


def _run(argv: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, (f"{' '.join(argv)}: exit {proc.returncode}\n"
                                  f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return proc


class Lines:
    """A background process whose output goes to files, read line by line (so a test can
    wait for a line without blocking on a pipe)."""

    def __init__(self, argv: list[str], logs: Path) -> None:
        self.argv, self.name = argv, argv[3]
        logs.mkdir(parents=True, exist_ok=True)
        self._out = logs / f"{self.name}.out"
        self._err = logs / f"{self.name}.err"
        with self._out.open("w") as out, self._err.open("w") as err:
            self.proc = subprocess.Popen(argv, cwd=ROOT, stdout=out, stderr=err, text=True)

    @property
    def lines(self) -> list[str]:
        return self._out.read_text("utf-8", errors="replace").splitlines()

    def exited(self) -> str | None:
        if self.proc.poll() is None:
            return None
        return (f"{self.name} exited ({self.proc.returncode}): "
                f"{self._err.read_text('utf-8', errors='replace')[-2000:]}")

    def wait_for(self, pattern: str, deadline_s: float = 90.0) -> re.Match:
        regex = re.compile(pattern)
        found: list[re.Match] = []

        def seen() -> bool:
            found[:] = [m for line in self.lines if (m := regex.search(line))]
            return bool(found)

        wait_until(seen, deadline_s, lambda: f"{pattern!r} from {self.name} "
                   f"(so far: {self.lines[-5:]})", alive=self.exited)
        return found[0]

    def stop(self, sig: int = signal.SIGTERM) -> int:
        stop(self.proc, sig, grace_s=30)
        return self.proc.returncode


@contextlib.contextmanager
def _background(argv: list[str], logs: Path) -> Iterator[Lines]:
    proc = Lines(argv, logs)
    try:
        yield proc
    finally:
        proc.stop()


# ----------------------------------------------------------------------------- the tour


def test_the_readme_holds_the_whole_tour_in_order():
    """Every step of the tour is a marked block, in the README's order, and the tour's
    section has no unmarked command block."""
    text = README.read_text("utf-8")
    assert tuple(tour()) == TOUR
    section = text[text.index("## A five-minute tour"):]
    section = section[:section.index("\n## ")]
    assert len(_SH_BLOCK.findall(section)) == len(_TOUR.findall(section)) == len(TOUR)


@pytest.mark.timeout(240)
def test_tour_rehearse_then_replay_its_journal(tmp_path):
    """Step 1 rehearses scenario 1 end to end (at the largest speedup); step 4 replays the
    journal step 1 wrote."""
    [rehearse] = _block("rehearse")
    argv = _with(_shorten(rehearse, tmp_path, free_local_endpoint()), "--speedup", "1000")
    proc = _run(argv)
    out = tmp_path / "out" / "rehearsal"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["cleared"] is True, proc.stdout[-2000:]
    assert (out / "rounds.csv").exists() and (out / "journal.sqlite").exists()
    [replay] = _block("replay")
    assert replay[-1] == "out/rehearsal/journal.sqlite"  # the journal step 1 writes
    done = _run(_shorten(replay, tmp_path, free_local_endpoint()))
    assert "replayed identically" in done.stdout


@pytest.mark.timeout(240)
def test_tour_watch_a_rehearsal_on_the_live_map(tmp_path):
    """Step 2: a rehearsal and ``hazfleet monitor --web`` joining it on one endpoint:
    the map's ``/state``, asked with the token of the URL it printed, shows the mission's
    sites and its round. Both are stopped once it
    does (the rehearsal by SIGTERM: exit 143; the monitor by Ctrl-C: exit 0)."""
    rehearse, monitor = _block("watch")
    # neither names an endpoint: the rehearsal listens where the monitor looks by default
    assert "--zenoh-listen" not in rehearse and "--zenoh-connect" not in monitor
    endpoint = free_local_endpoint()
    with _background(_shorten(rehearse, tmp_path, endpoint), tmp_path) as planner:
        planner.wait_for(r"^bus: ")
        with _background(_shorten(monitor, tmp_path, endpoint), tmp_path) as web:
            url = web.wait_for(r"live map of mission scenario1 at (http://\S+)").group(1)
            origin, _, token = url.partition("?")  # the page's token: ?token=...
            assert origin.endswith("/") and token.startswith("token=")
            state: dict = {}

            def shows_the_mission() -> bool:
                with urllib.request.urlopen(f"{origin}state?{token}", timeout=5) as reply:
                    state.update(json.load(reply))
                return state.get("round") is not None and len(state.get("sites", [])) == 20

            wait_until(shows_the_mission, 90, lambda: f"the map's state ({state})",
                       alive=lambda: web.exited() or planner.exited())
            assert web.stop(signal.SIGINT) == 0
        assert planner.stop(signal.SIGTERM) == 143


@pytest.mark.timeout(240)
def test_tour_run_against_a_simulated_fleet(tmp_path):
    """Step 3: ``hazfleet sim`` (on OS-picked ports instead of 14540 + N) and ``hazfleet
    run`` connected to every vehicle and the world: the fleet is found and round 1 flies
    and closes; then SIGTERM stops the planner (exit 143, the rounds so far written,
    the journal kept) and the simulator (exit 0)."""
    sim_cmd, run_cmd = _block("vehicles")
    with _background(_shorten(sim_cmd, tmp_path, free_local_endpoint()), tmp_path) as sim:
        ports: dict[int, str] = {}

        def every_vehicle() -> bool:
            for line in sim.lines:
                m = re.match(r"sysid=(\d+) kind=\w+ .*connect=(\S+)", line)
                if m:
                    ports[int(m.group(1))] = m.group(2)
            return WORLD_SYSID in ports

        wait_until(every_vehicle, 60, "hazfleet sim's lines", alive=sim.exited)
        argv = _shorten(run_cmd, tmp_path, "tcp/127.0.0.1:0")
        urls = [a for a in argv if a.startswith("udpout:")]
        assert len(urls) == len(ports)  # one --connect per vehicle and the world
        for url in urls:  # the README's fixed ports -> the ports the simulator printed
            port = int(url.rsplit(":", 1)[1]) - SIM_BASE_PORT
            argv[argv.index(url)] = ports[port or WORLD_SYSID]
        with _background(argv, tmp_path) as planner:
            planner.wait_for(r"^fleet: uav1=sysid 1, uav2=sysid 2, ugv1=sysid 3, ugv2=sysid 4")
            planner.wait_for(r"^round 1: \d+ readings, \d+ reports", deadline_s=120)
            assert planner.stop(signal.SIGTERM) == 143
        out = tmp_path / "out" / "run"
        summary = json.loads((out / "summary.json").read_text())
        assert summary["interrupted"] is True and summary["rounds"] >= 1
        assert (out / "journal.sqlite").exists()
        assert sim.stop(signal.SIGTERM) == 0


@pytest.mark.timeout(240)
def test_tour_experiment_then_report(tmp_path):
    """Step 5's sweep (one seed, three rounds a run) writes its files; step 6 draws the
    report of that folder."""
    [experiment] = _block("experiment")
    argv = _shorten(experiment, tmp_path, free_local_endpoint())
    _run(argv)
    out = tmp_path / "out" / "table5"
    strategies = _value(experiment, "--strategies").split(",")
    scenarios = [a for a in experiment if a.endswith(".toml")]
    rows = (out / "runs.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + len(strategies) * len(scenarios)
    assert (out / "rounds.csv").exists() and (out / "summary.json").exists()
    [report] = _block("report")
    assert report[-1] == "out/table5"  # the folder step 5 writes
    _run(_shorten(report, tmp_path, free_local_endpoint()))
    assert (out / "report" / "report.md").exists()
    assert list((out / "report").glob("*.png"))


# ----------------------------------------------------------------------------- static checks


def test_the_readme_is_at_most_300_lines():
    lines = len(README.read_text("utf-8").splitlines())
    assert lines <= MAX_LINES, f"README.md has {lines} lines (at most {MAX_LINES})"


def test_the_first_two_commands_are_the_main_job_and_the_tests_ci_runs():
    """The README opens with two commands: the first sets up and rehearses a mission, the
    second sets up and runs the test suite, which is what ``.ci/run`` runs."""
    first, second = (line.strip() for line in README.read_text("utf-8").splitlines()[2:4])
    assert first.startswith("python3 -m venv .venv && ") and " rehearse " in first
    assert second == ("python3 -m venv .venv && .venv/bin/pip install -e '.[test]' "
                      "&& .venv/bin/python -m pytest")
    assert f'"{second}"' in (ROOT / ".ci" / "run").read_text("utf-8")


def test_every_hazfleet_command_of_the_readme_parses():
    """Every ``hazfleet`` command in the README's ``sh`` blocks is accepted by the real
    argument parser: subcommands, options and their values (strategy names included)."""
    import planner.cli as cli

    cli._SUBCOMMAND_MODULES = cli._SUBCOMMAND_MODULES or cli._load_subcommand_modules()
    commands = [argv for body in _SH_BLOCK.findall(README.read_text("utf-8"))
                for argv in _commands(body) if argv[0] == "hazfleet"]
    assert len(commands) >= len(TOUR)
    for argv in commands:
        try:
            cli.build_parser().parse_args(argv[1:])
        except SystemExit as exc:  # argparse's way to refuse
            raise AssertionError(f"README.md: `{' '.join(argv)}` does not parse") from exc


_TOP = ("planner", "fleet_link", "sitl_sim", "hazmodel", "missions", "benchmarks", "tests",
        "docs", ".ci")
_PATH = re.compile(r"(?<![\w./-])((?:" + "|".join(map(re.escape, _TOP)) + r")/[\w./{},*-]*)")
_DOTTED = re.compile(r"(?<![\w./-])((?:planner|fleet_link|sitl_sim|hazmodel)(?:\.\w+)+)")
_LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def _expand(path: str) -> list[str]:
    """``missions/scenario{1,2}.toml`` -> both paths."""
    m = re.search(r"\{([^{}]*)\}", path)
    if m is None:
        return [path]
    return [p for alt in m.group(1).split(",")
            for p in _expand(path[:m.start()] + alt + path[m.end():])]


def _code_spans(text: str) -> list[str]:
    """Inline code, code blocks (fenced or indented) of a markdown text."""
    fenced = re.findall(r"```[a-z]*\n(.*?)```", text, re.S)
    rest = re.sub(r"```[a-z]*\n.*?```", "", text, flags=re.S)
    indented = [line for line in rest.splitlines() if line.startswith("    ")]
    inline = re.findall(r"`([^`\n]+(?:\n[^`\n]+)?)`", rest)  # may wrap onto a second line
    return inline + fenced + indented


def _exists(name: str) -> bool:
    """Whether a dotted name is a module, or an attribute (or a model's or dataclass's
    field) reached from the longest importable module prefix."""
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            fields = getattr(obj, "model_fields", None) or getattr(obj, "__dataclass_fields__",
                                                                    None) or {}
            if not hasattr(obj, attr) and attr in fields:
                return True
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def _missing(page: Path) -> list[str]:
    text = page.read_text("utf-8")
    missing = set()
    for span in _code_spans(text):
        for path in _PATH.findall(span):
            path = path.rstrip(".,:;)")
            if "<" in path:
                continue
            for p in _expand(path):
                if not (ROOT / p).exists() and not list(ROOT.glob(p)):
                    missing.add(p)
        missing.update(d for d in _DOTTED.findall(span) if not _exists(d))
    for link in _LINK.findall(text):
        if not link.startswith(("http://", "https://")) and not (page.parent / link).exists():
            missing.add(link)
    return sorted(missing)


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))],
                         ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_code_path_a_page_names_exists(page):
    assert _missing(page) == [], f"{page.relative_to(ROOT)} names what does not exist"
