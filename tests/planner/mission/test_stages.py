"""The mission machine's stage table (planner/mission/stages.py): the table is well formed
(checked at import, as the flights' table is), every stage change the machine makes goes
through it, and a move it does not have raises."""

from __future__ import annotations

import ast
import enum
from pathlib import Path

import pytest

from hazmodel.scenario import load_scenario
from hazmodel.world_params import world_params
from planner.errors import MissionError
from planner.experiment.headless import InstantFleet
from planner.mission.data import MissionConfig
from planner.mission.events import (
    BatteryIs,
    FenceDone,
    FleetFound,
    Operator,
    PreflightDone,
    WorldStepped,
)
from planner.mission.flights import OPEN, TRANSITIONS, FlightState, FlightTrigger
from planner.mission.machine import MissionRun
from planner.mission.stages import STAGE_TRANSITIONS, Stage, StageTrigger, check_table
from sitl_sim.world import HazardWorld
from tests.planner.mission.test_machine import TINY

ROOT = Path(__file__).resolve().parents[3]
S, G = Stage, StageTrigger
#: a scenario on the team's ground: the geofence is uploaded before round 1
GROUND = load_scenario(ROOT / "missions" / "examples" / "plant.toml")


class _Moves:
    """Every stage move a machine makes, (stage, trigger, next stage), in order."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.moves: list[tuple[Stage, StageTrigger, Stage]] = []
        move = MissionRun._move

        def recording(machine: MissionRun, trigger: StageTrigger) -> Stage:
            before = machine.stage
            after = move(machine, trigger)
            self.moves.append((before, trigger, after))
            return after

        monkeypatch.setattr(MissionRun, "_move", recording)


class _Fleet(InstantFleet):
    """Instant vehicles; ``edit(fleet, events) -> events`` rewrites their answers, and every
    step checks that the stage moved only through the recorded moves."""

    def __init__(self, moves: _Moves, config: MissionConfig, edit=None, scenario=TINY) -> None:
        world = HazardWorld.draw(scenario.sites.count, world_params(scenario), config.seed)
        machine = MissionRun(scenario, world.positions_km, config)
        super().__init__(machine, world, step=self._checked)
        self.moves, self.edit = moves, edit
        self.marks: set[str] = set()

    def _checked(self, event, now):
        before, seen = self.machine.stage, len(self.moves.moves)
        out = self.machine.handle(event, now)
        here = before
        for stage, _, after in self.moves.moves[seen:]:
            assert stage is here  # a chain: nothing changed the stage between two moves
            here = after
        assert self.machine.stage is here, f"{type(event).__name__} changed the stage outside _move"
        return out

    def respond(self, actions):
        events = super().respond(actions)
        return self.edit(self, events) if self.edit is not None else events


def _pause_once(fleet, events):
    if fleet.machine.round == 1 and "paused" not in fleet.marks:
        fleet.marks.add("paused")
        return [Operator("pause"), *events]
    if fleet.machine.stage is Stage.PAUSED:
        return [Operator("resume"), *events]
    return events


def _abort_in(stage: Stage, round_index: int = 2):
    def edit(fleet, events):
        if fleet.machine.round == round_index and fleet.machine.stage is stage:
            return [Operator("abort")]
        return events

    return edit


def _pause_then_abort(fleet, events):
    if fleet.machine.round == 1 and "paused" not in fleet.marks:
        fleet.marks.add("paused")
        return [Operator("pause"), *events]
    return _abort_in(Stage.PAUSED, 1)(fleet, events)


def _world_fails(fleet, events):
    return [WorldStepped(e.round, False) if isinstance(e, WorldStepped) else e for e in events]


def _fences_fail(fleet, events):
    return [FenceDone(e.vehicle, False, error="DENIED") if isinstance(e, FenceDone) else e
            for e in events]


def _slow_swaps(fleet, events):
    """The fresh packs of the swaps are reported only once a phase waits for them."""
    held = fleet.__dict__.setdefault("held", [])
    fresh = [e for e in events if isinstance(e, BatteryIs) and e.pct == 100]
    held.extend(fresh)
    events = [e for e in events if e not in fresh]
    if held and fleet.machine.stage is Stage.PACKS:
        events, held[:] = [*held, *events], []
    return events


def _never_swapped(fleet, events):
    """No fresh pack is ever reported: each wait for one times out."""
    return [e for e in events if not (isinstance(e, BatteryIs) and e.pct == 100)]


def _abort_waiting_for_packs(fleet, events):
    if fleet.machine.stage is Stage.PACKS:
        return [Operator("abort")]
    return _slow_swaps(fleet, events)


def _pause_with_packs(fleet, events):
    return _pause_once(fleet, _slow_swaps(fleet, events))


def _low_pack(fleet, events):
    return [PreflightDone(e.vehicle, True, True, 3, 40, 0.0) if isinstance(e, PreflightDone)
            else e for e in events]


ORACLE = "oracle"  # a strategy that asks for the true hazards
#: packs that a sortie spends, swapped in a minute
PACKED = TINY.with_overrides(fleet={"uav_endurance_min": 4, "ugv_endurance_min": 20,
                                    "battery_swap_min": 1})
RUNS = {
    "world and verdict": (dict(world=True, stop_rule="external"), None),
    "belief stop rule and world": (dict(world=True, max_rounds=3), None),
    "belief stop rule, no world": (dict(max_rounds=3), None),
    "verdict, no world": (dict(stop_rule="external", max_rounds=3), None),
    "the truth asked for": (dict(strategy=ORACLE, world=True, stop_rule="external"), None),
    "the truth, verdict, no world": (dict(strategy=ORACLE, stop_rule="external",
                                          max_rounds=2), None),
    "paused and resumed": (dict(world=True, stop_rule="external"), _pause_once),
    "paused, no world": (dict(max_rounds=2), _pause_once),
    "the truth, paused": (dict(strategy=ORACLE, max_rounds=2), _pause_once),
    "aborted in flight": (dict(world=True, stop_rule="external"), _abort_in(Stage.FLYING)),
    "aborted waiting for the truth": (dict(strategy=ORACLE, max_rounds=2),
                                      _abort_in(Stage.TRUTH)),
    "aborted while paused": (dict(max_rounds=3), _pause_then_abort),
    "the world fails": (dict(world=True, stop_rule="external"), _world_fails),
    "on the team's ground": (dict(world=True, stop_rule="external"), None, GROUND),
    "on the team's ground, the truth": (dict(strategy=ORACLE, max_rounds=2), None, GROUND),
    "no vehicle given its fence": (dict(max_rounds=2), _fences_fail, GROUND),
    "packs: world and verdict": (dict(world=True, stop_rule="external"), _slow_swaps, PACKED),
    "packs: belief, no world": (dict(max_rounds=3), _slow_swaps, PACKED),
    "packs: verdict, no world": (dict(stop_rule="external", max_rounds=3), _slow_swaps,
                                 PACKED),
    "packs: the truth": (dict(strategy=ORACLE, max_rounds=3), _slow_swaps, PACKED),
    "packs: paused": (dict(max_rounds=3), _pause_with_packs, PACKED),
    "packs: never swapped": (dict(max_rounds=3), _never_swapped, PACKED),
    "packs: aborted waiting": (dict(max_rounds=3), _abort_waiting_for_packs, PACKED),
    "preflight": (dict(preflight=True, max_rounds=2), None),
    "preflight, the truth": (dict(preflight=True, strategy=ORACLE, max_rounds=2), None),
    "preflight on the team's ground": (dict(preflight=True, max_rounds=2), None, GROUND),
    "preflight fails": (dict(preflight=True, max_rounds=2), _low_pack),
}


def test_every_stage_change_goes_through_the_table(monkeypatch):
    """Missions of every kind (world or none, verdict or belief, the truth asked for, the
    operator's pause, abort, a failing world, the geofence first, its uploads failing):
    each step's stage change is a chain of
    moves in STAGE_TRANSITIONS, and together they use every pair of the table but the
    operator's abort before round 1 (the next test's)."""
    moves = _Moves(monkeypatch)
    for name, (config, edit, *scenario) in RUNS.items():
        fleet = _Fleet(moves, MissionConfig(**config), edit, *scenario)
        ended = fleet.run()
        assert fleet.machine.stage is Stage.ENDED, name
        assert ended is not None, name
    used = {(s, t) for s, t, _ in moves.moves}
    assert all(STAGE_TRANSITIONS[(s, t)] is after for s, t, after in moves.moves)
    assert set(STAGE_TRANSITIONS) - used == {(S.DISCOVERING, G.END)}


def test_an_abort_before_the_fleet_is_found_ends_the_mission(monkeypatch):
    """DISCOVERING -> ENDED on the operator's abort (a pair the runs above do not make)."""
    moves = _Moves(monkeypatch)
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), 0)
    m = MissionRun(TINY, world.positions_km, MissionConfig())
    m.handle(Operator("abort"), 0.0)
    assert moves.moves == [(S.DISCOVERING, G.END, S.ENDED)] and m.ended is not None


