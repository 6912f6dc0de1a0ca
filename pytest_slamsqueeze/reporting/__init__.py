"""Tables and plots from a results folder (the paper's formats).

Imports core, datasets, evaluation and run (for the adapter's alignment rule); never the pytest surface.
"""
