"""PyVRP's iterated local search, run lean: the search of the cleaning VRPP and of PyVRP's
sensing solver (``planner/routing/sensing_pyvrp.py``).

:func:`iterated_local_search` returns the routes ``pyvrp.solve`` returns, with less
bookkeeping (tested); :func:`search_params` groups PyVRP's parameters of one search.
"""

from __future__ import annotations

import warnings

from pyvrp import ProblemData, RandomNumberGenerator, SolveParams
from pyvrp import Solution as PyVRPSolution
from pyvrp.exceptions import PenaltyBoundWarning
from pyvrp.IteratedLocalSearch import IteratedLocalSearchParams
from pyvrp.PenaltyManager import PenaltyManager, PenaltyParams
from pyvrp.search import (
    LocalSearch,
    NeighbourhoodParams,
    PerturbationManager,
    PerturbationParams,
    compute_neighbours,
)

# The sensing search (penalties updated every 50 registrations) can hold the distance
# penalty at PyVRP's maximum while it explores beyond the range, and PyVRP then warns
# that it "struggles to find a feasible solution"; the plans it returns are checked
# (Plan.feasible), so the warning says nothing to a user of hazfleet.
warnings.filterwarnings("ignore", category=PenaltyBoundWarning)


def search_params(neighbours: int, history_length: int, max_perturbations: int,
                  penalty_updates: int | None = None,
                  penalty: PenaltyParams | None = None) -> SolveParams:
    """PyVRP's parameters of one search: ``neighbours`` per client, a late-acceptance
    history of ``history_length``, perturbations of 1 to ``max_perturbations`` moves, the
    penalties updated every ``penalty_updates`` registrations (None: PyVRP's 500) and
    ``penalty``'s maximum (None: PyVRP's)."""
    kwargs = {
        "neighbourhood": NeighbourhoodParams(num_neighbours=neighbours),
        "ils": IteratedLocalSearchParams(history_length=history_length),
        "perturbation": PerturbationParams(1, max_perturbations),
    }
    if penalty is None and penalty_updates is not None:
        penalty = PenaltyParams(solutions_between_updates=penalty_updates)
    elif penalty is not None and penalty_updates is not None:
        penalty = PenaltyParams(solutions_between_updates=penalty_updates,
                                max_penalty=penalty.max_penalty)
    if penalty is not None:
        kwargs["penalty"] = penalty
    return SolveParams(**kwargs)


def iterated_local_search(
    data: ProblemData, stop, seed: int, params: SolveParams,
    initial: PyVRPSolution | None = None, empty_patience: int | None = None,
    penalties: tuple[list[float], float, float] | None = None,
) -> PyVRPSolution:
    """PyVRP 0.14's ``solve`` (its IteratedLocalSearch.run), without its per-iteration overhead.

    The same objects in the same order (random number generator, neighbours,
    local search, penalty manager, initial solution), the same late-acceptance
    loop and the same calls to the local search, so the best solution is the one
    ``pyvrp.solve(data, stop, seed, params=params, initial_solution=initial)``
    returns (tested). What it leaves out is bookkeeping our stops never read:
    statistics, progress printing, callbacks, a new cost evaluator and four
    penalised costs every iteration (the penalties change only once every
    ``solutions_between_updates`` registrations; the costs are kept until then).

    One addition: with ``empty_patience``, the search gives up once its best
    solution has visited no client for that many iterations. Where a route pays,
    the first iterations find one and the search runs its full course (the same
    routes); where nothing pays (a stalled baseline's tiny scores, most of a
    Table 5 sweep's rounds) it ends after ``empty_patience`` iterations instead of
    all of them. ``penalties`` (load, duration, distance) replace PyVRP's midpoint
    penalties as the penalty manager's start
    (:func:`planner.routing.sensing_pyvrp.initial_penalties`).
    """
    rng = RandomNumberGenerator(seed=seed)
    neighbours = compute_neighbours(data, params.neighbourhood)
    ls = LocalSearch(data, rng, neighbours, PerturbationManager(params.perturbation))
    for op in params.operators:
        if op.supports(data):
            ls.add_operator(op(data))
    pm = PenaltyManager(penalties or params.penalty.midpoint_penalties(data), params.penalty)
    init = initial
    if init is None:
        init = ls(PyVRPSolution.make_random(data, rng), pm.max_cost_evaluator(), exhaustive=True)
    ils = params.ils
    between = params.penalty.solutions_between_updates
    size = ils.history_length
    history: list[PyVRPSolution | None] = [None] * size
    hist_cost: list[int] = [0] * size  # penalised cost of each entry under `version`
    hist_version: list[int] = [-1] * size
    h_idx = 0
    best = curr = init
    cost_eval = pm.cost_evaluator()
    version, registered = 0, 0
    best_cost = cost_eval.cost(best)
    curr_cost = cost_eval.penalised_cost(curr)
    init_cost = curr_cost if curr is init else cost_eval.penalised_cost(init)
    no_improvement = 0
    iteration = 0
    while not stop(best_cost):
        if empty_patience is not None and iteration >= empty_patience \
                and best.num_clients() == 0:
            break  # nothing has paid yet: nothing will
        iteration += 1
        if no_improvement == ils.num_iters_no_improvement:
            history = [None] * size
            hist_version = [-1] * size
            h_idx = 0
            curr = best
            curr_cost = cost_eval.penalised_cost(curr)
            no_improvement = 0
        if registered and registered % between == 0 and registered // between != version:
            version = registered // between  # the penalties were updated: new costs
            cost_eval = pm.cost_evaluator()
            curr_cost = cost_eval.penalised_cost(curr)
            init_cost = cost_eval.penalised_cost(init)
        cand = ls(curr, cost_eval, exhaustive=False)
        pm.register(cand)
        registered += 1
        no_improvement += 1
        cand_true = cost_eval.cost(cand)
        if cand_true < best_cost:
            best, best_cost = cand, cand_true
            no_improvement = 0
            if ils.exhaustive_on_best:
                cand = ls(cand, cost_eval, exhaustive=True)
                if cand.is_feasible():
                    best, best_cost = cand, cost_eval.cost(cand)
        cand_cost = cost_eval.penalised_cost(cand)
        slot = h_idx % size
        late = history[slot]
        if late is None:
            late_cost = init_cost
        else:
            if hist_version[slot] != version:
                hist_cost[slot] = cost_eval.penalised_cost(late)
                hist_version[slot] = version
            late_cost = hist_cost[slot]
        if cand_cost < late_cost or cand_cost < curr_cost:
            curr, curr_cost = cand, cand_cost
        if curr_cost < late_cost or late is None:
            history[slot], hist_cost[slot], hist_version[slot] = curr, curr_cost, version
        h_idx += 1
    return best