def test_a_move_the_table_does_not_have_raises():
    """An illegal stage move is a MissionError naming the stage and the trigger, and the
    stage stays; an ended mission moves no more."""
    world = HazardWorld.draw(TINY.sites.count, world_params(TINY), 0)
    m = MissionRun(TINY, world.positions_km, MissionConfig())
    for trigger in (G.ASK_VERDICT, G.HOLD, G.SIGNAL_WORLD):  # nothing to close before round 1
        with pytest.raises(MissionError, match=f"no stage transition from discovering on "
                                               f"{trigger}"):
            m._move(trigger)
        assert m.stage is Stage.DISCOVERING
    m.handle(FleetFound((("uav1", 1, "uav"), ("ugv1", 2, "ugv"))), 0.0)
    assert m.stage is Stage.FLYING
    assert m._move(G.HOLD) is Stage.PAUSED
    for trigger in (G.ASK_VERDICT, G.HOLD):  # a held mission waits for the operator
        with pytest.raises(MissionError, match=f"from paused on {trigger}"):
            m._move(trigger)
    m._move(G.END)
    for trigger in StageTrigger:
        with pytest.raises(MissionError, match=f"from ended on {trigger}"):
            m._move(trigger)


def test_only_the_move_method_assigns_the_stage():
    """No module of planner/mission assigns the machine's stage but MissionRun.__init__ (the
    first stage) and MissionRun._move."""
    offenders = []
    for path in sorted((ROOT / "planner" / "mission").glob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef):
                continue
            for node in ast.walk(fn):
                targets = node.targets if isinstance(node, ast.Assign) else (
                    [node.target] if isinstance(node, ast.AnnAssign | ast.AugAssign) else [])
                for t in targets:
                    if isinstance(t, ast.Attribute) and t.attr in ("stage", "_stage"):
                        offenders.append((path.name, fn.name))
    assert sorted(offenders) == [("machine.py", "__init__"), ("machine.py", "_move")]


