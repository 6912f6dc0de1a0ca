"""The README's ten-line test, run as a new user would: two caps on the shared TUM copy (or the synthetic e2e
sequence, with the example's sensor changed to stereo)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

import capability

pytest_plugins = ["pytester"]
capability.importorskip("orbslam3", "pyorbslam3")
README = Path(__file__).resolve().parents[1] / "README.md"


def readme_test() -> str:
    section = README.read_text().split("### Writing a test", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_two_caps_and_fails_readably_when_too_tight(pytester, e2e_data):
    code = readme_test()
    assert len(code.strip().splitlines()) <= 10
    code = code.replace('sensor="rgbd"', f'sensor="{e2e_data.sensor}"')
    pytester.makepyfile(test_budget=code)
    tum = e2e_data.arg
    # 90 frames can never give the 150 poses the example asks for: both cells must fail, readably
    tight = pytester.runpytest_subprocess("test_budget.py", f"--squeeze-dataset={tum}", "--squeeze-frames=90",
                                          "-p", "no:cacheprovider", timeout=600)
    tight.assert_outcomes(failed=2)
    out = tight.stdout.str()
    for cell in (e2e_data.cell("cpu1"), e2e_data.cell("cpu0.5")):
        assert re.search(rf"{re.escape(cell)}: \d of \d checks failed", out), cell
    # a run that failed outright (e.g. ORB-SLAM3 reset its map) has no pose count to show: "n/a"
    assert re.search(r"poses K\s+(\d+|n/a)\s+>= 150\s+FAIL", out)
    assert "caps: cpu 0.5 cores; artifacts: " in out
    loose = code.replace("max_frame_loss_pct=20, min_poses=150, max_ate_m=0.05", "max_frame_loss_pct=100, must_succeed=False")
    assert loose != code
    pytester.makepyfile(test_budget=loose)
    ok = pytester.runpytest_subprocess("test_budget.py", f"--squeeze-dataset={tum}", "--squeeze-frames=90",
                                       "-p", "no:cacheprovider", timeout=600)
    ok.assert_outcomes(passed=2)
