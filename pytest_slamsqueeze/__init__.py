"""pytest-slamsqueeze: SLAM runs as pytest tests, under real resource constraints (SLAMSqueezeBench).

The public names are imported on first use, so a subprocess that imports one
module of the package (a workload pinning its BLAS threads before numpy loads,
the runner) does not pay for, or get configured by, the rest.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"
_EXPORTS = {
    "SystemAdapter": "run.adapter", "NativeAdapter": "run.adapter", "TrackOutput": "run.adapter", "assert_run": "evaluation.assertions",
    "Cell": "evaluation.results", "RunResult": "evaluation.results", "Scenario": "constraints.scenario",
    "inline": "constraints.scenario",
}
__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
