"""A system plugged in as ``module:Class``, as the README's "Adding a system" describes: what a new user sees.

The adapter here is real Python (no stub of the harness): it reports a pose
per frame, and its ``finish()`` forgets to save the trajectory, the mistake
a first adapter makes. The ids and the table must name it by its ``name``,
and the failure must say what is missing.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import pytest

from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.run.adapter import display_name

pytest_plugins = ["pytester"]

ADAPTER = '''
from pytest_slamsqueeze.run.adapter import SystemAdapter, TrackOutput


class RgbdVo(SystemAdapter):
    name = "rgbdvo"
    sensors = ("stereo",)

    def start(self, options, sensor, calibration):
        self.n = 0

    def track(self, frame, images, imu):
        self.n += 1
        return TrackOutput(True, "OK", (0.01 * self.n, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    def finish(self, trajectory_path):
        pass  # forgot to save


class Nameless(RgbdVo):
    name = ""
'''


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=12, width=96, height=64, seed=3)


def test_display_name_is_the_adapters_name(pytester, monkeypatch) -> None:
    pytester.makepyfile(myvo=ADAPTER)
    monkeypatch.syspath_prepend(str(pytester.path))
    assert display_name("orbslam3") == "orbslam3"
    assert display_name("myvo:RgbdVo") == "rgbdvo"
    assert display_name("myvo:Nameless") == "nameless"
    assert display_name("nosuchmodule_xyz:Thing") == "thing"


def test_module_class_system_shows_its_name_and_says_what_finish_missed(pytester, monkeypatch, tiny) -> None:
    pytester.makepyfile(myvo=ADAPTER)
    monkeypatch.setenv("PYTHONPATH", str(pytester.path))
    pytester.makepyfile(test_vo=textwrap.dedent('''
        import pytest

        @pytest.mark.slam(system="myvo:RgbdVo")
        @pytest.mark.squeeze(deadline=False)
        def test_vo(slam_run):
            pass
    '''))
    results = pytester.path / "results"
    result = pytester.runpytest_subprocess("--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "1",
                                           "--squeeze-results", str(results), "-p", "no:cacheprovider", "-v")
    out = result.stdout.str()
    assert "test_vo[rgbdvo-stereo-synthetic-" in out, out
    assert "myvo:RgbdVo" not in out.split("slamsqueeze results")[-1]  # the table names the row by name
    cell = json.loads(next((results / "cells").glob("*.json")).read_text())
    assert cell["system"] == "rgbdvo"
    assert cell["failures"] == ["finish() saved no poses to trajectory.txt; 12 live poses"]
