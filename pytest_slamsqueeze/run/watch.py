"""Watching a run while it goes, not only at its end.

- ``StallGuard``: no progress in the runner's event log for ``stall_s`` seconds
  after the system is up fails the run as "stalled" (a hung system would
  otherwise run until the timeout, 15 minutes by default).
- ``dead_workloads``: a workload that exited while its phase still wanted it
  makes the run invalid, naming it (the cell would claim it ran under it).
- ``HostLoad``: CPU time used on the host outside the run's own groups and
  outside the harness (from ``/proc/stat``), and steal time, over the run;
  above a threshold the run carries a warning: the host was not quiet.
- ``isolate``: disjoint cores for the harness, the system and the workloads.
"""

from __future__ import annotations

import os
import resource
import time
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from pytest_slamsqueeze.evaluation.results import NOT_QUIET

DEFAULT_STALL_S = 120.0
DEFAULT_QUIET_CORES = 0.25  # CPU used by others, in cores, above which a run is marked "host not quiet"
DEFAULT_QUIET_STEAL_PCT = 5.0


class StallGuard:
    """Fails a run whose runner wrote no event for ``stall_s`` seconds once the system was up."""

    def __init__(self, stall_s: float | None) -> None:
        self.stall_s = stall_s if stall_s and stall_s > 0 else None
        self._seen = -1
        self._since: float | None = None

    def check(self, events_seen: int, ready: bool, now: float, last_frame: int) -> str | None:
        """None while the run moves; the failure reason once it stalled."""
        if self.stall_s is None or not ready:
            return None
        if events_seen != self._seen:
            self._seen, self._since = events_seen, now
            return None
        if self._since is not None and now - self._since >= self.stall_s:
            where = f"after frame {last_frame}" if last_frame >= 0 else "before the first frame"
            return f"stalled: no frame progress for {self.stall_s:g} s ({where})"
        return None


def dead_workloads(active: Mapping[str, Any], paused: Iterable[str]) -> list[str]:
    """Workloads meant to run now whose process has exited, as 'name (exit code / signal, log tail)'."""
    out = []
    paused = set(paused)
    for name, w in active.items():
        if name in paused or w.running():
            continue
        info = w.exit_info() if hasattr(w, "exit_info") else {}
        how = f"signal {info['signal']}" if info.get("signal") else f"exit code {info.get('exit_code')}"
        tail = w.log_tail(3).strip().replace("\n", " | ") if hasattr(w, "log_tail") else ""
        out.append(f"{name} ({how}{': ' + tail[-200:] if tail else ''})")
    return out


# --------------------------------------------------------------------------- the host's own load


@dataclass
class CpuTimes:
    busy_s: float  # user + nice + system + irq + softirq, all CPUs (guest time is inside user)
    steal_s: float
    total_s: float
    harness_s: float  # this (pytest) process, every thread
    t: float


def _clock_ticks() -> int:
    try:
        return os.sysconf("SC_CLK_TCK")
    except (ValueError, OSError):
        return 100


def read_cpu_times(stat_text: str | None = None) -> CpuTimes:
    """The host's cumulative CPU time from the aggregate ``cpu`` line of ``/proc/stat``."""
    if stat_text is None:
        with open("/proc/stat", encoding="ascii") as fh:
            stat_text = fh.readline()
    fields = stat_text.split()
    if not fields or fields[0] != "cpu":
        raise ValueError(f"/proc/stat: expected the aggregate 'cpu' line first, got {stat_text[:40]!r}")
    v = [int(x) for x in fields[1:]] + [0] * 10
    user, nice, system, idle, iowait, irq, softirq, steal = v[:8]
    hz = _clock_ticks()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return CpuTimes(busy_s=(user + nice + system + irq + softirq) / hz, steal_s=steal / hz,
                    total_s=(user + nice + system + idle + iowait + irq + softirq + steal) / hz,
                    harness_s=usage.ru_utime + usage.ru_stime, t=time.monotonic())


def host_load(a: CpuTimes, b: CpuTimes, run_cpu_s: float) -> dict[str, Any]:
    """Cores used outside the run's groups and the harness between ``a`` and ``b``, and steal share."""
    wall = b.t - a.t
    if wall <= 0:
        return {}
    others = (b.busy_s - a.busy_s) - run_cpu_s - (b.harness_s - a.harness_s)
    total = b.total_s - a.total_s
    return {
        "window_s": round(wall, 3),
        "others_cores": round(max(0.0, others) / wall, 3),
        "steal_pct": round(100.0 * (b.steal_s - a.steal_s) / total, 2) if total > 0 else None,
        "harness_cores": round((b.harness_s - a.harness_s) / wall, 3),
    }


class HostLoad:
    """Snapshots around a run; ``warning`` says when the host was not quiet."""

    def __init__(self, max_cores: float | None = DEFAULT_QUIET_CORES,
                 max_steal_pct: float | None = DEFAULT_QUIET_STEAL_PCT) -> None:
        self.max_cores = max_cores
        self.max_steal_pct = max_steal_pct
        self.first: CpuTimes | None = None
        self.last: CpuTimes | None = None
        self.error: str | None = None

    def mark(self) -> None:
        try:
            now = read_cpu_times()
        except (OSError, ValueError) as exc:
            self.error = f"quiet-host check unavailable: {exc}"
            return
        if self.first is None:
            self.first = now
        else:
            self.last = now

    def result(self, run_cpu_s: float) -> tuple[dict[str, Any], str | None]:
        if self.first is None or self.last is None:
            return {}, self.error
        load = host_load(self.first, self.last, run_cpu_s)
        if not load:
            return {}, None
        why = []
        if self.max_cores is not None and load["others_cores"] > self.max_cores:
            why.append(f"{load['others_cores']:.2f} cores used outside the run (threshold {self.max_cores:g})")
        steal = load.get("steal_pct")
        if self.max_steal_pct is not None and steal is not None and steal > self.max_steal_pct:
            why.append(f"{steal:.1f} % CPU steal (threshold {self.max_steal_pct:g} %)")
        return load, (f"{NOT_QUIET}: " + ", ".join(why)) if why else None


# --------------------------------------------------------------------------- isolation


@dataclass
class Isolation:
    harness: list[int]
    system: list[int]
    workloads: list[int]
    note: str = ""


def isolate(cpus: list[int], has_workloads: bool) -> Isolation | None:
    """Disjoint cores for the harness, the system and the workloads; None (with why) when too few.

    The harness (pytest: orchestrator, telemetry) gets one core, the
    workloads (if any) half of the rest, the system the others.
    """
    cpus = sorted(cpus)
    need = 3 if has_workloads else 2
    if len(cpus) < need:
        return Isolation([], [], [], note=f"--squeeze-isolate: this host has {len(cpus)} usable core(s); "
                                          f"{need} are needed to keep the harness, the system"
                                          f"{' and the workloads' if has_workloads else ''} apart: not isolated")
    harness, rest = cpus[:1], cpus[1:]
    if not has_workloads:
        return Isolation(harness, rest, [])
    k = max(1, len(rest) // 2)
    return Isolation(harness, rest[k:], rest[:k])
