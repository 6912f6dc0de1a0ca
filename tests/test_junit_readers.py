"""The JUnit file as dashboards read it: two real readers (junitparser, junit2html), a "GitLab-style" reading
that ignores every property, ``--squeeze-findings report|junit|off``, and ``metrics.json``/``.csv``.

Real sessions of the trivial Python system on a tiny rendered synthetic sequence (12 frames, 96x64), each in
its own cache (no wait on another session's host lock). The project's conftest turns the first finding into
"not reproduced" (the trivial system decides none), so the sessions show what a failed finding does under
each setting: nothing to pytest's counts and exit status by default (``report``), a failed testcase and a
failed session under ``junit``, no verdict at all under ``off``.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pytest_slamsqueeze.cli import main as cli
from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.reporting import metrics_file

junitparser = pytest.importorskip("junitparser")  # the [test] extra
pytest_plugins = ["pytester"]
TESTS = Path(__file__).resolve().parent

SYSTEM = '''
from trivial_system import TrivialPrepared as Trivial, TrivialPython
'''
CONFTEST = '''
import pytest_slamsqueeze.reporting.findings as rf

_evaluate = rf.evaluate


def evaluate(cells, ctx):  # the first finding "not reproduced", whatever the cells say
    outcomes = _evaluate(cells, ctx)
    outcomes[0].verdict, outcomes[0].reason = rf.NOT_REPRODUCED, "forced by the test's conftest"
    return outcomes


rf.evaluate = evaluate
'''
CELLS = '''
import pytest


@pytest.mark.slam(system="jsys:Trivial")
@pytest.mark.squeeze(deadline=False, repeats=2, experiment="OK")
def test_ok(slam_run):
    assert slam_run.runs[0].succeeded


@pytest.mark.slam(system="jsys:Trivial")
@pytest.mark.squeeze(deadline=False, experiment="T")
@pytest.mark.slam_assert(min_poses=100000)  # 12 frames never make 100000 poses: a failed threshold
def test_threshold(slam_run):
    pass


@pytest.mark.skip(reason="not on this host")
def test_skipped():
    pass


def test_plain():
    pass
'''
QUIET = ["--squeeze-quiet-cores", "100", "--squeeze-quiet-steal", "100", "--squeeze-slow-host", "0",
         "--squeeze-plots", "none"]
FINDINGS = 14


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("junitproj")
    (folder / "jsys.py").write_text(SYSTEM)
    (folder / "conftest.py").write_text(CONFTEST)
    (folder / "test_cells.py").write_text(textwrap.dedent(CELLS))
    render(folder / "seq", frames=12, width=96, height=64, seed=3)
    return folder


def session(project: Path, name: str, *extra: str) -> tuple[subprocess.CompletedProcess, Path, Path]:
    """A session with its JUnit file ``<name>.xml`` and results folder ``<name>``."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(project)]), SLAMSQUEEZE_HOST="alpha")
    for var in ("PYTEST_ADDOPTS", "SLAMSQUEEZE_FINDINGS"):
        env.pop(var, None)
    xml, results = project / f"{name}.xml", project / name
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "test_cells.py", "-rfs",
           "--squeeze-dataset", f"synthetic:{project / 'seq'}", "--squeeze-repeats", "1",
           "--squeeze-results", str(results), "--squeeze-cache", str(project / "cache"), f"--junitxml={xml}",
           *QUIET, *extra]
    done = subprocess.run(cmd, cwd=project, env=env, capture_output=True, text=True, timeout=300)
    return done, xml, results


def outcomes(done: subprocess.CompletedProcess) -> dict[str, int]:
    """pytest's own counts, from its last line (``1 failed, 2 passed, 1 skipped in 3.2s``)."""
    line = [x for x in done.stdout.splitlines() if x.strip()][-1]
    counts = {}
    for part in line.split(" in ")[0].replace("=", "").split(","):
        n, word = part.split()
        counts[word.rstrip("s") if word != "passed" else word] = int(n)
    return {k: counts.get(k, 0) for k in ("passed", "failed", "skipped", "error")}


