"""The Podman runtime with the real Podman: runs in containers inside the run's cgroup.

Runs ORB-SLAM3 and small Python systems (``podman_systems``) in the ORB-SLAM3
image on a short synthetic sequence, through the same orchestrator as local
runs. Everything skips, with the reason, where Podman or the image is
missing (``./install.sh --with-podman`` provides both).
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Iterator

import pytest

import capability
from pytest_slamsqueeze.constraints import cgroups
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run import images, podman, podman_setup
from pytest_slamsqueeze.run.adapter import load_adapter
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

HERE = Path(__file__).parent
FRAMES = 60
sys.path.insert(0, str(HERE))


# --------------------------------------------------------------------------- without podman


def test_a_group_at_different_paths_per_hierarchy_is_refused(tmp_path):
    fs = cgroups.CgroupFS()
    mounts = {"cpu": str(tmp_path / "cpu"), "memory": str(tmp_path / "memory")}
    backend = cgroups.V1Backend(fs, mounts, dict(mounts), frozenset(mounts), {})
    same = cgroups.V1Group(backend, "r", {"cpu": mounts["cpu"] + "/a/r", "memory": mounts["memory"] + "/a/r"})
    assert podman_setup.cgroup_parent(same) == "/a/r"
    apart = cgroups.V1Group(backend, "r", {"cpu": mounts["cpu"] + "/a/r", "memory": mounts["memory"] + "/b/a/r"})
    with pytest.raises(podman_setup.PodmanError, match="different paths"):
        podman_setup.cgroup_parent(apart)


def test_mounts_name_the_run_folder_writable_and_everything_else_read_only(tmp_path):
    data, out, vocab = tmp_path / "data", tmp_path / "runs" / "r1", tmp_path / "cache" / "voc.txt"
    for d in (data, out, vocab.parent):
        d.mkdir(parents=True)
    vocab.write_text("v")
    (data / "sub").mkdir()
    spec = RunSpec("r1", SystemSpec("x", "stereo", adapter="podman_systems:Busy",
                                    options={"vocabulary": str(vocab), "inside": str(data / "sub"), "n": 3}),
                   DatasetSpec("synthetic", str(data)), DeadlineSpec(), str(out))
    extra = tmp_path / "site"
    extra.mkdir()
    volumes, pythonpath = podman_setup.mounts_for(spec, out, tmp_path / "code", {"PYTHONPATH": str(extra)})
    assert f"{out}:{out}:rw" in volumes
    assert f"{tmp_path / 'code'}:{podman_setup.CODE_MOUNT}:ro" in volumes
    assert f"{data}:{data}:ro" in volumes and f"{vocab}:{vocab}:ro" in volumes
    assert not any(v.startswith(f"{data / 'sub'}:") for v in volumes), "a path inside a mounted one is not mounted twice"
    assert [v for v in volumes if v.endswith(":rw")] == [f"{out}:{out}:rw"]
    assert str(HERE.resolve()) in pythonpath  # the test adapter's module, imported in the container
    assert pythonpath[0] == podman_setup.CODE_MOUNT and str(extra) in pythonpath and f"{extra}:{extra}:ro" in volumes


def test_the_container_reads_the_resolved_paths_it_is_given(tmp_path):
    """A symlinked cache, data or build folder: the mounts are the links' targets (the container has no
    symlink of the host's), so the spec the container reads names those targets too, and every path in it
    is inside a mount."""
    real, link = tmp_path / "disk", tmp_path / "link"
    for d in ("cache", "data/seq", "build", "runs/r1"):
        (real / d).mkdir(parents=True)
    (real / "cache" / "settings.yaml").write_text("s")
    (real / "build" / "runner").write_text("#!/bin/sh\n")
    link.symlink_to(real)
    spec = RunSpec("r1", SystemSpec("x", "stereo", options={"settings": str(link / "cache" / "settings.yaml"),
                                                            "nested": [{"dir": str(link / "cache")}], "n": 3},
                                    runner=[str(link / "build" / "runner")]),
                   DatasetSpec("synthetic", str(link / "data" / "seq")), DeadlineSpec(), str(link / "runs" / "r1"))
    inside = podman_setup.container_spec(spec)
    assert inside.out_dir == str(real / "runs" / "r1") and inside.dataset.path == str(real / "data" / "seq")
    assert inside.system.runner == [str(real / "build" / "runner")]
    assert inside.system.options == {"settings": str(real / "cache" / "settings.yaml"),
                                     "nested": [{"dir": str(real / "cache")}], "n": 3}
    volumes, _ = podman_setup.mounts_for(inside, Path(inside.out_dir), tmp_path / "code")
    targets = [v.split(":")[1] for v in volumes]
    named = [inside.out_dir, inside.dataset.path, *inside.system.runner, str(real / "cache" / "settings.yaml")]
    assert all(any(p == t or p.startswith(t + "/") for t in targets) for p in named), (named, volumes)
    assert not any(str(link) in v for v in volumes), volumes
    assert spec.out_dir == str(link / "runs" / "r1"), "the host's spec is left as it was"


def test_staged_code_is_keyed_by_content(tmp_path):
    a = podman_setup.stage_code(tmp_path)
    assert (a / "pytest_slamsqueeze" / "run" / "runner.py").is_file()
    assert (a / "pytest_slamsqueeze" / "systems" / "orbslam3" / "adapter.py").is_file()
    assert podman_setup.stage_code(tmp_path) == a


def test_without_podman_the_reason_says_how_to_install_it(monkeypatch):
    podman.missing.cache_clear()
    monkeypatch.setattr(podman, "podman_bin", lambda: None)
    try:
        assert "podman is not installed" in podman.missing() and "--with-podman" in podman.missing()
    finally:
        podman.missing.cache_clear()


# --------------------------------------------------------------------------- with podman


@pytest.fixture(scope="module")
def ready():
    reason = podman.missing()
    if reason:
        capability.skip("podman", reason)
    reason = images.status("orbslam3")
    if reason:
        capability.skip("podman", reason)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    from pytest_slamsqueeze.datasets.synthetic import ensure_rendered

    root = ensure_rendered(tmp_path_factory.mktemp("synthetic") / "seq", frames=FRAMES, seed=0)
    seq = open_dataset("synthetic", root)
    return seq, seq.select(0, FRAMES)


@contextlib.contextmanager
def spanning_session() -> Iterator[cgroups.Session]:
    """A cgroup session whose groups span every hierarchy runc touches; at its close all must be gone."""
    try:
        s = cgroups.Session(podman_setup.spanning(cgroups.detect()), register_atexit=False)
    except cgroups.CgroupUnavailable as exc:
        capability.skip("cgroups", f"cgroups unavailable: {exc}")
    yield s
    dirs = list(s.dirs.values())
    s.close()
    assert not any(os.path.exists(d) for d in dirs), "the session's cgroups were not removed in every hierarchy"


@pytest.fixture
def session(ready):
    with spanning_session() as s:
        yield s


def run(session, synthetic, tmp_path, *, adapter="", options=None, caps=None, name="r", deadline=False,
        cache=None):
    seq, frames = synthetic
    system = load_adapter(adapter or "orbslam3")
    if options is None:
        options = system().prepare(seq, frames, "stereo", cache or tmp_path / "cache")
    spec = RunSpec(run_id=f"{os.getpid()}-{name}", system=SystemSpec("orbslam3" if not adapter else system.name,
                                                                     "stereo", adapter=adapter, options=options),
                   dataset=DatasetSpec("synthetic", str(seq.root), count=FRAMES),
                   deadline=DeadlineSpec(enabled=deadline, rate_hz=20.0), out_dir=str(tmp_path / name),
                   phases=[Phase(caps=caps or {})], timeout_s=300.0)
    runtime = podman.PodmanRuntime(session.id, lambda s: podman.image_for(system), tmp_path / "cache")
    return Orchestrator(session, runtime=runtime).execute(spec, RunContext(seq, frames))


def cpu_seconds(r) -> float:
    return r.telemetry["slam"]["cpu_s"]


def containers_of(label: str) -> list[str]:
    out = subprocess.run(["podman", "ps", "--all", "--filter", f"label={label}", "--format", "{{.Names}}"],
                         capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_the_image_probe_names_a_module_the_image_lacks(ready, tmp_path):
    runtime = podman.PodmanRuntime("probe", lambda s: "", tmp_path / "cache")
    assert runtime.probe(images.image("orbslam3"), "podman_systems:Busy") is None
    reason = runtime.probe(images.image("orbslam3"), "podman_broken:Broken")
    assert reason and "slamsqueeze_no_such_package" in reason and "containers build orbslam3" in reason


def test_orbslam3_tracks_in_its_container_and_the_container_is_gone(session, synthetic, tmp_path, squeeze_cache):
    # the tests' shared cache: a fresh one rendered and trained the vocabulary every time (41 s of a 102 s test)
    r = run(session, synthetic, tmp_path, name="orb", cache=squeeze_cache)
    assert r.outcome == "succeeded", r.failure
    assert r.labels["runtime"] == "podman" and r.delivered == FRAMES and r.poses >= FRAMES - 5
    assert r.ate_m is not None and r.ate_m < 0.05
    # the container's CPU is counted in the run's group (ORB-SLAM3 needs ~20 ms per frame; a share, not
    # a rate, since the host may be busy)
    assert cpu_seconds(r) > 0.3, r.telemetry["slam"]
    startup = r.telemetry["runtime"]["startup_s"]
    assert startup is not None and 0 < startup < 30
    assert containers_of(f"{podman.LABEL_RUN}={os.getpid()}-orb") == []
    command = (tmp_path / "orb" / "podman_command.txt").read_text()
    assert "--network none" in command and "--read-only" in command


def test_half_core_cap_holds_inside_the_container(session, synthetic, tmp_path):
    r = run(session, synthetic, tmp_path, adapter="podman_systems:Busy", options={"busy_ms": 60},
            caps={"cpu": 0.5}, name="half")
    assert r.outcome == "succeeded", r.failure
    used = r.telemetry["slam"]["cpu_mean_cores"]
    assert used <= 0.5 * 1.05, f"{used:.3f} cores under a 0.5-core cap"
    # every CPU second the system spun (60 ms of thread time per frame) was counted in the run's group
    assert cpu_seconds(r) >= 0.95 * FRAMES * 0.060, r.telemetry["slam"]


def test_memory_cap_kill_in_the_container_is_out_of_memory(session, synthetic, tmp_path):
    r = run(session, synthetic, tmp_path, adapter="podman_systems:Busy", caps={"memory_mb": 150}, name="oom",
            options={"busy_ms": 5, "allocate_at": 10, "allocate_mb": 400})
    assert r.outcome == "failed"
    assert r.failure == "out of memory (cap 150 MB)", r.failure
    assert 8 <= r.delivered < FRAMES, "the frames before the kill are kept"
    assert containers_of(f"{podman.LABEL_RUN}={os.getpid()}-oom") == []


@pytest.fixture
def trivial_cpp(ready) -> Path:
    """The C++ trivial system (native/examples/trivial_system.cpp) built, and the base image it runs in."""
    import shutil

    import trivial_system

    if shutil.which("g++") is None or not Path("/usr/include/nlohmann/json.hpp").is_file():
        capability.skip("cxx", "no g++ or nlohmann/json headers to build the C++ runner "
                        "(apt-get install g++ nlohmann-json3-dev)")
    if images.status("base"):
        capability.skip("podman", images.status("base"))
    made = subprocess.run(["make", "-C", str(trivial_system.NATIVE), "build/trivial_system"], capture_output=True,
                          text=True)
    assert made.returncode == 0, made.stdout + made.stderr
    return trivial_system.BINARY


def run_cpp(session, synthetic, tmp_path, name: str, runner: Path, data: Path, out: Path):
    """The C++ trivial system's run of the synthetic frames in the base image, without a deadline."""
    seq, frames = synthetic
    spec = RunSpec(run_id=f"{os.getpid()}-{name}", system=SystemSpec(
                       "trivial", "stereo", options={"first_stamp": frames[0].stamp}, runner=[str(runner)]),
                   dataset=DatasetSpec("synthetic", str(data), count=FRAMES),
                   deadline=DeadlineSpec(enabled=False, rate_hz=20.0), out_dir=str(out), timeout_s=120.0)
    runtime = podman.PodmanRuntime(session.id, lambda s: images.image("base"), tmp_path / "cache")
    return Orchestrator(session, runtime=runtime).execute(spec, RunContext(seq, frames))


