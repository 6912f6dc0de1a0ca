"""JUnit XML: every metric of a cell as a ``slam.*`` property, host facts as suite properties.

Per-test properties are what Jenkins, GitLab and Azure read (the xunit1 and
legacy families). xunit2 allows properties only on the suite, so there each
cell's are written on the suite too, named ``<test id>|slam.*``, from the
cell files, which also makes them complete under pytest-xdist.

Everything goes through pytest's public routes: per-test properties through
``item.user_properties``; suite properties through the recorder that the
``record_testsuite_property`` fixture hands out (the plugin's autouse session
fixture keeps it, see ``plugin._slamsqueeze_suite_recorder``): host facts are
recorded when the first test sets up, what is known only at the session's end
(xunit2's per-cell properties, the findings') in ``pytest_sessionfinish``,
which the plugin runs first, before junitxml's own ``pytest_sessionfinish``
writes the file. The testcases a session adds at its end (a finding, a
baseline cell that compared nothing) are ``pytest.TestReport``s fed to the
public ``pytest_runtest_logreport`` hook, as pytest-xdist feeds its workers'
reports, so junitxml, the terminal's counts and the exit status all see them.

One exception: under pytest-xdist the recorder is a no-op on the workers
(junitxml runs on the controller only: pytest issue 7767) and the controller
runs no test, so no fixture ever hands it one; there, and only there, the
plugin uses junitxml's own object in ``config.stash`` (``_xdist_fallback``).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any, Callable, Iterable

import pytest

from pytest_slamsqueeze.evaluation.results import Cell

Recorder = Callable[[str, object], None]
#: the recorder ``record_testsuite_property`` gave this process (set by the plugin's autouse session fixture)
RECORDER: pytest.StashKey[Recorder] = pytest.StashKey()


def xdist_controller(config: pytest.Config) -> bool:
    return config.pluginmanager.getplugin("dsession") is not None


def _xdist_fallback(config: pytest.Config) -> Recorder | None:
    """Junitxml's own recorder, on the xdist controller only (see the module's docstring)."""
    try:
        from _pytest.junitxml import xml_key
    except ImportError:
        return None
    xml = config.stash.get(xml_key, None)
    return getattr(xml, "add_global_property", None)


def recorder(config: pytest.Config) -> Recorder | None:
    """Where suite properties go: the public fixture's recorder; under xdist's controller, the fallback;
    None where there is no JUnit file or no test was ever set up (then nothing was measured either)."""
    if config.getoption("xmlpath", None) is None or hasattr(config, "workerinput"):
        return None
    found = config.stash.get(RECORDER, None)
    if found is None and xdist_controller(config):
        found = _xdist_fallback(config)
    return found


def family(config: pytest.Config) -> str:
    try:
        return str(config.getini("junit_family") or "xunit2")
    except ValueError:  # -p no:junitxml: no such ini value, and no file to write
        return "xunit2"


def junit_path(config: pytest.Config) -> Path | None:
    """The ``--junitxml`` file, resolved as junitxml resolves it (in the controller; None on a worker)."""
    xmlpath = config.getoption("xmlpath", None)
    if not xmlpath or hasattr(config, "workerinput"):
        return None
    return Path(os.path.normpath(os.path.abspath(os.path.expanduser(os.path.expandvars(xmlpath)))))


def host_facts() -> dict[str, str]:
    """The suite's ``slam.*`` properties: the host label its testcases carry (``SLAMSQUEEZE_HOST``, else the
    machine's name, which the suite's ``hostname`` attribute holds) and that host's facts."""
    from pytest_slamsqueeze.constraints.caps import available_cores
    from pytest_slamsqueeze.surface.remote import host_label

    return {
        "slam.host": host_label(),
        "slam.host_cores": str(available_cores()),
        "slam.host_memory_gib": f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.1f}",
        "slam.kernel": platform.release(),
        "slam.python": platform.python_version(),
    }


def add_host_facts(record: Recorder | None) -> None:
    if record is not None:
        for name, value in host_facts().items():
            record(name, value)


