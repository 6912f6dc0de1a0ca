"""How a run that did not succeed failed, in one line: exit status, signal, OOM kill, timeout, stall, no poses."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.evaluation.results import RunResult
from pytest_slamsqueeze.core.spec import RunSpec


def classify(result: RunResult, status: dict[str, Any], timed_out: bool, oom: int, spec: RunSpec,
              stalled: str | None = None) -> None:
    """Failed on an execution error, on no poses, or on the system's own tracking-failure indicator.

    OOM is what the kernel counted, never guessed from a SIGKILL: anything may
    send SIGKILL (a user, a watchdog, the runtime), and calling that an OOM
    kill would blame the memory cap for it.
    """
    code = result.exit_code
    mem = next((p.caps.get("memory_mb") for p in spec.phases if "memory_mb" in p.caps), None)
    reason: str | None = None
    if not result.valid:
        reason = f"invalid run: {result.invalid_reason}"
    elif timed_out:
        reason = f"timeout after {spec.timeout_s:g} s"
    elif stalled:
        reason = stalled
    elif oom > 0:
        reason = f"out of memory (cap {mem:g} MB)" if mem is not None else "out of memory"
    elif code in (-signal.SIGKILL, 137):
        reason = f"killed by SIGKILL{_where(result, status)}" + (
            f" (not an OOM kill: the kernel counted none under the {mem:g} MB cap)" if mem is not None else "")
    elif code is not None and code < 0:
        reason = f"killed by {signal.Signals(-code).name}{_where(result, status)}"
    elif code not in (0, None):
        err = status.get("error") or _last_log_line(Path(spec.out_dir) / "runner.log")
        reason = f"exit code {code}{_where(result, status)}" + (f": {err}" if err else "")
    elif status.get("failure"):
        reason = str(status["failure"])
    elif result.poses == 0:
        save = (status.get("info") or {}).get("save_crash")
        reason = _no_poses(Path(spec.out_dir), result) + (f" ({save})" if save else "")
    result.failure = reason
    result.outcome = "failed" if reason else "succeeded"


def _no_poses(out: Path, result: RunResult) -> str:
    """Say what is missing: the saved trajectory, or any pose at all."""
    try:
        with open(out / "poses_live.txt", "rb") as fh:
            live = sum(1 for line in fh if line.strip())
    except OSError:
        live = 0
    if live:
        return f"finish() saved no poses to trajectory.txt; {live} live poses"
    return f"no poses: the system returned no valid pose for any of {result.delivered} delivered frames"


def _where(result: RunResult, status: dict[str, Any]) -> str:
    if result.delivered == 0:
        return " before the first frame (while the system started)"
    return f" after {result.delivered} delivered frames"


def _last_log_line(path: Path) -> str:
    """The runner's last words: a system that calls exit() leaves no status file, only its log."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][:300] if lines else ""
