"""Telemetry without cgroups: the runner's process tree read through psutil."""

from __future__ import annotations

import subprocess
import sys
import time

import psutil
import pytest

from pytest_slamsqueeze.run.telemetry import ProcessTree, read_sample

# a parent that starts one spinning child and one sleeping child, then waits
TREE = ("import subprocess, sys\n"
        "kids = [subprocess.Popen([sys.executable, '-c', 'while True: pass']),\n"
        "        subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])]\n"
        "[k.wait() for k in kids]\n")


@pytest.fixture
def tree():
    p = subprocess.Popen([sys.executable, "-c", TREE])
    try:
        deadline = time.monotonic() + 10
        while len(psutil.Process(p.pid).children()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        yield p
    finally:
        for child in psutil.Process(p.pid).children(recursive=True):
            child.kill()
        p.kill()
        p.wait()


def test_a_sample_sees_the_children_and_walks_proc_once(tree, monkeypatch):
    pt = ProcessTree(tree.pid)
    walks = []
    real = psutil.Process.children
    monkeypatch.setattr(psutil.Process, "children", lambda self, **kw: walks.append(1) or real(self, **kw))
    first = read_sample(pt, 0.0)
    assert len(walks) == 1, f"{len(walks)} walks of /proc for one sample (CPU, memory and I/O reads)"
    time.sleep(0.5)
    second = read_sample(pt, 0.5)
    assert len(walks) == 2  # a later sample looks again: a child started meanwhile is counted
    assert second.cpu_s - first.cpu_s > 0.2, "the spinning grandchild's CPU time was not counted"
    assert second.mem_mb > 3 * 5  # three interpreters' resident memory
