"""The E1 suite end to end on the shared TUM recording (or the synthetic e2e sequence): six columns, JUnit properties, the table."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import capability

pytest_plugins = ["pytester"]
capability.importorskip("orbslam3", "pyorbslam3")
REPO = Path(__file__).resolve().parents[1]
PROPS = ("slam.outcome", "slam.frame_loss_pct", "slam.poses", "slam.ate_m", "slam.spe_m", "slam.cpu_mean_cores",
         "slam.cap_cores")


def test_e1_on_tum_writes_properties_and_prints_the_table(pytester, e2e_data, tmp_path):
    xml = tmp_path / "e1.xml"
    result = pytester.runpytest_subprocess(
        str(REPO / "suites" / "e1_cpu.py"), "--squeeze-dataset", e2e_data.arg, "--squeeze-repeats", "1",
        "--squeeze-frames", "90", "--squeeze-systems", "orbslam3", f"--squeeze-sensors={e2e_data.sensor}",
        f"--junitxml={xml}",
        f"--squeeze-results={tmp_path / 'results'}",
        "-p", "no:cacheprovider", timeout=900,
    )
    result.assert_outcomes(passed=6)
    out = result.stdout.str()
    assert f"E1 on {e2e_data.title}" in out
    for column in ("no deadline", "deadline", "4 cores", "2 cores", "1 core", "0.5 cores"):
        assert column in out
    cases = ET.parse(xml).getroot().iter("testcase")
    by_id = {}
    for case in cases:
        if not case.get("name", "").startswith("test_e1["):  # the findings report adds testcases of its own
            continue
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        by_id[case.get("name")] = props
        for name in PROPS:
            assert name in props, f"{case.get('name')} lacks {name}"
        assert props["slam.outcome"] in ("succeeded", "failed")
        if props["slam.outcome"] == "failed":
            assert props["slam.failure"]
    assert set(by_id) == {f"test_e1[{e2e_data.cell(c)}]" for c in
                          ("no-deadline", "deadline", "cpu4", "cpu2", "cpu1", "cpu0.5")}
    free = by_id[f"test_e1[{e2e_data.cell('no-deadline')}]"]
    assert float(free["slam.frame_loss_pct"]) == 0 and float(free["slam.poses"]) == 90
    half = by_id[f"test_e1[{e2e_data.cell('cpu0.5')}]"]
    assert float(half["slam.cpu_mean_cores"]) <= 0.525
    assert float(half["slam.frame_loss_pct"]) > float(free["slam.frame_loss_pct"])
    tables = list((tmp_path / "results" / "tables").glob("E1-*"))
    assert {p.suffix for p in tables} == {".md", ".csv", ".tex"}
