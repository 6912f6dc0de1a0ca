"""Resource caps on a cgroup: CPU (cores), memory (MB) and disk I/O (MB/s).

Each cap is one controller with the same four operations, so a scenario can
apply, change in place and remove any of them at a phase boundary without
knowing the cgroup version:

    apply(group, value)    set the cap and read it back
    change(group, value)   the same on a running group (no restart)
    remove(group)          back to unlimited, read back
    read_back(group)       what the kernel holds now (None = unlimited)

Every write is read back. A cap that did not take (the kernel clamped or
refused it) raises ``CapNotApplied``: a run under a cap other than the one
named in its results is worse than no run. A cap the host cannot give at all
(no such controller, read-only cgroupfs, not root) raises ``CapUnavailable``,
which the plugin reports as a skip with the message as its reason.

Units follow the paper: MB here is MiB (200 MB -> 209715200 bytes), MB/s is
MiB/s, and one core is 100 ms of CPU time per 100 ms period.

The caps live one per module (``cpu``, ``memory``, ``disk``) on a common
``base``; ``capset`` applies a phase's caps to a group and ``cpusets``
places groups on cores. Which cap kinds exist, their units and valid values
are the cap registry's (``core.capkinds``).
"""

from pytest_slamsqueeze.constraints.caps.base import MIB, MIN_QUOTA_US, PERIOD_US, Cap, CapNotApplied, CapUnavailable
from pytest_slamsqueeze.constraints.caps.capset import CapSet
from pytest_slamsqueeze.constraints.caps.cpu import CpuCap, available_cores, binding, quota_us
from pytest_slamsqueeze.constraints.caps.cpusets import compete_as_tasks, cpu_list, parse_cpu_list, partition_cpus, pin_cpus
from pytest_slamsqueeze.constraints.caps.disk import DiskIOCap, IORate, block_device, mount_source
from pytest_slamsqueeze.constraints.caps.memory import MemoryCap, oom_killed, oom_kills

__all__ = [
    "MIB", "MIN_QUOTA_US", "PERIOD_US", "Cap", "CapNotApplied", "CapSet", "CapUnavailable", "CpuCap", "DiskIOCap",
    "IORate", "MemoryCap", "available_cores", "binding", "block_device", "compete_as_tasks", "cpu_list",
    "mount_source", "oom_killed", "oom_kills", "parse_cpu_list", "partition_cpus", "pin_cpus", "quota_us",
]
