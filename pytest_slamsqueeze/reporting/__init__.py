"""Tables and plots from a results folder (the paper's formats): ``tables`` and ``report``; the plots in
``plotkit`` (reading a run folder back, shared helpers), ``timeline_plot``, ``trajectory_plot`` and
``experiment_plot``, all written by ``plots.write_all``; ``html`` makes the folder one self-contained page
(``report.html``).

Imports core, datasets, evaluation and run (for the adapter's alignment rule); never the pytest surface.
"""

# which runs get a timeline and trajectory at a session's end (plots.write_all): here, so the options can
# check a value without importing matplotlib
PLOTS = ("all", "failed", "none")
