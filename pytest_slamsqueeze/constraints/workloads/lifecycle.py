"""A run's workloads across its phases: started, stopped, frozen and thawed at each boundary, each in its own group."""

from __future__ import annotations

import time
from typing import Any

from pytest_slamsqueeze.constraints.caps import compete_as_tasks, pin_cpus
from pytest_slamsqueeze.constraints.cgroups import CgroupError, Group
from pytest_slamsqueeze.constraints.cgroups import Session as CgroupSession
from pytest_slamsqueeze.core.spec import Phase
from pytest_slamsqueeze.constraints.workloads import Workload, WorkloadContext, WorkloadError, create


class Workloads:
    """The run's workloads by name, each in its own cgroup, started/stopped/paused per phase."""

    def __init__(self, cg: CgroupSession | None, run_id: str, ctx: WorkloadContext, sampler_add: Any,
                 cpus: list[int] | None = None) -> None:
        self.cg = cg
        self.cpus = cpus
        self.run_id = run_id
        self.ctx = ctx
        self.active: dict[str, Workload] = {}
        self.finished: list[Workload] = []
        self.groups: dict[str, Group] = {}
        self.paused: set[str] = set()
        self._sampler_add = sampler_add
        self.log: list[dict[str, Any]] = []

    @staticmethod
    def names(phase: Phase) -> dict[str, dict[str, Any]]:
        counts: dict[str, int] = {}
        out = {}
        for w in phase.workloads:
            counts[w["kind"]] = counts.get(w["kind"], 0) + 1
            out[w.get("name") or f"{w['kind']}-{counts[w['kind']]}"] = w
        return out

    def apply(self, phase: Phase, previous: Phase | None) -> None:
        wanted = self.names(phase)
        for name in list(self.active):
            if name in wanted and wanted[name] == self.active[name].spec:
                if name in self.paused:
                    self.groups[name].thaw()
                    self.paused.discard(name)
                    self.log.append({"t": time.monotonic(), "workload": name, "action": "resume"})
                continue
            if name not in wanted and previous is not None and previous.on_exit == "pause" and name in self.groups:
                if name not in self.paused:
                    self.groups[name].freeze()
                    self.paused.add(name)
                    self.log.append({"t": time.monotonic(), "workload": name, "action": "pause"})
                continue
            self._stop(name)
        for name, spec in wanted.items():
            if name not in self.active:
                self._start(name, spec)

    def _start(self, name: str, spec: dict[str, Any]) -> None:
        if self.cg is None:
            raise WorkloadError("workloads need cgroups (their own group, apart from the SLAM caps)")
        group = self.cg.group(f"w-{self.run_id}-{name}")
        self.groups[name] = group
        compete_as_tasks(group, int(spec.get("workers", 1)))
        if self.cpus:
            pin_cpus(group, self.cpus)
        workload = create(spec, name, self.ctx)
        workload.start(group.preexec())
        self.active[name] = workload
        self._sampler_add(name, group)
        self.log.append({"t": time.monotonic(), "workload": name, "action": "start"})

    def _stop(self, name: str) -> None:
        workload = self.active.pop(name, None)
        group = self.groups.get(name)
        if name in self.paused and group is not None:
            group.thaw()  # a frozen process cannot act on SIGTERM
            self.paused.discard(name)
        if workload is not None:
            workload.stop()
            self.finished.append(workload)
            self.log.append({"t": time.monotonic(), "workload": name, "action": "stop"})
        if group is not None:
            group.kill_all()

    def info(self) -> dict[str, Any]:
        """What each workload reported; one stopped and restarted within a run appears as name#2."""
        out: dict[str, Any] = {}
        for w in self.finished + list(self.active.values()):
            key, n = w.name, 1
            while key in out:
                n += 1
                key = f"{w.name}#{n}"
            out[key] = w.info()
        return out

    def close(self) -> list[str]:
        """Stop every workload and remove every group; what failed is returned, each one named."""
        errors = []
        for name in list(self.active):
            try:
                self._stop(name)
            except Exception as exc:  # keep stopping the others, but say so
                errors.append(f"stopping {name}: {type(exc).__name__}: {exc}")
        for name, group in self.groups.items():
            try:
                group.remove()
            except (CgroupError, OSError) as exc:
                errors.append(f"removing the group of {name}: {exc}")
        return errors
