"""One short capped cell on whatever cgroups this host has (v1 here, v2 in tests/vm/cgroup2_vm.py's guest).

The fault-free ``FaultSystem`` (no SLAM build needed) works 100 ms of CPU per
frame, so it wants a whole core; the cell caps it at 0.5 cores and 256 MB.
While it runs, the run's group is read back (the kernel files and the caps'
``read_back``); the figures go into the JUnit XML as properties, so the VM
script can report them beside the host's.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pytest_slamsqueeze.constraints import caps  # noqa: E402
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, spec_for  # noqa: E402

CPU, MEMORY_MB = 0.5, 256
FILES = {1: [("cpu", "cpu.cfs_quota_us"), ("cpu", "cpu.cfs_period_us"), ("memory", "memory.limit_in_bytes")],
         2: [("cpu", "cpu.max"), ("memory", "memory.max"), ("memory", "memory.swap.max")]}


def test_capped_cell_reads_back_and_holds(session, tmp_path, record_property):
    tum = fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)
    seen: dict[str, object] = {}
    stop = threading.Event()

    def watch() -> None:  # the group exists only while the run does
        while not stop.is_set() and "cpu_read_back" not in seen:
            for g in list(session.groups.values()):
                if g.name.startswith("r-") and not g.removed:
                    try:
                        cpu = caps.CpuCap().read_back(g)
                        if cpu is None:
                            continue
                        seen["cpu_read_back"] = cpu
                        seen["memory_read_back_mb"] = caps.MemoryCap().read_back(g)
                        seen["group_dir"] = g.dir("cpu")
                        for ctl, name in FILES[g.version]:
                            seen[name] = g.read(ctl, name).strip()
                    except Exception as e:  # noqa: BLE001 - gone between the listing and the read
                        seen["error"] = repr(e)
            time.sleep(0.02)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    t0 = time.monotonic()
    try:
        r = execute(session, spec_for(tmp_path / "cell", tum, caps={"cpu": CPU, "memory_mb": MEMORY_MB},
                                      work_ms=100, timeout=600.0), tum)
    finally:
        stop.set()
        t.join(5)
    wall = time.monotonic() - t0
    slam = r.telemetry.get("slam", {})
    figures = {"cgroup_version": session.backend.version, "base": sorted(set(session.backend.bases.values())),
               "outcome": r.outcome, "valid": r.valid, "cell_wall_s": round(wall, 2),
               "cpu_mean_cores": slam.get("cpu_mean_cores"), "mem_peak_mb": slam.get("mem_peak_mb"),
               "load_average": os.getloadavg()[0], **seen}
    for k, v in figures.items():
        record_property(k, v)
    print("\nVM-CELL " + " ".join(f"{k}={v}" for k, v in figures.items()))
    assert r.outcome == "succeeded" and r.valid, (r.failure, r.invalid_reason)
    assert seen.get("cpu_read_back") == CPU and seen.get("memory_read_back_mb") == MEMORY_MB, seen
    if session.backend.version == 2:
        assert seen["cpu.max"] == "50000 100000" and seen["memory.max"] == str(MEMORY_MB << 20), seen
    assert slam["cpu_mean_cores"] <= CPU * 1.1, slam
