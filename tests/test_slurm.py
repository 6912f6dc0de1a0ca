"""``slamsqueeze slurm submit|status`` against a real one-node Slurm cluster on 127.0.0.1.

The cluster is Debian's ``slurm-wlm`` with ``munge``, started by this module
in a folder of its own (its own munged, key, ports, state and logs:
``surface/slurm_cluster.private``) with the plugins that leave cgroups to the
plugin (proctrack/linuxproc, task/none), and stopped at the end with no
daemon left. The session it runs is test_shard_merge.py's: the trivial Python
system on a 12-frame synthetic sequence, as 3 shards on the one node, one at
a time (``--exclusive``), merged by the dependent job. Without Slurm the
cluster's tests skip, tagged ``slurm`` (tests/capability.py), so CI, which
installs it, fails them instead.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Iterator

import pytest

import capability
from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.surface import slurm, slurm_cluster
from test_shard_merge import CELL_ITEMS, QUIET, TESTS, project

SHARDS = 3
COMMANDS = ("slurmctld", "slurmd", "munged", "sbatch", "squeue", "scontrol", "sinfo")


def cli(*args: object, env: dict[str, str] | None = None, cwd: Path | None = None,
        timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest_slamsqueeze.cli", "slurm", *map(str, args)],
                          capture_output=True, text=True, env=env, cwd=cwd, timeout=timeout)


def daemons() -> set[tuple[int, str]]:
    """Every Slurm or munge process on the machine (pid, name), to see that the cluster left none behind."""
    found = set()
    for proc in Path("/proc").iterdir():
        try:
            name = (proc / "comm").read_text().strip()
        except OSError:
            continue
        if name in ("slurmctld", "slurmd", "slurmstepd", "slurmscriptd", "munged"):
            found.add((int(proc.name), name))
    return found


def slurm_groups() -> set[str]:
    """Cgroups Slurm made anywhere in the host's hierarchies (it must make none: they are not its to take)."""
    return {str(p) for p in Path("/sys/fs/cgroup").glob("*/*") if "slurm" in p.name.lower()}


def say(request: pytest.FixtureRequest, text: str) -> None:
    """Onto the terminal past pytest's capture: the cluster's timings and the submission's output are the record."""
    with request.config.pluginmanager.getplugin("capturemanager").global_and_fixture_disabled():
        print(text, flush=True)


@pytest.fixture(scope="module")
def cluster(request: pytest.FixtureRequest) -> Iterator[slurm_cluster.Layout]:
    missing = [c for c in COMMANDS if shutil.which(c) is None]
    if missing:
        capability.skip("slurm", f"{', '.join(missing)} not on PATH (apt-get install slurm-wlm munge)")
    if os.geteuid() != 0:
        capability.skip("slurm", "slurmd launches jobs as their owner and needs root")
    before, groups_before = daemons(), slurm_groups()
    folder = Path(tempfile.mkdtemp(prefix="slamsqueeze-slurm-", dir="/tmp"))  # munged: a folder all may enter
    folder.chmod(0o755)
    layout = slurm_cluster.private(folder)
    slurm_cluster.write_config(layout)
    try:
        started = slurm_cluster.start(layout)
        say(request, f"\nslurm cluster: node {layout.node} idle {started:.2f} s after the start of munged, slurmctld "
                     f"and slurmd (ports {layout.ctld_port}/{layout.node_port})")
        yield layout
    finally:
        stopped = slurm_cluster.stop(layout, cancel_jobs=True)
        say(request, f"\nslurm cluster: stopped in {stopped:.2f} s")
        left = daemons() - before
        shutil.rmtree(folder, ignore_errors=True)
        assert not left, f"daemons left running after the cluster stopped: {sorted(left)}"
        assert slurm_groups() == groups_before, "Slurm made cgroups of its own"


def env_for(layout: slurm_cluster.Layout, folder: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(TESTS), str(folder)]), **layout.env())
    for name in ("SLAMSQUEEZE_HOST", "PYTEST_ADDOPTS", "SLAMSQUEEZE_SHARD"):
        env.pop(name, None)
    return env


