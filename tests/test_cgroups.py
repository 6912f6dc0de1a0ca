"""Groups, sessions and stale-tree cleanup on this host's real cgroups (v1 here).

Everything here touches the kernel: processes really join, freeze and die.
The tests skip, with the reason, where the host cannot give cgroups (not
root, no hierarchies); they never leave a group or a process behind, which
the module's last check asserts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from typing import Iterator

import pytest

import capability
from pytest_slamsqueeze.constraints import cgroups as cg

SPIN = "while True: pass"
OURS: set[str] = set()  # every session id a test here made, real or faked


@pytest.fixture(scope="module")
def backend() -> cg.Backend:
    if os.geteuid() != 0:
        capability.skip("cgroups", "real cgroup tests need root")
    try:
        b = cg.detect()
        probe = cg.Session(b, register_atexit=False)
        OURS.add(probe.id)
        probe.close()
    except cg.CgroupUnavailable as e:
        capability.skip("cgroups", f"no usable cgroups on this host: {e}")
    return b


@pytest.fixture(scope="module", autouse=True)
def no_leftovers(backend: cg.Backend) -> Iterator[None]:
    yield
    left = []
    for tree in set(backend.tree_dirs().values()):
        for sid in cg.CgroupFS().subdirs(tree):
            if sid in OURS or sid.startswith(f"s{os.getpid()}-"):
                left.append(os.path.join(tree, sid))
    assert not left, f"test sessions left behind: {left}"


@pytest.fixture
def session(backend: cg.Backend) -> Iterator[cg.Session]:
    s = cg.Session(backend, register_atexit=False)
    OURS.add(s.id)
    try:
        yield s
    finally:
        s.close()


def alive(pid: int) -> bool:
    return cg.proc_starttime(pid) is not None  # gone or a zombie both count as dead


def dead_pid() -> int:
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                       capture_output=True, text=True, check=True)
    pid = int(p.stdout)
    assert not alive(pid)
    return pid


def test_detects_this_hosts_cgroups(backend: cg.Backend) -> None:
    own = {}
    for line in open("/proc/self/cgroup").read().splitlines():
        _, ctrls, path = line.split(":", 2)
        for c in ctrls.split(","):
            own[c] = path
    if backend.version == 1:
        assert {"cpu", "cpuacct", "memory"} <= backend.controllers
        for c in backend.controllers:
            # our tree hangs below the cgroup this process is in, per hierarchy
            assert backend.bases[c].endswith(own[c].rstrip("/")), (c, backend.bases[c], own[c])
    else:
        assert backend.bases[cg.UNIFIED].startswith("/sys/fs/cgroup")


def test_create_and_remove_span_every_hierarchy(session: cg.Session) -> None:
    g = session.group("slam")
    assert session.group("slam") is g
    dirs = sorted(set(g.paths.values()))
    assert dirs and all(os.path.isdir(d) for d in dirs)
    assert all(d.endswith(f"/slamsqueeze/{session.id}/slam") for d in dirs)
    if g.version == 1:
        assert len(dirs) == len(session.backend.controllers)
        if "cpuset" in g.paths:  # a fresh v1 cpuset refuses tasks until given cpus and mems
            assert g.read("cpuset", "cpuset.cpus").strip() and g.read("cpuset", "cpuset.mems").strip()
    g.remove()
    assert not any(os.path.exists(d) for d in dirs)
    with pytest.raises(ValueError, match="bad cgroup name"):
        session.group("../escape")


def test_preexec_joins_before_exec(session: cg.Session) -> None:
    """The group's CPU accounting must contain the child's start-up, which runs after exec."""
    g = session.group("slam")
    script = "import time; print(open('/proc/self/cgroup').read(), flush=True); time.sleep(0.2)"
    p = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True,
                         preexec_fn=g.preexec())
    out = p.stdout.read()  # type: ignore[union-attr]
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    assert p.returncode == 0
    shown = {}  # controller ("" for v2) -> the child's cgroup path, as it saw it after exec
    for line in filter(None, out.splitlines()):
        _, ctrls, path = line.split(":", 2)
        for c in ctrls.split(","):
            shown[c] = path
    for key, d in g.paths.items():
        mount = session.backend.mounts[key]
        assert shown["" if key == cg.UNIFIED else key] == d[len(mount):], (key, shown)
    child_cpu_ns = (usage.ru_utime + usage.ru_stime) * 1e9
    assert child_cpu_ns > 5e6  # the interpreter's start-up is measurable
    assert g.cpu_usage_ns() >= 0.9 * child_cpu_ns

    # Control: a process that joins once its start-up is over is missing that CPU
    # from the group, so the check above can tell the two apart.
    late = session.group("late")
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.4)"])
    time.sleep(0.2)
    late.add_pid(p.pid)
    _, _, usage = os.wait4(p.pid, 0)
    p.returncode = 0
    assert late.cpu_usage_ns() < 0.5 * (usage.ru_utime + usage.ru_stime) * 1e9


def test_kill_all_kills_children_and_grandchildren(session: cg.Session) -> None:
    g = session.group("workload-0")
    p = subprocess.Popen(["sh", "-c", "sleep 300 & sleep 300 & sleep 300 & wait"], preexec_fn=g.preexec())
    assert cg.fs.wait_for(lambda: len(g.pids()) == 4, 5)
    pids = g.pids()
    killed = g.kill_all()
    assert sorted(killed) == sorted(pids)
    assert g.pids() == []
    assert p.wait(timeout=5) == -signal.SIGKILL
    assert cg.fs.wait_for(lambda: not any(alive(x) for x in pids), 5)


def test_kill_all_kills_a_frozen_group(session: cg.Session) -> None:
    """A paused workload must still die at teardown (frozen v1 tasks die only when thawed)."""
    g = session.group("paused")
    p = subprocess.Popen(["sleep", "300"], preexec_fn=g.preexec())
    g.freeze()
    assert g.frozen()
    g.kill_all(timeout=3)
    assert p.wait(timeout=5) == -signal.SIGKILL
    assert not g.frozen()


def test_freeze_stops_cpu_and_thaw_resumes(session: cg.Session) -> None:
    g = session.group("spin")
    p = subprocess.Popen([sys.executable, "-c", SPIN], preexec_fn=g.preexec())
    try:
        time.sleep(0.2)
        g.freeze()
        assert g.frozen()
        if g.version == 1:
            assert g.read("freezer", "freezer.state").strip() == "FROZEN"
        u0 = g.cpu_usage_ns()
        time.sleep(0.4)
        frozen_ns = g.cpu_usage_ns() - u0
        assert frozen_ns < 2e6, f"{frozen_ns / 1e6:.1f} ms of CPU while frozen"
        g.thaw()
        assert not g.frozen()
        u0 = g.cpu_usage_ns()
        time.sleep(0.4)
        assert g.cpu_usage_ns() - u0 > 0.2e9  # it spins again (0.4 s on one core)
        assert p.poll() is None
    finally:
        g.kill_all()
        p.wait()


def test_readings_are_cheap_and_sane(session: cg.Session) -> None:
    g = session.group("slam")
    p = subprocess.Popen([sys.executable, "-c", "b = b'x' * (64 << 20); import time; time.sleep(0.5)"],
                         preexec_fn=g.preexec())
    try:
        time.sleep(0.3)
        t0 = time.perf_counter()
        n = 500
        for _ in range(n):
            g.cpu_usage_ns(), g.throttling(), g.memory_current(), g.memory_peak(), g.io_bytes()
        per_sample = (time.perf_counter() - t0) / n
        print(f"\none telemetry sample (5 readings): {per_sample * 1e6:.0f} us")
        # a full sample every 10 ms must stay well under 2 % of a core
        assert per_sample < 0.2e-3 * 5, f"{per_sample * 1e3:.3f} ms per sample"
        assert g.memory_peak() >= 64 << 20
        assert g.cpu_usage_ns() > 0
    finally:
        p.wait()


def test_close_is_idempotent_and_kills(backend: cg.Backend) -> None:
    s = cg.Session(backend, register_atexit=False)
    OURS.add(s.id)
    g = s.group("slam")
    p = subprocess.Popen(["sleep", "300"], preexec_fn=g.preexec())
    dirs = list(s.dirs.values())
    s.close()
    assert p.wait(timeout=5) == -signal.SIGKILL
    assert not any(os.path.exists(d) for d in dirs)
    s.close()
    with pytest.raises(cg.CgroupError, match="closed"):
        s.group("again")


def test_context_manager_cleans_up_on_exception(backend: cg.Backend) -> None:
    procs = []
    with pytest.raises(RuntimeError, match="boom"):
        with cg.Session(backend, register_atexit=False) as s:
            OURS.add(s.id)
            procs.append(subprocess.Popen(["sleep", "300"], preexec_fn=s.group("slam").preexec()))
            raise RuntimeError("boom")
    assert procs[0].wait(timeout=5) == -signal.SIGKILL
    assert not any(os.path.exists(d) for d in s.dirs.values())


def test_atexit_closes_the_session_of_an_exiting_interpreter(backend: cg.Backend) -> None:
    code = textwrap.dedent("""
        import subprocess
        from pytest_slamsqueeze.constraints import cgroups as cg
        s = cg.Session()
        p = subprocess.Popen(["sleep", "300"], preexec_fn=s.group("slam").preexec(), start_new_session=True)
        print(s.id, p.pid, flush=True)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=30)
    sid, pid = out.stdout.split()
    OURS.add(sid)
    assert cg.fs.wait_for(lambda: not alive(int(pid)), 5)
    assert all(not os.path.exists(os.path.join(t, sid)) for t in backend.tree_dirs().values())


