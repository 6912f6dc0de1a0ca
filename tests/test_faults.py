"""Fault injection: every fault ends in a failed or invalid run with the right reason, the files so far kept.

A tiny system made for faults (``crashing_system.FaultSystem``: ground truth as
its poses, a fault on request) runs through the real orchestrator, runner,
cgroups and telemetry on a small fake TUM folder, so these need no SLAM build
and take a second or two each. The ``session`` fixture checks after each test
that no process is left in any group: the next test starts clean. The system's
own faults (a segfault, an abort, a hang, a hang with a child, an exception,
an OOM kill, a corrupt image, a full disk) are rows of ``test_fault_table``,
which runs each through the Python and the C++ runner, on the host and in a
container, with these helpers.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import psutil
import pytest

import capability
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

sys.path.insert(0, str(Path(__file__).parent))
from crashing_system import FaultSystem  # noqa: E402
from fakes import fake_tum  # noqa: E402

pytest_plugins = ["pytester"]
FRAMES = 30
TESTS = str(Path(__file__).parent)


@pytest.fixture
def tum(tmp_path):
    return fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)


def spec_for(out: Path, tum: Path, *, fault=None, at=10, caps=None, timeout=60.0, deadline=False, workloads=(),
             runner=(), **options) -> RunSpec:
    """FaultSystem's run of ``tum``; with ``runner``, its C++ twin's (native/examples/fault_system.cpp)."""
    opts = dict(options, fault=fault, at=at)
    opts.update(FaultSystem().prepare(open_dataset("tum", tum), [], "rgbd", out.parent / "cache"))
    return RunSpec(
        run_id=out.name, system=SystemSpec("faults", "rgbd", adapter="" if runner else "crashing_system:FaultSystem",
                                           options=opts, runner=list(runner)),
        dataset=DatasetSpec("tum", str(tum), count=FRAMES), deadline=DeadlineSpec(enabled=deadline, rate_hz=30.0),
        out_dir=str(out), phases=[Phase(caps=caps or {}, workloads=list(workloads))], timeout_s=timeout,
        env={"PYTHONPATH": TESTS},
    )


def execute(session, spec, tum, **orch):
    seq = open_dataset("tum", tum)
    return Orchestrator(session, **orch).execute(spec, RunContext(seq, seq.select(0, FRAMES)))


def runners_of(out: Path) -> list[psutil.Process]:
    found = []
    for p in psutil.process_iter(["cmdline", "cwd"]):
        try:
            if str(out) in " ".join(p.info["cmdline"] or []) or str(out) == p.info["cwd"]:
                found.append(p)
        except psutil.Error:
            continue
    return found


def kept(out: Path, live_poses: int) -> None:
    """Every artifact produced so far is there, and the poses streamed before the fault survived it."""
    for name in ("spec.json", "events.csv", "poses_live.txt", "telemetry.csv", "summary.json", "runner.log"):
        assert (out / name).is_file(), f"{name} missing"
    assert len((out / "poses_live.txt").read_text().splitlines()) == live_poses
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "failed" or summary["valid"] is False
    assert not runners_of(out), "a runner or its child outlived the run"


def test_clean_run_succeeds_with_every_file(session, tum, tmp_path):
    r = execute(session, spec_for(tmp_path / "ok", tum), tum)
    assert r.outcome == "succeeded", r.failure
    assert r.poses == FRAMES and r.valid
    assert r.ate_m == pytest.approx(0, abs=1e-6), r.metric_note
    assert "host" in r.telemetry and r.telemetry["host"]["window_s"] > 0


def test_sigkill_of_the_runner_is_not_called_oom(session, tum, tmp_path):
    """Before: any SIGKILL under a memory cap read as "out of memory" although the kernel counted none."""
    r = execute(session, spec_for(tmp_path / "kill", tum, fault="sigkill", caps={"memory_mb": 500}), tum)
    assert r.failure == ("killed by SIGKILL after 11 delivered frames (not an OOM kill: the kernel counted none "
                         "under the 500 MB cap)")
    kept(tmp_path / "kill", 10)


def test_truncated_dataset_index_names_file_and_line(tum):
    from pytest_slamsqueeze.datasets.base import DatasetError

    text = (tum / "rgb.txt").read_text()
    (tum / "rgb.txt").write_text(text[: text.rindex("\n", 0, len(text) - 1) + 5])  # the last line cut to "100."
    with pytest.raises(DatasetError) as err:
        open_dataset("tum", tum).frames
    assert "rgb.txt" in str(err.value) and f":{FRAMES + 2}" in str(err.value), err.value


def test_missing_ground_truth_keeps_frame_loss_and_poses(session, tum, tmp_path):
    (tum / "groundtruth.txt").unlink()
    r = execute(session, spec_for(tmp_path / "nogt", tum), tum)
    assert r.outcome == "succeeded" and r.poses == FRAMES and r.ate_m is None
    assert r.metric_note.startswith("no ground truth"), r.metric_note


def test_workload_death_invalidates_the_run_naming_it(session, tum, tmp_path):
    """Before: a workload that exited mid-run went unnoticed; the cell claimed it ran under it."""
    if shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "stress-ng is not installed")
    out = tmp_path / "wl"

    def kill_stress_ng_once_tracking() -> None:  # as the OOM killer or a crash would, mid-run
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if (out / "events.csv").is_file() and "deliver," in (out / "events.csv").read_text():
                for p in runners_of(out):
                    if p.name().startswith("stress-ng"):
                        p.kill()
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_stress_ng_once_tracking)
    killer.start()
    w = {"kind": "stress-cpu", "workers": 1}
    r = execute(session, spec_for(out, tum, work_ms=150, workloads=[w]), tum)
    killer.join()
    assert not r.valid and r.outcome == "failed"
    assert r.invalid_reason.startswith("workload exited early: stress-cpu-1 (signal SIGKILL"), r.invalid_reason
    kept(tmp_path / "wl", len((tmp_path / "wl" / "poses_live.txt").read_text().splitlines()))


def test_torch_fallback_that_did_not_apply_voids_the_run(session, tum, tmp_path):
    """Before: the fallback's own report said applied: False, and the run still counted as capped."""
    from pytest_slamsqueeze.constraints.gpu import torch_fallback_env

    caps = {"gpu_memory_mb": 512}
    spec = spec_for(tmp_path / "gpu", tum, caps=caps)
    seq = open_dataset("tum", tum)
    ctx = RunContext(seq, seq.select(0, FRAMES), gpu_env_for=lambda out: torch_fallback_env(caps, 8192, out))
    r = Orchestrator(session).execute(spec, ctx)
    assert not r.valid and r.outcome == "failed"
    assert r.invalid_reason.startswith("cap did not take: GPU memory cap (torch fallback) not applied: "), r.invalid_reason
    assert r.telemetry["gpu_cap"]["applied"] is False


