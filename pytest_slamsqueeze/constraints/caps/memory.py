"""The memory cap: MB of memory with swap capped too; the kernel OOM-kills inside the group beyond it."""

from __future__ import annotations

import os
from typing import Any

from pytest_slamsqueeze.constraints.cgroups import V1_UNLIMITED, Group
from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.constraints.caps.base import Cap, MIB, read_opt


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
            text = read_opt(group, "memory", name)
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
        return ", ".join(f"{name} reads {read_opt(group, 'memory', name)!r}"
                         for name, _ in self._limits(group))


def oom_kills(group: Group) -> int:
    """Processes of the group the kernel OOM-killed; on v1 the only place that says so."""
    return group.oom_counts().oom_kill


def oom_killed(group: Group) -> bool:
    return oom_kills(group) > 0
