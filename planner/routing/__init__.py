"""The two vehicle routing problems with profits (docs/method.md, VRPP) and their solvers.

Each solve is a pure function of its problem, its solver's settings (the scenario's
``[routing.sensing]`` or ``[routing.cleaning]``: ``hazmodel/routing.py``) and a seed
(:class:`~planner.routing.starts.Seeded`): iteration-based stops, so the same input gives
the same routes in any process.

* ``problems.py``: the problems (validated on construction) and their plans;
* ``pyvrp_data.py``: PyVRP's integer units and the distances of a layout;
  ``pyvrp_search.py``: PyVRP's iterated local search, run lean;
  ``starts.py``: a solve's seed and its independent starts on threads;
* sensing: ``sensing.py`` chooses the solver from one table and solves;
  ``sensing_instance.py`` builds the PyVRP instance and declares the solver protocol;
  the solvers: ``sensing_sisr.py`` (ruin and recreate by string removals, ``sisr.py``,
  compiled with numba; the default, its plans polished on small instances by
  ``polish.py``), ``sensing_ils.py`` (the team-orienteering search of ``ils.py``, the
  default until issue 28), ``sensing_pyvrp.py`` (PyVRP's search, with ``drop_add.py``
  after it) and ``sensing_exact.py`` (Held-Karp, for small instances); ``granular.py``
  holds what the compiled searches share;
* ``travel.py``: distances on the team's ground, around its no-go zones;
* cleaning: ``cleaning.py`` (PyVRP's search over per-UGV profiles) from the load
  assignment of ``loads.py`` (all if they fit, the knapsack MIP, tank by tank).
"""
