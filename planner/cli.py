"""The `hazfleet` command line: one entry point, subcommands per job.

Subcommands are registered by the package that owns them (``planner.experiment.runner``
for ``experiment``, ``fleet_link.cli`` for ``mission``); each registered
subcommand sets ``func`` to a callable taking the parsed arguments and
returning the process exit status.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import logging
import sys
from collections.abc import Sequence


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hazfleet", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for module in _SUBCOMMAND_MODULES:
        module.register(sub)
    return parser


# modules that register a subcommand, in help order; a module not built yet is skipped,
# but an error inside one that exists is not hidden
_SUBCOMMANDS = ("planner.experiment.cli", "planner.report.cli", "fleet_link.cli", "sitl_sim.cli",
               "planner.service.cli", "planner.service.preflight_cli", "planner.monitor.cli", "planner.monitor.control_cli",
               "planner.area_cli")


def _load_subcommand_modules() -> list:
    modules = []
    for name in _SUBCOMMANDS:
        if importlib.util.find_spec(name) is not None:
            modules.append(importlib.import_module(name))
    return modules


_SUBCOMMAND_MODULES: list = []


def main(argv: Sequence[str] | None = None) -> int:
    global _SUBCOMMAND_MODULES
    if not _SUBCOMMAND_MODULES:
        _SUBCOMMAND_MODULES = _load_subcommand_modules()
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    return int(args.func(args))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