def read(xml: Path) -> tuple[list, list]:
    """(suites, cases) through junitparser."""
    doc = junitparser.JUnitXml.fromfile(str(xml))
    suites = [doc] if isinstance(doc, junitparser.TestSuite) else list(doc)
    return suites, [case for suite in suites for case in suite]


def verdict(case) -> str:
    if case.is_passed:
        return "passed"
    return "skipped" if case.is_skipped else "failed"  # an error counts as failed, as pytest's exit status does


def counts(cases) -> dict[str, int]:
    got = {"passed": 0, "failed": 0, "skipped": 0, "error": 0}
    for case in cases:
        got["error" if case.is_error else verdict(case)] += 1
    return got


def case_properties(case) -> dict[str, str]:
    return {p.name: p.value for props in case.iterchildren(junitparser.Properties) for p in props}


def suite_properties(suite) -> dict[str, str]:
    return {p.name: p.value for p in suite.properties()}


def gitlab_reading(xml: Path) -> dict[str, str]:
    """What a reader that knows no properties sees: testcase name -> passed/failed/skipped, from the
    testcase's children alone (GitLab's test report, Jenkins' JUnit plugin)."""
    import xml.etree.ElementTree as ET

    out = {}
    for case in ET.parse(xml).iter("testcase"):
        kids = {child.tag for child in case}
        out[f"{case.get('classname')}::{case.get('name')}"] = (
            "failed" if kids & {"failure", "error"} else "skipped" if "skipped" in kids else "passed")
    return out


def test_default_report_a_failed_threshold_is_the_only_failure_and_the_readers_agree(project, tmp_path) -> None:
    done, xml, results = session(project, "report", "-o", "junit_family=xunit1")
    assert done.returncode == 1, done.stdout[-3000:] + done.stderr[-3000:]
    mine = outcomes(done)
    assert mine == {"passed": 2, "failed": 1, "skipped": 1, "error": 0}, done.stdout[-2000:]
    # junitparser: the same counts, the slam.* properties per testcase, the host facts on the suite
    suites, cases = read(xml)
    assert counts(cases) == mine
    assert sum(s.tests for s in suites) == len(cases) == 4 and sum(s.failures for s in suites) == 1
    by_name = {c.name: c for c in cases}
    ok = case_properties(by_name["test_ok[trivial-stereo-synthetic-no-deadline]"])
    assert ok["slam.outcome"] == "succeeded" and ok["slam.repeats"] == "2" and float(ok["slam.poses"]) > 0
    assert {"slam.frame_loss_pct", "slam.ate_m", "slam.spe_m", "slam.mem_peak_mb", "slam.cpu_mean_cores",
            "slam.run2.frame_loss_pct"} <= set(ok)
    host = suite_properties(suites[0])
    assert host["slam.host"] == "alpha" and int(host["slam.host_cores"]) >= 1 and host["slam.python"]  # the label
    # findings: judged and reported (terminal, findings.md/.json), not testcases, not a failure
    assert not [c for c in cases if c.classname.startswith("slamsqueeze.findings")]
    assert "Paper findings: 0 reproduced, 1 not reproduced" in done.stdout
    assert "| NOT reproduced |" in (results / "findings.md").read_text()
    # the GitLab-style reading: pass/fail right without a single property
    seen = gitlab_reading(xml)
    assert seen == {"test_cells::test_ok[trivial-stereo-synthetic-no-deadline]": "passed",
                    "test_cells::test_threshold[trivial-stereo-synthetic-no-deadline]": "failed",
                    "test_cells::test_skipped": "skipped", "test_cells::test_plain": "passed"}
    # junit2html renders it: every test and its outcome on the page
    if not _which("junit2html"):
        pytest.skip("junit2html is not installed (the [test] extra)")
    page = tmp_path / "junit.html"
    rendered = subprocess.run([_which("junit2html"), str(xml), str(page)], capture_output=True, text=True,
                              timeout=120)
    assert rendered.returncode == 0, rendered.stderr
    html = page.read_text()
    for name in ("test_ok[trivial-stereo-synthetic-no-deadline]",
                 "test_threshold[trivial-stereo-synthetic-no-deadline]", "test_skipped", "test_plain"):
        assert name in html, name
    assert _outcome_in_html(html, "test_threshold[") == "failed"
    assert _outcome_in_html(html, "test_ok[") == "passed"
    assert _outcome_in_html(html, "test_skipped") == "skipped"
    assert _outcome_in_html(html, "test_plain") == "passed"
    assert html.count("<th>Outcome:</th><td>Failed</td>") == 1
    # metrics.json / metrics.csv: a row per run and per cell, the JUnit's figures
    check_metrics(results, {c.name: case_properties(c) for c in cases})


