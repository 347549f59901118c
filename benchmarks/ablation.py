"""The ablation of the model policy: its parameter sets, by name, and the experiment over them.

``best`` (``planner.strategies.model.BEST``) is the policy as shipped. Each set below is
``best`` with one part taken away, the model belief with parts added one at a time, or
an earlier version; none is a strategy a mission offers (``hazfleet run --strategy``), so
they live here, as :class:`~planner.strategies.model.PolicyParams` of the one policy
class. This script is ``hazfleet experiment`` with these names added to ``--strategies``
(the registered strategies stay available beside them) and writes what an experiment
writes (``DIR/runs.csv``, ``rounds.csv``, ``summary.json``, ``runs/``), so that
``hazfleet report DIR`` reads it. Each run's parameters are kept in ``DIR/runs/``, and the
report runs a set again from them.

    python benchmarks/ablation.py missions/scenario1.toml missions/scenario2.toml \\
        missions/scenario3.toml --seeds 100 --workers 2 --out out/ablation
    hazfleet report out/ablation

Without ``--strategies`` it runs ``best`` and every set.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace

from planner.strategies.learning import LearningParams
from planner.strategies.model import BEST, PolicyParams

#: the previous ``best``: model belief, growth-aware prizes, 10% overbooked tanks, loads at
#: their expected removal and the endgame. Copies in arrival order (``best_arrival_copies``)
#: bought 0.01-0.07 rounds for a second cleaning solve: 3.4x BUCB's planner time in scenario 3
BEST_V2 = PolicyParams(horizon=20.0, prize_power=0.5, overbook=0.1, endgame=True,
                       expected_loads=True, slack_copy_value=50.0)
#: ``best`` as it grew from ``best_v2``: rounds with slack, tanks 10% over in them, the
#: critical path, the routes' orientation, without the expected loads (with the orientation
#: they cost rounds on every tuning range: ``best_expected_loads``), and the world's
#: parameters learned online (``best_v4`` takes the configured ones as the truth)
BEST_FROM_V2 = replace(BEST_V2, robust_fill=True, robust_min_sigmas=1.0, endgame_overbook=0.1,
                       critical_weight=3.0, orient=True, expected_loads=False,
                       learning=LearningParams())
#: the model belief alone, with the paper's cleaning (prizes mu R, tanks at Q_m, no endgame)
MODEL_ONLY = PolicyParams(horizon=0.0, prize_power=1.0, overbook=0.0, endgame=False)

#: every parameter set of the ablation, by name, in the order the tables list them
SETS: dict[str, PolicyParams] = {
    "model": BEST,  # the former alias of best
    # the parts added one at a time ...
    "model_pf": MODEL_ONLY,
    "model_pf_endgame": replace(MODEL_ONLY, endgame=True),
    "model_pf_endgame_ob": replace(MODEL_ONLY, endgame=True, overbook=0.1),
    # ... and taken away one at a time
    "best_paper_belief": replace(BEST, model_belief=False),
    "best_paper_prizes": replace(BEST, horizon=0.0, prize_power=1.0),
    "best_expected_loads": replace(BEST, expected_loads=True),
    "best_arrival_copies": replace(BEST, arrival_copies=True),
    "best_no_slack_value": replace(BEST, slack_copy_value=0.0),
    "best_no_endgame": replace(BEST, endgame=False),
    "best_no_overbook": replace(BEST, overbook=0.0),
    "best_growth_only": replace(BEST, prize_power=0.0),
    "best_no_robust": replace(BEST, robust_fill=False, endgame_overbook=0.0),
    "best_no_critical": replace(BEST, critical_weight=0.0),
    "best_no_orient": replace(BEST, orient=False),
    # the earlier versions
    "best_v2": BEST_V2,
    "best_v3": replace(BEST, orient=False, expected_loads=True, learning=None),  # before the
    # orientation
    "best_v4": replace(BEST, learning=None),  # before learning the world (issue 27)
    "best_v2_critical": replace(BEST_V2, critical_weight=3.0),
    "best_v2_robust_fill": replace(BEST_V2, robust_fill=True),
}


def main(argv: list[str] | None = None) -> int:
    from planner.experiment.cli import add_arguments, run

    parser = argparse.ArgumentParser(
        prog="benchmarks/ablation.py", description=__doc__.splitlines()[0],
        epilog="parameter sets: " + ", ".join(SETS))
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    add_arguments(parser, SETS, default_strategies=",".join(["best", *SETS]))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(levelname)s %(name)s: %(message)s")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
