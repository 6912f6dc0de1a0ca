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
"""

from __future__ import annotations

import errno
import os
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Generic, Mapping, TypeVar

from pytest_slamsqueeze.constraints.cgroups import V1_UNLIMITED, CgroupUnavailable, Group
from pytest_slamsqueeze.core import capkinds

PERIOD_US = 100_000
MIN_QUOTA_US = 1_000  # the kernel refuses smaller cfs quotas
MIB = 1024 * 1024

T = TypeVar("T")


class CapNotApplied(RuntimeError):
    """The cgroup file does not hold the cap we wrote; the run would be invalid."""


class CapUnavailable(CgroupUnavailable):
    """This host cannot enforce the cap; the message says what is missing."""


class Cap(ABC, Generic[T]):
    """One cgroup cap; subclasses say which files hold it in v1 and v2."""

    name: str
    unit: str
    controller: str  # the controller it needs (v1 hierarchy or v2 controller name)

    def apply(self, group: Group, value: T) -> None:
        value = self.validate(value)
        self._require(group)
        self._guard(group, lambda: self._write(group, value), value)
        self._verify(group, value)

    def change(self, group: Group, value: T) -> None:
        """Change the cap of a running group in place; processes keep running."""
        self.apply(group, value)

    def remove(self, group: Group) -> None:
        self._require(group)
        self._guard(group, lambda: self._write(group, None), None)
        self._verify(group, None)

    @abstractmethod
    def read_back(self, group: Group) -> T | None: ...

    @abstractmethod
    def validate(self, value: Any) -> T: ...

    @abstractmethod
    def _write(self, group: Group, value: T | None) -> None:
        """Write ``value`` (None: unlimited) to the version's files."""

    @abstractmethod
    def _matches(self, group: Group, wanted: T | None, got: T | None) -> bool: ...

    @abstractmethod
    def _raw(self, group: Group) -> str:
        """The files' contents, for error messages."""

    def describe(self, value: T | None) -> str:
        return "unlimited" if value is None else f"{value:g} {self.unit}"

    def _require(self, group: Group) -> None:
        try:
            group.dir(self.controller)
        except CgroupUnavailable as e:
            raise CapUnavailable(f"{self.name} cap unavailable: {e}") from e

    def _guard(self, group: Group, action: Any, value: T | None) -> None:
        try:
            action()
        except OSError as e:
            if e.errno in (errno.EACCES, errno.EPERM):
                raise CapUnavailable(f"{self.name} cap unavailable: permission denied writing "
                                     f"{e.filename or 'cgroup files'} (needs root)") from e
            if e.errno == errno.EROFS:
                raise CapUnavailable(f"{self.name} cap unavailable: cgroupfs is read-only") from e
            if e.errno == errno.ENOENT:
                raise CapUnavailable(f"{self.name} cap unavailable: the kernel has no "
                                     f"{e.filename or 'such file'}") from e
            raise CapNotApplied(f"{self.name} cap {self.describe(value)} not applied: the kernel refused "
                                f"it ({e.strerror or e}); {self._raw(group)}") from e

    def _verify(self, group: Group, wanted: T | None) -> None:
        got = self.read_back(group)
        if not self._matches(group, wanted, got):
            raise CapNotApplied(f"{self.name} cap {self.describe(wanted)} not applied: "
                                f"{self._raw(group)} (reads as {self.describe(got)})")


def _read_opt(group: Group, controller: str, name: str) -> str | None:
    return group.read(controller, name).strip() if group.exists(controller, name) else None


# --------------------------------------------------------------------------- CPU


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
        burst = _read_opt(group, "cpu", "cpu.max.burst" if group.version == 2 else "cpu.cfs_burst_us")
        if burst not in (None, "0"):
            return False
        if wanted is None:
            return q is None
        return p == PERIOD_US and q == quota_us(wanted)

    def _raw(self, group: Group) -> str:
        if group.version == 2:
            text = f"cpu.max reads {group.read('cpu', 'cpu.max').strip()!r}"
            burst = _read_opt(group, "cpu", "cpu.max.burst")
            return text + (f", cpu.max.burst {burst!r}" if burst is not None else "")
        text = (f"cpu.cfs_quota_us reads {group.read('cpu', 'cpu.cfs_quota_us').strip()!r}, "
                f"cpu.cfs_period_us {group.read('cpu', 'cpu.cfs_period_us').strip()!r}")
        burst = _read_opt(group, "cpu", "cpu.cfs_burst_us")
        return text + (f", cpu.cfs_burst_us {burst!r}" if burst is not None else "")


