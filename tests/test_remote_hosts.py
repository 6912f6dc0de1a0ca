"""Several hosts: two pytest-xdist ``popen`` workers in folders of their own stand in for two machines.

Each worker runs every cell (``--dist each``) into its own results folder and
sends its cells back over xdist's worker->controller channel; the one table,
JUnit file and results folder of the controller hold both hosts' cells, each
labelled with its host.
"""

from __future__ import annotations

import json
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.datasets.synthetic import render

pytest_plugins = ["pytester"]
capability.importorskip("xdist", "xdist", "pytest-xdist is not installed")
TESTS = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=12, width=96, height=64, seed=3)


def test_two_hosts_send_their_cells_to_one_table_junit_and_folder(pytester, monkeypatch, tiny, tmp_path) -> None:
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    pytester.makepyfile(test_hosts=textwrap.dedent('''
        import pytest

        @pytest.mark.slam(system="rgbdvo:SavingVo")
        @pytest.mark.squeeze(columns=[{"label": "no deadline", "deadline": False}, {"label": "deadline"}])
        def test_hosts(slam_run):
            assert slam_run.runs[0].succeeded
    '''))
    hosts = {"board-a": tmp_path / "a", "board-b": tmp_path / "b"}
    tx = []
    for name, folder in hosts.items():
        folder.mkdir()
        tx += ["--tx", f"popen//chdir={folder}//env:SLAMSQUEEZE_HOST={name}"]
    results, xml = tmp_path / "results", tmp_path / "out.xml"
    result = pytester.runpytest_subprocess(
        *tx, "--dist", "each", "--rsyncdir", str(pytester.path), str(pytester.path / "test_hosts.py"),
        "--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats", "1", "--squeeze-results", str(results),
        f"--junitxml={xml}", "-p", "no:cacheprovider", timeout=600)
    out = result.stdout.str()
    result.assert_outcomes(passed=4)
    # one table, a row per host
    assert "savingvo stereo @board-a" in out and "savingvo stereo @board-b" in out, out
    cells = [json.loads(p.read_text()) for p in sorted((results / "cells").glob("*.json"))]
    assert sorted((c["labels"]["host"], c["column"]) for c in cells) == [
        ("board-a", "deadline"), ("board-a", "no deadline"), ("board-b", "deadline"), ("board-b", "no deadline")]
    for c in cells:  # the run folders came along, into the controller's folder
        summary = Path(c["run_results"][0]["artifacts"]["summary"])
        assert results in summary.parents and summary.is_file(), summary
        assert (summary.parent / "events.csv").is_file()
    for name, folder in hosts.items():  # each worker kept its own folder on its "host"
        assert list(folder.glob(".slamsqueeze/*/cells/*.json")), name
    assert len(list((results / "runs").glob("*@board-?/r1/events.csv"))) == 4
    props = [{p.get("name"): p.get("value") for p in case.iter("property")}
             for case in ET.parse(xml).getroot().iter("testcase") if case.get("name", "").startswith("test_hosts")]
    assert sorted(p.get("slam.host", "?") for p in props) == ["board-a", "board-a", "board-b", "board-b"], props
    tables = list((results / "tables").glob("*.md"))
    assert tables and "@board-b" in tables[0].read_text()
