"""Nothing is left behind: not after Ctrl-C, not after kill -9 of pytest (the next session cleans up)."""

from __future__ import annotations

import glob
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import psutil
import pytest

import capability
from pytest_slamsqueeze.constraints import cgroups

capability.importorskip("orbslam3", "pyorbslam3")

TEST_FILE = """
import pytest

@pytest.mark.slam(system="orbslam3")
@pytest.mark.squeeze(cpu=0.5, workload={"kind": "stress-cpu", "workers": 1}, repeats=1)
def test_long(slam_run):
    pass
"""


def session_dirs(pid: int) -> list[str]:
    """Every cgroup dir of the session owned by ``pid``, in every hierarchy."""
    return [d for d in glob.glob(f"/sys/fs/cgroup/**/slamsqueeze/s{pid}-*", recursive=True) if os.path.isdir(d)]


def runners(results: Path) -> list[psutil.Process]:
    """The session's runner and workload processes (stress-ng runs in the run folder)."""
    found = []
    for p in psutil.process_iter(["cmdline", "cwd"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if ("pytest_slamsqueeze.run.runner" in cmd and str(results) in cmd) or (
                "stress-ng" in cmd and str(results) in (p.info["cwd"] or "")):
            found.append(p)
    return found


def start_session(tmp_path: Path, data) -> tuple[subprocess.Popen, Path]:
    try:
        cgroups.detect()
    except cgroups.CgroupUnavailable as exc:
        capability.skip("cgroups", f"cgroups unavailable: {exc}")
    (tmp_path / "test_long.py").write_text(textwrap.dedent(TEST_FILE))
    results = tmp_path / "results"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pytest", str(tmp_path / "test_long.py"), f"--squeeze-dataset={data.arg}", "--squeeze-rate=5",  # slow camera: the run outlasts the test
         f"--squeeze-results={results}", "-p", "no:cacheprovider", "-q"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        # a background job of a non-interactive shell (nohup, CI wrappers) inherits SIGINT ignored, and Python
        # then keeps ignoring it: give the session Ctrl-C as a terminal would
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 300  # a busy host: vocabulary training and start-up take a while
    while not any(results.glob("runs/*/r1/events.csv")):  # the runner is up and tracking
        assert proc.poll() is None, proc.stdout.read()
        assert time.monotonic() < deadline, "the run never started"
        time.sleep(0.1)
    deadline = time.monotonic() + 30
    while len(runners(results)) < 2:  # the runner and stress-ng (parent and worker)
        assert time.monotonic() < deadline, f"runner and workload not both found: {runners(results)}"
        time.sleep(0.1)
    assert session_dirs(proc.pid), "no cgroup of the session found"
    return proc, results


def test_ctrl_c_stops_the_runner_and_removes_every_cgroup(tmp_path, e2e_data):
    proc, results = start_session(tmp_path, e2e_data)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0, out
    assert not runners(results), "a runner survived Ctrl-C"
    assert not session_dirs(proc.pid), f"cgroups survived Ctrl-C: {session_dirs(proc.pid)}"
    assert "KeyboardInterrupt" in out or "Interrupted" in out


def test_after_kill_9_the_next_session_removes_the_leftovers_and_says_so(tmp_path, e2e_data):
    proc, results = start_session(tmp_path, e2e_data)
    procs = runners(results)
    proc.kill()
    proc.wait(timeout=10)
    # armed with PR_SET_PDEATHSIG, the runner and the workload end by themselves within a second
    _, alive = psutil.wait_procs(procs, timeout=1.0)
    alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"still running a second after kill -9 of pytest: {alive}"
    assert session_dirs(proc.pid), "the groups stay until the next session reaps them"
    follow = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", str(tmp_path / "none")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )
    assert f"removed stale session s{proc.pid}-" in follow.stdout, follow.stdout
    assert not runners(results), "the stale runner was not killed"
    assert not session_dirs(proc.pid), "the stale cgroups were not removed"
