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
from pytest_slamsqueeze.constraints.workloads.process import ProcessWorkload, SpecError, reject_unknown, spec_int

STRESS_NG = "stress-ng"
DEFAULT_TIMEOUT_S = 3600
#: stress-ng cannot find the L3 size on these VMs and then runs far past --timeout (DESIGN.md)
DEFAULT_L3_SIZE = "32M"
#: stress-ng's own default for --vm-bytes
DEFAULT_VM_BYTES = "256M"

_SIZE_RE = re.compile(r"^[1-9][0-9]*[bkmgBKMG]?$")
_PERCENT_RE = re.compile(r"^([1-9][0-9]?|100)%$")
# "stress-ng: metrc: [pid] cpu   3846   1.03   2.04   0.00   3726.00   1887.97"
_METRIC_RE = re.compile(
    r"metrc:\s*\[\d+\]\s+([A-Za-z0-9_-]+)\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)")


def spec_timeout(spec: dict[str, Any], where: str) -> int:
    value = spec.get("timeout_s", DEFAULT_TIMEOUT_S)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise SpecError(f"{where}: 'timeout_s' must be a number of seconds > 0, found {value!r}")
    return max(1, math.ceil(value))  # stress-ng takes whole seconds


def spec_size(spec: dict[str, Any], key: str, where: str, default: str, percent: bool) -> str:
    value = spec.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise SpecError(f"{where}: '{key}' must be a size like 100M or 1G, found {value!r}")
    text = str(value).strip()
    if _SIZE_RE.match(text) or (percent and _PERCENT_RE.match(text)):
        return text
    forms = "100M, 1G, 4096k" + (" or a share of memory such as 50%" if percent else "")
    raise SpecError(f"{where}: '{key}' must be a size such as {forms} (suffix b, k, m or g), found {value!r}")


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

    Spec keys: ``kind``; ``workers`` (default 1); ``method`` (stress-cpu, default
    ``double``); ``l3_size`` (stress-stream, default 32M); ``bytes``
    (stress-vm, per worker, default 256M, or a share such as 50%);
    ``timeout_s`` (default 3600); ``name`` (the workload's name in the run).
    """

    KINDS = ("stress-cpu", "stress-stream", "stress-vm")
    _COMMON = {"kind", "name", "workers", "timeout_s"}
    _KEYS = {"stress-cpu": {"method"}, "stress-stream": {"l3_size"}, "stress-vm": {"bytes"}}

    def __init__(self, spec: dict[str, Any], name: str, ctx: WorkloadContext) -> None:
        super().__init__(name, ctx)
        self.spec = spec
        kind = spec.get("kind")
        where = f"workload {name!r} ({kind})"
        if kind not in self.KINDS:
            raise SpecError(f"workload {name!r}: 'kind' must be one of {', '.join(self.KINDS)}, found {kind!r}")
        reject_unknown(spec, self._COMMON | self._KEYS[kind], where)
        self.kind: str = kind
        self.workers = spec_int(spec, "workers", where, default=1)
        self.timeout_s = spec_timeout(spec, where)
        self.args: list[str]
        if kind == "stress-cpu":
            method = spec.get("method", "double")
            if not isinstance(method, str) or not re.fullmatch(r"[a-z0-9_]+", method):
                raise SpecError(f"{where}: 'method' must be a stress-ng cpu method name such as 'double', "
                                f"found {method!r}")
            self.args = ["--cpu", str(self.workers), "--cpu-method", method]
        elif kind == "stress-stream":
            l3 = spec_size(spec, "l3_size", where, DEFAULT_L3_SIZE, percent=False)
            self.args = ["--stream", str(self.workers), "--stream-l3-size", l3]
        else:
            size = spec_size(spec, "bytes", where, DEFAULT_VM_BYTES, percent=True)
            self.args = ["--vm", str(self.workers), "--vm-bytes", size, "--vm-keep"]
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
