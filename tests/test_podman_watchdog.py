"""A killed harness takes its containers with it (``run/podman_watchdog.py``).

Two halves. Without Podman: the watchdog against a stand-in ``podman`` (a script that "removes"
marker files) and a stand-in ``podman run`` CLI, so its protocol, its sweep and its notes are
checked on any host in a second. With Podman: a real pytest session (and an xdist worker) killed
with SIGKILL in the middle of a container run and before its runner started, timed until the
container is gone, then the next session's reaping.
"""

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
from pytest_slamsqueeze.run import podman_setup, podman_watchdog
from test_podman import ready  # noqa: F401 - the fixture: podman and the ORB-SLAM3 image are there

HERE = Path(__file__).parent
#: the bound the issue asks for is "a second or two"; a busy 2-core host gets some slack
GONE_WITHIN_S = 4.0


def alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def wait_until(check, timeout: float, step: float = 0.02) -> float | None:
    """Seconds until ``check()`` held, or None when it never did within ``timeout``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if check():
            return time.monotonic() - t0
        time.sleep(step)
    return None


# --------------------------------------------------------------------------- without podman


FAKE_PODMAN = """#!/bin/sh
# podman rm --force --ignore --time 0 NAME...: removes the "containers" that exist and prints their names
echo "$@" >> {dir}/calls
if [ "$1" = rm ]; then
  shift 5
  for n; do if [ -e {dir}/c-"$n" ]; then rm -f {dir}/c-"$n"; echo "$n"; fi; done
fi
"""

# a "podman run --name NAME": makes its container after a moment, then lives as long as the container does
FAKE_CLI = "import os, sys, time\ntime.sleep(float(sys.argv[5]))\nopen(sys.argv[4], 'w').close()\n" \
           "while os.path.exists(sys.argv[4]): time.sleep(0.02)\n"

HARNESS = textwrap.dedent("""
    import subprocess, sys, time
    from pathlib import Path
    from pytest_slamsqueeze.run.podman_watchdog import Watchdog
    name, fake, notes, out, delay, mode = sys.argv[1:7]
    dog = Watchdog.for_this_process()
    dog.watch(name, "s1-1", Path(out), Path(notes), fake)
    cli = subprocess.Popen(["bash", "-c", 'exec -a podman "$0" -c "$1" run --name "$2" "$3" "$4"', sys.executable,
                            {cli!r}, name, str(Path(fake).parent / ("c-" + name)), delay], start_new_session=True)
    print(cli.pid, dog.pid, flush=True)
    if mode == "clean":  # the run ended as runs do: the harness removed it, then exits
        cli.wait()
        dog.release(name)
        sys.exit(0)
    if mode == "exit":  # sys.exit in the middle of a run: atexit closes the pipe with the container outstanding
        time.sleep(0.5)
        sys.exit(3)
    time.sleep(120)