def test_a_session_as_slurm_shards_merges_into_one_report(cluster, tmp_path, request) -> None:
    folder = project(tmp_path / "project")
    seq = render(tmp_path / "seq", frames=12, width=96, height=64, seed=3)
    env = env_for(cluster, folder)
    t0 = time.monotonic()
    sub = cli("submit", "--shards", SHARDS, "--time", "10", "--", "test_cells.py", "-q",
              "-p", "no:cacheprovider", "--squeeze-dataset", f"synthetic:{seq}", "--squeeze-repeats", "1",
              "--squeeze-cache", folder / "cache", "-o", "junit_family=xunit1", *QUIET, env=env, cwd=folder)
    assert sub.returncode == 0, sub.stdout + sub.stderr
    (root,) = [p.parent for p in (folder / ".slamsqueeze").glob(f"slurm-*/{slurm.RECORD}")]  # the default root
    record = json.loads((root / slurm.RECORD).read_text())
    assert record["array_job"] and record["merge_job"] and record["shards"] == SHARDS
    assert f"--dependency=afterany:{record['array_job']}" in record["commands"][1]
    follow = cli("status", record["array_job"], "--wait", "--interval", "1", "--timeout", "600", env=env,
                 cwd=folder, timeout=660)  # the job id, found among the submissions under .slamsqueeze/
    wall = time.monotonic() - t0
    merge_log = (root / "logs" / "merge.out").read_text()
    say(request, f"\n$ slamsqueeze slurm submit ...\n{sub.stdout}\n$ slamsqueeze slurm status --wait\n"
                 f"{follow.stdout}\n$ cat {root}/logs/merge.out\n{merge_log}\nsubmit to merged: {wall:.1f} s")
    assert follow.returncode == 0, follow.stdout + follow.stderr + merge_log
    lines = follow.stdout.splitlines()
    assert lines[-1] == "state: completed"
    tasks = [line for line in lines if line.strip().startswith("shard ")]
    assert len(tasks) == SHARDS and all("COMPLETED" in t and f"node {cluster.node}" in t and "exit 0" in t
                                        for t in tasks), tasks
    assert any(line.strip().startswith("merge ") and "COMPLETED" in line for line in lines), lines
    # each task on its own folder, labelled with the node's Slurm name, and one task at a time (--exclusive)
    shards = sorted(p.name for p in root.glob("shard-*"))
    assert shards == [f"shard-{k}-of-{SHARDS}@{cluster.node}" for k in range(1, SHARDS + 1)]
    spans = sorted((r["started"], r["ended"]) for r in
                   (slurm._read_status(root / "status" / f"shard-{k}.txt") for k in range(1, SHARDS + 1)))
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:])), f"tasks overlapped on one node: {spans}"
    # the merged folder: every cell once, with its host; every item's testcase once
    merged = root / slurm.MERGED
    cells = [json.loads(p.read_text()) for p in sorted((merged / "cells").glob("*.json"))]
    assert len(cells) == 3 and len({c["uid"] for c in cells}) == 3, [c["uid"] for c in cells]
    assert {c["labels"]["host"] for c in cells} == {cluster.node}
    info = json.loads((merged / "merge.json").read_text())
    assert sorted(i["shard"] for i in info["inputs"]) == [f"{k}/{SHARDS}" for k in range(1, SHARDS + 1)]
    assert not info["warnings"], info["warnings"]
    suite = ET.parse(merged / "junit.xml").getroot().find("testsuite")
    names = [f"{c.get('classname')}::{c.get('name')}" for c in suite.findall("testcase")
             if not c.get("classname", "").startswith("slamsqueeze.findings")]
    assert len(names) == len(set(names)) == CELL_ITEMS + 1, names
    hosts = {p.get("value") for case in suite.findall("testcase") for p in case.iter("property")
             if p.get("name") == "slam.host"}  # each cell's label (the suite's own slam.host is the same label)
    assert hosts == {cluster.node}, hosts
    table = next((merged / "tables").glob("test_cells-*.md")).read_text()  # one host: rows without "@host"
    assert "trivial stereo" in table and "no deadline" in table and "deadline" in table, table
    # no answer from Slurm (here: no squeue on PATH; slurmctld forgetting the jobs after MinJobAge or a restart
    # takes the same path): the jobs' own records still tell the story
    later = cli("status", root, env=dict(env, PATH=str(tmp_path / "no-slurm-here")))
    assert later.returncode == 0 and "does not know these jobs" in later.stdout, later.stdout + later.stderr
    assert later.stdout.splitlines()[-1] == "state: completed"


def test_failed_shards_still_get_their_merge_job_and_status_says_what_failed(cluster, tmp_path) -> None:
    root = tmp_path / "root"
    env = env_for(cluster, tmp_path)
    sub = cli("submit", "--shards", 2, "--root", root, "--python", shutil.which("false"), "--", "x.py", env=env,
              cwd=tmp_path)  # every task exits 1 and leaves no results folder
    assert sub.returncode == 0, sub.stdout + sub.stderr
    follow = cli("status", root, "--wait", "--interval", "1", "--timeout", "120", env=env, timeout=180)
    assert follow.returncode == 1, follow.stdout + follow.stderr
    lines = follow.stdout.splitlines()
    assert lines[-1] == "state: failed"
    assert sum("FAILED" in line and "exit 1" in line for line in lines if line.strip().startswith("shard ")) == 2
    # afterany: the merge ran although every shard failed, and said there was nothing to merge
    assert any(line.strip().startswith("merge ") and "exit 2" in line for line in lines), lines
    assert "no shard left a results folder" in (root / "logs" / "merge.out").read_text()


