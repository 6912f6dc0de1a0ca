"""Cells aggregate as the paper does, and `slamsqueeze report` renders its tables from a results folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pytest_slamsqueeze.evaluation.results import Cell, RunResult


def run(rid: str, ok: bool, loss: float, ate: float | None = None, spe: float | None = None, k: int = 0) -> RunResult:
    return RunResult(run_id=rid, system="orbslam3", sensor="rgbd", dataset="tum:x", outcome="succeeded" if ok else "failed",
                     failure=None if ok else "map reset", frame_loss_pct=loss, ate_m=ate, spe_m=spe, poses=k)


def test_cell_means_follow_the_paper():
    cell = Cell("c", "orbslam3", "tum:x", "1 core",
                [run("a", True, 10, 0.02, 0.03, 180), run("b", True, 20, 0.04, 0.05, 160), run("c", False, 60, 0.9, 0.9, 5)])
    assert cell.frame_loss_pct == pytest.approx(30)  # over all runs
    assert cell.ate_m == pytest.approx(0.03) and cell.spe_m == pytest.approx(0.04)  # over successful runs only
    assert cell.poses == pytest.approx(170)
    assert not cell.failed and cell.entry() == "30/0.030/0.040 [170]"
    failed = Cell("d", "orbslam3", "tum:x", "0.5 cores", [run("e", False, 70), run("f", False, 64)])
    assert failed.failed and failed.entry() == "67 / \u00d7"
    assert failed.failure == "map reset"
    noted = Cell("g", "orbslam3", "tum:x", "1 core", [run("h", True, 0, 0.027, 0.026, 396)], labels={"note": "30"})
    assert noted.entry() == "0/0.027/0.026 [396] (30)"  # E2's worker count


def write_folder(tmp_path: Path) -> Path:
    cells = [
        Cell("orbslam3-rgbd-tum-deadline", "orbslam3", "tum:rpy", "deadline", [run("a", True, 3, 0.033, 0.032, 194)],
             labels={"experiment": "E1", "column_index": 1, "sensor": "rgbd"}),
        Cell("orbslam3-rgbd-tum-cpu4", "orbslam3", "tum:rpy", "4 cores", [run("b", True, 2, 0.028, 0.027, 195)],
             labels={"experiment": "E1", "column_index": 2, "sensor": "rgbd", "cap_binding": {"cpu": False}}),
        Cell("orbslam3-rgbd-tum-cpu0.5", "orbslam3", "tum:rpy", "0.5 cores", [run("c", False, 66)],
             labels={"experiment": "E1", "column_index": 5, "sensor": "rgbd", "cap_binding": {"cpu": True}}),
    ]
    folder = tmp_path / "results"
    (folder / "cells").mkdir(parents=True)
    for c in cells:
        data = c.to_dict()
        data["run_results"] = [r.to_dict() for r in c.runs]
        (folder / "cells" / f"{c.uid}.json").write_text(json.dumps(data))
    return folder


def test_report_command_renders_the_tables_in_the_papers_form(tmp_path):
    folder = write_folder(tmp_path)
    out = subprocess.run([sys.executable, "-m", "pytest_slamsqueeze.cli", "report", str(folder)],
                         capture_output=True, text=True, check=True).stdout
    header = next(line for line in out.splitlines() if line.startswith("system"))
    assert header.split() == ["system", "deadline", "4", "cores*", "0.5", "cores"]  # columns in table order
    row = next(line for line in out.splitlines() if line.startswith("orbslam3 rgbd"))
    assert "3/0.033/0.032 [194]" in row and "2/0.028/0.027 [195]" in row and "66 / \u00d7" in row
    assert "not binding" in out
    tex = (folder / "tables" / "E1-tum_rpy.tex").read_text()
    assert r"\begin{tabular}{@{}LEEE@{}}" in tex and r"66 / \fail" in tex and r"4 cores$^*$" in tex
    md = (folder / "tables" / "E1-tum_rpy.md").read_text()
    assert "| orbslam3 rgbd | 3/0.033/0.032 [194] | 2/0.028/0.027 [195] | 66 / \u00d7 |" in md
    rows = (folder / "tables" / "E1-tum_rpy.csv").read_text().splitlines()
    assert rows[0].startswith("system,column,frame_loss_pct,ate_m,spe_m,poses,failed")
    assert len(rows) == 4
    assert json.loads((folder / "results.json").read_text())["cells"]
    assert "Paper findings: " in out and (folder / "findings.md").is_file()  # re-rendered with the tables
    assert len(json.loads((folder / "findings.json").read_text())["findings"]) == 14


def test_report_refuses_a_folder_that_is_not_a_results_folder(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pytest_slamsqueeze.cli", "report", str(tmp_path)],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "not a session results folder" in done.stderr


def test_xunit2_gets_each_cells_properties_on_the_suite(tmp_path):
    from pytest_slamsqueeze.surface import junit

    folder = write_folder(tmp_path)
    for path in (folder / "cells").glob("*.json"):
        data = json.loads(path.read_text())
        data["labels"]["nodeid"] = f"suites/e1_cpu.py::test_e1[{data['key']}]"
        path.write_text(json.dumps(data))

    recorded: list[tuple[str, str]] = []  # what record_testsuite_property's recorder got
    junit.add_cell_suite_properties(lambda name, value: recorded.append((name, value)), "xunit2", folder)
    junit.add_cell_suite_properties(lambda name, value: recorded.append(("xunit1!", value)), "xunit1", folder)
    assert recorded and not [n for n, _ in recorded if n == "xunit1!"]
    props = dict(recorded)
    assert props["suites/e1_cpu.py::test_e1[orbslam3-rgbd-tum-cpu0.5]|slam.outcome"] == "failed"
    assert props["suites/e1_cpu.py::test_e1[orbslam3-rgbd-tum-deadline]|slam.frame_loss_pct"] == "3"