def test_a_cpp_runner_runs_in_the_base_image_with_its_folder_mounted(trivial_cpp, session, synthetic, tmp_path):
    """The C++ runner contract (native/examples/trivial_system.cpp) through the container: the
    executable is the host's, mounted read-only; the base image has only its C++ runtime."""
    r = run_cpp(session, synthetic, tmp_path, "cpp", trivial_cpp, synthetic[0].root, tmp_path / "cpp")
    assert r.outcome == "succeeded", r.failure
    assert r.delivered == FRAMES and r.poses == FRAMES and r.system_info.get("system") == "trivial"
    command = (tmp_path / "cpp" / "podman_command.txt").read_text()
    build = str(trivial_cpp.parent.resolve())
    assert f"--volume {build}:{build}:ro" in command


def test_a_symlinked_runner_data_and_run_folder_run_in_the_container(trivial_cpp, session, synthetic, tmp_path):
    """The C++ trivial runner, its build folder, the dataset and the run folder each reached through a
    symlink: the container is given their targets, and so is the spec it reads (before, the spec's and the
    workdir's paths named nothing inside: 'exit code 126 before the first frame: workdir ... does not exist')."""
    seq, _ = synthetic
    (tmp_path / "runs").mkdir()
    for name, target in (("build", trivial_cpp.parent), ("data", seq.root), ("out", tmp_path / "runs")):
        (tmp_path / name).symlink_to(target)
    r = run_cpp(session, synthetic, tmp_path, "linked", tmp_path / "build" / trivial_cpp.name, tmp_path / "data",
                tmp_path / "out" / "r")
    assert r.outcome == "succeeded", r.failure
    assert r.delivered == FRAMES and r.poses == FRAMES
    written = RunSpec.read(tmp_path / "runs" / "r" / "spec.json")  # what the container read
    assert written.system.runner == [str(trivial_cpp.resolve())]
    assert written.dataset.path == str(Path(seq.root).resolve())
    assert written.out_dir == str((tmp_path / "runs" / "r").resolve())