def _stale_session(backend: cg.Backend, sid: str) -> tuple[cg.Session, list[subprocess.Popen[bytes]]]:
    s = cg.Session(backend, session_id=sid, register_atexit=False)
    OURS.add(sid)
    procs = [subprocess.Popen(["sleep", "300"], preexec_fn=s.group(name).preexec()) for name in ("slam", "workload-0")]
    return s, procs


def test_remove_stale_kills_and_removes_dead_sessions(backend: cg.Backend, session: cg.Session) -> None:
    session.group("slam")  # a live session beside the stale ones must survive
    dead = f"s{dead_pid()}-{12345}"
    reused = f"s{os.getpid()}-{cg.proc_starttime(os.getpid()) + 1}"  # our pid, another start time
    stale = [_stale_session(backend, sid) for sid in (dead, reused)]
    live_pids = {p.pid for _, procs in stale for p in procs}
    assert all(alive(pid) for pid in live_pids)

    messages = cg.remove_stale(backend)
    for sid, (s, procs) in zip((dead, reused), stale):
        mine = [m for m in messages if f"session {sid} " in m]
        assert len(mine) == 1, messages
        assert "killed" in mine[0] and "sleep" in mine[0] and "slam, workload-0" in mine[0]
        assert all(str(p.pid) in mine[0] for p in procs)
        for p in procs:
            assert p.wait(timeout=5) == -signal.SIGKILL
        assert all(not os.path.exists(d) for d in s.dirs.values())
        s.close()  # already removed: must not fail
    assert all(os.path.isdir(d) for d in session.groups["slam"].paths.values())
    assert all(f"session {session.id} " not in m for m in messages)