def _which(tool: str) -> str | None:
    here = Path(sys.executable).parent / tool
    if here.exists():
        return str(here)
    import shutil

    return shutil.which(tool)


def _outcome_in_html(html: str, name: str) -> str:
    """junit2html lists each testcase as ``<li class="outcome outcome-<x>"><a href="#id">NAME</a>`` (x: passed,
    failed, skipped) and details it in ``<div class="test outcome outcome-<x>">`` with ``Outcome: <X>``."""
    import re

    found = re.findall(r'<li class="outcome outcome-(\w+)"><a href="#\w+">' + re.escape(name), html)
    assert len(found) == 1, (name, found)
    return found[0]


def check_metrics(results: Path, junit_props: dict[str, dict[str, str]]) -> None:
    data = json.loads((results / "metrics.json").read_text())
    assert data["format"] == "slamsqueeze-metrics" and data["version"] == 1
    assert list(data["columns"]) == list(metrics_file.COLUMNS)
    rows = data["rows"]
    with (results / "metrics.csv").open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows) and list(table[0]) == list(metrics_file.COLUMNS)
    ok = [r for r in table if r["test"].startswith("test_cells.py::test_ok")]
    assert [r["row"] for r in ok] == ["run", "run", "mean"] and [r["repeat"] for r in ok] == ["1", "2", ""]
    assert all(r["host"] == "alpha" and r["valid"] == "true" and r["system"] == "trivial" for r in ok)
    mean = ok[-1]
    props = junit_props["test_ok[trivial-stereo-synthetic-no-deadline]"]
    for column, prop in (("frame_loss_pct", "slam.frame_loss_pct"), ("ate_m", "slam.ate_m"),
                         ("spe_m", "slam.spe_m"), ("poses", "slam.poses"), ("mem_peak_mb", "slam.mem_peak_mb"),
                         ("cpu_mean_cores", "slam.cpu_mean_cores"), ("cpu_peak_cores", "slam.cpu_peak_cores"),
                         ("outcome", "slam.outcome")):
        assert mean[column] == props[prop], (column, mean[column], props[prop])
    for k, run in enumerate(ok[:2], 1):
        assert run["frame_loss_pct"] == props[f"slam.run{k}.frame_loss_pct"]
        assert run["ate_m"] == props[f"slam.run{k}.ate_m"]
    threshold = [r for r in rows if r["test"].startswith("test_cells.py::test_threshold")]
    assert [r["row"] for r in threshold] == ["run", "mean"] and threshold[-1]["runs"] == 1


def test_junit_findings_are_testcases_and_a_failed_one_fails_the_session(project) -> None:
    done, xml, results = session(project, "junit", "-o", "junit_family=xunit2", "--squeeze-findings=junit",
                                 "-k", "not threshold")
    mine = outcomes(done)
    suites, cases = read(xml)
    findings = [c for c in cases if c.classname.startswith("slamsqueeze.findings")]
    assert len(findings) == FINDINGS
    assert [verdict(c) for c in findings].count("failed") == 1  # the forced one; the rest not decidable here
    # what the JUnit file says is what pytest says: the counts and the exit status
    assert counts(cases) == mine == {"passed": 2, "failed": 1, "skipped": 1 + FINDINGS - 1, "error": 0}, done.stdout
    assert done.returncode == pytest.ExitCode.TESTS_FAILED
    assert "not reproduced: failed JUnit testcases under --squeeze-findings junit" in done.stdout
    # xunit2: no properties on a testcase; each cell's on the suite, recorded at the session's end
    props = suite_properties(suites[0])
    nodeid = "test_cells.py::test_ok[trivial-stereo-synthetic-no-deadline]"
    assert props[f"{nodeid}|slam.outcome"] == "succeeded" and props[f"{nodeid}|slam.repeats"] == "2"
    assert props["slam.host"] and props["slam.kernel"]
    assert any(name.endswith("|slam.verdict") and value == "not reproduced" for name, value in props.items())
    failed = [c for c in findings if verdict(c) == "failed"]
    assert gitlab_reading(xml)[f"{failed[0].classname}::{failed[0].name}"] == "failed"


