"""The strategies a user can choose (planner/strategies/registry.py): at most eight, each
described in one line, and listed so in the --help of run, rehearse and experiment."""

import os
import subprocess
import sys

import pytest

from planner.errors import PlannerError
from planner.strategies.model import BEST, ModelPolicy
from planner.strategies.registry import STRATEGIES, make_strategy, strategy_table


def test_the_registry_is_small_and_every_strategy_described_in_one_line():
    """The paper's five, best and oracle_plus; each description fits beside its name in an
    80-column help (60 characters)."""
    assert list(STRATEGIES) == ["bucb", "point_estimate", "random", "round_robin", "oracle",
                                "best", "oracle_plus"]
    for name, choice in STRATEGIES.items():
        assert choice.name == name
        assert choice.description and "\n" not in choice.description
        assert len(choice.description) <= 60, name
    rows = strategy_table().splitlines()
    assert len(rows) == len(STRATEGIES) <= 8


def _help(command: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "planner.cli", command, "--help"],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "COLUMNS": "80"})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


@pytest.mark.parametrize("command", ["run", "rehearse", "experiment"])
def test_help_lists_each_strategy_with_its_description(command):
    """Each command's --help ends with the table: one line per strategy, name and
    description (each on one line at 80 columns), and no other strategy name."""
    text = _help(command)
    table = text[text.index("strategies (--strateg"):].splitlines()[1:]
    assert [line.split()[0] for line in table if line.strip()] == list(STRATEGIES)
    for line, choice in zip(table, STRATEGIES.values()):
        assert line.split(None, 1)[1] == choice.description
    assert "best_v2" not in text and "model_pf" not in text


def test_make_strategy_makes_a_new_instance_each_time():
    """A strategy may hold state (the model policy's particles): one per mission."""
    a, b = make_strategy("best"), make_strategy("best")
    assert a is not b and a.params == b.params == BEST


def test_a_parameter_set_runs_under_its_own_name_never_a_registered_one():
    """make_strategy(name, params) is the model policy with those parameters under name
    (an ablation's set); a registered name with other parameters is refused."""
    policy = make_strategy("my_set", BEST)
    assert isinstance(policy, ModelPolicy) and policy.name == "my_set" and policy.params == BEST
    with pytest.raises(PlannerError, match="registered strategy"):
        make_strategy("best", BEST)
    with pytest.raises(PlannerError, match="unknown strategy 'my_set'"):
        make_strategy("my_set")
