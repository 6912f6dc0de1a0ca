"""End to end: E1 and E6 on a short stretch of the embedded synthetic sequence produce the findings report."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import capability

pytest_plugins = ["pytester"]
SUITES = Path(__file__).resolve().parents[1] / "suites"


def test_e1_and_e6_on_a_short_sequence_decide_their_findings(pytester, tmp_path):
    capability.importorskip("orbslam3", "pyorbslam3", "ORB-SLAM3 (pyorbslam3) is not installed")
    if os.geteuid() != 0:
        capability.skip("cgroups", "CPU caps need cgroups, which need root")
    out_xml, results = tmp_path / "out.xml", tmp_path / "res"
    result = pytester.runpytest_subprocess(
        str(SUITES / "e1_cpu.py"), str(SUITES / "e6_recovery.py"), "-k", "deadline or cpu0.5 or e6", "--squeeze-sensors", "stereo",
        "--squeeze-frames", "80", "--squeeze-repeats", "1", f"--junitxml={out_xml}", f"--squeeze-results={results}",
        "--squeeze-findings=junit", "-p", "no:cacheprovider", timeout=2400)  # 4 runs; a busy 2-core host queues them on run.lock
    result.stdout.fnmatch_lines(["*slamsqueeze findings*", "Paper findings: *"])
    data = json.loads((results / "findings.json").read_text())
    verdicts = {f["id"]: f for f in data["findings"]}
    assert len(verdicts) == 14
    for fid in ("E1.1", "E1.3", "E1.4", "E6.1"):  # the cells of this session can decide these, or say why not
        f = verdicts[fid]
        assert f["verdict"] != "not decidable here" or f["reason"], f
        assert f["measured"], f  # the numbers behind the verdict
    for fid in ("E1.3", "E6.1"):  # 0.5 cores binds on any host, yet one run a side decides nothing
        assert verdicts[fid]["verdict"] == "not decidable here" and "needs 3 repeats" in verdicts[fid]["reason"], \
            verdicts[fid]
    assert any("saved poses from the clean phase" in m for m in verdicts["E6.1"]["measured"])
    for fid in ("E3.1", "E3.2", "E4.2"):
        assert verdicts[fid]["verdict"] == "not decidable here"
    import xml.etree.ElementTree as ET

    cases = [c for c in ET.parse(out_xml).iter("testcase") if c.get("classname", "").startswith("slamsqueeze.findings")]
    assert len(cases) == 14
    skipped = {c.get("name") for c in cases if c.find("skipped") is not None}
    assert {"finding_E3_1", "finding_E3_2", "finding_E4_2"} <= skipped
    assert (results / "findings.md").read_text().startswith("# Paper findings")