""").format(cli=FAKE_CLI)


@pytest.fixture
def fake(tmp_path):
    exe = tmp_path / "bin" / "podman"
    exe.parent.mkdir()
    exe.write_text(FAKE_PODMAN.format(dir=tmp_path / "bin"))
    exe.chmod(0o755)
    (tmp_path / "out").mkdir()
    started: list[int] = []

    def start(mode: str = "kill", delay: float = 0.0) -> tuple[subprocess.Popen[str], int, int, Path]:
        harness = subprocess.Popen([sys.executable, "-c", HARNESS, "slamsqueeze-t1", str(exe), str(tmp_path / "notes"),
                                    str(tmp_path / "out"), str(delay), mode], stdout=subprocess.PIPE, text=True)
        assert harness.stdout is not None
        cli, dog = (int(x) for x in harness.stdout.readline().split())
        started.extend([harness.pid, cli, dog])
        return harness, cli, dog, exe.parent / "c-slamsqueeze-t1"

    yield start
    for pid in started:  # nothing of a failed test stays behind
        if alive(pid):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("delay", [0.0, 1.0], ids=["container-running", "container-not-made-yet"])
def test_a_killed_harness_has_its_container_removed_and_noted(fake, tmp_path, delay):
    harness, cli, dog, container = fake("kill", delay)
    if delay == 0:
        assert wait_until(container.exists, 10), "the stand-in CLI never made its container"
    harness.kill()
    harness.wait()
    # the sweep goes on until the CLI has made its container (after 1 s) and it is removed
    took = wait_until(lambda: not alive(cli) and not container.exists(), delay + GONE_WITHIN_S)
    assert took is not None, f"container {container.exists()}, CLI alive {alive(cli)}"
    assert wait_until(lambda: not alive(dog), 5) is not None, "the watchdog did not end after its sweep"
    calls = (tmp_path / "bin" / "calls").read_text().splitlines()
    assert calls[0] == "rm --force --ignore --time 0 slamsqueeze-t1"
    note = (tmp_path / "out" / "watchdog.txt").read_text()
    assert "died during a container run" in note and "removed 1 container(s)" in note and "slamsqueeze-t1" in note
    messages = podman_watchdog.reported(tmp_path / "notes")
    assert len(messages) == 1 and "removed 1 container(s)" in messages[0] and "s1-1" in messages[0], messages
    assert list((tmp_path / "notes").iterdir()) == [], "a note is reported once, then removed"


def test_a_harness_that_ends_cleanly_ends_its_watchdog_without_calling_podman(fake, tmp_path):
    harness, cli, dog, container = fake("clean", 0.2)
    assert wait_until(container.exists, 10)
    container.unlink()  # the run ends: its container goes
    assert harness.wait(timeout=10) == 0
    assert wait_until(lambda: not alive(dog), 5) is not None, "the watchdog outlived a clean harness"
    assert not (tmp_path / "bin" / "calls").exists(), "a clean exit needs no podman call"
    assert list((tmp_path / "notes").iterdir()) == [], "an empty log is not kept"
    assert podman_watchdog.reported(tmp_path / "notes") == []


def test_an_exit_in_the_middle_of_a_run_still_removes_the_container(fake, tmp_path):
    harness, cli, dog, container = fake("exit", 0.0)
    assert harness.wait(timeout=10) == 3
    assert wait_until(lambda: not alive(cli) and not container.exists(), GONE_WITHIN_S) is not None
    assert wait_until(lambda: not alive(dog), 5) is not None, "the watchdog did not end after its sweep"
    assert "removed 1 container(s)" in (tmp_path / "out" / "watchdog.txt").read_text()


def test_the_reaper_keeps_the_notes_of_live_harnesses(tmp_path):
    me = os.getpid()
    mine = tmp_path / f"{podman_watchdog.note_stem(me, podman_watchdog._starttime(me))}.txt"
    mine.write_text("not yet\n")
    dead = tmp_path / "999999999-1.log"
    dead.write_text("Traceback: boom\n")
    messages = podman_watchdog.reported(tmp_path)
    assert mine.exists() and not dead.exists()
    assert messages == ["slamsqueeze: the watchdog of harness pid 999999999 wrote (PROBLEMS): Traceback: boom"]


def test_the_watchdog_removes_its_dead_harness_s_cgroup_trees_only(tmp_path):
    """``remove_groups(pid, start)``: every session of that one dead process (``s<pid>-<start>``, ``...-2``), in
    every hierarchy; not a dead session of the same pid with another start time, nor a live one."""
    from pytest_slamsqueeze.constraints import cgroups

    if os.geteuid() != 0:
        capability.skip("cgroups", "real cgroup tests need root")
    try:
        backend = podman_setup.spanning(cgroups.detect())
        live = cgroups.Session(backend, register_atexit=False)
    except cgroups.CgroupUnavailable as exc:
        capability.skip("cgroups", f"no usable cgroups on this host: {exc}")
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    sessions = [cgroups.Session(backend, session_id=sid, register_atexit=False)
                for sid in (f"s{dead}-12345", f"s{dead}-12345-2", f"s{dead}-12346")]
    try:
        for s in (live, *sessions):
            s.group("r-1")
        assert set(cgroups.stale_sessions(backend, owner=(dead, 12345))) == {f"s{dead}-12345", f"s{dead}-12345-2"}
        said = podman_watchdog.remove_groups(dead, 12345)
        assert len(said) == 2 and all("cgroup dirs removed" in m and "PROBLEMS" not in m for m in said), said
        assert not any(os.path.exists(d) for s in sessions[:2] for d in s.dirs.values())
        assert all(os.path.isdir(d) for d in live.groups["r-1"].paths.values())
        line = podman_watchdog.report(dead, 12345, {}, [], [], 0.0, said, str(tmp_path))
        assert line.startswith(f"the harness (pid {dead}) died with no container run outstanding; then removed "
                               f"stale session s{dead}-12345 "), line
        assert podman_watchdog.reported(tmp_path) == [f"slamsqueeze: {line}"]
    finally:
        for s in (live, *sessions):
            s.close()


# --------------------------------------------------------------------------- with podman


TEST_FILE = """
import pytest

