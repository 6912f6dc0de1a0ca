"""A group's cgroup caps across phases: apply the next phase's, remove what it omits, read back."""

from __future__ import annotations

from typing import Any, Mapping

from pytest_slamsqueeze.constraints.cgroups import Group
from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.constraints.caps.cpu import CpuCap
from pytest_slamsqueeze.constraints.caps.disk import DiskIOCap, IORate
from pytest_slamsqueeze.constraints.caps.memory import MemoryCap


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
