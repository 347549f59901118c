"""``hazfleet control --help``: the whole description, what is journaled, the exit codes."""

from __future__ import annotations

import pytest

from planner.cli import main
from planner.monitor.control_cli import DESCRIPTION, EXIT_CODES


def test_control_help_says_it_all(capsys):
    with pytest.raises(SystemExit) as stopped:
        main(["control", "--help"])
    assert stopped.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for sentence in (DESCRIPTION, EXIT_CODES):
        assert " ".join(sentence.split()) in text
    assert "Exit codes: 0 accepted; 1 refused by the planner" in text and "2 bad usage." in text
    assert "never reaches the planner, so it is not journaled" in text
    assert "recall VEHICLE (send one vehicle home; it is not planned until resumed)" in text
