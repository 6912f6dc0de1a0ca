"""What this host can give: cgroup controllers, GPU caps, workloads.

A constraint the host cannot give skips its cell with the reason (no GPU, no
HAMi-core, no io controller, no SAM 3); a constraint that is wrong as written
(a bad workload spec, GPU caps that change between phases) fails it, so a
misconfiguration never passes as a skip.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.surface.matrix import MatrixPoint
from pytest_slamsqueeze.constraints.scenario import Scenario


class Host:
    def __init__(self, cg: Any, hami_lib: str | None) -> None:
        self.cg = cg  # the cgroup session, or None without cgroups
        self.hami_lib = hami_lib
        self._gpu_support: Any = None

    def controller_reason(self, scenario: Scenario) -> str | None:
        """A cap whose cgroup controller this host lacks (e.g. no io controller delegated)."""
        if self.cg is None:
            return None
        backend = self.cg.backend
        for phase in scenario.phases:
            wanted = {capkinds.KINDS[k].controller for k in capkinds.of(phase.caps, capkinds.CGROUP)}
            if phase.on_exit == "pause" and backend.version == 1:
                wanted.add("freezer")
            for controller in sorted(wanted):
                name = "blkio" if controller == "io" and backend.version == 1 else controller
                if name not in backend.controllers:
                    return backend.missing.get(name) or f"the cgroup {name} controller is not available on this host"
        return None

    def gpu_support(self) -> Any:
        if self._gpu_support is None:
            from pytest_slamsqueeze.constraints.gpu import GpuCapSupport

            self._gpu_support = GpuCapSupport.detect()
        return self._gpu_support

    def gpu_caps(self, point: MatrixPoint) -> dict[str, float]:
        from pytest_slamsqueeze.constraints.gpu import gpu_caps

        per_phase = [gpu_caps(p.caps) for p in point.scenario.phases]
        if any(c != per_phase[0] for c in per_phase):
            pytest.fail(f"{point.id}: GPU caps cannot change between phases (HAMi-core reads them when the "
                        f"system starts); found {per_phase}", pytrace=False)
        return per_phase[0] if per_phase else {}

    def gpu_applies(self, point: MatrixPoint, cls: Any) -> bool:
        """A GPU cap applies only to a system that uses a GPU: on a CPU-only system it caps nothing,
        even on a host with a GPU (it must not be labelled "hami-core" there)."""
        return bool(self.gpu_caps(point)) and bool(cls.uses_gpu)

    def gpu_reason(self, point: MatrixPoint, cls: Any) -> str | None:
        if not self.gpu_applies(point, cls):
            return None
        from pytest_slamsqueeze.constraints.gpu import GpuCapError

        try:
            return self.gpu_support().reason_for(self.gpu_caps(point), self.hami_lib,
                                                 torch_fallback=cls.torch_based)
        except GpuCapError as exc:
            pytest.fail(f"{point.id}: {exc}", pytrace=False)

    def workload_reason(self, point: MatrixPoint, kind: str, path: str) -> str | None:
        """A workload this host cannot run (no GPU, no stress-ng, no SAM 3) skips; a bad spec fails."""
        import tempfile

        from pytest_slamsqueeze.constraints.workloads import WorkloadContext, WorkloadError, create
        from pytest_slamsqueeze.constraints.workloads.process import SpecError

        with tempfile.TemporaryDirectory() as tmp:
            ctx = WorkloadContext(out_dir=Path(tmp), dataset_kind=kind, dataset_path=path)
            for phase in point.scenario.phases:
                for k, spec in enumerate(phase.workloads):
                    try:
                        create(spec, f"check-{k}", ctx)
                    except SpecError as exc:
                        pytest.fail(f"{point.id}: {exc}", pytrace=False)
                    except WorkloadError as exc:
                        return str(exc)
        return None

    def gpu_env_for(self, point: MatrixPoint, cls: Any) -> tuple[Any, str | None]:
        """The runner's GPU environment (per run folder) and how GPU caps are enforced, or why not."""
        caps = self.gpu_caps(point)
        if not caps:
            return None, None
        if not self.gpu_applies(point, cls):
            return None, f"not applied: {point.system} uses no GPU"
        from pytest_slamsqueeze.constraints.gpu import hami_env, torch_fallback_env

        mode = self.gpu_support().mode(caps, self.hami_lib, torch_fallback=cls.torch_based)
        lib = self.hami_lib
        if mode == "hami":
            return (lambda run_dir: hami_env(caps, lib, run_dir)), "hami-core"
        return (lambda run_dir: torch_fallback_env(caps, run_dir=run_dir)), "torch fallback"
