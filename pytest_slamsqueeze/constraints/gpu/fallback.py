"""The PyTorch fallback: a GPU memory cap as torch's per-process memory fraction, where HAMi-core is absent."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Mapping

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.constraints.gpu.hami import GpuCapError, gpu_caps
from pytest_slamsqueeze.constraints.gpu.support import GpuCapSupport


TORCH_FRACTION_ENV = "SLAMSQUEEZE_TORCH_MEMORY_FRACTION"
TORCH_CAP_MB_ENV = "SLAMSQUEEZE_TORCH_MEMORY_MB"
GPU_CAP_REPORT_ENV = "SLAMSQUEEZE_GPU_CAP_REPORT"
GPU_CAP_REPORT_NAME = "gpu_cap.json"


# --------------------------------------------------------------------------- PyTorch fallback


def torch_fraction(cap_mb: float, total_mb: float) -> float:
    """The share of the device's memory that the cap allows, at most 1."""
    if not total_mb > 0:
        raise GpuCapError(f"device total memory must be > 0 MB, got {total_mb!r}")
    if not cap_mb > 0:
        raise GpuCapError(f"gpu_memory_mb must be > 0, got {cap_mb!r}")
    return min(1.0, cap_mb / total_mb)


def torch_fallback_env(caps: Mapping[str, Any], total_mb: float | None = None, run_dir: Path | None = None,
                       support: GpuCapSupport | None = None) -> dict[str, str]:
    """The runner's environment for capping PyTorch's memory (empty without a memory cap).

    ``total_mb`` is the device's memory; by default NVML's figure for the
    device the runner will see as cuda:0.
    """
    g = gpu_caps(caps)
    if "gpu_memory_mb" not in g:
        return {}
    if total_mb is None:
        sup = support or GpuCapSupport.detect()
        dev = sup.visible_device()
        if dev is None:
            raise GpuCapError(sup.reason or "no GPU: CUDA_VISIBLE_DEVICES names no device NVML knows")
        total_mb = dev.total_mb
    env = {TORCH_FRACTION_ENV: f"{torch_fraction(g['gpu_memory_mb'], total_mb):.6f}",
           TORCH_CAP_MB_ENV: str(g["gpu_memory_mb"])}
    if run_dir is not None:
        env[GPU_CAP_REPORT_ENV] = str(Path(run_dir) / GPU_CAP_REPORT_NAME)
    return env


def apply_torch_fallback(environ: Mapping[str, str] | None = None) -> dict[str, Any] | None:
    """Called by the runner at start: cap PyTorch's allocator if the orchestrator asked for it.

    Returns (and writes to ``$SLAMSQUEEZE_GPU_CAP_REPORT``) what was done, so
    results mark the cap "torch fallback" and say whether it took; None when
    no fallback was asked for. torch is imported only when it was.
    """
    env = os.environ if environ is None else environ
    text = env.get(TORCH_FRACTION_ENV)
    if not text:
        return None
    out: dict[str, Any] = {"mode": "torch fallback", "applied": False}
    try:
        fraction = float(text)
        if not 0.0 < fraction <= 1.0:
            raise ValueError
    except ValueError:
        out["reason"] = f"{TORCH_FRACTION_ENV}={text!r} is not a fraction within (0, 1]"
        return report_cap(out, env)
    out["fraction"] = fraction
    cap_mb = env.get(TORCH_CAP_MB_ENV)
    out["cap_mb"] = int(cap_mb) if cap_mb and cap_mb.isdigit() else None
    try:
        import torch
    except ImportError as exc:
        out["reason"] = f"torch is not installed in the runner's environment ({exc})"
        return report_cap(out, env)
    if not torch.cuda.is_available():
        out["reason"] = f"torch {torch.__version__} sees no CUDA device"
        return report_cap(out, env)
    devices = []
    for i in range(torch.cuda.device_count()):
        total = torch.cuda.get_device_properties(i).total_memory
        # the cap in MB is exact on every visible device; the fraction was computed for cuda:0
        f = min(1.0, out["cap_mb"] * 2**20 / total) if out["cap_mb"] else fraction
        torch.cuda.set_per_process_memory_fraction(f, i)
        devices.append({"index": i, "fraction": round(f, 6), "total_mb": round(total / 2**20, 1)})
    out.update(applied=True, devices=devices)
    return report_cap(out, env)


def report_cap(out: dict[str, Any], env: Mapping[str, str]) -> dict[str, Any]:
    print(f"slamsqueeze: GPU memory cap by torch fallback: {json.dumps(out, sort_keys=True)}", file=sys.stderr)
    path = env.get(GPU_CAP_REPORT_ENV)
    if path:
        write_json_atomic(path, out)
    return out
