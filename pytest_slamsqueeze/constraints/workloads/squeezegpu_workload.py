"""SqueezeGPU as a workload of a run: the program below as a subprocess, its report in the run folder."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Any, Callable

from pytest_slamsqueeze.constraints.workloads.base import WorkloadContext, WorkloadError
from pytest_slamsqueeze.constraints.workloads.process import ProcessWorkload
from pytest_slamsqueeze.constraints.workloads.gpuload import nvml_reason


class SqueezeGpuWorkload(ProcessWorkload):
    """SqueezeGPU as a workload of a run: one process, its report in the run folder.

    Spec keys (``schema.SqueezeGpu``): ``kind: squeezegpu``; ``matmul_n`` (4096); ``duty_cycle`` (0.5);
    ``vram_mb`` (0); ``device`` (cuda); ``period_s`` (0.1); ``dtype`` (float32);
    ``backend`` (auto); ``threads``; ``timeout_s`` (3600, a safety bound: a
    SqueezeGPU that outlives a crashed orchestrator stops by itself); ``name``.
    """

    def __init__(self, spec: dict[str, Any], name: str, ctx: WorkloadContext) -> None:
        super().__init__(name, ctx)
        m = self.checked(spec, "squeezegpu")
        self.matmul_n: int = m.matmul_n
        self.duty_cycle: float = m.duty_cycle
        self.vram_mb: int = m.vram_mb
        self.period_s: float = m.period_s
        self.timeout_s: float = m.timeout_s
        self.threads: int | None = m.threads
        self.device: str = m.device
        self.dtype: str = m.dtype
        self.backend: str = m.backend
        self.report_path = Path(ctx.out_dir) / f"squeezegpu-{name}.json"
        self._check_host()

    def _check_host(self) -> None:
        """Fail before anything starts when the device cannot run here, saying what is missing."""
        if self.device == "cpu" or self.backend == "numpy":
            return
        reason = nvml_reason()  # no GPU is the more basic reason, so it is said first
        if not reason.startswith("NVML sees") or reason.startswith("NVML sees 0 "):
            raise WorkloadError(f"SqueezeGPU on {self.device} needs an NVIDIA GPU: {reason}")
        if importlib.util.find_spec("torch") is None:
            raise WorkloadError(f"SqueezeGPU on {self.device} needs PyTorch with CUDA, which is not installed")

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "pytest_slamsqueeze.constraints.workloads.squeezegpu",
               "--matmul-n", str(self.matmul_n), "--duty-cycle", repr(self.duty_cycle),
               "--vram-mb", str(self.vram_mb), "--device", str(self.device), "--backend", self.backend,
               "--dtype", self.dtype, "--period-s", repr(self.period_s), "--duration-s", repr(self.timeout_s),
               "--report", str(self.report_path)]
        if self.threads is not None:
            cmd += ["--threads", str(self.threads)]
        return cmd

    def start(self, preexec: Callable[[], None] | None) -> None:
        self.report_path.unlink(missing_ok=True)  # a stale report must not pass for this run's
        super().start(preexec)

    def report(self) -> dict[str, Any] | None:
        try:
            return json.loads(self.report_path.read_text())
        except (OSError, ValueError):
            return None

    def info(self) -> dict[str, Any]:
        out = self.exit_info()
        out.update(kind="squeezegpu", matmul_n=self.matmul_n, duty_cycle=self.duty_cycle, vram_mb=self.vram_mb,
                   device=self.device, report=str(self.report_path))
        rep = self.report()
        if rep is not None:
            for key in ("busy_share", "period_share_mean", "period_share_p5", "period_share_p95",
                        "multiplications", "gflops", "periods", "late_periods", "elapsed_s", "backend",
                        "cpu_share", "error"):
                if key in rep:
                    out[key] = rep[key]
            out["report_state"] = rep.get("state")
        if out.get("state") == "exited" and out.get("exit_code") not in (0, None) and not out.get("killed"):
            out["log_tail"] = self.log_tail()
        return out
