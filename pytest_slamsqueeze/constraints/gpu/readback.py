"""Reading GPU caps back: the limits HAMi-core enforces (its shared region) or the torch fallback's report."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping
from pytest_slamsqueeze.constraints.gpu.hami import gpu_caps, read_shared_region
from pytest_slamsqueeze.constraints.gpu.support import nvml


def read_back(pids: set[int], caps: Mapping[str, Any], *, cache_file: Path | None = None,
              mode: str = "hami", context_allowance_mb: float | None = None) -> dict[str, Any]:
    """What can be verified of the GPU caps now: HAMi-core's recorded limits, and NVML's memory use.

    ``verified`` is True when every check passed, False when one failed (the
    cap did not take: the run is invalid), None when nothing could be checked
    (``reason`` says why). NVML shows only live processes, so call it while
    the runner runs. Under the torch fallback the CUDA context is outside the
    cap, hence ``context_allowance_mb`` (default 1024 MB there, 0 under HAMi,
    which counts the context against the limit).
    """
    g = gpu_caps(caps)
    out: dict[str, Any] = {"mode": mode, "caps": g, "checks": [], "verified": None, "reason": ""}
    if not g:
        out["reason"] = "no GPU caps requested"
        return out
    checks: list[dict[str, Any]] = out["checks"]
    reasons: list[str] = []
    if mode == "hami":
        region = read_shared_region(cache_file) if cache_file is not None else None
        if region is None:
            reasons.append(f"HAMi-core shared region {cache_file} not found or not readable "
                           "(it appears when the runner first calls CUDA)")
        else:
            out["shared_region"] = {"version": region.version, "layout": region.layout,
                                    "memory_limit_mb": region.memory_limit_bytes[0] / 2**20,
                                    "sm_limit_pct": region.sm_limit_pct[0]}
            if "gpu_memory_mb" in g:
                found = region.memory_limit_bytes[0] / 2**20
                checks.append({"check": "HAMi-core memory limit (device 0)", "expected_mb": g["gpu_memory_mb"],
                               "found_mb": found, "ok": found == g["gpu_memory_mb"]})
            if "gpu_sm_pct" in g:
                found_sm = region.sm_limit_pct[0]
                checks.append({"check": "HAMi-core SM limit (device 0)", "expected_pct": g["gpu_sm_pct"],
                               "found_pct": found_sm, "ok": found_sm == g["gpu_sm_pct"]})
    allowance = context_allowance_mb if context_allowance_mb is not None else (0.0 if mode == "hami" else 1024.0)
    try:
        nv = nvml()
    except Exception as exc:
        reasons.append(f"no GPU: NVML is not available ({type(exc).__name__}: {exc})")
    else:
        try:
            devices = []
            for i in range(nv.nvmlDeviceGetCount()):
                h = nv.nvmlDeviceGetHandleByIndex(i)
                mem = nv.nvmlDeviceGetMemoryInfo(h)
                used = 0.0
                seen = False
                for getter in ("nvmlDeviceGetComputeRunningProcesses", "nvmlDeviceGetGraphicsRunningProcesses"):
                    try:
                        procs = getattr(nv, getter)(h)
                    except nv.NVMLError:
                        continue
                    for p in procs:
                        if p.pid in pids:
                            seen = True
                            used += (p.usedGpuMemory or 0) / 2**20
                devices.append({"index": i, "total_mb": mem.total / 2**20, "used_mb": mem.used / 2**20,
                                "runner_used_mb": used if seen else None})
                if seen and "gpu_memory_mb" in g:
                    limit = g["gpu_memory_mb"] + allowance
                    checks.append({"check": f"runner's GPU memory on device {i} within the cap",
                                   "limit_mb": limit, "found_mb": round(used, 1), "ok": used <= limit})
            out["devices"] = devices
            if not any(d["runner_used_mb"] is not None for d in devices):
                reasons.append("NVML lists none of the runner's processes on a GPU (not started on CUDA yet?)")
        except Exception as exc:
            reasons.append(f"NVML query failed ({type(exc).__name__}: {exc})")
        finally:
            try:
                nv.nvmlShutdown()
            except Exception:
                pass
    if checks:
        out["verified"] = all(c["ok"] for c in checks)
    out["reason"] = "; ".join(reasons)
    return out
