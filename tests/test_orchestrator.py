"""Real runs of ORB-SLAM3 through the orchestrator: results, crashes, timeouts, caps, cleanup.

Each run uses the first frames of the shared TUM RGB-D recording, so the
whole file stays around a minute while every part (runner process, cgroup,
deadline, telemetry, metrics) is the real one.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import psutil
import pytest

from pytest_slamsqueeze.adapter import load_adapter
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.orchestrator import Orchestrator, RunContext
from pytest_slamsqueeze.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec

pytest.importorskip("pyorbslam3", reason="pyorbslam3 is not installed")
cgroups = pytest.importorskip("pytest_slamsqueeze.cgroups")

FRAMES = 90
sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="module")
def tum(shared_data):
    seq = open_dataset("tum", shared_data / "tum" / "rgbd_dataset_freiburg1_rpy")
    return seq, seq.select(0, FRAMES)


@pytest.fixture(scope="module")
def options(tum, tmp_path_factory):
    seq, frames = tum
    cache = Path(os.environ.get("SLAMSQUEEZE_TEST_CACHE", tmp_path_factory.mktemp("cache")))
    return load_adapter("orbslam3")().prepare(seq, frames, "rgbd", cache)


@pytest.fixture
def cg():
    try:
        session = cgroups.Session()
    except cgroups.CgroupUnavailable as exc:
        pytest.skip(f"cgroups unavailable: {exc}")
    yield session
    dirs = list(session.dirs.values())
    session.close()
    assert not any(os.path.exists(d) for d in dirs), "the session's cgroups were not removed"


def spec_for(tmp_path, options, *, caps=None, deadline=True, adapter="", timeout=120.0, name="r"):
    return RunSpec(
        run_id=name, system=SystemSpec("orbslam3", "rgbd", adapter=adapter, options=dict(options)),
        dataset=DatasetSpec("tum", "", count=FRAMES),
        deadline=DeadlineSpec(enabled=deadline, rate_hz=30.0), out_dir=str(tmp_path / name),
        phases=[Phase(caps=caps or {})], timeout_s=timeout,
        env={"PYTHONPATH": str(Path(__file__).parent)} if adapter else {},
    )


def run(cg, tum, spec):
    seq, frames = tum
    spec.dataset.path = str(seq.root)
    return Orchestrator(cg).execute(spec, RunContext(seq, frames))


def no_runner_left(out_dir: Path) -> bool:
    for p in psutil.process_iter(["cmdline"]):
        if any(str(out_dir) in part for part in (p.info["cmdline"] or [])):
            return False
    return True


def test_uncapped_run_tracks_and_keeps_every_file(cg, tum, options, tmp_path):
    r = run(cg, tum, spec_for(tmp_path, options, deadline=False, name="free"))
    assert r.outcome == "succeeded", r.failure
    assert r.frame_loss_pct == 0 and r.delivered == FRAMES
    assert r.poses == FRAMES and r.ate_m is not None and r.ate_m < 0.05
    out = tmp_path / "free"
    for name in ("spec.json", "events.csv", "droplog.csv", "poses_live.txt", "trajectory.txt", "telemetry.csv",
                 "summary.json", "groundtruth.txt", "trajectory_aligned.txt", "runner.log"):
        assert (out / name).is_file(), name
    assert r.telemetry["slam"]["cpu_mean_cores"] > 0.2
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


def test_timeout_kills_the_run_and_says_so(cg, tum, options, tmp_path):
    r = run(cg, tum, spec_for(tmp_path, options, deadline=False, timeout=2.0, name="slow"))
    assert r.outcome == "failed" and r.failure == "timeout after 2 s"
    assert no_runner_left(tmp_path / "slow")
    assert r.wall_s < 15


def test_cap_above_host_cores_runs_but_is_not_binding(cg, tum, options, tmp_path):
    cores = len(os.sched_getaffinity(0))
    r = run(cg, tum, spec_for(tmp_path, options, caps={"cpu": cores + 2}, name="wide"))
    assert r.cap_binding == {"cpu": False}
    assert r.outcome == "succeeded", r.failure


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
