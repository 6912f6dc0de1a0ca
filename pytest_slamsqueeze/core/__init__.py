"""The vocabulary every layer shares: the run spec (what crosses into the runner process) with the one
``Phase`` type and ``POLICIES``, the cap registry (``capkinds``: each cap kind's key, unit, valid values
and backend), trajectory files, and atomic file writes (``files``).

Imports nothing of the package; everything else may import it.
"""
