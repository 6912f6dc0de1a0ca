"""Real runs of ORB-SLAM3 through the orchestrator: results, crashes, timeouts, caps, cleanup.

Each run uses the first frames of the shared TUM RGB-D recording (or, without
it, of the small synthetic stereo sequence: ``e2e_data``), so the whole file
stays around a minute while every part (runner process, cgroup, deadline,
telemetry, metrics) is the real one.
"""

from __future__ import annotations

import csv
import os
import sys
from pathlib import Path

import numpy as np
import psutil
import pytest
from scipy.spatial.transform import Rotation

import capability
from pytest_slamsqueeze.constraints import cgroups
from pytest_slamsqueeze.run.adapter import load_adapter
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
from pytest_slamsqueeze.core.trajectory import read_tum
from pytest_slamsqueeze.evaluation.metrics import associate

capability.importorskip("orbslam3", "pyorbslam3")

FRAMES = 90
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="module")
def tum(e2e_data):
    seq = open_dataset(e2e_data.kind, e2e_data.path)
    return seq, seq.select(0, FRAMES)


@pytest.fixture(scope="module")
def options(tum, e2e_data, tmp_path_factory):
    seq, frames = tum
    cache = Path(os.environ.get("SLAMSQUEEZE_TEST_CACHE", tmp_path_factory.mktemp("cache")))
    opts = load_adapter("orbslam3")().prepare(seq, frames, e2e_data.sensor, cache)
    return dict(opts, _kind=e2e_data.kind, _sensor=e2e_data.sensor)  # the adapter ignores unknown keys


@pytest.fixture
def cg():
    try:
        session = cgroups.Session()
    except cgroups.CgroupUnavailable as exc:
        capability.skip("cgroups", f"cgroups unavailable: {exc}")
    yield session
    dirs = list(session.dirs.values())
    session.close()
    assert not any(os.path.exists(d) for d in dirs), "the session's cgroups were not removed"


RATE = {"tum": 30.0, "synthetic": 60.0}  # small synthetic frames are cheap: a faster camera makes them demand a core


def spec_for(tmp_path, options, *, caps=None, deadline=True, adapter="", timeout=120.0, name="r"):
    kind = options["_kind"]
    return RunSpec(
        run_id=name, system=SystemSpec("orbslam3", options["_sensor"], adapter=adapter, options=dict(options)),
        dataset=DatasetSpec(kind, "", count=FRAMES),
        deadline=DeadlineSpec(enabled=deadline, rate_hz=RATE[kind]), out_dir=str(tmp_path / name),
        phases=[Phase(caps=caps or {})], timeout_s=timeout,
        env={"PYTHONPATH": str(Path(__file__).parent)} if adapter else {},
    )


def run(cg, tum, spec):
    seq, frames = tum
    spec.dataset.path = str(seq.root)
    return Orchestrator(cg).execute(spec, RunContext(seq, frames))


def turn_and_miss_deg(out: Path) -> tuple[float, float]:
    """RMS of the camera's turn from its first pose, and of the estimate's error in that turn (degrees).

    A relative rotation's angle is the same in the body's and the camera's frame (a conjugation keeps it), so
    this needs no hand-eye rotation and no alignment; an estimate that stands still misses the whole turn.
    """
    gt, est = read_tum(out / "groundtruth.txt"), read_tum(out / "trajectory.txt")
    i_gt, i_est = associate(gt, est)

    def turn(quat_wxyz: np.ndarray) -> np.ndarray:
        r = Rotation.from_quat(quat_wxyz[:, [1, 2, 3, 0]])
        return np.degrees((r[0].inv() * r).magnitude())

    truth, estimate = turn(gt.quat_wxyz[i_gt]), turn(est.quat_wxyz[i_est])
    return float(np.sqrt(np.mean(truth**2))), float(np.sqrt(np.mean((truth - estimate) ** 2)))


# fr1/rpy's first 3 s turn ~98 degrees but move little: standing still scores 0.041 m of ATE there, and 52 uncapped
# runs measured 0.022-0.064 m (CI saw 0.087) with a turn missed by 2.5-4.3 degrees RMS. The synthetic sequence
# moves 0.28 m of standing-still ATE, so there the ATE bound is a tracking check of its own.
ATE_BOUND_M = {"tum": 0.15, "synthetic": 0.05}


def no_runner_left(out_dir: Path) -> bool:
    for p in psutil.process_iter(["cmdline"]):
        if any(str(out_dir) in part for part in (p.info["cmdline"] or [])):
            return False
    return True


