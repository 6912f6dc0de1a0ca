"""Read-back of every cap while a run goes: a cap not in force voids the run, it never measures.

cgroup caps are read back by ``CapSet`` each time a phase applies, changes or
removes them; ``cgroup_caps`` checks once more at the end of the run that the
last phase's caps are still what the kernel enforces (another tool may have
rewritten them). GPU caps are checked from what enforces them: HAMi-core's
shared region (the limits the preloaded library actually uses) and NVML's
view of the runner's memory, or the torch fallback's own report in
``status.json`` / ``gpu_cap.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

from pytest_slamsqueeze.constraints.caps import CapNotApplied, CapSet, IORate
from pytest_slamsqueeze.constraints.gpu import GPU_CAP_REPORT_NAME, gpu_caps, read_back

HAMI_CACHE_ENV = "CUDA_DEVICE_MEMORY_SHARED_CACHE"
TORCH_FRACTION_ENV = "SLAMSQUEEZE_TORCH_MEMORY_FRACTION"


def cgroup_caps(capset: CapSet, caps: Mapping[str, float]) -> None:
    """Raise ``CapNotApplied`` unless the group's cgroup caps are exactly ``caps`` now."""
    group = capset.group
    if group.has("cpu"):
        capset.cpu._verify(group, caps.get("cpu"))
    if group.has("memory"):
        capset.memory._verify(group, caps.get("memory_mb"))
    if capset.disk is not None and group.has("io" if group.version == 2 else "blkio"):
        rate = IORate(caps.get("disk_read_mbps"), caps.get("disk_write_mbps"))
        capset.disk._verify(group, None if rate == IORate() else rate)


def gpu_mode(env: Mapping[str, str]) -> str | None:
    """How the runner's GPU caps are enforced, from its environment: 'hami', 'torch' or None."""
    if HAMI_CACHE_ENV in env and "LD_PRELOAD" in env:
        return "hami"
    if TORCH_FRACTION_ENV in env:
        return "torch"
    return None


def _record(result: Any, check: dict[str, Any], when: str) -> None:
    result.telemetry.setdefault("gpu_cap_checks", []).append(dict(check, when=when))
    if check.get("verified") is False:
        failed = [c for c in check.get("checks", []) if not c.get("ok")]
        raise CapNotApplied(f"GPU cap not in force ({when}): " + "; ".join(
            f"{c['check']}: expected {c.get('expected_mb', c.get('expected_pct', c.get('limit_mb')))}, "
            f"found {c.get('found_mb', c.get('found_pct'))}" for c in failed))
    if check.get("verified") is None and check.get("reason"):
        note = f"GPU cap not verified ({when}): {check['reason']}"
        if note not in result.warnings:
            result.warnings.append(note)


def gpu_during_run(env: Mapping[str, str], pids: set[int], caps: Mapping[str, Any], result: Any) -> None:
    """While the runner runs (NVML sees only live processes): the limits HAMi-core uses, the memory used."""
    mode = gpu_mode(env)
    if mode is None or not gpu_caps(caps):
        return
    cache = Path(env[HAMI_CACHE_ENV]) if mode == "hami" else None
    _record(result, read_back(pids, caps, cache_file=cache, mode=mode), "while running")


def gpu_after_run(env: Mapping[str, str], status: Mapping[str, Any], result: Any, out: Path) -> None:
    """After the run: the torch fallback's own report (applied or not), HAMi-core's recorded limits."""
    mode = gpu_mode(env)
    if mode == "torch":
        report = status.get("gpu_cap")
        if report is None:
            try:
                report = json.loads((out / GPU_CAP_REPORT_NAME).read_text())
            except (OSError, ValueError):
                report = None
        if report is None:
            raise CapNotApplied("GPU memory cap (torch fallback): the runner never reported applying it")
        result.telemetry["gpu_cap"] = report
        if not report.get("applied"):
            raise CapNotApplied(f"GPU memory cap (torch fallback) not applied: {report.get('reason') or 'no reason given'}")
    elif mode == "hami":
        caps = result.caps
        if gpu_caps(caps):
            _record(result, read_back(set(), caps, cache_file=Path(env[HAMI_CACHE_ENV]), mode="hami"), "after the run")
