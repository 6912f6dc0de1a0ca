"""``--squeeze-shard K/N`` and ``slamsqueeze merge``: a session split over machines, and put back together.

Real sessions of the trivial Python system (``trivial_system.TrivialPython``)
on a tiny rendered synthetic sequence (12 frames, 96x64), each in its own cache
so that no run waits on another session's host lock. Both directions: one
session's results folder split into three by cell and merged back gives the
same reports byte for byte, and three shards run as three "hosts"
(``SLAMSQUEEZE_HOST``) merge into one report holding every cell once.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from fractions import Fraction
from pathlib import Path

import pytest

from pytest_slamsqueeze.cli import main as cli
from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.surface import shard

pytest_plugins = ["pytester"]
TESTS = Path(__file__).resolve().parent

SYSTEM = '''
from trivial_system import TrivialPrepared as Trivial, TrivialPython
'''
CELLS = '''
import pytest


@pytest.mark.slam(system="shardsys:Trivial")
@pytest.mark.squeeze(columns=[{"label": "no deadline", "deadline": False}, {"label": "deadline"}])
def test_a(slam_run):
    assert slam_run.runs[0].succeeded


@pytest.mark.slam(system="shardsys:Trivial")
@pytest.mark.squeeze(deadline=False, repeats=2, experiment="R")
def test_b(slam_run):
    assert len(slam_run.runs) == 2


@pytest.mark.slam(system="shardsys:Trivial", sensor="rgbd")  # the sequence has no depth: skips, with a skip file
@pytest.mark.squeeze(deadline=False)
def test_skips(slam_run):
    pass


def test_plain():
    pass
'''
CELL_ITEMS = 4  # test_a x 2, test_b, test_skips
# no host-speed marks: no per-run plots (the VM host's CPU steal marks runs too: 5-42 % here)
QUIET = ["--squeeze-quiet-cores", "100", "--squeeze-quiet-steal", "100", "--squeeze-slow-host", "0"]


def project(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "shardsys.py").write_text(SYSTEM)
    (folder / "test_cells.py").write_text(textwrap.dedent(CELLS))
    return folder


def session(folder: Path, seq: Path, results: Path, *extra: str, host: str = "alpha") -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(folder)]), SLAMSQUEEZE_HOST=host)
    env.pop("PYTEST_ADDOPTS", None)
    cmd = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", "test_cells.py",
           "--squeeze-dataset", f"synthetic:{seq}", "--squeeze-repeats", "1", "--squeeze-results", str(results),
           "--squeeze-cache", str(folder / "cache"), *QUIET, *extra]
    done = subprocess.run(cmd, cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return done


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    return render(tmp_path_factory.mktemp("synth") / "seq", frames=12, width=96, height=64, seed=3)


@pytest.fixture(scope="module")
def original(tmp_path_factory, tiny) -> Path:
    """One whole session's results folder (its JUnit copied in as junit.xml; xunit2, pytest's default)."""
    folder = project(tmp_path_factory.mktemp("whole"))
    results = folder / "results"
    session(folder, tiny, results, f"--junitxml={folder / 'out.xml'}")
    assert (results / "junit.xml").read_bytes() == (folder / "out.xml").read_bytes()
    return results


def merge(*args: object) -> int:
    return cli(["merge", *map(str, args)])


REPORTS = ("tables/*", "plots/*.png", "findings.md", "findings.json", "results.json", "junit.xml")


def reports(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for pattern in REPORTS for p in sorted(folder.glob(pattern))}


# -- (a) the split --------------------------------------------------------------------------
def test_lpt_balances_by_expected_time_and_breaks_ties_by_order() -> None:
    weights = [Fraction(w) for w in (5, 4, 3, 3, 2, 1)]
    shards, loads = shard.assign(weights, 2)
    assert shards == [0, 1, 1, 0, 1, 0] and loads == [9, 9]
    assert shard.assign([Fraction(1)] * 3, 3) == ([0, 1, 2], [1, 1, 1])
    assert shard.parse(" 2/3 ") == (2, 3)
    for bad in ("0/3", "4/3", "3", "a/b", "1/0"):
        with pytest.raises(ValueError):
            shard.parse(bad)


def collect(pytester, tiny, *extra: str) -> tuple[list[str], dict]:
    results = pytester.path / f"results-{len(list(pytester.path.glob('results-*')))}"
    result = pytester.runpytest("--collect-only", "-q", "--squeeze-dataset", f"synthetic:{tiny}", "--squeeze-repeats=1",
                                "--squeeze-results", str(results), "--squeeze-cache", str(pytester.path / "cache"),
                                "-p", "no:cacheprovider", *extra)
    assert result.ret == 0, result.stdout.str()
    ids = [line for line in result.stdout.lines if "::" in line]
    record = json.loads((results / shard.FILE).read_text()) if (results / shard.FILE).is_file() else {}
    return ids, record


def test_shards_partition_the_items_deterministically(pytester, monkeypatch, tiny) -> None:
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.syspath_prepend(str(project(pytester.path)))
    every, _ = collect(pytester, tiny)
    assert len(every) == CELL_ITEMS + 1
    shards = []
    for k in (1, 2, 3):
        ids, record = collect(pytester, tiny, f"--squeeze-shard={k}/3")
        assert ids == record["items"] and record["shard"] == k and record["of"] == 3 and record["host"]
        assert record["collected"] == every
        shards.append(ids)
    assert sorted(sum(shards, [])) == sorted(every)  # the union is every item, each exactly once
    assert all(shards) and len(set(sum(shards, []))) == len(every)
    assert "test_cells.py::test_plain" in shards[0]  # items that run no cell: shard 1
    # test_b runs 2 repeats (its marker): its whole item, every repeat, is the heaviest and goes first
    assert shards[0][0] == "test_cells.py::test_b[trivial-stereo-synthetic-no-deadline]"
    assert record["loads_s"] == [50.0, 50.0, 25.0]  # repeats x 500 frames (none given) / 20 Hz
    again, _ = collect(pytester, tiny, "--squeeze-shard=2/3")
    assert again == shards[1]
    # A/B: both sides of a cell run inside its item; twice the time each, so the same split
    ab, ab_record = collect(pytester, tiny, "--squeeze-shard=3/3", "--squeeze-variant=a", "--squeeze-variant=b")
    assert ab == shards[2] and ab_record["sides"] == 2 and ab_record["loads_s"] == [100.0, 100.0, 50.0]
    # -k first, then the split of what is selected
    only_a, rec = collect(pytester, tiny, "--squeeze-shard=1/2", "-k", "test_a")
    assert rec["collected"] == [i for i in every if "test_a" in i] and len(only_a) == 1
    for bad in ("0/3", "4/3", "two"):
        result = pytester.runpytest("--collect-only", f"--squeeze-shard={bad}", "-p", "no:cacheprovider")
        assert result.ret == pytest.ExitCode.USAGE_ERROR
        assert "--squeeze-shard" in result.stderr.str(), result.stderr.str()


# -- (b) split by cell, merged back -----------------------------------------------------------
def split(original: Path, into: Path, n: int = 3) -> tuple[list[Path], list[Path]]:
    """The folder as ``n`` folders by cell (its run folders with it, skips and the plain tests' JUnit in the
    first), and its JUnit as ``n`` files beside them: testcases and suite properties go with their cell."""
    pieces = [into / f"part{k}" for k in range(1, n + 1)]
    piece_of: dict[str, int] = {}
    for i, path in enumerate(sorted((original / "cells").glob("*.json"))):
        k = i % n
        cell = json.loads(path.read_text())
        piece_of[cell["labels"]["nodeid"]] = k
        (pieces[k] / "cells").mkdir(parents=True, exist_ok=True)
        shutil.copy(path, pieces[k] / "cells" / path.name)
        folders = {Path(r["artifacts"]["summary"]).parent.parent.name for r in cell["run_results"]}
        for name in folders:
            shutil.copytree(original / "runs" / name, pieces[k] / "runs" / name)
    shutil.copytree(original / "skips", pieces[0] / "skips")
    for piece in pieces:
        shutil.copy(original / "findings.json", piece / "findings.json")  # the host's context
    tree = ET.parse(original / "junit.xml")
    suite = tree.getroot().find("testsuite")
    files = []
    for k in range(n):
        mine = ET.Element("testsuite", dict(suite.attrib))
        props = ET.SubElement(mine, "properties")
        for p in suite.find("properties"):
            nodeid = p.get("name").split("|")[0] if "|" in p.get("name") else None
            if nodeid is None or piece_of.get(nodeid, 0) == k:
                props.append(p)
        for case in suite.findall("testcase"):
            nodeid = f"{case.get('classname').replace('.', '/')}.py::{case.get('name')}"
            if piece_of.get(nodeid, 0) == k:
                mine.append(case)
        root = ET.Element("testsuites", name="pytest tests")
        root.append(mine)
        files.append(into / f"part{k + 1}.xml")
        files[-1].write_text('<?xml version="1.0" encoding="utf-8"?>' + ET.tostring(root, encoding="unicode"))
    return pieces, files


def test_a_folder_split_by_cell_and_merged_back_gives_the_same_reports(original, tmp_path) -> None:
    merged = tmp_path / "merged"
    assert merge(original, "--into", merged, "--findings", "junit") == 0
    whole = reports(merged)
    # the tables, findings and plots are the session's own, byte for byte (the PNGs too: matplotlib's Agg
    # writes no date, and every point comes from the cells)
    for name, data in reports(original).items():
        if name not in ("junit.xml", "results.json"):  # these name the artifacts' folder, now the merged one
            assert whole[name] == data, name
    assert {n for n in whole if n.startswith("tables/")} == {n for n in reports(original) if n.startswith("tables/")}
    pieces, files = split(original, tmp_path / "split")
    shutil.rmtree(merged)
    assert merge(*pieces, "--into", merged, "--junit", *files, "--findings", "junit") == 0
    again = reports(merged)
    assert sorted(again) == sorted(whole)
    for name in whole:
        assert again[name] == whole[name], name
    junit = ET.parse(merged / "junit.xml").getroot().find("testsuite")
    assert int(junit.get("tests")) == CELL_ITEMS + 1 + 14 and int(junit.get("skipped")) == 1 + 14
    props = {p.get("name"): p.get("value") for p in junit.find("properties")}
    artifacts = [v for n, v in props.items() if n.endswith("|slam.artifacts")]
    assert len(artifacts) == 3 and all(v.startswith(str(merged / "runs")) for v in artifacts), artifacts


# -- (c) three shards on three hosts -----------------------------------------------------------
def test_three_shards_on_three_hosts_merge_into_one_report(tmp_path, tiny) -> None:
    folder = project(tmp_path / "project")
    shards, hosts = [], {}
    for k in (1, 2, 3):
        results = tmp_path / f"shard{k}"
        done = session(folder, tiny, results, f"--squeeze-shard={k}/3", f"--junitxml={tmp_path / f'{k}.xml'}",
                       "-o", "junit_family=xunit1", "--squeeze-save=main", f"--squeeze-baselines={tmp_path / 'bl'}",
                       "--squeeze-findings=junit",  # kept in shard.json: the merge judges them as JUnit testcases
                       host=f"board-{k}")
        assert f"shard {k}/3:" in done.stdout and "Paper findings" not in done.stdout  # judged at the merge
        assert not (results / "findings.md").exists()
        record = json.loads((results / shard.FILE).read_text())
        assert record["host"] == f"board-{k}" and record["save"] == "main" and record["findings_context"]
        assert record["findings"] == "junit"
        hosts.update({nodeid: f"board-{k}" for nodeid in record["items"]})
        assert suite_properties(tmp_path / f"{k}.xml")["slam.host"] == [f"board-{k}"]  # the testcases' label
        shards.append(results)
    assert len(hosts) == CELL_ITEMS + 1
    merged = tmp_path / "merged"
    assert merge(*shards, "--into", merged) == 0
    cells = [json.loads(p.read_text()) for p in sorted((merged / "cells").glob("*.json"))]
    assert len(cells) == 3 and len({c["uid"] for c in cells}) == 3  # every cell once (test_skips has none)
    for c in cells:  # each with its host and its run folders, copied into the merged folder
        assert c["labels"]["host"] == hosts[c["labels"]["nodeid"]]
        assert len(c["run_results"]) == c["labels"]["repeats"]
        for run in c["run_results"]:
            summary = Path(run["artifacts"]["summary"])
            assert merged in summary.parents and summary.is_file()
    b = next(c for c in cells if c["labels"]["experiment"] == "R")
    assert len(b["run_results"]) == 2 and len({Path(r["artifacts"]["summary"]).parent.parent for r in b["run_results"]}) == 1
    table = (merged / "tables" / f"test_cells-synthetic_{tiny.name}.md").read_text()
    for c in cells:
        if c["labels"]["experiment"] == "test_cells":
            assert f"trivial stereo @{c['labels']['host']}" in table, table
    # one JUnit file: every item's testcase once, the findings judged once on every cell
    suite = ET.parse(merged / "junit.xml").getroot().find("testsuite")
    cases = suite.findall("testcase")
    names = [f"{c.get('classname')}::{c.get('name')}" for c in cases]
    assert len(names) == len(set(names)) == CELL_ITEMS + 1 + 14
    assert sum(n.startswith("slamsqueeze.findings.") for n in names) == 14
    assert names[:CELL_ITEMS + 1] == [n.replace(".py::", "::") for n in json.loads(
        (shards[0] / shard.FILE).read_text())["collected"]]  # in the session's order
    assert suite.get("tests") == str(len(cases)) and suite.get("skipped") == str(1 + 14)
    facts = suite_properties(merged / "junit.xml")  # each host fact once, one value per host, in slam.host's order
    assert facts["slam.host"] == ["board-1,board-2,board-3"]
    assert len(facts["slam.host_cores"]) == 1 and len(facts["slam.host_cores"][0].split(",")) == 3
    for case in cases:
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        nodeid = f"{case.get('classname')}.py::{case.get('name')}"
        if "slam.host" in props:
            assert props["slam.host"] == hosts[nodeid]
            assert props["slam.artifacts"].startswith(str(merged / "runs"))
    assert (merged / "findings.md").is_file() and json.loads((merged / "findings.json").read_text())["findings"]
    saved = sorted(p.relative_to(merged / "baselines" / "main").parts[0] for p in (merged / "baselines").rglob("*.json"))
    assert saved == sorted(c["labels"]["host"] for c in cells)
    # a shard missing is said, not hidden
    partial = tmp_path / "partial"
    assert merge(shards[0], shards[1], "--into", partial, "--plots", "none") == 0
    assert any("3/3 not given" in w for w in json.loads((partial / "merge.json").read_text())["warnings"])


def suite_properties(xml: Path) -> dict[str, list[str]]:
    """The first testsuite's own properties (not its testcases'): name -> every value it is given."""
    props: dict[str, list[str]] = {}
    for p in next(ET.parse(xml).getroot().iter("testsuite")).findall("properties/property"):
        props.setdefault(p.get("name"), []).append(p.get("value"))
    return props


def test_merged_host_facts_are_one_per_name_with_a_value_per_host(tmp_path) -> None:
    from pytest_slamsqueeze.reporting.merge import merge_junit

    def shard_file(name: str, host: str, cores: str, extra: str = "") -> Path:
        path = tmp_path / f"{name}.xml"
        path.write_text(f'<testsuites><testsuite name="pytest" hostname="machine" timestamp="2026-01-0{name}T00:00:00">'
                        f'<properties><property name="slam.host" value="{host}"/>'
                        f'<property name="slam.host_cores" value="{cores}"/>{extra}</properties>'
                        f'<testcase classname="t" name="test_{name}" time="1"/></testsuite></testsuites>')
        return path

    one, two, three = shard_file("1", "b", "8"), shard_file("2", "a", "4"), shard_file("3", "b", "8")
    shard_file("4", "a", "4", '<property name="user" value="x"/>')
    merge_junit([one, three], tmp_path / "same.xml", [], [], {})  # one host: as it was
    assert suite_properties(tmp_path / "same.xml") == {"slam.host": ["b"], "slam.host_cores": ["8"]}
    merge_junit([one, two, three, tmp_path / "4.xml"], tmp_path / "two.xml", [], [], {})
    assert suite_properties(tmp_path / "two.xml") == {"slam.host": ["a,b"], "slam.host_cores": ["4,8"],
                                                      "user": ["x"]}


# -- (d) what merge refuses ----------------------------------------------------------------
def copy_with(original: Path, target: Path, change) -> Path:
    shutil.copytree(original, target)
    path = sorted((target / "cells").glob("test_cells--*.json"))[0]
    cell = json.loads(path.read_text())
    change(cell)
    path.write_text(json.dumps(cell, indent=2, sort_keys=True))
    return target


def test_merge_refuses_one_cell_id_with_two_identities_and_a_cell_measured_twice(original, tmp_path, capsys) -> None:
    uid = json.loads(sorted((original / "cells").glob("test_cells--*.json"))[0].read_text())["uid"]

    def settings(cell):
        cell["labels"]["fingerprint"]["subject"]["settings"] = "0123456789abcdef"

    other = copy_with(original, tmp_path / "other-settings", settings)
    assert merge(original, other, "--into", tmp_path / "m1", "--plots", "none") == 2
    err = capsys.readouterr().err
    assert f"cell {uid}" in err and str(original) in err and str(other) in err and "subject.settings" in err, err
    assert not (tmp_path / "m1").exists()

    def rerun(cell):
        cell["runs"] = ["another-run-1"]

    again = copy_with(original, tmp_path / "again", rerun)
    assert merge(original, again, "--into", tmp_path / "m2", "--plots", "none") == 2
    err = capsys.readouterr().err
    assert f"cell {uid} was measured twice on host 'alpha'" in err and "--allow-repeats" in err, err
    assert merge(original, again, "--into", tmp_path / "m3", "--plots", "none", "--allow-repeats") == 0
    assert json.loads((tmp_path / "m3" / "merge.json").read_text())["dropped"]
    # the very same folder copied: kept once; the same cells from another host: both, each named by host
    assert merge(original, copy_with(original, tmp_path / "copy", lambda c: None), "--into", tmp_path / "m4",
                 "--plots", "none") == 0
    assert len(list((tmp_path / "m4" / "cells").glob("*.json"))) == len(list((original / "cells").glob("*.json")))

    def elsewhere(cell):
        cell["labels"]["host"] = "beta"

    beta = copy_with(original, tmp_path / "beta", elsewhere)
    assert merge(original, beta, "--into", tmp_path / "m5", "--plots", "none") == 0
    assert {f"{uid}@alpha.json", f"{uid}@beta.json"} <= {p.name for p in (tmp_path / "m5" / "cells").iterdir()}
    assert merge(original, "--into", tmp_path / "m5", "--plots", "none") == 2  # not into a folder with results
    assert "not empty" in capsys.readouterr().err
