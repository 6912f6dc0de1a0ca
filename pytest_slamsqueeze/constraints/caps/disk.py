"""The disk caps: read and write MB/s on the block device that holds the dataset."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from pytest_slamsqueeze.constraints.cgroups import Group
from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.constraints.caps.base import Cap, CapUnavailable, MIB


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
        source, fstype = mount_source(path)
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


def mount_source(path: str) -> tuple[str, str]:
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