def test_uncapped_run_tracks_and_keeps_every_file(cg, tum, options, tmp_path):
    r = run(cg, tum, spec_for(tmp_path, options, deadline=False, name="free"))
    assert r.outcome == "succeeded", r.failure
    assert r.frame_loss_pct == 0 and r.delivered == FRAMES
    assert r.poses == FRAMES and r.ate_m is not None and r.ate_m < ATE_BOUND_M[options["_kind"]], r.ate_m
    out = tmp_path / "free"
    turned, missed = turn_and_miss_deg(out)
    assert missed < 0.2 * turned, f"the camera turned {turned:.0f} deg RMS; the estimate missed {missed:.1f} deg"
    for name in ("spec.json", "events.csv", "droplog.csv", "poses_live.txt", "trajectory.txt", "telemetry.csv",
                 "summary.json", "groundtruth.txt", "trajectory_aligned.txt", "runner.log"):
        assert (out / name).is_file(), name
    assert r.telemetry["slam"]["cpu_mean_cores"] > 0.05  # measured: small frames are cheap, the host is shared
    assert "vocabulary" in r.system_info and r.system_info["vocabulary_source"]
    assert no_runner_left(out)


def test_half_core_cap_holds_and_loses_more_frames(cg, tum, options, tmp_path):
    free = run(cg, tum, spec_for(tmp_path, options, name="deadline"))
    capped = run(cg, tum, spec_for(tmp_path, options, caps={"cpu": 0.5}, name="half"))
    assert capped.caps == {"cpu": 0.5}
    used = capped.telemetry["slam"]["cpu_mean_cores"]
    assert used <= 0.5 * 1.05, f"{used:.3f} cores under a 0.5-core cap"
    assert capped.frame_loss_pct > free.frame_loss_pct
    assert capped.telemetry["slam"]["throttled_s"] > 0


def test_system_that_exits_at_start_fails_with_its_last_words(cg, tum, options, tmp_path):
    bad = dict(options)
    vocab = tmp_path / "broken_vocabulary.txt"
    vocab.write_text("this is not a vocabulary\n")
    bad["vocabulary"] = str(vocab)
    r = run(cg, tum, spec_for(tmp_path, bad, name="badvoc"))
    assert r.outcome == "failed"
    # ORB-SLAM3 exits or segfaults on a bad vocabulary, depending on how it is bad
    assert r.failure.startswith(("exit code ", "killed by SIG")), r.failure
    assert "before the first frame" in r.failure
    assert (tmp_path / "badvoc" / "runner.log").stat().st_size > 0
    assert no_runner_left(tmp_path / "badvoc")


def test_segfault_mid_run_keeps_what_was_streamed(cg, tum, options, tmp_path):
    opts = dict(options, crash_at=30)
    r = run(cg, tum, spec_for(tmp_path, opts, deadline=False, adapter="crashing_system:CrashingOrbSlam3",
                              name="segv"))
    assert r.outcome == "failed" and r.failure.startswith("killed by SIGSEGV after 31 delivered frames"), r.failure
    live = (tmp_path / "segv" / "poses_live.txt").read_text().splitlines()
    assert len(live) == 30, "the poses streamed before the crash must survive it"
    assert r.frame_loss_pct == pytest.approx(100 * (FRAMES - 31) / FRAMES)
    assert no_runner_left(tmp_path / "segv")


def test_a_save_that_crashes_or_deadlocks_ends_at_once_not_at_its_alarm(cg, tum, options, tmp_path):
    """No map with a keyframe: ORB-SLAM3's save crashes or hangs on a lock; the forked save is seen to."""
    r = run(cg, tum, spec_for(tmp_path, options, deadline=False, adapter="crashing_system:BlindOrbSlam3",
                              name="blind"))
    assert r.outcome == "failed" and r.failure == "never initialised", r.failure
    save = r.system_info["isolated_save"]
    assert save["how"] in ("signal", "deadlock"), save
    assert save["seconds"] < 10, save  # the child's alarm is 30 s: a deadlock must not wait for it
    assert no_runner_left(tmp_path / "blind")


def test_memory_cap_kills_a_run_that_exceeds_it_and_keeps_its_files(cg, tum, options, tmp_path):
    opts = dict(options, allocate_at=30, allocate_mb=500)
    r = run(cg, tum, spec_for(tmp_path, opts, caps={"memory_mb": 200}, deadline=False,
                              adapter="crashing_system:HungryOrbSlam3", name="oom"))
    assert r.outcome == "failed" and r.failure == "out of memory (cap 200 MB)", r.failure
    live = (tmp_path / "oom" / "poses_live.txt").read_text().splitlines()
    assert len(live) == 30, "the poses streamed before the kill must survive it"
    assert r.telemetry["slam"]["mem_peak_mb"] <= 200.5
    assert no_runner_left(tmp_path / "oom")


def test_disk_read_cap_makes_frames_come_from_disk_at_the_cap(cg, tum, options, tmp_path):
    seq, frames = tum
    size_mb = sum(p.stat().st_size for f in frames for p in f.paths.values()) / 2**20
    r = run(cg, tum, spec_for(tmp_path, options, caps={"disk_read_mbps": 10}, deadline=False, name="disk"))
    assert r.outcome == "succeeded", r.failure
    read = r.telemetry["slam"]["read_mb"]
    assert read >= 0.9 * size_mb, f"only {read:.1f} of {size_mb:.1f} MB came from disk: the page cache served it"
    rate = read / r.tracking_s
    assert rate <= 10 * 1.15, f"read {rate:.1f} MB/s under a 10 MB/s cap"
    assert r.tracking_s >= 0.8 * size_mb / 10