@pytest.mark.slam(system="podman_systems:Slow", sensor="stereo")
@pytest.mark.squeeze(cpu=1, workload={"kind": "stress-cpu", "workers": 1}, deadline=False, repeats=1)
def test_long(slam_run):
    pass
"""


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    from pytest_slamsqueeze.datasets.synthetic import ensure_rendered

    return ensure_rendered(tmp_path_factory.mktemp("synthetic") / "seq", frames=60, seed=0)


def clis(name: str | None = None, parent: int | None = None) -> list[psutil.Process]:
    """The ``podman run`` CLIs of slamsqueeze containers (of one name, or started by one process)."""
    found = []
    for p in psutil.process_iter(["cmdline", "ppid"]):
        argv = p.info["cmdline"] or []
        if argv[:2] and os.path.basename(argv[0]) == "podman" and argv[1] == "run" and "--name" in argv:
            given = argv[argv.index("--name") + 1]
            if given.startswith("slamsqueeze-") and name in (None, given) and parent in (None, p.info["ppid"]):
                found.append(p)
    return found


def container_exists(name: str) -> bool:
    out = subprocess.run(["podman", "ps", "--all", "--filter", f"name=^{name}$", "--format", "{{.Names}}"],
                         capture_output=True, text=True, timeout=60)
    return name in out.stdout.split()


def groups_of(pid: int) -> list[str]:
    return [d for p in podman_setup._v1_mount_points() for d in glob.glob(f"{p}/**/slamsqueeze/s{pid}-*", recursive=True)]


def left_processes(pid: int, name: str, results: Path) -> list[str]:
    """What of the killed harness still runs: its CLI, conmon, stress-ng, its watchdog."""
    left = []
    for p in psutil.process_iter(["cmdline", "cwd"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if (name in cmd or ("stress-ng" in cmd and str(results) in (p.info["cwd"] or ""))
                or f"podman_watchdog {pid} " in cmd + " "):
            left.append(f"{p.pid} {cmd[:120]}")
    return left


def start_session(tmp_path: Path, sequence: Path, *extra: str) -> tuple[subprocess.Popen[str], Path]:
    (tmp_path / "test_long.py").write_text(TEST_FILE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]))
    results = tmp_path / "results"
    proc = subprocess.Popen(
        [sys.executable, "-m", "pytest", str(tmp_path / "test_long.py"), "--squeeze-runtime=podman",
         f"--squeeze-dataset=synthetic:{sequence}", f"--squeeze-cache={tmp_path / 'cache'}",
         f"--squeeze-results={results}", "-p", "no:cacheprovider", "-q", *extra],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, results


def next_session(tmp_path: Path) -> str:
    follow = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
         f"--squeeze-cache={tmp_path / 'cache'}", str(tmp_path / "none")],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    return follow.stdout


def kill_and_time(proc: subprocess.Popen[str], harness: int, name: str) -> float | None:
    """SIGKILL ``harness``; seconds until the container and its CLI are gone."""
    os.kill(harness, signal.SIGKILL)
    took = wait_until(lambda: not container_exists(name) and not clis(name), 30, step=0.05)
    print(f"kill -9 of {'pytest' if harness == proc.pid else 'the xdist worker'}: container {name} gone after "
          f"{took if took is None else round(took, 2)} s")
    return took


def check_groups_gone(harness: int) -> None:
    """The watchdog removes the killed harness's cgroup trees after its containers, in every hierarchy: none is
    left for the next session to reap. (Another session starting meanwhile could remove them first, as stale:
    either way none is left.)"""
    took = wait_until(lambda: groups_of(harness) == [], GONE_WITHIN_S + 2, step=0.05)
    print(f"cgroup trees of pid {harness} gone {took if took is None else round(took, 2)} s after the container")
    assert took is not None, f"cgroup folders left after the watchdog: {groups_of(harness)}"


def check_the_reap(tmp_path: Path, harness: int, name: str, results: Path) -> None:
    """The next session says what the watchdog removed (its note is in this test's cache: no other session reads
    it) and nothing is left after it. Whether the note names the groups too is not checked: a session starting
    elsewhere on the host in the moment between the kill and the watchdog's removal reaps them first, as stale
    (``test_the_watchdog_removes_its_dead_harness_s_cgroup_trees_only`` checks the watchdog's part)."""
    out = next_session(tmp_path)
    assert "its watchdog removed 1 container(s)" in out and name in out, out
    assert groups_of(harness) == [], "cgroup folders left after the reap"
    assert left_processes(harness, name, results) == []


@pytest.mark.parametrize("when", ["mid-run", "before-the-runner"])
def test_kill_9_of_pytest_removes_its_container_within_seconds(ready, sequence, tmp_path, when):
    proc, results = start_session(tmp_path, sequence)
    try:
        if when == "mid-run":
            found = wait_until(lambda: any("deliver" in e.read_text() for e in results.glob("runs/*/r1/events.csv")),
                               180, step=0.1)
            assert found is not None, "the runner never delivered a frame"
        else:  # the moment the CLI is there: no container yet, no runner
            assert wait_until(lambda: clis(parent=proc.pid), 180, step=0.005) is not None, "no podman run started"
        cli = clis(parent=proc.pid)[0]
        name = cli.cmdline()[cli.cmdline().index("--name") + 1]
        started = any(results.glob("runs/*/r1/events.csv"))
        took = kill_and_time(proc, proc.pid, name)
        assert started == (when == "mid-run"), "killed at the wrong moment"
        proc.wait(timeout=10)
        assert took is not None and took < GONE_WITHIN_S, f"container {name} still there {took} s after kill -9"
        check_groups_gone(proc.pid)
        if when == "before-the-runner":  # and no CLI left to make it later
            time.sleep(2)
            assert not container_exists(name)
        # written once its last sweep found nothing left, a moment after the container went
        assert wait_until(lambda: any(results.glob("runs/*/r1/watchdog.txt")), 10) is not None
        assert "removed 1 container(s)" in next(results.glob("runs/*/r1/watchdog.txt")).read_text()
        check_the_reap(tmp_path, proc.pid, name, results)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_kill_9_of_an_xdist_worker_removes_its_container_within_seconds(ready, sequence, tmp_path):
    capability.importorskip("xdist", "xdist", "pytest-xdist is not installed")
    proc, results = start_session(tmp_path, sequence, "-n", "1")
    try:
        found = wait_until(lambda: any("deliver" in e.read_text() for e in results.glob("runs/*/r1/events.csv")),
                           180, step=0.1)
        assert found is not None, "the runner never delivered a frame"
        workers = [c.pid for c in psutil.Process(proc.pid).children()]
        cli = next(c for c in clis() if c.ppid() in workers)  # the worker's, not another session's on this host
        worker = cli.ppid()
        name = cli.cmdline()[cli.cmdline().index("--name") + 1]
        took = kill_and_time(proc, worker, name)
        assert took is not None and took < GONE_WITHIN_S, f"container {name} still there {took} s after kill -9"
        check_groups_gone(worker)
        out, _ = proc.communicate(timeout=180)  # the controller goes on without the worker and ends
        check_the_reap(tmp_path, worker, name, results)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
