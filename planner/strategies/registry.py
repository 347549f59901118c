"""The strategies a user can choose, by name, each with one line that says what it does.

:data:`STRATEGIES` is what ``hazfleet run``, ``rehearse`` and ``experiment`` offer: the
paper's five (:mod:`planner.strategies.paper`), the model policy as shipped (``best``)
and its bound (``oracle_plus``) (:mod:`planner.strategies.model`). Other parameter sets
of the model policy (the ablation's, earlier versions) are not strategies a mission
offers: ``benchmarks/ablation.py`` names them and runs them with :func:`make_strategy`'s
``params``. :func:`describe_strategies` lists the registry in a command's ``--help``.
"""

from __future__ import annotations

import argparse
import re
import textwrap
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from planner.errors import PlannerError
from planner.strategies.base import Strategy
from planner.strategies.model import BEST, ORACLE_PLUS, ModelPolicy, PolicyParams
from planner.strategies.paper import BUCB, Oracle, PointEstimate, Random, RoundRobin

__all__ = ["StrategyChoice", "STRATEGIES", "make_strategy", "strategy_table",
           "describe_strategies", "TableHelpFormatter"]


@dataclass(frozen=True)
class StrategyChoice:
    """One strategy of the registry: its name, one line for ``--help``, and how to make it
    (a new instance per mission: a strategy may hold state)."""

    name: str
    description: str
    make: Callable[[], Strategy]


def _choices(*choices: StrategyChoice) -> dict[str, StrategyChoice]:
    table = {c.name: c for c in choices}
    if len(table) != len(choices):
        raise PlannerError("two strategies share a name")
    return table


#: the registry, in the order ``--help`` lists it (the default, ``bucb``, first)
STRATEGIES: dict[str, StrategyChoice] = _choices(
    StrategyChoice("bucb", "the paper's planner: sense by mu + beta sigma, clean by mu R",
                   BUCB),
    StrategyChoice("point_estimate", "the paper's baseline: the latest reading, unread sites "
                   "first", PointEstimate),
    StrategyChoice("random", "the paper's baseline: sites at random", Random),
    StrategyChoice("round_robin", "the paper's baseline: the least-sensed sites first",
                   RoundRobin),
    StrategyChoice("oracle", "the paper's bound: the true hazards (simulated world only)",
                   Oracle),
    StrategyChoice("best", "beyond the paper: learns the world, growth-aware cleaning",
                   partial(ModelPolicy, BEST, "best")),
    StrategyChoice("oracle_plus", "best's bound: best with the true hazards (simulated only)",
                   partial(ModelPolicy, ORACLE_PLUS, "oracle_plus")),
)


def make_strategy(name: str, params: PolicyParams | None = None) -> Strategy:
    """A new instance of the strategy called ``name`` (one of :data:`STRATEGIES`). With
    ``params``, the model policy (:class:`~planner.strategies.model.ModelPolicy`) with
    those parameters under ``name``, which must not be a registered name (a parameter set
    of the ablation, ``benchmarks/ablation.py``)."""
    if params is not None:
        if name in STRATEGIES:
            raise PlannerError(f"{name!r} is a registered strategy: name the parameter set "
                               "otherwise")
        return ModelPolicy(params, name)
    try:
        return STRATEGIES[name].make()
    except KeyError:
        known = ", ".join(STRATEGIES)
        raise PlannerError(f"unknown strategy {name!r} (known: {known})") from None


def strategy_table(indent: str = "  ") -> str:
    """One line per registered strategy: its name, then its description."""
    width = max(len(name) for name in STRATEGIES) + 2
    return "\n".join(f"{indent}{c.name:<{width}}{c.description}" for c in STRATEGIES.values())


class TableHelpFormatter(argparse.HelpFormatter):
    """argparse's formatter, except that a description or epilog of several lines keeps
    its lines (each wrapped on its own, under its own second column): the strategy table
    of :func:`describe_strategies`."""

    _row = re.compile(r"\s*\S+\s{2,}")

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" not in text:
            return super()._fill_text(text, width, indent)
        lines = []
        for line in text.splitlines():
            row = self._row.match(line)
            lines.extend(textwrap.wrap(line, width, initial_indent=indent,
                                       subsequent_indent=indent + " " * (row.end() if row
                                                                         else 0)) or [""])
        return "\n".join(lines)


def describe_strategies(parser: argparse.ArgumentParser, option: str) -> None:
    """List the registry under ``parser``'s help (its epilog): the strategies ``option``
    takes, one line each."""
    parser.epilog = f"strategies ({option}):\n{strategy_table()}"
    parser.formatter_class = TableHelpFormatter
