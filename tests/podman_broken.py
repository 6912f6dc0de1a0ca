"""A system whose module imports a package no image has: the image probe must say so."""

import slamsqueeze_no_such_package  # noqa: F401
