"""Merge gating: --squeeze-save, then --squeeze-compare under a worse constraint fails only the regressed cells."""

from __future__ import annotations

import textwrap

import pytest

pytest_plugins = ["pytester"]
pytest.importorskip("pyorbslam3", reason="pyorbslam3 is not installed")

GATE = """
import pytest

@pytest.mark.slam(system="orbslam3")
@pytest.mark.squeeze(columns=[{"label": "no deadline", "deadline": False}, {"label": "1 core", "cpu": 1}])
def test_gate(slam_run):
    pass
"""


def test_save_then_compare_fails_the_regressed_cell_only(pytester, e2e_data, tmp_path):
    pytester.makepyfile(test_gate=textwrap.dedent(GATE))
    common = [f"--squeeze-dataset={e2e_data.arg}", "--squeeze-repeats=1", "--squeeze-frames=90",
              f"--squeeze-baselines={tmp_path / 'baselines'}", "-p", "no:cacheprovider", "-rA"]
    # the baseline's camera is slow (10 Hz), so its 1-core cell keeps most frames on a busy host too (16-19 %
    # lost under 8-20 % CPU steal; 97 % at 80 Hz): at 30 Hz under 33 % steal it lost 90 % and failed, which
    # left no room for the regression below to show
    saved = pytester.runpytest_subprocess(*common, "--squeeze-save=main", "--squeeze-rate=10", timeout=600)
    saved.assert_outcomes(passed=2)
    assert "saved baseline 'main'" in saved.stdout.str()
    assert (tmp_path / "baselines" / "main.json").is_file()

    # the same cells with the camera eight times as fast: the capped cell must lose far more frames;
    # the tolerances are wide because ORB-SLAM3 alone varies (one run in ten has 3x the usual ATE)
    worse = pytester.runpytest_subprocess(*common, "--squeeze-compare=main", "--squeeze-rate=80",
                                          "--squeeze-tolerance=loss=10,ate=0.1,spe=0.1", timeout=600)
    worse.assert_outcomes(passed=1, failed=1)
    out = worse.stdout.str()
    assert f"FAILED test_gate.py::test_gate[{e2e_data.cell('cpu1')}]" in out
    assert f"{e2e_data.cell('cpu1')}: regressed against the baseline (" in out
    assert "loss " in out and "REGRESSED" in out
    assert f"PASSED test_gate.py::test_gate[{e2e_data.cell('no-deadline')}]" in out
    assert "comparison with baseline 'main'" in out

    missing = pytester.runpytest_subprocess(*common, "--squeeze-compare=nosuch", timeout=120)
    assert missing.ret != 0 and "no baseline 'nosuch'" in missing.stderr.str()
