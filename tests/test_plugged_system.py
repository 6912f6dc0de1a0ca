"""A system plugged in as ``module:Class``, as the README's "Adding a system" describes: what a new user sees.

The adapter here is real Python (no stub of the harness): it reports a pose
per frame, and its ``finish()`` forgets to save the trajectory, the mistake
a first adapter makes. The ids and the table must name it by its ``name``,
and the failure must say what is missing.
"""

from __future__ import annotations

import io
import json
import re
import textwrap
from pathlib import Path

import pytest

from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.run.adapter import display_name

pytest_plugins = ["pytester"]

TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=12, width=96, height=64, seed=3)


def test_display_name_is_the_adapters_name(monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(TESTS))
    assert display_name("orbslam3") == "orbslam3"
    assert display_name("rgbdvo:RgbdVo") == "rgbdvo"
    assert display_name("rgbdvo:Nameless") == "nameless"
    assert display_name("nosuchmodule_xyz:Thing") == "thing"


def test_module_class_system_shows_its_name_and_says_what_finish_missed(pytester, monkeypatch, tiny) -> None:
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    pytester.makepyfile(test_vo=textwrap.dedent('''
        import pytest

        @pytest.mark.slam(system="rgbdvo:RgbdVo")
        @pytest.mark.squeeze(deadline=False)
        def test_vo(slam_run):
            pass
    '''))
    results = pytester.path / "results"
    result = pytester.runpytest_subprocess("--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "1",
                                           "--squeeze-results", str(results), "-p", "no:cacheprovider", "-v")
    out = result.stdout.str()
    assert "test_vo[rgbdvo-stereo-synthetic-" in out, out
    assert "rgbdvo:RgbdVo" not in out.split("slamsqueeze results")[-1]  # the table names the row by name
    cell = json.loads(next((results / "cells").glob("*.json")).read_text())
    assert cell["system"] == "rgbdvo"
    assert cell["failures"] == ["finish() saved no poses to trajectory.txt; 12 live poses"]
    # not a terminal: one line per finished run, in the test's place in the output
    assert re.search(r"^  rgbdvo-stereo-synthetic-no-deadline  run 1/1  12/12 frames delivered, 0 dropped, "
                     r"[0-9.]+ s: failed \(finish\(\) saved no poses", out, re.M), out
    quiet = pytester.runpytest_subprocess("--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "1",
                                          "--squeeze-results", str(results) + "-q", "-p", "no:cacheprovider", "-q")
    assert "frames delivered" not in quiet.stdout.str()  # -q: quiet


class FakeTerminal:
    """What LiveProgress uses of pytest's TerminalReporter, on a terminal (isatty)."""

    def __init__(self) -> None:
        self.out = io.StringIO()
        self.currentfspath: object = "suites/e1_cpu.py"

        class Tw:
            fullwidth = 100

        self._tw = Tw()

    def isatty(self) -> bool:
        return True

    def ensure_newline(self) -> None:
        if self.currentfspath:
            self.out.write("\n")
            self.currentfspath = None

    def rewrite(self, line: str, erase: bool = False) -> None:
        self.out.write("\r" + line)

    def write(self, text: str) -> None:
        self.out.write(text)

    def write_line(self, text: str) -> None:
        self.out.write(text + "\n")


def test_a_terminal_gets_a_live_line_replaced_by_the_finished_runs_line(pytester) -> None:
    from types import SimpleNamespace

    from pytest_slamsqueeze.evaluation.results import RunResult
    from pytest_slamsqueeze.surface.progress import LiveProgress

    config = pytester.parseconfig()
    live = LiveProgress(config)
    live._tr = FakeTerminal()
    live.begin_run("orbslam3-stereo-synthetic-cpu0.5", 2, 3, 500, 25.0)
    live.update(None, SimpleNamespace(delivered=120, dropped=7, ready=1.0), 6.2)
    live.update(None, SimpleNamespace(delivered=121, dropped=7, ready=1.0), 6.3)  # within 0.25 s: not redrawn
    result = RunResult(run_id="x", system="orbslam3", sensor="stereo", dataset="synthetic:x", outcome="succeeded",
                       selected=500, delivered=480, dropped=20, wall_s=26.4)
    live.finish_run(result)
    text = live._tr.out.getvalue()
    assert text.startswith("\n\r  orbslam3-stereo-synthetic-cpu0.5  run 2/3  120/500 frames delivered, 7 dropped  6 s of ~25 s")
    assert "121/500" not in text
    assert text.endswith("\r  orbslam3-stereo-synthetic-cpu0.5  run 2/3  480/500 frames delivered, 20 dropped, 26.4 s: ok\n")
    assert live._tr.currentfspath is None  # pytest writes its own prefix again on the next line
    live.begin_run("orbslam3-stereo-synthetic-cpu0.5", 3, 3, 500, 25.0)
    result.outcome, result.failure = "failed", ("finish() saved no poses to trajectory.txt; 51 live poses "
                                                "(ORB-SLAM3 hung on a lock saving its trajectory (after 0.6 s): "
                                                "no map with a keyframe)")
    live.finish_run(result)
    last = live._tr.out.getvalue().splitlines()[-1]
    assert last.endswith(": failed (finish() saved no poses to trajectory.txt; 51 live poses (ORB-SLAM3 hung on a "
                         "lock saving its trajectory (after 0.6 ...)"), last  # cut between words
    live.task("rendering the synthetic sequence (frames)", 500, 500)
    assert "rendering the synthetic sequence (frames): 500/500 done in 0 s\n" in live._tr.out.getvalue()
