"""Assertion helpers: thresholds on a run's (or cell's) frame loss, pose count, ATE, SPE and resources.

A failure says, in a few lines, which cell it was, every metric against its
threshold, the caps in force and where the artifacts are, because the person
reading a red CI job has only that message.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.evaluation.results import Cell, RunResult

#: the resource thresholds: (keyword, run-record field, label, unit, the cell's figure: peak or mean over runs)
RESOURCES = (("max_mem_peak_mb", "mem_peak_mb", "memory peak", " MB", max),
             ("max_cpu_mean_cores", "cpu_mean_cores", "CPU mean", " cores", None),
             ("max_cpu_peak_cores", "cpu_peak_cores", "CPU peak", " cores", max),
             ("max_handoff_p99_ms", "handoff_p99_ms", "hand-off p99", " ms", None),
             ("max_startup_s", "startup_s", "start-up", " s", None))
THRESHOLDS = ("max_frame_loss_pct", "min_poses", "max_ate_m", "max_spe_m", "max_rpe_m", "min_coverage_pct",
              *(r[0] for r in RESOURCES))
#: an ATE or RPE threshold also asks this much ground-truth time coverage unless min_coverage_pct says otherwise:
#: a run that tracked only the start has a good ATE over the little it has
DEFAULT_COVERAGE_PCT = 80.0


class SlamAssertionError(AssertionError):
    pass


def _fmt(v: float | None, unit: str, digits: int = 3) -> str:
    if v is None:
        return "n/a"
    return f"{v:.{digits}f}{unit}" if unit != "" else f"{v:.0f}"


def resource(result: Cell | RunResult, field: str, combine: Any) -> float | None:
    """A resource figure of a run, or of a cell over its valid runs (the peak, or the mean)."""
    from pytest_slamsqueeze.evaluation.gate import run_record

    runs = result.runs if isinstance(result, Cell) else [result]
    values = [v for r in runs if r.valid and (v := run_record(r.to_dict()).get(field)) is not None]
    if not values:
        return None
    return combine(values) if combine else sum(values) / len(values)


def check(result: Cell | RunResult, *, max_frame_loss_pct: float | None = None, min_poses: float | None = None,
          max_ate_m: float | None = None, max_spe_m: float | None = None, max_rpe_m: float | None = None,
          min_coverage_pct: float | None = None, must_succeed: bool = True, **limits: float | None) -> list[str]:
    """Lines for every metric, each ending in ``ok`` or ``FAIL``; ``FAIL`` lines mean the check failed."""
    failed = result.failed if isinstance(result, Cell) else not result.succeeded
    loss, poses = result.frame_loss_pct, result.poses
    ate, spe = result.ate_m, result.spe_m
    rows = []

    def row(name: str, value: str, rule: str, ok: bool) -> None:
        rows.append(f"  {name:<11} {value:>10}  {rule:<14} {'ok' if ok else 'FAIL'}")

    if must_succeed:
        reason = "; ".join(result.failures) if isinstance(result, Cell) else (result.failure or "")
        row("outcome", "failed" if failed else "succeeded", "succeeded", not failed)
        if failed and reason:
            rows[-1] += f" ({reason})"
    if max_frame_loss_pct is not None:
        row("frame loss", _fmt(loss, " %", 1), f"<= {max_frame_loss_pct:g} %", loss is not None and loss <= max_frame_loss_pct)
    if min_poses is not None:
        row("poses K", _fmt(poses, ""), f">= {min_poses:g}", poses is not None and poses >= min_poses)
    if max_ate_m is not None:
        row("ATE", _fmt(ate, " m"), f"<= {max_ate_m:g} m", ate is not None and ate <= max_ate_m)
    if max_spe_m is not None:
        row("SPE", _fmt(spe, " m"), f"<= {max_spe_m:g} m", spe is not None and spe <= max_spe_m)
    if max_rpe_m is not None:
        rpe = result.rpe_m
        row("RPE", _fmt(rpe, " m"), f"<= {max_rpe_m:g} m", rpe is not None and rpe <= max_rpe_m)
    for key, field, label, unit, combine in RESOURCES:
        limit = limits.pop(key, None)
        if limit is not None:
            value = resource(result, field, combine)
            row(label, _fmt(value, unit, 2), f"<= {limit:g}{unit}", value is not None and value <= limit)
    if limits:
        raise TypeError(f"unknown threshold(s) {sorted(limits)} (known: {', '.join(THRESHOLDS)})")
    if min_coverage_pct is None and (max_ate_m is not None or max_rpe_m is not None) and not failed:
        min_coverage_pct = DEFAULT_COVERAGE_PCT
    if min_coverage_pct is not None and min_coverage_pct > 0:
        cov = result.coverage_pct
        row("GT coverage", _fmt(cov, " %", 1), f">= {min_coverage_pct:g} %",
            cov is None or cov >= min_coverage_pct)
    return rows


def describe(result: Cell | RunResult) -> tuple[str, dict[str, Any], str]:
    if isinstance(result, Cell):
        caps = result.labels.get("caps", {})
        return result.key, caps, str(result.folder or "")
    return str(result.labels.get("cell", result.run_id)), result.caps, str(Path(result.artifacts.get("summary", ".")).parent)


def assert_run(result: Cell | RunResult, *, max_frame_loss_pct: float | None = None, min_poses: float | None = None,
               max_ate_m: float | None = None, max_spe_m: float | None = None, max_rpe_m: float | None = None,
               min_coverage_pct: float | None = None, must_succeed: bool = True, **limits: float | None) -> None:
    """Fail with a readable message when any threshold is not met (resources: ``RESOURCES``' keywords)."""
    __tracebackhide__ = True  # the message says it all; pytest shows the test's line, not this module
    rows = check(result, max_frame_loss_pct=max_frame_loss_pct, min_poses=min_poses, max_ate_m=max_ate_m,
                 max_spe_m=max_spe_m, max_rpe_m=max_rpe_m, min_coverage_pct=min_coverage_pct,
                 must_succeed=must_succeed, **limits)
    bad = [r for r in rows if "FAIL" in r]
    if not bad:
        return
    name, caps, folder = describe(result)
    runs = len(result.runs) if isinstance(result, Cell) else 1
    lines = [f"{name}: {len(bad)} of {len(rows)} checks failed ({runs} run{'s' if runs != 1 else ''})"]
    lines += rows
    lines.append(f"  caps: {capkinds.text(caps)}; artifacts: {folder}")
    raise SlamAssertionError("\n".join(lines))