# --------------------------------------------------------------------------- memory


class MemoryCap(Cap[float]):
    """A memory budget in MB; the kernel OOM-kills inside the group beyond it.

    Swap is capped too (v2 ``memory.swap.max`` 0, v1 ``memsw`` = the limit) so a
    capped run cannot swap its way around the cap. The kernel rounds limits
    down to whole pages, so the read-back may be up to a page below the value.
    """

    name = "memory"
    unit = "MB"
    controller = "memory"

    def validate(self, value: Any) -> float:
        return capkinds.KINDS["memory_mb"].check(value, "memory cap")

    @staticmethod
    def bytes_of(mb: float) -> int:
        return round(mb * MIB)

    def _write(self, group: Group, value: float | None) -> None:
        if group.version == 2:
            group.write("memory", "memory.max", "max" if value is None else str(self.bytes_of(value)))
            if group.exists("memory", "memory.swap.max"):
                group.write("memory", "memory.swap.max", "max" if value is None else "0")
            return
        new = "-1" if value is None else str(self.bytes_of(value))
        if not group.exists("memory", "memory.memsw.limit_in_bytes"):
            group.write("memory", "memory.limit_in_bytes", new)
            return
        # v1 insists memsw >= limit at every moment: raise memsw first, lower it last.
        current = int(group.read("memory", "memory.limit_in_bytes"))
        raising = value is None or self.bytes_of(value) > current
        order = (["memory.memsw.limit_in_bytes", "memory.limit_in_bytes"] if raising
                 else ["memory.limit_in_bytes", "memory.memsw.limit_in_bytes"])
        for name in order:
            group.write("memory", name, new)

    def _limits(self, group: Group) -> list[tuple[str, int | None]]:
        files = (["memory.max", "memory.swap.max"] if group.version == 2
                 else ["memory.limit_in_bytes", "memory.memsw.limit_in_bytes"])
        out: list[tuple[str, int | None]] = []
        for name in files:
            text = _read_opt(group, "memory", name)
            if text is None:
                continue
            value = None if text == "max" else int(text)
            if value is not None and group.version == 1 and value >= V1_UNLIMITED:
                value = None
            out.append((name, value))
        return out

    def read_back(self, group: Group) -> float | None:
        limit = self._limits(group)[0][1]
        return None if limit is None else limit / MIB

    def _matches(self, group: Group, wanted: float | None, got: float | None) -> bool:
        limits = self._limits(group)
        page = os.sysconf("SC_PAGE_SIZE")
        for i, (name, value) in enumerate(limits):
            if wanted is None:
                ok = value is None
            elif group.version == 2 and i == 1:  # swap.max
                ok = value == 0
            else:
                ok = value is not None and 0 <= self.bytes_of(wanted) - value < page
            if not ok:
                return False
        return True

    def _raw(self, group: Group) -> str:
        return ", ".join(f"{name} reads {_read_opt(group, 'memory', name)!r}"
                         for name, _ in self._limits(group))


def oom_kills(group: Group) -> int:
    """Processes of the group the kernel OOM-killed; on v1 the only place that says so."""
    return group.oom_counts().oom_kill


def oom_killed(group: Group) -> bool:
    return oom_kills(group) > 0


# --------------------------------------------------------------------------- disk I/O


@dataclass(frozen=True)
class IORate:
    """Read and write caps in MB/s; None leaves that direction unlimited."""

    read_mbps: float | None = None
    write_mbps: float | None = None

    def __str__(self) -> str:
        def one(v: float | None) -> str:
            return "unlimited" if v is None else f"{v:g} MB/s"
        return f"read {one(self.read_mbps)}, write {one(self.write_mbps)}"


