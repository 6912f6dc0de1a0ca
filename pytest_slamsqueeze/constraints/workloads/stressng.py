"""stress-ng as a competing workload: CPU (E2), memory bandwidth, memory allocation.

The paper's E2 loads the machine with ``stress-ng --cpu N --cpu-method double``
beside an uncapped SLAM system, and the other two stressors are its memory
counterparts. The command line is built from the spec and nothing else, so a
result always says exactly what load stood beside the system: only
``--timeout`` (a safety bound: a stress-ng that outlives a crashed
orchestrator dies by itself) and ``--metrics-brief`` (its bogo-ops figures,
which change nothing about the load) are added.

"""

from __future__ import annotations

import functools
import math
import re
import shutil
import subprocess
from typing import Any


from pytest_slamsqueeze.constraints.workloads.base import WorkloadContext, WorkloadError
from pytest_slamsqueeze.constraints.workloads.process import ProcessWorkload, SpecError

STRESS_NG = "stress-ng"
# "stress-ng: metrc: [pid] cpu   3846   1.03   2.04   0.00   3726.00   1887.97"
_METRIC_RE = re.compile(
    r"metrc:\s*\[\d+\]\s+([A-Za-z0-9_-]+)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)")


# --------------------------------------------------------------------------- stress-ng


@functools.lru_cache(maxsize=4)
def cpu_methods(exe: str) -> frozenset[str]:
    """The methods this stress-ng knows (``--cpu-method which``); empty if it will not say."""
    try:
        out = subprocess.run([exe, "--cpu-method", "which"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return frozenset()
    text = out.stdout + out.stderr
    _, sep, names = text.partition("must be one of:")
    return frozenset(names.split()) if sep else frozenset()


def parse_metrics(text: str) -> dict[str, dict[str, float]]:
    """``--metrics-brief`` rows by stressor: bogo ops, times and rates (summed over its workers)."""
    out: dict[str, dict[str, float]] = {}
    for m in _METRIC_RE.finditer(text):
        out[m.group(1)] = {
            "bogo_ops": int(m.group(2)),
            "real_s": float(m.group(3)),
            "usr_s": float(m.group(4)),
            "sys_s": float(m.group(5)),
            "bogo_ops_per_s_real": float(m.group(6)),
            "bogo_ops_per_s_cpu": float(m.group(7)),
        }
    return out


class StressNg(ProcessWorkload):
    """``stress-cpu``, ``stress-stream`` or ``stress-vm``, as one stress-ng process tree.

    Spec keys (``schema.StressCpu``, ``StressStream``, ``StressVm``): ``kind``;
    ``workers`` (default 1); ``method`` (stress-cpu, default ``double``);
    ``l3_size`` (stress-stream, default 32M); ``bytes`` (stress-vm, per worker,
    default 256M, or a share such as 50%); ``timeout_s`` (default 3600);
    ``name`` (the workload's name in the run).
    """

    KINDS = ("stress-cpu", "stress-stream", "stress-vm")

    def __init__(self, spec: dict[str, Any], name: str, ctx: WorkloadContext) -> None:
        super().__init__(name, ctx)
        kind = spec.get("kind")
        if kind not in self.KINDS:
            raise SpecError(f"workload {name!r}: 'kind' must be one of {', '.join(self.KINDS)}, found {kind!r}")
        m = self.checked(spec, kind)
        where = self.where
        self.kind: str = kind
        self.workers: int = m.workers
        self.timeout_s = max(1, math.ceil(m.timeout_s))  # stress-ng takes whole seconds
        self.args: list[str]
        if kind == "stress-cpu":
            self.args = ["--cpu", str(self.workers), "--cpu-method", m.method]
        elif kind == "stress-stream":
            self.args = ["--stream", str(self.workers), "--stream-l3-size", str(m.l3_size).strip()]
        else:
            self.args = ["--vm", str(self.workers), "--vm-bytes", str(m.bytes).strip(), "--vm-keep"]
        exe = shutil.which(STRESS_NG)
        if exe is None:
            raise WorkloadError("stress-ng is not installed (apt-get install stress-ng)")
        self.exe = exe
        if kind == "stress-cpu":
            known = cpu_methods(exe)
            if known and self.args[3] not in known:
                raise SpecError(f"{where}: 'method' {self.args[3]!r} is not a cpu method of this stress-ng "
                                f"(e.g. double, int64, matrixprod)")

    def command(self) -> list[str]:
        return [self.exe, *self.args, "--timeout", f"{self.timeout_s}s", "--metrics-brief"]

    def info(self) -> dict[str, Any]:
        out = self.exit_info()
        out["kind"] = self.kind
        out["workers"] = self.workers
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            text = ""
        metrics = parse_metrics(text)
        if metrics:
            out["metrics"] = metrics
        rates = [line.split("stream:", 1)[1].strip() for line in text.splitlines() if "memory rate" in line]
        if rates:
            out["stream_rates"] = rates
        if out.get("state") == "exited" and out.get("exit_code") not in (0, None) and not out.get("killed"):
            out["log_tail"] = self.log_tail()
        return out
