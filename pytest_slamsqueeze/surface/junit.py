"""JUnit XML: every metric of a cell as a ``slam.*`` property, host facts as suite properties.

Per-test properties are what Jenkins, GitLab and Azure read (the xunit1 and
legacy families). xunit2 allows properties only on the suite, so there each
cell's are written on the suite too, named ``<test id>|slam.*``, from the
cell files, which also makes them complete under pytest-xdist.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import pytest

from pytest_slamsqueeze.evaluation.results import Cell, RunResult


def _xml(config: pytest.Config) -> Any:
    try:
        from _pytest.junitxml import xml_key
    except ImportError:
        return None
    return config.stash.get(xml_key, None)


def host_facts() -> dict[str, str]:
    from pytest_slamsqueeze.constraints.caps import available_cores

    return {
        "slam.host": platform.node(),
        "slam.host_cores": str(available_cores()),
        "slam.host_memory_gib": f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.1f}",
        "slam.kernel": platform.release(),
        "slam.python": platform.python_version(),
    }


def add_host_facts(config: pytest.Config) -> None:
    xml = _xml(config)
    if xml is not None:
        for name, value in host_facts().items():
            xml.add_global_property(name, value)


def add_cell_suite_properties(config: pytest.Config, results_dir: Path) -> None:
    xml = _xml(config)
    if xml is None or getattr(xml, "family", "xunit1") != "xunit2" or not (results_dir / "cells").is_dir():
        return
    from pytest_slamsqueeze.reporting import report

    for data in report.load_cells(results_dir):
        labels = data.get("labels", {})
        nodeid = labels.get("nodeid")
        if not nodeid or str(labels.get("experiment", "")).endswith(("-search", "-reference")):
            continue
        runs = [RunResult.from_dict(r) for r in data.get("run_results", [])]
        cell = Cell(key=data["key"], system=data["system"], dataset=data["dataset"], column=data["column"],
                    runs=runs, labels=labels)
        for name, value in properties(cell).items():
            xml.add_global_property(f"{nodeid}|{name}", value)


def _prop(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


RUN_METRICS = ("outcome", "frame_loss_pct", "ate_m", "spe_m", "rpe_m", "poses", "coverage_pct", "handoff_p50_ms",
               "handoff_p99_ms", "wall_s")


def spread_properties(cell: Cell) -> dict[str, Any]:
    """Every run's values (``slam.run2.ate_m``) and per metric sd, median and MAD over the repeats."""
    props: dict[str, Any] = {}
    for k, run in enumerate(cell.runs, 1):
        for m in RUN_METRICS:
            props[f"slam.run{k}.{m}"] = getattr(run, m)
    if len(cell.runs) > 1:
        for m in ("frame_loss_pct", "ate_m", "spe_m", "rpe_m", "poses"):
            st = cell.stats(m)
            for key in ("sd", "median", "mad", "min", "max"):
                props[f"slam.{m}_{key}"] = st[key]
    return props


