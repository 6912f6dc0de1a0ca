"""stress-ng workloads as real processes in real cgroups: the load they put on the host, measured.

E2 matches a capped run's CPU use with stress-ng workers, so one worker must
really cost about one core, freezing must really stop it, and stopping must
really leave nothing. Each figure here is read from the workload's own
cgroup while it runs. The tests skip, with the reason, without root,
without cgroups or without stress-ng.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Iterator

import psutil
import pytest

import capability
from pytest_slamsqueeze.constraints import cgroups as cg
from pytest_slamsqueeze.constraints.workloads import WorkloadContext, WorkloadError, create
from pytest_slamsqueeze.constraints.workloads import stressng
from pytest_slamsqueeze.constraints.workloads.stressng import SpecError, StressNg

MiB = 1 << 20
SEEN_PIDS: set[int] = set()  # every process a test here started, checked at the end


@pytest.fixture(scope="module", autouse=True)
def nothing_left() -> Iterator[None]:
    yield
    alive = [p for p in SEEN_PIDS if is_alive(p, "stress-ng")]
    assert not alive, f"stress-ng processes left running: {alive}"


@pytest.fixture
def session(session: cg.Session) -> cg.Session:
    if shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "stress-ng is not installed (apt-get install stress-ng)")
    return session


def is_alive(pid: int, name: str = "") -> bool:
    """A live, non-zombie process (whose name contains ``name``: pids get reused)."""
    try:
        p = psutil.Process(pid)
        return p.status() != psutil.STATUS_ZOMBIE and name in p.name()
    except psutil.NoSuchProcess:
        return False


def ctx(tmp_path: Path) -> WorkloadContext:
    return WorkloadContext(out_dir=tmp_path)


def started(session: cg.Session, tmp_path: Path, spec: dict, name: str, expect_procs: int) -> tuple[StressNg, cg.Group]:
    """Start ``spec`` in a group of its own and wait until its workers exist."""
    group = session.group(f"w-{name}")
    w = create(spec, name, ctx(tmp_path))
    assert isinstance(w, StressNg)
    w.start(group.preexec())
    deadline = time.monotonic() + 5
    while len(w.pids()) < expect_procs and time.monotonic() < deadline:
        time.sleep(0.02)
    SEEN_PIDS.update(w.pids())
    assert len(w.pids()) >= expect_procs, f"{name}: workers did not start: {w.info()}"
    assert set(w.pids()) <= set(group.pids()), "the workers are not in the workload's group"
    return w, group


def cores(group: cg.Group, seconds: float) -> float:
    """Mean CPU use of the group in cores over ``seconds``, from its accounting."""
    u0, t0 = group.cpu_usage_ns(), time.monotonic()
    time.sleep(seconds)
    return (group.cpu_usage_ns() - u0) / 1e9 / (time.monotonic() - t0)


def usable_cpus() -> int:
    return len(os.sched_getaffinity(0))


def host_jiffies() -> tuple[int, int]:
    """(idle, all) CPU time of the whole host from /proc/stat, in clock ticks."""
    with open("/proc/stat") as fh:
        values = [int(v) for v in fh.readline().split()[1:9]]
    return values[3] + values[4], sum(values)


def sample(group: cg.Group, seconds: float) -> tuple[float, float]:
    """The group's mean cores over ``seconds``, and the host's idle cores meanwhile."""
    hz = os.sysconf("SC_CLK_TCK")
    i0, _ = host_jiffies()
    u0, t0 = group.cpu_usage_ns(), time.monotonic()
    time.sleep(seconds)
    used_ns, wall = group.cpu_usage_ns() - u0, time.monotonic() - t0
    i1, _ = host_jiffies()
    return used_ns / 1e9 / wall, (i1 - i0) / hz / wall


def at_least(group: cg.Group, enough: float, what: str, seconds: float = 1.0, tries: int = 3) -> float:
    """The group's CPU use, measured up to ``tries`` times until it reaches ``enough``.

    The tests share a 2-core host with whatever else runs there. A shortfall on
    a host with idle CPU is a failure; on a saturated host (no idle CPU in the
    best sample) the figure says nothing about the workload, so the test skips
    and says who took the CPU.
    """
    best, idle = 0.0, 0.0
    for _ in range(tries):
        used, free = sample(group, seconds)
        if used > best:
            best, idle = used, free
        if used >= enough:
            return used
    if idle < 0.15:
        pytest.skip(f"the host is saturated by other processes: {what} got {best:.2f} cores "
                    f"(wanted {enough}) with {idle:.2f} cores idle")
    return best


# --------------------------------------------------------------------------- commands and specs


def test_command_lines_are_exactly_the_papers(tmp_path: Path) -> None:
    if shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "stress-ng is not installed (apt-get install stress-ng)")
    c = ctx(tmp_path)
    cpu = StressNg({"kind": "stress-cpu", "workers": 3, "method": "double"}, "c", c).command()
    assert cpu[1:] == ["--cpu", "3", "--cpu-method", "double", "--timeout", "3600s", "--metrics-brief"]
    stream = StressNg({"kind": "stress-stream", "workers": 1, "timeout_s": 7.2}, "s", c).command()
    assert stream[1:] == ["--stream", "1", "--stream-l3-size", "32M", "--timeout", "8s", "--metrics-brief"]
    vm = StressNg({"kind": "stress-vm", "workers": 2, "bytes": "512M", "name": "alloc"}, "v", c).command()
    assert vm[1:] == ["--vm", "2", "--vm-bytes", "512M", "--vm-keep", "--timeout", "3600s", "--metrics-brief"]
    assert StressNg({"kind": "stress-vm", "bytes": "25%"}, "p", c).command()[4] == "25%"


@pytest.mark.parametrize("spec, field", [
    ({"kind": "stress-cpu", "workers": 0}, "workers"),
    ({"kind": "stress-cpu", "workers": "2"}, "workers"),
    ({"kind": "stress-cpu", "workers": True}, "workers"),
    ({"kind": "stress-cpu", "workers": 1.5}, "workers"),
    ({"kind": "stress-cpu", "method": "nosuchmethod"}, "method"),
    ({"kind": "stress-cpu", "method": "double; rm"}, "method"),
    ({"kind": "stress-cpu", "bytes": "64M"}, "bytes"),  # a vm key on a cpu workload
    ({"kind": "stress-vm", "bytes": "64X"}, "bytes"),
    ({"kind": "stress-vm", "bytes": "0M"}, "bytes"),
    ({"kind": "stress-vm", "bytes": "150%"}, "bytes"),
    ({"kind": "stress-vm", "byte": "64M"}, "byte"),
    ({"kind": "stress-stream", "l3_size": "big"}, "l3_size"),
    ({"kind": "stress-stream", "l3_size": "50%"}, "l3_size"),
    ({"kind": "stress-stream", "timeout_s": -1}, "timeout_s"),
    ({"kind": "stress-stream", "timeout_s": "1h"}, "timeout_s"),
    ({"kind": "stress-io"}, "kind"),
])
def test_bad_specs_are_rejected_naming_the_field(tmp_path: Path, spec: dict, field: str) -> None:
    if shutil.which("stress-ng") is None and field == "method" and spec.get("method") == "nosuchmethod":
        capability.skip("stress-ng", "checking a method name needs stress-ng")
    with pytest.raises(SpecError) as err:
        StressNg(spec, "bad", ctx(tmp_path))
    assert f"'{field}'" in str(err.value)
    assert isinstance(err.value, ValueError) and isinstance(err.value, WorkloadError)


def test_missing_stress_ng_says_how_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(stressng.shutil, "which", lambda name: None)
    with pytest.raises(WorkloadError, match=r"stress-ng is not installed \(apt-get install stress-ng\)"):
        StressNg({"kind": "stress-cpu", "workers": 1}, "c", ctx(tmp_path))


def test_unknown_kind_through_create(tmp_path: Path) -> None:
    with pytest.raises(WorkloadError, match="unknown workload kind"):
        create({"kind": "stress-disk"}, "x", ctx(tmp_path))


# --------------------------------------------------------------------------- measured load


def test_one_cpu_worker_uses_about_one_core(session: cg.Session, tmp_path: Path) -> None:
    w, group = started(session, tmp_path, {"kind": "stress-cpu", "workers": 1}, "cpu1", 2)
    try:
        used = at_least(group, 0.7, "one stress-ng worker", seconds=1.5)
    finally:
        w.stop()
    print(f"stress-cpu 1 worker: {used:.3f} cores")
    assert 0.7 <= used <= 1.05, f"one worker used {used:.2f} cores"


def test_two_cpu_workers_use_more_than_one(session: cg.Session, tmp_path: Path) -> None:
    if usable_cpus() < 2:
        pytest.skip(f"this process may use {usable_cpus()} CPU; two workers cannot use more than one")
    w, group = started(session, tmp_path, {"kind": "stress-cpu", "workers": 2}, "cpu2", 3)
    try:
        used = at_least(group, 1.3, "two stress-ng workers", seconds=1.5)
    finally:
        w.stop()
    print(f"stress-cpu 2 workers: {used:.3f} cores ({used / 2:.3f} per worker)")
    assert 1.3 <= used <= 2.1, f"two workers used {used:.2f} cores"


def test_freezing_stops_cpu_and_thawing_resumes_it(session: cg.Session, tmp_path: Path) -> None:
    w, group = started(session, tmp_path, {"kind": "stress-cpu", "workers": 1}, "frz", 2)
    try:
        group.freeze()
        frozen = cores(group, 0.6)
        group.thaw()
        thawed = at_least(group, 0.6, "the thawed worker", seconds=0.6)
    finally:
        if group.frozen():
            group.thaw()  # a frozen process cannot act on SIGTERM
        w.stop()
    print(f"frozen: {frozen:.4f} cores, thawed: {thawed:.3f} cores")
    assert frozen < 0.02, f"a frozen group still used {frozen:.3f} cores"
    assert thawed > 0.6, f"after thawing the group used only {thawed:.2f} cores"


def test_stop_leaves_no_process_and_is_idempotent(session: cg.Session, tmp_path: Path) -> None:
    w, group = started(session, tmp_path, {"kind": "stress-cpu", "workers": 2, "timeout_s": 60}, "stop", 3)
    pids = w.pids()
    assert w.running() and len(pids) == 3  # the stress-ng parent and its two workers
    time.sleep(0.3)  # let it work, so the exit status and metrics are those of a real run
    t0 = time.monotonic()
    w.stop()
    took = time.monotonic() - t0
    left = [p for p in pids if is_alive(p)]
    assert not left, f"still there after stop: {left}"
    assert group.pids() == [] and w.pids() == set() and not w.running()
    t1 = time.monotonic()
    w.stop()
    assert time.monotonic() - t1 < 0.5
    info = w.info()
    print(f"stop took {took:.3f} s; info: {info}")
    assert took < 2.5, "stress-ng should exit on SIGTERM without needing SIGKILL"
    assert info["exit_code"] == 0 and info["killed"] is False
    assert info["command"].endswith("--cpu 2 --cpu-method double --timeout 60s --metrics-brief")
    assert info["metrics"]["cpu"]["bogo_ops"] > 0


class Stubborn(stressng.ProcessWorkload):
    """A process tree that ignores SIGTERM (a hung workload): stop must fall back to SIGKILL."""

    def command(self) -> list[str]:
        return ["bash", "-c", "trap '' TERM; bash -c \"trap '' TERM; while :; do sleep 0.05; done\" & wait"]


def test_stop_kills_what_ignores_sigterm(session: cg.Session, tmp_path: Path) -> None:
    group = session.group("w-stubborn")
    w = Stubborn("stubborn", ctx(tmp_path))
    w.start(group.preexec())
    assert wait_until(lambda: len(w.pids()) >= 2, 3)
    pids = w.pids()
    t0 = time.monotonic()
    w.stop(grace_s=0.5)
    took = time.monotonic() - t0
    assert not [p for p in pids if is_alive(p)] and group.pids() == []
    info = w.exit_info()
    assert info["killed"] is True and info["signal"] == "SIGKILL"
    assert 0.5 <= took < 2.0


def wait_until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def test_stop_before_start_and_after_exit_is_harmless(tmp_path: Path) -> None:
    if shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "stress-ng is not installed (apt-get install stress-ng)")
    w = StressNg({"kind": "stress-cpu"}, "never", ctx(tmp_path))
    w.stop()
    assert w.pids() == set() and not w.running() and w.info()["state"] == "not started"


def test_vm_worker_keeps_its_memory_in_its_group(session: cg.Session, tmp_path: Path) -> None:
    w, group = started(session, tmp_path, {"kind": "stress-vm", "workers": 1, "bytes": "64M"}, "vm", 2)
    try:
        deadline = time.monotonic() + 5
        samples: list[int] = []
        while time.monotonic() < deadline:
            samples.append(group.memory_current())
            if len(samples) >= 10 and max(samples[-10:]) - min(samples[-10:]) < 2 * MiB and samples[-1] > 60 * MiB:
                break
            time.sleep(0.05)
        held = samples[-1]
    finally:
        w.stop()
    print(f"stress-vm 64M: group holds {held / MiB:.1f} MiB")
    assert 60 * MiB <= held <= 64 * MiB + 40 * MiB, f"the group holds {held / MiB:.1f} MiB"


def test_stream_honours_a_short_timeout(session: cg.Session, tmp_path: Path) -> None:
    w, group = started(session, tmp_path, {"kind": "stress-stream", "workers": 1, "timeout_s": 2}, "stream", 2)
    t0 = time.monotonic()
    try:
        assert at_least(group, 0.3, "stress-stream", seconds=0.4, tries=2) > 0.3  # it really streams
        while w.running() and time.monotonic() - t0 < 8:
            time.sleep(0.05)
        ran = time.monotonic() - t0
    finally:
        w.stop()
    info = w.info()
    print(f"stress-stream --timeout 2s exited by itself after {ran:.2f} s: {info.get('metrics')}")
    assert not info["killed"] and info["exit_code"] == 0
    assert ran < 2 + 3, f"stress-stream ran {ran:.1f} s past a 2 s timeout"
    assert info["metrics"]["stream"]["bogo_ops"] > 0