class _A(enum.StrEnum):
    START = "start"
    MIDDLE = "middle"
    END = "end"


class _Go(enum.StrEnum):
    ON = "on"
    STOP = "stop"


def test_a_malformed_table_fails_its_check():
    """check_table (run on import for the stages' and the flights' tables) refuses a table
    with a state out of reach, a terminal state with a move, a stage without the ``always``
    move, a key or target outside the enums."""
    good = {(_A.START, _Go.ON): _A.MIDDLE, (_A.START, _Go.STOP): _A.END,
            (_A.MIDDLE, _Go.STOP): _A.END}
    check_table("T", good, _A, _Go, _A.START, {_A.END}, always=(_Go.STOP,))
    bad = {
        "unreachable": {(_A.START, _Go.STOP): _A.END, (_A.MIDDLE, _Go.STOP): _A.END},
        "terminal": {**good, (_A.END, _Go.ON): _A.START},
        "cannot move on": {(_A.START, _Go.ON): _A.MIDDLE, (_A.MIDDLE, _Go.STOP): _A.END},
        "not a key": {**good, (_A.MIDDLE, G.FLY): _A.END},
        "not a state": {**good, (_A.MIDDLE, _Go.ON): S.FLYING},
        "have no move": {(_A.START, _Go.STOP): _A.END},
    }
    for what, table in bad.items():
        with pytest.raises(MissionError, match=what):
            check_table("T", table, _A, _Go, _A.START, {_A.END}, always=(_Go.STOP,))


def test_the_tables_pass_their_own_check():
    """What the modules check at import, checked again here: both tables are well formed,
    and every open flight state can be lost or recalled."""
    check_table("Stage", STAGE_TRANSITIONS, Stage, StageTrigger, Stage.DISCOVERING,
                {Stage.ENDED}, always=(StageTrigger.END,))
    check_table("FlightState", TRANSITIONS, FlightState, FlightTrigger, FlightState.UPLOADING,
                set(FlightState) - set(OPEN), always=(FlightTrigger.LOST,
                                                      FlightTrigger.RECALLED))
