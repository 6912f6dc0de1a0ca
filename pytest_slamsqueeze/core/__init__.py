"""The vocabulary every layer shares: the run spec (what crosses into the runner process) and trajectory files.

Imports nothing of the package; everything else may import it.
"""
