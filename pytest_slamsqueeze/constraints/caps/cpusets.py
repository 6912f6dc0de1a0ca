"""Where a group runs and how it competes: cpusets for xdist workers, CPU weight by task count."""

from __future__ import annotations


from pytest_slamsqueeze.constraints.cgroups import Group
from pytest_slamsqueeze.constraints.caps.base import CapNotApplied, CapUnavailable


def compete_as_tasks(group: Group, tasks: int) -> None:
    """Give a workload's group the CPU weight of ``tasks`` ordinary processes.

    The kernel shares CPU between sibling cgroups by weight, not by process
    count, so 30 stress-ng workers in one group would get no more CPU than the
    SLAM runner's one group. On a robot they are 30 processes competing with
    SLAM's threads one for one; weighting the group by its worker count
    restores that (v1 ``cpu.shares`` 1024 per task, v2 ``cpu.weight`` 100 per
    task, within each version's range).
    """
    if tasks < 1 or not group.has("cpu"):
        return
    if group.version == 1:
        group.write("cpu", "cpu.shares", str(min(1024 * tasks, 262144)))
    else:
        group.write("cpu", "cpu.weight", str(min(100 * tasks, 10000)))


def cpu_list(cpus: list[int]) -> str:
    return ",".join(str(c) for c in sorted(cpus))


def parse_cpu_list(text: str) -> list[int]:
    """``0-2,5`` -> [0, 1, 2, 5] (the kernel's cpuset syntax)."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        lo, _, hi = part.partition("-")
        out.extend(range(int(lo), int(hi or lo) + 1))
    return out


def pin_cpus(group: Group, cpus: list[int]) -> None:
    """Confine a group to ``cpus`` (cpuset), so runs of parallel xdist workers never share a core."""
    if not group.has("cpuset"):
        raise CapUnavailable("partitioning cores needs the cpuset controller, which this host does not give")
    group.write("cpuset", "cpuset.cpus", cpu_list(cpus))
    got = parse_cpu_list(group.read("cpuset", "cpuset.cpus"))
    if sorted(got) != sorted(cpus):
        raise CapNotApplied(f"cpuset: wanted cpus {cpu_list(cpus)}, cpuset.cpus reads {cpu_list(got)!r}")


def partition_cpus(cpus: list[int], workers: int, index: int) -> list[int]:
    """Worker ``index`` of ``workers``: a contiguous, disjoint share of the cores (the remainder unused)."""
    if workers > len(cpus):
        raise ValueError(f"{workers} xdist workers but only {len(cpus)} cores: cannot give each its own core")
    share = len(cpus) // workers
    return sorted(cpus)[index * share:(index + 1) * share]
