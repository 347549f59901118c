"""`hazfleet report`: the paper's figures and tables, for an experiment or for one run.

Modules: ``cli`` (the subcommand), ``build`` (which figures a report draws, writing the
PNGs and ``report.md``), ``data`` (reading an experiment's CSVs, a rounds.csv or a
journal into what the figures draw), ``canvas`` (the Agg figure every one is drawn on),
``aggregate_figures`` (an experiment's figures), ``single_run_figures`` (one run's maps,
routes and curves), ``tables`` (ours beside the paper's Tables 5 and 6, the score-scale
verdict) and ``paper`` (the paper's numbers).
"""
