"""Scale benchmark: the sensing search, the round and the cleaning at 50, 200, 500 and 1,000 sites.

The sizes are scenario 2 (50 sites, 2 UAVs, 2 UGVs) and ``missions/scenario200.toml``,
``scenario500.toml`` and ``scenario1000.toml`` (8, 20 and 40 of each; the map and the
UAV range grown with the site count, so the density and the reach of every site stay
scenario 2's). For each, ``benchmarks/routing.py``'s measurement: the default sensing
search beside the previous default (the ILS at 50 sites, PyVRP's search as the 200- and
500-site files pinned it before issue 28, and as 500's at 1,000 sites) on the same
instances of BUCB's runs, spread over their rounds, each against plain PyVRP run for
``--reference-seconds`` of CPU; the cleaning solves; the planner's median round of each.

Usage::

    python benchmarks/scale.py [--sizes 50,200,500,1000] [--instances 60,10,10,10]
        [--seeds 10,10,10,5] [--reference-seconds 10] [--jobs 2]
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from routing import parser, run  # noqa: E402


def main(argv=None) -> int:
    ap = parser("50,200,500,1000", 10)
    ap.description = __doc__.splitlines()[0]
    ap.set_defaults(instances="60,10,10,10", seeds="10,10,10,5", cleaning_instances=3)
    return run(ap, argv)


if __name__ == "__main__":
    sys.exit(main())