def test_findings_off_judges_nothing(project) -> None:
    done, xml, results = session(project, "off", "--squeeze-findings=off", "-k", "test_ok")
    assert done.returncode == 0, done.stdout[-3000:]
    assert "Paper findings" not in done.stdout and not (results / "findings.md").exists()
    assert not (results / "findings.json").exists() and (results / "metrics.json").is_file()
    _, cases = read(xml)
    assert len(cases) == 1 and not [c for c in cases if c.classname.startswith("slamsqueeze.findings")]


def test_merge_honours_the_findings_setting(project, tmp_path) -> None:
    results = project / "report"
    if not (results / "cells").is_dir():
        session(project, "report", "-o", "junit_family=xunit1")
    plain = tmp_path / "plain"
    assert cli(["merge", str(results), "--into", str(plain), "--plots", "none"]) == 0  # no shard.json: report
    _, cases = read(plain / "junit.xml")
    assert len(cases) == 4 and (plain / "findings.md").is_file() and (plain / "metrics.csv").is_file()
    assert json.loads((plain / "merge.json").read_text())["findings"] == "report"
    assert json.loads((plain / "metrics.json").read_text())["rows"] == json.loads(
        (results / "metrics.json").read_text())["rows"]  # no artifact path in it: the same rows
    judged = tmp_path / "judged"
    assert cli(["merge", str(results), "--into", str(judged), "--plots", "none", "--findings", "junit"]) == 0
    _, cases = read(judged / "junit.xml")
    assert len([c for c in cases if c.classname.startswith("slamsqueeze.findings")]) == FINDINGS
    off = tmp_path / "off"
    assert cli(["merge", str(results), "--into", str(off), "--plots", "none", "--findings", "off"]) == 0
    assert not (off / "findings.md").exists() and len(read(off / "junit.xml")[1]) == 4


def test_a_bad_findings_value_is_a_usage_error(pytester) -> None:
    result = pytester.runpytest("--squeeze-findings=maybe", "-p", "no:cacheprovider")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    assert "--squeeze-findings" in result.stderr.str() and "report, junit, off" in result.stderr.str()



def test_under_xdist_the_controller_writes_the_suite_properties_and_the_findings(project) -> None:
    pytest.importorskip("xdist")
    done, xml, results = session(project, "xdist", "-n", "2", "-o", "junit_family=xunit2",
                                 "--squeeze-findings=junit", "-k", "not threshold")
    suites, cases = read(xml)
    assert counts(cases) == outcomes(done) == {"passed": 2, "failed": 1, "skipped": FINDINGS, "error": 0}, \
        done.stdout[-3000:]
    assert done.returncode == pytest.ExitCode.TESTS_FAILED
    props = suite_properties(suites[0])
    assert props["slam.host"]  # record_testsuite_property is a no-op on xdist: the controller's fallback
    assert props["test_cells.py::test_ok[trivial-stereo-synthetic-no-deadline]|slam.repeats"] == "2"
    assert list(props).count("slam.host") == 1


def test_without_junitxml_the_recorder_is_never_asked_for(pytester) -> None:
    pytester.makepyfile(test_x="def test_x():\n    pass\n")
    for args in (["-p", "no:junitxml"], [], [f"--junitxml={pytester.path / 'x.xml'}"]):
        result = pytester.runpytest("-p", "no:cacheprovider", f"--squeeze-results={pytester.path / 'res'}", *args)
        result.assert_outcomes(passed=1)
    props = {p.name: p.value for p in read(pytester.path / "x.xml")[0][0].properties()}
    assert props["slam.host"] and props["slam.python"]  # a session of plain tests still says where it ran
