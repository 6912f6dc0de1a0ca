"""The CPU cap: cores as CFS bandwidth (quota per 100 ms period), burst pinned to 0."""

from __future__ import annotations

import os
from typing import Any

from pytest_slamsqueeze.constraints.cgroups import Group
from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.constraints.caps.base import Cap, MIN_QUOTA_US, PERIOD_US, read_opt


def quota_us(cores: float) -> int:
    return round(cores * PERIOD_US)


def available_cores() -> int:
    """Cores this process may run on (affinity, which a cpuset also narrows)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def binding(cores: float, cpus: int | None = None) -> bool:
    """Whether a CPU cap can bind at all: 4 cores on a 2-core host (or cpuset) limits nothing."""
    return cores < (cpus or available_cores())


class CpuCap(Cap[float]):
    """Cores as CFS bandwidth: quota = cores x 100 ms per 100 ms period.

    Burst is pinned to 0 where the kernel has it, or saved-up quota would let a
    capped run exceed its cap for a while. On v1 the quota lives in the ``cpu``
    hierarchy and the accounting in the separate ``cpuacct`` one.
    """

    name = "CPU"
    unit = "cores"
    controller = "cpu"

    def validate(self, value: Any) -> float:
        v = capkinds.KINDS["cpu"].check(value, "CPU cap")
        if quota_us(v) < MIN_QUOTA_US:
            raise ValueError(f"CPU cap {v} cores is below the kernel's minimum quota of "
                             f"{MIN_QUOTA_US} us per {PERIOD_US} us period ({MIN_QUOTA_US / PERIOD_US} cores)")
        return v

    def _write(self, group: Group, value: float | None) -> None:
        if group.version == 2:
            group.write("cpu", "cpu.max", f"{'max' if value is None else quota_us(value)} {PERIOD_US}")
            if group.exists("cpu", "cpu.max.burst"):
                group.write("cpu", "cpu.max.burst", "0")
        else:
            group.write("cpu", "cpu.cfs_period_us", str(PERIOD_US))
            group.write("cpu", "cpu.cfs_quota_us", "-1" if value is None else str(quota_us(value)))
            if group.exists("cpu", "cpu.cfs_burst_us"):
                group.write("cpu", "cpu.cfs_burst_us", "0")

    def _quota_period(self, group: Group) -> tuple[int | None, int]:
        if group.version == 2:
            q, _, p = group.read("cpu", "cpu.max").strip().partition(" ")
            return (None if q == "max" else int(q)), int(p or PERIOD_US)
        q = int(group.read("cpu", "cpu.cfs_quota_us"))
        return (None if q < 0 else q), int(group.read("cpu", "cpu.cfs_period_us"))

    def read_back(self, group: Group) -> float | None:
        q, p = self._quota_period(group)
        return None if q is None else q / p

    def _matches(self, group: Group, wanted: float | None, got: float | None) -> bool:
        q, p = self._quota_period(group)
        burst = read_opt(group, "cpu", "cpu.max.burst" if group.version == 2 else "cpu.cfs_burst_us")
        if burst not in (None, "0"):
            return False
        if wanted is None:
            return q is None
        return p == PERIOD_US and q == quota_us(wanted)

    def _raw(self, group: Group) -> str:
        if group.version == 2:
            text = f"cpu.max reads {group.read('cpu', 'cpu.max').strip()!r}"
            burst = read_opt(group, "cpu", "cpu.max.burst")
            return text + (f", cpu.max.burst {burst!r}" if burst is not None else "")
        text = (f"cpu.cfs_quota_us reads {group.read('cpu', 'cpu.cfs_quota_us').strip()!r}, "
                f"cpu.cfs_period_us {group.read('cpu', 'cpu.cfs_period_us').strip()!r}")
        burst = read_opt(group, "cpu", "cpu.cfs_burst_us")
        return text + (f", cpu.cfs_burst_us {burst!r}" if burst is not None else "")