def block_device(path: str) -> tuple[int, int]:
    """(major, minor) of the whole disk that holds ``path``.

    The kernel throttles whole disks, so a partition maps to its parent
    (``/sys/dev/block/MAJ:MIN/partition`` marks one). Filesystems with an
    anonymous st_dev (btrfs) are found through their mount source.
    """
    dev = os.stat(path).st_dev
    major, minor = os.major(dev), os.minor(dev)
    sysdir = f"/sys/dev/block/{major}:{minor}"
    if not os.path.exists(sysdir):
        source, fstype = _mount_source(path)
        if not source.startswith("/dev/"):
            raise CapUnavailable(f"disk cap unavailable: {path} is on {fstype} ({source}), "
                                 "which has no block device to throttle")
        rdev = os.stat(source).st_rdev
        major, minor = os.major(rdev), os.minor(rdev)
        sysdir = f"/sys/dev/block/{major}:{minor}"
    if os.path.exists(os.path.join(sysdir, "partition")):
        with open(os.path.join(os.path.realpath(sysdir), "..", "dev")) as f:
            major_s, _, minor_s = f.read().strip().partition(":")
        major, minor = int(major_s), int(minor_s)
    return major, minor


def _mount_source(path: str) -> tuple[str, str]:
    real = os.path.realpath(path)
    best = ("", "?", "?")
    with open("/proc/self/mountinfo") as f:
        for line in f:
            left, _, right = line.partition(" - ")
            mp, rf = left.split()[4], right.split()
            if (real == mp or real.startswith(mp.rstrip("/") + "/")) and len(mp) >= len(best[0]):
                best = (mp, rf[1] if len(rf) > 1 else "?", rf[0])
    return best[1], best[2]


class DiskIOCap(Cap[IORate]):
    """Read/write throughput on the block device that holds ``path`` (the dataset).

    cgroup v1 does not throttle buffered writes: dirty pages reach the disk
    later from the kernel's writeback threads, outside the group, so on v1 a
    write cap binds only O_DIRECT writes and the writeback a capped process
    forces itself (``fsync``). v2 charges writeback to the group that dirtied
    the pages. Reads are throttled on both, page-cache hits excepted (drop the
    dataset from the cache, or the cap measures nothing).
    """

    name = "disk"
    unit = "MB/s"
    controller = "io"

    def __init__(self, path: str, device: str | None = None) -> None:
        """``device`` ("MAJ:MIN") overrides the lookup, for hosts where the data sits on
        a stacked filesystem whose disk the user knows, and for faked cgroup trees."""
        self.path = path
        self._device: tuple[int, int] | None = None
        if device is not None:
            major, _, minor = device.partition(":")
            self._device = (int(major), int(minor))

    @property
    def device(self) -> str:
        if self._device is None:
            self._device = block_device(self.path)
        return f"{self._device[0]}:{self._device[1]}"

    def throttles_buffered_writes(self, group: Group) -> bool:
        return group.version == 2

    def validate(self, value: Any) -> IORate:
        if not isinstance(value, IORate):
            raise ValueError(f"disk cap must be an IORate(read_mbps, write_mbps), got {value!r}")
        if value.read_mbps is None and value.write_mbps is None:
            raise ValueError("disk cap needs a read or a write rate (MB/s); use remove() for none")
        r = None if value.read_mbps is None else capkinds.KINDS["disk_read_mbps"].check(value.read_mbps, "disk read cap")
        w = None if value.write_mbps is None else capkinds.KINDS["disk_write_mbps"].check(value.write_mbps,
                                                                                          "disk write cap")
        return IORate(r, w)

    def describe(self, value: IORate | None) -> str:
        return f"{value or IORate()} on {self.path} ({self.device})"

    @staticmethod
    def _bps(mbps: float | None) -> int | None:
        return None if mbps is None else round(mbps * MIB)

    def _write(self, group: Group, value: IORate | None) -> None:
        value = value or IORate()
        r, w = self._bps(value.read_mbps), self._bps(value.write_mbps)
        if group.version == 2:
            group.write("io", "io.max", f"{self.device} rbps={r or 'max'} wbps={w or 'max'}")
        else:
            group.write("io", "blkio.throttle.read_bps_device", f"{self.device} {r or 0}")
            group.write("io", "blkio.throttle.write_bps_device", f"{self.device} {w or 0}")

    def _bps_read(self, group: Group) -> tuple[int | None, int | None]:
        if group.version == 2:
            for line in group.read("io", "io.max").splitlines():
                fields = line.split()
                if fields and fields[0] == self.device:
                    kv = dict(f.partition("=")[::2] for f in fields[1:])
                    return tuple(None if kv.get(k, "max") == "max" else int(kv[k])  # type: ignore[return-value]
                                 for k in ("rbps", "wbps"))
            return None, None
        out: list[int | None] = []
        for name in ("blkio.throttle.read_bps_device", "blkio.throttle.write_bps_device"):
            value = None
            for line in group.read("io", name).splitlines():
                fields = line.split()
                if len(fields) == 2 and fields[0] == self.device:
                    value = int(fields[1]) or None
            out.append(value)
        return out[0], out[1]

    def read_back(self, group: Group) -> IORate | None:
        r, w = self._bps_read(group)
        if r is None and w is None:
            return None
        return IORate(None if r is None else r / MIB, None if w is None else w / MIB)

    def _matches(self, group: Group, wanted: IORate | None, got: IORate | None) -> bool:
        wanted = wanted or IORate()
        return self._bps_read(group) == (self._bps(wanted.read_mbps), self._bps(wanted.write_mbps))

    def _raw(self, group: Group) -> str:
        if group.version == 2:
            return f"io.max reads {group.read('io', 'io.max').strip()!r}"
        return (f"blkio.throttle.read_bps_device reads {group.read('io', 'blkio.throttle.read_bps_device').strip()!r}, "
                f"write_bps_device {group.read('io', 'blkio.throttle.write_bps_device').strip()!r}")