KILLED_SESSION = textwrap.dedent("""
    import sys
    sys.path.insert(0, {here!r})
    from pytest_slamsqueeze.constraints import cgroups
    from pytest_slamsqueeze.run import podman, podman_setup
    from pytest_slamsqueeze.run.adapter import load_adapter
    from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, RunSpec, SystemSpec
    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext
    seq = open_dataset("synthetic", {root!r})
    from pytest_slamsqueeze.run.podman_watchdog import Watchdog
    s = cgroups.Session(podman_setup.spanning(cgroups.detect()))
    spec = RunSpec("killed", SystemSpec("podman-busy", "stereo", adapter="podman_systems:Busy",
                   options={{"busy_ms": 1, "sleep_s": 5}}), DatasetSpec("synthetic", {root!r}, count=30),
                   DeadlineSpec(enabled=False), {out!r})
    runtime = podman.PodmanRuntime(s.id, lambda spec: podman.image_for(load_adapter("podman_systems:Busy")),
                                   {cache!r})
    print(s.id, Watchdog.for_this_process().pid, flush=True)
    Orchestrator(s, runtime=runtime).execute(spec, RunContext(seq, seq.select(0, 30)))
""")


def test_a_killed_sessions_container_and_groups_are_reaped(ready, synthetic, tmp_path):
    """The reaper's share: the harness killed together with its watchdog (which would otherwise remove the
    container within a second: tests/test_podman_watchdog.py), so the container is still there."""
    seq, _ = synthetic
    script = KILLED_SESSION.format(here=str(HERE), root=str(seq.root), out=str(tmp_path / "killed"),
                                   cache=str(tmp_path / "cache"))
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        sid, watchdog = child.stdout.readline().split()
        deadline = time.monotonic() + 120
        while not (tmp_path / "killed" / "events.csv").exists():  # the runner runs in its container
            assert time.monotonic() < deadline and child.poll() is None, "the container never started"
            time.sleep(0.2)
    finally:
        os.kill(int(watchdog), signal.SIGKILL)
        child.send_signal(signal.SIGKILL)
        child.wait()
    label = f"{podman.LABEL_SESSION}={sid}"
    assert containers_of(label), "the killed session left its container"
    messages = podman.reap_stale()
    assert any(sid in m and "removed" in m for m in messages), messages
    assert containers_of(label) == []
    messages = cgroups.remove_stale(podman_setup.spanning(cgroups.detect()))
    assert any(sid in m for m in messages), messages
    left = [p for p in podman_setup._v1_mount_points() if (Path(p) / "slamsqueeze" / sid).exists()]
    assert left == [], f"the killed session's groups are still in {left}"


