"""Sensing strategies and the model policy, behind one seam.

* :mod:`planner.strategies.base`: the :class:`~planner.strategies.base.Strategy` protocol
  (every hook :class:`planner.core.RoundPlanner` calls), its defaults, and what the hooks
  receive (:class:`~planner.strategies.base.ScoreContext`,
  :class:`~planner.strategies.base.PlannerView`);
* :mod:`planner.strategies.paper`: the paper's five (BUCB and its baselines and bound);
* :mod:`planner.strategies.particles`: the model policy's particle belief;
* :mod:`planner.strategies.prizes`: its cleaning rules (prizes, amounts, copies, routes);
* :mod:`planner.strategies.model`: the model policy, its parameters and ``best``;
* :mod:`planner.strategies.registry`: the strategies a user can choose, by name.
"""