def test_a_taken_results_folder_is_never_shared(session, tum, tmp_path):
    """Before: a second runner in the same folder appended to the first's events.csv."""
    first = execute(session, spec_for(tmp_path / "same", tum), tum)
    second = execute(session, spec_for(tmp_path / "same", tum), tum)
    assert first.outcome == "succeeded" and not second.valid
    assert "already belongs to another run" in second.invalid_reason
    events = (tmp_path / "same" / "events.csv").read_text().splitlines()
    assert sum(1 for e in events if e.startswith("deliver,")) == FRAMES


def test_cleanup_error_is_reported_and_summary_still_written(session, tum, tmp_path, monkeypatch):
    """Before: an exception from remove() in the finally replaced the result and skipped summary.json."""
    from pytest_slamsqueeze.constraints.cgroups import CgroupError

    real = session.group

    def group(name):
        g = real(name)
        original = g.remove
        calls = []

        def remove(*a, **k):
            calls.append(1)
            if len(calls) == 1:
                raise CgroupError(f"cgroup {name} could not be removed (injected)")
            original(*a, **k)  # the session's own close removes it

        g.remove = remove
        return g

    monkeypatch.setattr(session, "group", group)
    r = execute(session, spec_for(tmp_path / "rm", tum), tum)
    assert r.outcome == "succeeded", r.failure
    assert any("could not be removed (injected)" in w for w in r.warnings), r.warnings
    assert json.loads((tmp_path / "rm" / "summary.json").read_text())["warnings"] == r.warnings


HARNESS = """
import sys, time
sys.path.insert(0, {tests!r})
from test_faults import execute, spec_for
from pathlib import Path
from pytest_slamsqueeze.constraints import cgroups as cg
s = cg.Session()
execute(s, spec_for(Path({out!r}), Path({tum!r}), fault="spawn-and-hang", at=5, timeout=300), Path({tum!r}))
"""


def test_kill_9_of_the_harness_ends_runner_and_children_within_a_second(backend, tum, tmp_path):
    """Before: after kill -9 of pytest the runner ran on as an orphan until its sequence ended."""
    out = tmp_path / "orphan"
    harness = subprocess.Popen([sys.executable, "-c", HARNESS.format(tests=TESTS, out=str(out), tum=str(tum))])
    deadline = time.monotonic() + 60
    while len(runners_of(out)) < 2:  # the runner and the child it spawned, both hung
        assert harness.poll() is None and time.monotonic() < deadline, "the run never got to its fault"
        time.sleep(0.05)
    procs = runners_of(out)
    harness.kill()
    harness.wait()
    killed_at = time.monotonic()
    gone, alive = psutil.wait_procs(procs, timeout=1.0)
    alive = [p for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]  # a zombie has ended
    assert not alive, f"still running {time.monotonic() - killed_at:.2f} s after kill -9: {alive}"
    from pytest_slamsqueeze.constraints import cgroups as cg

    messages = cg.remove_stale(backend)  # what the next session does first
    assert any(f"removed stale session s{harness.pid}-" in m for m in messages), messages


def test_xdist_worker_crash_fails_that_test_only(pytester, tum, monkeypatch):
    capability.importorskip("xdist", "xdist", "pytest-xdist is not installed")
    monkeypatch.setenv("PYTHONPATH", TESTS)
    pytester.makepyfile(test_crash=textwrap.dedent("""
        import os, sys
        import pytest

        @pytest.mark.slam(system="crashing_system:FaultSystem")
        @pytest.mark.squeeze(repeats=1, deadline=False)
        def test_crash(slam_run):
            os._exit(9)  # the worker dies

        @pytest.mark.slam(system="crashing_system:FaultSystem")
        @pytest.mark.squeeze(repeats=1, deadline=False)
        def test_fine(slam_run):
            assert slam_run.outcome == "succeeded"
    """))
    result = pytester.runpytest_subprocess("-n", "2", f"--squeeze-dataset=tum:{tum}", "-p", "no:cacheprovider",
                                           timeout=300)
    result.assert_outcomes(passed=1, failed=1)
    assert "crashed" in result.stdout.str()
