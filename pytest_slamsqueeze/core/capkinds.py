"""The cap registry: every kind of cap a run can have, defined once.

One entry per kind says its key (as written in markers, scenario files and
``spec.Phase.caps``), its unit, which values it takes, and which backend
applies it and reads it back. Markers, scenario files, the session's skip
checks, the orchestrator, the host checks, the cgroup caps, the GPU caps and
the assertion messages all ask this table instead of keeping a key list of
their own; a new kind of cap starts here.

The backends (``constraints.caps`` for cgroups, ``constraints.gpu`` for
HAMi-core) add what only they know, e.g. the kernel's minimum CFS quota.
The registry sits in core, not in constraints, because the evaluation layer
(below constraints) writes caps with their units in assertion messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

CGROUP = "cgroup"  # written into the run's cgroup files and read back from them (constraints.caps)
HAMI = "hami"  # HAMi-core's environment for the runner, read back from its shared region (constraints.gpu)


@dataclass(frozen=True)
class CapKind:
    key: str  # e.g. "memory_mb"
    unit: str  # e.g. "MB" (MiB, as in the paper)
    label: str  # the short id part: cpu0.5, mem200, rd10
    says: str  # how an assertion message writes the unit after the value
    backend: str  # CGROUP or HAMI
    controller: str = ""  # the cgroup v2 controller that holds it (v1: "io" is "blkio"); "" for HAMi-core
    applied_by: str = ""  # the class or function that applies it and reads it back
    maximum: float | None = None
    whole: bool = False  # HAMi-core takes whole MB and whole per cent

    @property
    def expected(self) -> str:
        """What the kind accepts, said the way every error message says it."""
        unit = f"whole {self.unit}" if self.whole else self.unit
        bound = f" and at most {self.maximum:g}" if self.maximum is not None else ""
        return f"a number > 0{bound} ({unit})"

    def problem(self, value: Any) -> str | None:
        """None if ``value`` is a valid cap of this kind, else what was expected."""
        ok = (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
              and value > 0 and (self.maximum is None or value <= self.maximum)
              and (not self.whole or value == int(value)))
        return None if ok else self.expected

    def check(self, value: Any, who: str | None = None) -> float:
        """``value`` as a float; ValueError ``"<who> must be <expected>, got <value>"`` otherwise."""
        if self.problem(value) is not None:
            raise CapValueError(f"{who or self.key} must be {self.expected}, got {value!r}")
        return float(value)

    def text(self, value: float) -> str:
        """``cpu 0.5 cores``, ``memory 200 MB``: the cap as an assertion message writes it."""
        says = " core" if self.key == "cpu" and value == 1 else self.says
        return f"{self.key.split('_')[0]} {value:g}{says}"


class CapValueError(ValueError):
    """A cap value its kind does not take; the message says what it expected."""


KINDS: dict[str, CapKind] = {k.key: k for k in (
    CapKind("cpu", "cores", "cpu", " cores", CGROUP, "cpu", "constraints.caps.CpuCap (cpu.max / cpu.cfs_quota_us)"),
    CapKind("memory_mb", "MB", "mem", " MB", CGROUP, "memory",
            "constraints.caps.MemoryCap (memory.max / memory.limit_in_bytes, swap capped too)"),
    CapKind("disk_read_mbps", "MB/s", "rd", " MB/s read", CGROUP, "io",
            "constraints.caps.DiskIOCap (io.max rbps / blkio.throttle.read_bps_device)"),
    CapKind("disk_write_mbps", "MB/s", "wr", " MB/s write", CGROUP, "io",
            "constraints.caps.DiskIOCap (io.max wbps / blkio.throttle.write_bps_device)"),
    CapKind("gpu_memory_mb", "MB", "gpumem", " MB GPU", HAMI, "",
            "constraints.gpu.hami_env (CUDA_DEVICE_MEMORY_LIMIT; torch fallback), read_back (shared region)",
            whole=True),
    CapKind("gpu_sm_pct", "%", "gpusm", " % GPU SM", HAMI, "",
            "constraints.gpu.hami_env (CUDA_DEVICE_SM_LIMIT), read_back (shared region)", maximum=100, whole=True),
)}
KEYS: tuple[str, ...] = tuple(KINDS)


def keys(backend: str) -> tuple[str, ...]:
    """The keys one backend applies, in registry order."""
    return tuple(k for k, kind in KINDS.items() if kind.backend == backend)


def of(caps: Mapping[str, Any], backend: str) -> dict[str, Any]:
    """The caps of ``caps`` that ``backend`` applies (None values left out)."""
    return {k: v for k, v in caps.items() if k in KINDS and KINDS[k].backend == backend and v is not None}


def unknown(names: Iterable[str]) -> list[str]:
    return sorted(set(names) - set(KINDS))


def text(caps: Mapping[str, float]) -> str:
    """``cpu 0.5 cores, memory 200 MB`` (unknown keys bare), or ``none``."""
    return ", ".join(KINDS[k].text(v) if k in KINDS else f"{k.split('_')[0]} {v:g}" for k, v in caps.items()) or "none"