def add_cell_suite_properties(record: Recorder | None, junit_family: str, results_dir: Path) -> None:
    """Under xunit2, every cell's properties on the suite as ``<test id>|slam.*``, from the cell files."""
    if record is None or junit_family != "xunit2" or not (results_dir / "cells").is_dir():
        return
    from pytest_slamsqueeze.reporting import report

    for data in report.load_cells(results_dir):
        labels = data.get("labels", {})
        nodeid = labels.get("nodeid")
        if not nodeid or str(labels.get("experiment", "")).endswith(("-search", "-reference")):
            continue
        for name, value in properties(Cell.from_dict(data)).items():
            record(f"{nodeid}|{name}", value)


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
        "slam.load_ms": cell.frame_time_mean("load_ms"),  # a frame's image read and decode, mean (replay: in the caps)
        "slam.system_ms": cell.frame_time_mean("system_ms"),  # the system's own time per frame, mean
        "slam.frames": cell.labels.get("frames"),
        "slam.device": (cell.labels.get("device") or {}).get("name"),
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
    ``slam.compare.loss`` (the verdict), ``.effect``, ``.lo``, ``.hi``, ``.a_mean``, ``.b_mean``, ``.n``
    (against a stored baseline also ``.session_sd`` and ``.saves``, what its session-to-session term was);
    a ``slam_runner`` cell's under ``slam.compare.<cell>.``."""
    base = f"slam.compare.{prefix}." if prefix else "slam.compare."
    props: dict[str, Any] = {f"{base}verdict": cmp.summary, f"{base}mode": cmp.mode}
    for v in cmp.verdicts:
        m = f"{base}{v.metric}"
        props[m] = v.verdict
        for key, value in (("effect", v.effect), ("lo", v.lo), ("hi", v.hi), ("p", v.p), ("a_mean", v.mean_a),
                           ("b_mean", v.mean_b), ("n", f"{v.n_a}/{v.n_b}"), ("needs", v.needs),
                           ("session_sd", v.between_sd), ("saves", v.sessions)):
            if value is not None:
                props[f"{m}.{key}"] = value
    return {k: _prop(v) for k, v in props.items()}


def report_testcases(config: pytest.Config, reports: Iterable[Any]) -> bool:
    """Testcases made at the session's end (``pytest.TestReport``s), through the public
    ``pytest_runtest_logreport`` hook: junitxml writes them, the terminal counts them. Returns whether
    any failed (the caller makes the exit status say so: it was decided before ``pytest_sessionfinish``)."""
    failed = False
    reports = list(reports)
    tr = config.pluginmanager.get_plugin("terminalreporter")
    if tr is not None and reports and config.getoption("verbose", 0) <= 0:
        tr.ensure_newline()  # their letters on a line of their own, after the tests' [100%]
        tr.write(f"{reports[0].location[0]} ")
    for report in reports:
        config.hook.pytest_runtest_logreport(report=report)
        failed = failed or report.failed
    return failed


def add_session_failure(config: pytest.Config, nodeid: str, text: str) -> None:
    """A failed testcase for what fails the session as a whole, after its tests: baseline cells whose tests
    were selected yet compared nothing, a finding's check that raised."""
    from pytest_slamsqueeze.reporting.findings import failure_reports

    report_testcases(config, failure_reports(nodeid, text))


def add_findings(config: pytest.Config, outcomes: list[Any]) -> bool:
    """One testcase per paper finding (``--squeeze-findings junit``): passed (reproduced), failed (not
    reproduced), skipped (not decidable here, with the reason); in the controller, so it works under xdist
    (``reporting.findings.junit_reports``; ``slamsqueeze merge`` writes the same ones). Returns whether a
    finding failed: that fails the session, so the exit status says what the JUnit file says."""
    from pytest_slamsqueeze.reporting.findings import junit_reports

    suite_props, reports = junit_reports(outcomes, family(config) == "xunit2")
    record = recorder(config)
    for name, value in suite_props if record is not None else ():
        record(name, value)
    return report_testcases(config, reports)
