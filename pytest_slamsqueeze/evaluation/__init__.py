"""Turning a run's files into numbers and verdicts: metrics (ATE, SPE), run and cell results, assertions, baselines.

Imports core and datasets only.
"""
