"""One run from spec to files: the system adapter contract, the deadline iterator, the runner process,
the runtimes that host it, telemetry and the orchestrator.

Imports core, datasets, evaluation and constraints.
"""
