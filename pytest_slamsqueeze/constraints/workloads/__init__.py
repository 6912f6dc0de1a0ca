"""Competing workloads: stress-ng (CPU, memory bandwidth, allocation), SqueezeGPU, real co-tenants.

``schema`` is the one definition of each kind's fields and values, used by the
scenario check and by the workload classes; ``base`` is the contract, and
``process`` what the subprocess workloads share.
"""

from __future__ import annotations

import importlib
from typing import Any

from pytest_slamsqueeze.constraints.workloads.base import Workload, WorkloadContext, WorkloadError

KINDS = {
    "stress-cpu": "pytest_slamsqueeze.constraints.workloads.stressng:StressNg",
    "stress-stream": "pytest_slamsqueeze.constraints.workloads.stressng:StressNg",
    "stress-vm": "pytest_slamsqueeze.constraints.workloads.stressng:StressNg",
    "squeezegpu": "pytest_slamsqueeze.constraints.workloads.squeezegpu_workload:SqueezeGpuWorkload",
    "cotenant": "pytest_slamsqueeze.constraints.workloads.cotenant:CoTenant",
}


def create(spec: dict[str, Any], name: str, ctx: WorkloadContext) -> Workload:
    kind = spec.get("kind")
    if kind not in KINDS:
        raise WorkloadError(f"unknown workload kind {kind!r}; expected one of {', '.join(KINDS)}")
    module, _, attr = KINDS[kind].partition(":")
    cls = getattr(importlib.import_module(module), attr)
    return cls(spec, name, ctx)


__all__ = ["KINDS", "Workload", "WorkloadContext", "WorkloadError", "create"]
