"""The workload controller's contract: start, stop, pause, resume, each in its own group.

A workload runs in a cgroup of its own (never the SLAM runner's), so the SLAM
caps do not apply to it and its use is measured apart. Pausing uses the cgroup
freezer, so a paused workload holds its memory but takes no CPU, which is
what "paused" means for a co-tenant on a robot.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

# defaults and choices of the workload schema (schema.py), here so the workload subprocesses need no pydantic
DEFAULT_TIMEOUT_S = 3600.0  # a safety bound: a workload that outlives a crashed orchestrator stops by itself
DEFAULT_L3_SIZE = "32M"  # stress-ng cannot find the L3 size on these VMs and then runs far past --timeout
DEFAULT_VM_BYTES = "256M"  # stress-ng's own default for --vm-bytes
PERIOD_S = 0.1  # SqueezeGPU's duty-cycle period
DTYPES = ("float32", "float16", "bfloat16")
BACKENDS = ("auto", "torch", "numpy")
MODELS = ("flow", "sam3")  # the co-tenants


@dataclass
class WorkloadContext:
    """What a workload may need besides its own settings."""

    out_dir: Path  # the run's artifact folder; a workload logs to <out_dir>/workload-<name>.log
    dataset_kind: str = ""
    dataset_path: str = ""
    first: int = 0
    count: int | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class WorkloadError(RuntimeError):
    """A workload that cannot start here (tool missing, no GPU); the message says what is missing."""


class Workload(Protocol):
    name: str  # unique within a run, e.g. "stress-cpu-1"
    spec: dict[str, Any]

    def start(self, preexec: Any) -> None:
        """Start the process(es); ``preexec`` joins the workload's group before exec."""

    def stop(self) -> None:
        """Stop for good (SIGTERM, then SIGKILL); idempotent."""

    def running(self) -> bool: ...

    def pids(self) -> set[int]: ...

    def info(self) -> dict[str, Any]:
        """What the workload reported (e.g. SqueezeGPU's achieved busy share)."""