@pytest.mark.parametrize("name, min_poses", [("okvis2", 55), ("openvins", 10)])
def test_a_native_system_tracks_in_its_own_image(name, min_poses, ready, session, tmp_path, native_start):
    """OKVIS2 and OpenVINS, host-built, in the images that hold only the libraries they link: 60 frames of the
    embedded sequence tracked (OpenVINS initialises after its 2 s window: 14 poses), and nothing the runner links
    missing."""
    system = load_adapter(name)
    reason = images.status(name)
    if reason:
        capability.skip("podman", reason)
    spec, context = native_start(system, f"{os.getpid()}-{name}")
    runner = spec.system.runner
    build = str(Path(runner[0]).parents[1])
    ldd = subprocess.run(["podman", "run", "--rm", "--network", "none", "-v", f"{build}:{build}:ro",
                          podman.image_for(system), "ldd", runner[0]], capture_output=True, text=True, timeout=120)
    assert ldd.returncode == 0 and "not found" not in ldd.stdout, ldd.stdout + ldd.stderr
    runtime = podman.PodmanRuntime(session.id, lambda s: podman.image_for(system), tmp_path / "cache")
    r = Orchestrator(session, runtime=runtime).execute(spec, context)
    assert r.outcome == "succeeded", r.failure
    assert r.labels["runtime"] == "podman" and r.delivered == 60 and r.poses >= min_poses, (r.delivered, r.poses)
    assert r.ate_m is not None and r.ate_m < 0.05
    assert containers_of(f"{podman.LABEL_RUN}={os.getpid()}-{name}") == []
