"""hazmodel: the model both sides of a run agree on, and nothing else.

The scenario files (:mod:`hazmodel.scenario`; their ``[routing]`` section, one settings
model per solver, :mod:`hazmodel.routing`), the seeded site layout
(:mod:`hazmodel.layout`), the ground-truth world parameters
(:mod:`hazmodel.world_params`) and their errors (:mod:`hazmodel.errors`).
It is a leaf of the package graph: ``planner`` and ``sitl_sim`` import it, and
it imports neither ``planner`` nor ``sitl_sim`` nor ``fleet_link``
(``tests/test_package_graph.py`` checks this).
"""
