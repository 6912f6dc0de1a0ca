"""pytest-slamsqueeze: SLAM runs as pytest tests, under real resource constraints (SLAMSqueezeBench)."""

from .adapter import SystemAdapter, TrackOutput
from .assertions import assert_run
from .results import Cell, RunResult
from .scenario import Scenario, inline

__version__ = "0.1.0"
__all__ = ["Cell", "RunResult", "Scenario", "SystemAdapter", "TrackOutput", "assert_run", "inline", "__version__"]
