"""The pytest surface: hooks, the session object in config.stash, options, markers and the matrix,
host checks, JUnit properties.

The top layer: it may import every other subpackage; nothing imports it.
"""
