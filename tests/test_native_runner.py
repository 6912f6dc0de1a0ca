"""The C++ runner contract (native/slamsqueeze_runner.hpp) against the Python runner.

The same spec runs through ``python -m pytest_slamsqueeze.run.runner`` with a
trivial Python system and through the C++ runner with its C++ twin
(tests/trivial_system.py, native/examples/trivial_system.cpp): deliveries,
drops, poses, IMU chunks, files, exit codes and SIGTERM handling must be the
same, so nothing downstream can tell which runner ran. The busy time per frame
is longer than the camera period (heavy drops) and each request is held half a
period off the arrival grid, so the drop set is fixed by the rules, not by
scheduling noise, and is also checked against the iterator's virtual-clock
simulation.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

import capability
import recordings
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, RunSpec, SystemSpec
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run.deadline import DeadlineIterator, VirtualClock
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext
from pytest_slamsqueeze.run.runtime import LocalRuntime

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
import trivial_system  # noqa: E402

RATE = 5.0  # a period of 200 ms: requests sit 100 ms off the arrival grid, which load on 2 cores does not shift
BUSY = 0.34


def _why_not_buildable() -> str | None:
    if shutil.which(os.environ.get("CXX", "g++")) is None:
        return "no C++ compiler (g++) to build the C++ runner"
    if shutil.which("make") is None:
        return "no make to build the C++ runner"
    if not Path("/usr/include/nlohmann/json.hpp").is_file():
        return "nlohmann/json headers missing (apt-get install nlohmann-json3-dev)"
    return None


def build_native(target: str) -> None:
    """``make -C native TARGET`` (native/Makefile), or a skip saying what building it lacks."""
    reason = _why_not_buildable()
    if reason:
        capability.skip("cxx", reason)
    proc = subprocess.run(["make", "-C", str(trivial_system.NATIVE), f"-j{os.cpu_count() or 1}", target],
                          capture_output=True, text=True)  # runners, two programs: 27 s in parallel, 60 s one by one
    assert proc.returncode == 0, proc.stdout + proc.stderr


def build_trivial() -> Path:
    """The C++ trivial system (``make -C native runners``), or a skip saying what building it lacks."""
    build_native("runners")
    return trivial_system.BINARY


@pytest.fixture(scope="module")
def binary() -> Path:
    return build_trivial()


def test_cpp_self_test_of_the_contract(binary):
    """native/test_runner.cpp: IMU chunk bounds, stereo pairing, association, formats, spec parsing."""
    proc = subprocess.run([str(binary.parent / "test_runner")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "all checks passed" in proc.stdout, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from pytest_slamsqueeze.datasets.synthetic import render

    root = render(tmp_path_factory.mktemp("synth") / "seq", frames=24, width=64, height=48, rate_hz=RATE, seed=3)
    return open_dataset("synthetic", root)


def _spec(tmp_path: Path, seq, which: str, *, name: str, deadline: bool = True, first: int = 0,
          count: int | None = None, warmup: int = 0, sensor: str = "stereo-inertial", preload: bool = False,
          **options) -> RunSpec:
    options.setdefault("first_stamp", seq.frames[0].stamp)
    native = which == "cpp"
    return RunSpec(
        run_id=f"{name}-{which}",
        system=SystemSpec("trivial", sensor, adapter="" if native else "trivial_system:TrivialPython",
                          options=options, runner=trivial_system.TrivialNative.runner(tmp_path) if native else []),
        dataset=DatasetSpec(seq.kind, str(seq.root), first=first, count=count, preload=preload),
        deadline=DeadlineSpec(enabled=deadline, rate_hz=RATE, capacity=2, policy="drop_oldest", warmup=warmup),
        out_dir=str(tmp_path / f"{name}-{which}"), timeout_s=120.0,
        env={"PYTHONPATH": str(TESTS)},
    )


def _both(tmp_path, seq, **kw):
    results = {}
    for which in ("py", "cpp"):
        spec = _spec(tmp_path, seq, which, **kw)
        frames = seq.select(spec.dataset.first, spec.dataset.count)
        results[which] = (Orchestrator(None).execute(spec, RunContext(seq, frames)), Path(spec.out_dir))
    return results


def _events(out: Path) -> list[dict[str, str]]:
    with open(out / "events.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _simulated_drops(n: int) -> list[int]:
    """The trivial system on a virtual clock: busy BUSY, then to half a period off the grid."""
    clock = VirtualClock(100.0)
    it = DeadlineIterator(n, RATE, 2, "drop_oldest", 0, clock=clock, sleep=clock.sleep, sleep_until=clock.sleep_until)
    t0 = None
    while it.next() is not None:
        t0 = clock.now if t0 is None else t0
        until = clock.now + BUSY
        clock.now = t0 + (math.ceil((until - t0) * RATE - 0.5) + 0.5) / RATE
    return [i for i, _, _ in it.dropped]


def test_same_spec_gives_the_same_drops_poses_and_files_in_both_runners(binary, synth, tmp_path):
    # preloaded: the Python runner's first image read (and cv2 import) must not delay frame 0
    runs = _both(tmp_path, synth, name="drops", busy_s=BUSY, phase_hz=RATE, preload=True)
    (py, py_out), (cpp, cpp_out) = runs["py"], runs["cpp"]
    for r in (py, cpp):
        assert r.exit_code == 0 and r.outcome == "succeeded", r.failure
    expected = _simulated_drops(len(synth.frames))
    assert expected, "the busy time must be long enough to drop frames"
    drops = {w: [int(e["index"]) for e in _events(out) if e["event"] == "drop"] for w, (_, out) in runs.items()}
    assert drops["py"] == drops["cpp"] == expected
    assert py.delivered == cpp.delivered and py.dropped == cpp.dropped and py.poses == cpp.poses == py.delivered
    assert py.frame_loss_pct == cpp.frame_loss_pct > 0
    # the same files, the same columns, the same rows up to the clock's readings
    for name in ("events.csv", "poses_live.txt", "trajectory.txt", "status.json", "droplog.csv", "summary.json"):
        assert (py_out / name).is_file() and (cpp_out / name).is_file(), name
    assert (py_out / "events.csv").read_text().splitlines()[0] == (cpp_out / "events.csv").read_text().splitlines()[0]
    ev_py, ev_cpp = _events(py_out), _events(cpp_out)
    shape = lambda e: (e["event"], e["index"], e["stamp"], e["arrival_s"] == "", e["time_s"] == "", e["state"],
                       e["pose_valid"])  # noqa: E731
    assert [shape(e) for e in ev_py] == [shape(e) for e in ev_cpp]
    assert all(len(e["time_s"].split(".")[-1]) == 6 for e in ev_cpp if e["time_s"])
    assert (py_out / "poses_live.txt").read_text() == (cpp_out / "poses_live.txt").read_text()
    assert (py_out / "trajectory.txt").read_text() == (cpp_out / "trajectory.txt").read_text()
    status_py, status_cpp = (json.loads((o / "status.json").read_text()) for o in (py_out, cpp_out))
    assert list(status_py) == list(status_cpp) == ["run_id", "pid", "failure", "info"]
    assert status_py["info"] == status_cpp["info"] and status_py["info"]["imu_samples"] > 0
    assert status_py["failure"] is status_cpp["failure"] is None
    # the times are on the orchestrator's clock: the camera started after "ready", within the run
    ready = float(next(e["time_s"] for e in ev_cpp if e["event"] == "ready"))
    first = float(next(e["time_s"] for e in ev_cpp if e["event"] == "deliver"))
    assert ready <= first <= ready + 1.0 and abs(first - time.monotonic()) < 120


def test_no_deadline_warmup_and_a_selection_match(binary, synth, tmp_path):
    """Every frame on request without a deadline; warm-up frames have no arrival; first/count select alike."""
    for deadline, warmup in ((False, 0), (True, 3)):
        runs = _both(tmp_path, synth, name=f"sel-{deadline}", deadline=deadline, warmup=warmup, first=5, count=12)
        events = {w: _events(out) for w, (_, out) in runs.items()}
        for w, ev in events.items():
            delivered = [e for e in ev if e["event"] == "deliver"]
            assert [int(e["index"]) for e in delivered] == list(range(12)), w
            assert delivered[0]["stamp"] == f"{synth.frames[5].stamp:.9f}"
            no_arrival = [e["arrival_s"] == "" for e in delivered]
            assert no_arrival == ([True] * 12 if not deadline else [True] * 3 + [False] * 9), w
        assert runs["py"][0].poses == runs["cpp"][0].poses == 12
        infos = [json.loads((out / "status.json").read_text())["info"] for _, out in runs.values()]
        assert infos[0] == infos[1]


def test_a_system_error_and_sigterm_end_both_runners_alike(binary, synth, tmp_path):
    runs = _both(tmp_path, synth, name="fail", deadline=False, fail_at=4)
    for w, (r, out) in runs.items():
        status = json.loads((out / "status.json").read_text())
        assert r.exit_code == 3 and r.outcome == "failed", w
        assert "asked to fail at frame 4" in status["error"] and "exit code 3" in r.failure
        assert [e["event"] for e in _events(out)].count("done") == 4
    for which in ("py", "cpp"):
        spec = _spec(tmp_path, synth, which, name="term", deadline=False, busy_s=0.5)
        spec_path = spec.write()
        handle = LocalRuntime().start(spec_path, Path(spec.out_dir), dict(spec.env), None)
        events = Path(spec.out_dir) / "events.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "deliver" not in (events.read_text() if events.exists() else ""):
            time.sleep(0.02)
        code = handle.terminate(grace_s=10.0)
        status = json.loads((Path(spec.out_dir) / "status.json").read_text())
        assert code == 143, (which, code)
        assert status["error"] == "terminated by SIGTERM", which
        assert not (Path(spec.out_dir) / "status.json.part").exists()


@pytest.mark.parametrize("kind,copy,sensor", [
    pytest.param(sub.split("/")[0], c, sensor, id=f"{sub.split('/')[0]}-{c.source}")
    for sub, sensor in ((recordings.EUROC_V101, "stereo-inertial"), (recordings.TUM_RPY, "rgbd"))
    for c in recordings.available(sub)
])
def test_recorded_sequences_list_the_same_frames_and_imu(binary, tmp_path, kind, copy, sensor):
    """The C++ readers pair, skip and stamp frames as the Python ones do (each EuRoC copy is trimmed unevenly),
    on each copy of the recordings here (tests/recordings.py)."""
    seq = open_dataset(kind, copy.path)
    runs = _both(tmp_path, seq, name=kind, deadline=False, first=2, sensor=sensor)
    stamps = {w: [e["stamp"] for e in _events(out) if e["event"] == "deliver"] for w, (_, out) in runs.items()}
    assert stamps["py"] == stamps["cpp"] == [f"{f.stamp:.9f}" for f in seq.frames[2:]]
    infos = [json.loads((out / "status.json").read_text())["info"] for _, out in runs.values()]
    assert infos[0] == infos[1]


def test_both_runners_record_each_frames_load_and_it_adds_up_with_the_system_time(binary, synth, tmp_path):
    """events.csv's loaded_s (deliver -> loaded: the frame's images read; loaded -> done: the system), from the
    Python runner (its image reads) and the C++ one (the trivial system's load_frame), replayed and preloaded."""
    for preload in (False, True):
        runs = _both(tmp_path, synth, name=f"load-{preload}", deadline=False, busy_s=0.01, preload=preload)
        for which, (result, out) in runs.items():
            assert (out / "events.csv").read_text().splitlines()[0].endswith(",pose_valid,loaded_s"), which
            ev = _events(out)
            handed = {e["index"]: float(e["time_s"]) for e in ev if e["event"] == "deliver"}
            done = [e for e in ev if e["event"] == "done"]
            assert len(done) == len(handed) == len(synth.frames), which
            for e in done:  # deliver <= loaded <= done, each frame
                assert handed[e["index"]] <= float(e["loaded_s"]) <= float(e["time_s"]), (which, e)
            times = result.frame_time
            assert times["frames"] == len(synth.frames) and times["frames_from"] == ("camera" if preload else "replay")
            assert times["load_ms"] > 0 and times["system_ms"] >= 9.99, (which, times)  # busy_s: 10 ms a frame
            assert times["load_ms"] + times["system_ms"] == pytest.approx(times["frame_ms"], rel=1e-9), which
            mean = sum(float(e["time_s"]) - handed[e["index"]] for e in done) / len(done)
            assert times["frame_ms"] == pytest.approx(1e3 * mean, rel=1e-6), which
            assert ("preloaded_mb" in times) == preload, which