def test_frame_indexed_phases_change_cpu_use_at_those_frames(cg, tum, options, tmp_path):
    phases = [Phase(name="clean", until_frame=30), Phase(name="squeeze", caps={"cpu": 0.5}, until_frame=60),
              Phase(name="released")]
    spec = spec_for(tmp_path, options, name="step")
    spec.phases = phases
    r = run(cg, tum, spec)
    assert [p["phase"] for p in r.phases] == ["clean", "squeeze", "released"]
    assert [p["first_frame"] for p in r.phases] == [0, 30, 60]
    start = r.phases[0]["t"]
    events = list(csv.DictReader(open(tmp_path / "step" / "events.csv")))
    clock = min(float(e["arrival_s"]) for e in events if e["event"] == "deliver" and e["arrival_s"])
    end = next(float(e["time_s"]) for e in events if e["event"] == "end")
    for p, frame in zip(r.phases[1:], (30, 60)):
        rate = RATE[spec.dataset.kind]
        arrival = clock + frame / rate
        assert abs(p["t"] - arrival) <= 1 / rate + 0.02, f"{p['phase']} began {p['t'] - arrival:+.3f} s off frame {frame}"
    cores = phase_cores(tmp_path / "step" / "telemetry.csv", [start, r.phases[1]["t"], r.phases[2]["t"], end])
    # a 1-1.5 s phase read from 100 ms telemetry samples: each end's sample may lag its stamp by a few tens of
    # ms on 2 busy cores, so 20 % here (0.58 was seen once on the synthetic e2e sequence); whole runs hold a
    # 0.5-core cap to 1-2 % (test_caps, the E1 suite test)
    assert cores[1] <= 0.5 * 1.2, f"squeeze phase used {cores[1]:.2f} cores"
    # the cap took and was lifted, by the kernel's own count: CFS throttled the group only in the squeeze. (CPU use
    # in the free phases is the system's demand: TUM's first 30 frames used 0.58 cores against 0.50 capped here
    # once, so a ratio of the two could not tell.)
    bounds = [start, r.phases[1]["t"], r.phases[2]["t"], end]
    throttled = phase_counter(tmp_path / "step" / "telemetry.csv", bounds, "nr_throttled")
    assert throttled[1] > 0 and throttled[0] == throttled[2] == 0, f"throttled periods per phase: {throttled}"


def phase_counter(telemetry: Path, bounds: list, column: str) -> list[float]:
    """How much a counter of the SLAM group grew between consecutive bounds (a sample counts what came
    before it, so each phase's first 0.15 s is left to the phase before)."""
    rows = [(float(r["t"]), float(r[column])) for r in csv.DictReader(open(telemetry)) if r["group"] == "slam"]
    out = []
    for lo, hi in zip(bounds, bounds[1:]):
        inside = [x for x in rows if lo + 0.15 <= x[0] <= hi - 0.05]
        out.append(inside[-1][1] - inside[0][1])
    return out


def phase_cores(telemetry: Path, bounds: list) -> list[float]:
    """Mean CPU use of the SLAM group between consecutive bounds, from the telemetry CSV itself."""
    rows = [(float(r["t"]), float(r["cpu_s"])) for r in csv.DictReader(open(telemetry)) if r["group"] == "slam"]
    out = []
    for lo, hi in zip(bounds, bounds[1:]):
        inside = [x for x in rows if lo + 0.15 <= x[0] <= hi - 0.05]
        (t0, c0), (t1, c1) = inside[0], inside[-1]
        out.append((c1 - c0) / (t1 - t0))
    return out


def test_timeout_kills_the_run_and_says_so(cg, tum, options, tmp_path):
    r = run(cg, tum, spec_for(tmp_path, options, deadline=False, timeout=2.0, name="slow"))
    assert r.outcome == "failed" and r.failure == "timeout after 2 s"
    assert no_runner_left(tmp_path / "slow")
    assert r.wall_s < 15


def test_cap_above_host_cores_runs_but_is_not_binding(cg, tum, options, tmp_path):
    cores = len(os.sched_getaffinity(0))
    r = run(cg, tum, spec_for(tmp_path, options, caps={"cpu": cores + 2}, name="wide"))
    assert r.cap_binding == {"cpu": False}
    # the cap is applied and the run measured (not voided); whether ORB-SLAM3 keeps its map on TUM under the
    # deadline is its own matter (with the out-of-sample vocabulary it reset its map in 2 of 3 runs here)
    assert r.valid, r.invalid_reason
    assert r.caps == {"cpu": cores + 2} and r.exit_code == 0, (r.caps, r.exit_code, r.failure)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