def test_a_submission_sbatch_refuses_says_why(cluster, tmp_path) -> None:
    done = cli("submit", "--root", tmp_path / "root", "--partition", "no-such-partition", "--", "x.py",
               env=env_for(cluster, tmp_path), cwd=tmp_path)
    assert done.returncode == 2
    assert "sbatch refused the array job of shards" in done.stderr and "partition" in done.stderr.lower(), done.stderr
    assert (tmp_path / "root" / slurm.SHARDS_SCRIPT).is_file()  # the scripts stay, to read or fix


# -- without a cluster ------------------------------------------------------------------------
def test_submit_writes_scripts_a_person_can_read(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    root = tmp_path / "root"
    sub = slurm.submit(["suites/e1_cpu.py", "-k", "cpu1 or cpu0.5"], 3, root, partition="gpu", time_limit="30",
                       sbatch_args=["--account=lab", "--qos short"], python="/opt/venv/bin/python", dry_run=True)
    shards, merge = (p.read_text() for p in sub.scripts)
    for line in ("#SBATCH --array=1-3", "#SBATCH --exclusive", "#SBATCH --partition=gpu", "#SBATCH --time=30",
                 "#SBATCH --account=lab", "#SBATCH --qos short", f"#SBATCH --chdir={tmp_path}",
                 f"#SBATCH --output={root}/logs/shard-%a.out"):
        assert line in shards.splitlines(), line
    assert "/opt/venv/bin/python -m pytest suites/e1_cpu.py -k 'cpu1 or cpu0.5' --squeeze-shard=\"$k/$n\"" in shards
    assert "#SBATCH --exclusive" not in merge and "#SBATCH --partition=gpu" in merge
    assert "pytest_slamsqueeze.cli merge" in merge and "#SBATCH --array" not in merge
    for script in sub.scripts:
        assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
    assert json.loads((root / slurm.RECORD).read_text())["array_job"] is None
    with pytest.raises(slurm.SlurmError, match="already holds a submission"):
        slurm.submit([], 3, root, dry_run=True)
    for bad in (["--squeeze-shard=1/2"], ["--squeeze-results", "x"], ["--junitxml=a.xml"]):
        with pytest.raises(slurm.SlurmError, match="set per task"):
            slurm.submit(bad, 2, tmp_path / "other", dry_run=True)


def test_without_sbatch_submit_says_so_and_keeps_the_scripts(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert slurm.slurm_main(["submit", "--root", str(tmp_path / "root"), "--", "x.py"]) == 2
    err = capsys.readouterr().err
    assert "sbatch is not on PATH" in err and "nothing was submitted" in err, err
    assert (tmp_path / "root" / slurm.MERGE_SCRIPT).is_file()
    assert slurm.slurm_main(["status", str(tmp_path / "root")]) == 2
    assert "not submitted" in capsys.readouterr().out


def test_the_cluster_config_leaves_cgroups_alone_and_a_machines_own_config_untouched(tmp_path) -> None:
    layout = slurm_cluster.Layout(conf_dir=tmp_path / "etc", state_dir=tmp_path / "state", spool_dir=tmp_path / "spool",
                                  log_dir=tmp_path / "log", run_dir=tmp_path / "run", node="n1", ctld_port=7001,
                                  node_port=7002, slurm_user="root", munge_dir=None)
    assert slurm_cluster.write_config(layout)
    conf = layout.conf.read_text().splitlines()
    for line in ("ProctrackType=proctrack/linuxproc", "TaskPlugin=task/none", "JobAcctGatherType=jobacct_gather/none",
                 "SelectType=select/linear", "SlurmctldPort=7001", "SlurmdPort=7002"):
        assert line in conf, line
    assert not any(line.startswith("AuthInfo=") for line in conf)  # the machine's munged: its default socket
    cgroup = (layout.conf_dir / "cgroup.conf").read_text().splitlines()
    assert "CgroupPlugin=cgroup/v1" in cgroup and "CgroupAutomount=no" in cgroup
    assert slurm_cluster.write_config(layout)  # ours: written again, the same
    theirs = "ClusterName=lab\nSlurmctldHost=head\n"
    layout.conf.write_text(theirs)
    assert not slurm_cluster.write_config(layout)
    assert layout.conf.read_text() == theirs
