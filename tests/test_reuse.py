"""E2 compares with the capped cell the session already measured (E1's), not a one-run re-measurement."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path
from typing import Any

import pytest

from pytest_slamsqueeze.datasets.synthetic import render

pytest_plugins = ["pytester"]

ADAPTER = '''
from pytest_slamsqueeze.run.adapter import SystemAdapter, TrackOutput


class Still(SystemAdapter):
    name = "still"
    sensors = ("stereo",)

    def start(self, options, sensor, calibration):
        self.stamps = []

    def track(self, frame, images, imu):
        self.stamps.append(frame.stamp)
        return TrackOutput(True, "OK", (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    def finish(self, trajectory_path):
        trajectory_path.write_text("".join(f"{t:.9f} 0 0 0 0 0 0 1\\n" for t in self.stamps))
'''


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=8, width=96, height=64, seed=5)


def _session(pytester, monkeypatch, tiny: Path, tests: str) -> tuple[Any, Path]:
    """A 2-repeat session of ``tests`` on the Still adapter: (its result, its results folder)."""
    pytester.makepyfile(still=ADAPTER)
    monkeypatch.setenv("PYTHONPATH", str(pytester.path))
    pytester.makepyfile(test_session=textwrap.dedent(tests))
    results = pytester.path / "results"
    result = pytester.runpytest_subprocess("--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "2",
                                           "--squeeze-results", str(results), "--squeeze-cache",
                                           str(pytester.path / "cache"), "-p", "no:cacheprovider")
    return result, results


def test_slam_runner_reuses_the_cell_of_the_same_setting(pytester, monkeypatch, tiny) -> None:
    result, results = _session(pytester, monkeypatch, tiny, '''
        import pytest

        @pytest.mark.slam(system="still:Still")
        @pytest.mark.squeeze(columns=[{"label": "deadline"}], experiment="E1")
        def test_a_measures(slam_run):
            assert len(slam_run.runs) == 2

        @pytest.mark.slam(system="still:Still")
        @pytest.mark.squeeze(columns=[{"label": "deadline"}], experiment="E2")
        def test_b_reuses(squeeze_point, slam_runner):
            same = slam_runner(point=squeeze_point, experiment="E2-reference", reuse=True)
            assert same.labels["experiment"] == "E1" and len(same.runs) == 2
            other = slam_runner(point=squeeze_point, experiment="E2-reference", repeats=1, reuse=True)
            assert other.labels["experiment"] == "E2-reference" and len(other.runs) == 1  # other repeats: measured
            cell = slam_runner(point=squeeze_point, record=True, labels={"e2_reference": same.uid})
            assert cell.labels["e2_reference"] == same.uid
    ''')
    result.assert_outcomes(passed=2)
    experiments = sorted(json.loads(p.read_text())["labels"]["experiment"] for p in (results / "cells").glob("*.json"))
    assert experiments == ["E1", "E2", "E2-reference"]  # E1 measured once, reused by E2


def test_two_tests_measuring_one_cell_id_differently_keep_both_cells(pytester, monkeypatch, tiny) -> None:
    """The same system, column and experiment in two tests with other repeats: the second measurement is a
    result too, so it gets a file of its own instead of replacing the first's (and the session says so)."""
    result, results = _session(pytester, monkeypatch, tiny, '''
        import pytest

        @pytest.mark.slam(system="still:Still")
        @pytest.mark.squeeze(columns=[{"label": "deadline"}], experiment="E1")
        def test_once(slam_run):
            assert len(slam_run.runs) == 2

        @pytest.mark.slam(system="still:Still")
        @pytest.mark.squeeze(columns=[{"label": "deadline"}], experiment="E1", repeats=1)
        def test_again(slam_run):
            assert len(slam_run.runs) == 1
    ''')
    result.assert_outcomes(passed=2)
    cells = sorted((results / "cells").glob("*.json"))
    runs = sorted(len(json.loads(p.read_text())["run_results"]) for p in cells)
    assert runs == [1, 2], [p.name for p in cells]
    assert any(p.name.endswith("~2.json") for p in cells)
    result.stdout.fnmatch_lines(["*was measured by two tests with different settings*both kept*"])