def test_remove_stale_after_kill_9_of_the_owner(backend: cg.Backend) -> None:
    """The real thing: an owner killed with SIGKILL leaves a process running in its groups.

    Runners and workloads die with their owner (PR_SET_PDEATHSIG); what does not (a
    container, a process that re-parented itself) is what the reaping is for: this one opts out.
    """
    code = textwrap.dedent("""
        import subprocess, time
        from pytest_slamsqueeze.constraints import cgroups as cg
        s = cg.Session()
        p = subprocess.Popen(["sleep", "300"], preexec_fn=s.group("slam").preexec(die_with_parent=False),
                             start_new_session=True)
        print(s.id, p.pid, flush=True)
        time.sleep(300)
    """)
    owner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    sid, pid = owner.stdout.readline().split()  # type: ignore[union-attr]
    OURS.add(sid)
    owner.kill()
    owner.wait()
    assert alive(int(pid))
    assert sid in cg.stale_sessions(backend)
    messages = cg.remove_stale(backend)
    assert any(sid in m and pid in m for m in messages), messages
    assert cg.fs.wait_for(lambda: not alive(int(pid)), 5)
    assert all(not os.path.exists(os.path.join(t, sid)) for t in backend.tree_dirs().values())


def test_a_child_dies_with_its_owner_by_default(backend: cg.Backend) -> None:
    """Before: after kill -9 of the owner its children ran on as orphans until someone reaped them."""
    code = textwrap.dedent("""
        import subprocess, time
        from pytest_slamsqueeze.constraints import cgroups as cg
        s = cg.Session()
        p = subprocess.Popen(["sleep", "300"], preexec_fn=s.group("slam").preexec(), start_new_session=True)
        print(s.id, p.pid, flush=True)
        time.sleep(300)
    """)
    owner = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    sid, pid = owner.stdout.readline().split()  # type: ignore[union-attr]
    OURS.add(sid)
    owner.kill()
    owner.wait()
    assert cg.fs.wait_for(lambda: not alive(int(pid)), 1.0), "the child outlived its owner by more than 1 s"
    messages = cg.remove_stale(backend)
    assert any(sid in m for m in messages), messages


def test_cleanup_command(backend: cg.Backend, capsys: pytest.CaptureFixture[str]) -> None:
    sid = f"s{dead_pid()}-7"
    s, procs = _stale_session(backend, sid)
    assert cg.cleanup_main(["--list"]) == 0
    assert sid in capsys.readouterr().out
    assert all(p.poll() is None for p in procs)  # --list changes nothing
    assert cg.cleanup_main([]) == 0
    out = capsys.readouterr().out
    assert f"removed stale session {sid}" in out
    assert all(p.wait(timeout=5) == -signal.SIGKILL for p in procs)
    s.close()
    assert cg.cleanup_main([]) == 0
    assert "no stale sessions" in capsys.readouterr().out
