"""The `hazfleet` command line: one entry point, subcommands per job.

Subcommands are registered by the package that owns them (``planner.experiment``
for ``experiment``, ``fleet_link.cli`` for ``mission``); each registered
subcommand sets ``func`` to a callable taking the parsed arguments and
returning the process exit status.
"""

from __future__ import annotations

import argparse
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


def _load_subcommand_modules() -> list:
    from planner import experiment_cli

    modules = [experiment_cli]
    try:
        from fleet_link import cli as fleet_cli
    except ImportError:  # pragma: no cover - fleet_link CLI not built yet
        pass
    else:
        modules.append(fleet_cli)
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
