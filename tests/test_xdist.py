"""pytest-xdist: workers share one results folder and table; runs never overlap unless cores are partitioned."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import capability

pytest_plugins = ["pytester"]
capability.importorskip("xdist", "xdist", "pytest-xdist is not installed")
capability.importorskip("orbslam3", "pyorbslam3")
REPO = Path(__file__).resolve().parents[1]
FRAMES = "60"
CELLS = 3  # no deadline, deadline, 0.5 cores: enough for two workers to share, half the time of all six


def e1(pytester, data, tmp_path, *extra):
    xml = tmp_path / "e1.xml"
    result = pytester.runpytest_subprocess(
        str(REPO / "suites" / "e1_cpu.py"), f"--squeeze-dataset={data.arg}", "--squeeze-repeats=1",
        f"--squeeze-frames={FRAMES}", "--squeeze-systems=orbslam3", "-k", "deadline or cpu0.5", f"--squeeze-sensors={data.sensor}",
        f"--junitxml={xml}",
        f"--squeeze-results={tmp_path / 'results'}",
        "-p", "no:cacheprovider", *extra, timeout=900,
    )
    props = {c.get("name"): {p.get("name"): p.get("value") for p in c.iter("property")}
             for c in ET.parse(xml).getroot().iter("testcase")
             if c.get("name", "").startswith("test_e1[")}  # not the findings report's own testcases
    return result, props, tmp_path / "results"


def run_spans(results: Path) -> list[tuple[float, float, list[int] | None]]:
    """(first event, last event, cpus) of every run, from the files the runners streamed."""
    spans = []
    for events in results.glob("runs/*/r*/events.csv"):
        times = [float(r["time_s"]) for r in csv.DictReader(open(events)) if r["time_s"]]
        summary = json.loads((events.parent / "summary.json").read_text())
        spans.append((min(times), max(times), summary["labels"].get("cpus")))
    return sorted(spans)


def test_two_workers_give_the_same_cells_and_never_overlap(pytester, e2e_data, tmp_path):
    serial, serial_props, _ = e1(pytester, e2e_data, tmp_path / "serial")
    serial.assert_outcomes(passed=CELLS)
    parallel, parallel_props, results = e1(pytester, e2e_data, tmp_path / "parallel", "-n", "2")
    parallel.assert_outcomes(passed=CELLS)
    assert set(parallel_props) == set(serial_props)
    for test, props in parallel_props.items():
        assert set(props) == set(serial_props[test]), test
    free = f"test_e1[{e2e_data.cell('no-deadline')}]"
    for props in (serial_props, parallel_props):
        assert float(props[free]["slam.frame_loss_pct"]) == 0 and props[free]["slam.poses"] == FRAMES
    assert f"E1 on {e2e_data.title}" in parallel.stdout.str()  # one table from both workers
    spans = run_spans(results)
    assert len(spans) == CELLS
    for (a0, a1, _), (b0, b1, _) in zip(spans, spans[1:]):
        assert b0 >= a1, f"two runs overlapped: {a0:.2f}-{a1:.2f} and {b0:.2f}-{b1:.2f}"


def test_cpusets_give_each_worker_its_own_cores(pytester, e2e_data, tmp_path):
    result, props, results = e1(pytester, e2e_data, tmp_path, "-n", "2", "--squeeze-cpusets")
    result.assert_outcomes(passed=CELLS)
    spans = run_spans(results)
    cpus = {tuple(c) for _, _, c in spans}
    assert len(cpus) == 2 and not set(cpus.pop()) & set(cpus.pop()), "the workers' cores must be disjoint"
    overlapping = any(b0 < a1 for (a0, a1, _), (b0, b1, _) in zip(spans, spans[1:]))
    assert overlapping, "with cpusets the two workers should run at the same time"