def properties(cell: Cell) -> dict[str, str]:
    caps = cell.labels.get("caps", {})
    first = cell.runs[0] if cell.runs else None
    props: dict[str, Any] = {
        "slam.outcome": cell.outcome,
        "slam.failure": cell.failure,
        "slam.frame_loss_pct": cell.frame_loss_pct,
        "slam.poses": cell.poses,
        "slam.ate_m": cell.ate_m,
        "slam.spe_m": cell.spe_m,
        "slam.rpe_m": cell.rpe_m,
        "slam.coverage_pct": cell.coverage_pct,
        "slam.handoff_p50_ms": cell.handoff_p50_ms,
        "slam.handoff_p99_ms": cell.handoff_p99_ms,
        "slam.cpu_mean_cores": cell.cpu_mean_cores,
        "slam.cap_cores": caps.get("cpu"),
        "slam.cap_binding": all((cell.labels.get("cap_binding") or {}).values()) if caps.get("cpu") else None,
        "slam.repeats": len(cell.runs),
        "slam.runs_succeeded": len(cell.succeeded_runs),
        "slam.system": cell.system,
        "slam.host": cell.labels.get("host"),
        "slam.dataset": cell.dataset,
        "slam.column": cell.column,
        "slam.deadline": cell.labels.get("deadline"),
        "slam.cpu_peak_cores": cell.telemetry_peak("slam", "cpu_peak_cores_1s"),
        "slam.throttled_s": cell.telemetry_mean("slam", "throttled_s"),
        "slam.mem_mean_mb": cell.telemetry_mean("slam", "mem_mean_mb"),
        "slam.mem_peak_mb": cell.telemetry_peak("slam", "mem_peak_mb"),
        "slam.read_mb": cell.telemetry_mean("slam", "read_mb"),
        "slam.gpu_mem_peak_mb": cell.telemetry_peak("slam", "gpu_mem_peak_mb"),
        "slam.vocabulary": (first.system_info.get("vocabulary_source") if first else None),
        "slam.artifacts": str(cell.folder) if cell.folder else None,
        "slam.warnings": "; ".join(dict.fromkeys(w for r in cell.runs for w in r.warnings)) or None,
    }
    props.update(spread_properties(cell))
    for key in ("memory_mb", "disk_read_mbps", "disk_write_mbps", "gpu_memory_mb", "gpu_sm_pct"):
        if key in caps:
            props[f"slam.cap_{key}"] = caps[key]
    if cell.labels.get("gpu_caps"):
        props["slam.gpu_caps"] = cell.labels["gpu_caps"]
    for name in sorted({n for r in cell.runs for n in r.telemetry.get("workload_info", {})}):
        group = name.split("#")[0]
        props[f"slam.workload.{name}.cpu_mean_cores"] = cell.telemetry_mean(group, "cpu_mean_cores")
        for key in ("busy_share", "frames_processed", "mean_ms_per_frame", "state"):
            values = [r.telemetry["workload_info"][name].get(key) for r in cell.runs
                      if name in r.telemetry.get("workload_info", {})]
            values = [v for v in values if v is not None]
            if values:
                props[f"slam.workload.{name}.{key}"] = (sum(values) / len(values)
                                                        if all(isinstance(v, (int, float)) for v in values)
                                                        else values[0])
    return {k: _prop(v) for k, v in props.items()}


def comparison_properties(cmp: Any, prefix: str | None = None) -> dict[str, str]:
    """A comparison's verdicts with both sides' figures: ``slam.compare.verdict``, and per metric
    ``slam.compare.loss`` (the verdict), ``.effect``, ``.lo``, ``.hi``, ``.a_mean``, ``.b_mean``, ``.n``;
    a ``slam_runner`` cell's under ``slam.compare.<cell>.``."""
    base = f"slam.compare.{prefix}." if prefix else "slam.compare."
    props: dict[str, Any] = {f"{base}verdict": cmp.summary, f"{base}mode": cmp.mode}
    for v in cmp.verdicts:
        m = f"{base}{v.metric}"
        props[m] = v.verdict
        for key, value in (("effect", v.effect), ("lo", v.lo), ("hi", v.hi), ("p", v.p), ("a_mean", v.mean_a),
                           ("b_mean", v.mean_b), ("n", f"{v.n_a}/{v.n_b}"), ("needs", v.needs)):
            if value is not None:
                props[f"{m}.{key}"] = value
    return {k: _prop(v) for k, v in props.items()}


def add_session_failure(config: pytest.Config, nodeid: str, text: str) -> None:
    """A failed testcase for what fails the session as a whole, after its tests: baseline cells whose tests
    were selected yet compared nothing, a finding's check that raised."""
    xml = _xml(config)
    if xml is None:
        return
    from pytest_slamsqueeze.reporting.findings import failure_reports

    for report in failure_reports(nodeid, text):
        xml.pytest_runtest_logreport(report)


FINDINGS_FILE = "slamsqueeze/findings"


def add_findings(config: pytest.Config, outcomes: list[Any]) -> None:
    """One JUnit testcase per paper finding: passed (reproduced), failed (not reproduced), skipped (not
    decidable here, with the reason). Fed to junitxml's own report handler at session end, in the
    controller, so it works under xdist and leaves pytest's exit status and counts alone
    (``reporting.findings.junit_reports``; ``slamsqueeze merge`` writes the same ones)."""
    xml = _xml(config)
    if xml is None:
        return
    from pytest_slamsqueeze.reporting.findings import junit_reports

    suite_props, reports = junit_reports(outcomes, getattr(xml, "family", "xunit1") == "xunit2")
    for name, value in suite_props:
        xml.add_global_property(name, value)
    for report in reports:
        xml.pytest_runtest_logreport(report)