# --------------------------------------------------------------------------- a phase's caps


class CapSet:
    """The cgroup caps of one group across phases, keyed as in ``spec.Phase.caps``.

    ``set`` applies a phase: caps named are applied or changed in place, caps
    the previous phase had and this one omits are removed. Kinds whose backend
    is not the cgroup (``core.capkinds``: the GPU ones) are left to theirs.
    """

    def __init__(self, group: Group, disk_path: str | None = None) -> None:
        self.group = group
        self.cpu = CpuCap()
        self.memory = MemoryCap()
        self.disk = DiskIOCap(disk_path) if disk_path else None
        self.active: dict[str, Any] = {}

    def set(self, caps: Mapping[str, float]) -> dict[str, Any]:
        unknown = capkinds.unknown(caps)
        if unknown:
            raise ValueError(f"unknown cap(s) {unknown}; known: {', '.join(capkinds.KEYS)}")
        if "cpu" in caps:
            self.cpu.change(self.group, caps["cpu"])
        elif "cpu" in self.active:
            self.cpu.remove(self.group)
        if "memory_mb" in caps:
            self.memory.change(self.group, caps["memory_mb"])
        elif "memory_mb" in self.active:
            self.memory.remove(self.group)
        rate = IORate(caps.get("disk_read_mbps"), caps.get("disk_write_mbps"))
        if rate != IORate():
            if self.disk is None:
                raise ValueError("a disk cap needs the path of the data it throttles (disk_path)")
            self.disk.change(self.group, rate)
        elif self.disk is not None and "disk" in self.active:
            self.disk.remove(self.group)
        self.active = self.read_back()
        return self.active

    def read_back(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self.group.has("cpu") and (v := self.cpu.read_back(self.group)) is not None:
            out["cpu"] = v
        if self.group.has("memory") and (m := self.memory.read_back(self.group)) is not None:
            out["memory_mb"] = m
        if self.disk is not None and self.group.has("io" if self.group.version == 2 else "blkio"):
            if (d := self.disk.read_back(self.group)) is not None:
                out["disk"] = d
        return out

    def clear(self) -> None:
        """Remove every cap this set applied (the group goes on, uncapped)."""
        self.set({})


# --------------------------------------------------------------------------- competing as processes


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
