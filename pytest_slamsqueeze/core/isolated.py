"""A C++ system's last call, made in a forked child that may crash or hang.

ORB-SLAM3 saves its trajectory from the biggest map; when no map has a
keyframe it follows an uninitialised pointer and either segfaults or locks a
"mutex" in freed memory. The second case used to cost a whole alarm (30 s)
per run. Two facts make it cheap to tell apart from a slow save:

- a forked child has one thread, so a futex wait with no CPU progress can
  never be woken: it is a deadlock, seen within a fraction of a second;
- a fork copies the locks that other threads hold, locked; waiting until the
  system's own threads are quiet (not a fixed sleep) keeps a healthy save
  from deadlocking on a lock a mapping thread held at the fork.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import time
from dataclasses import dataclass
from typing import Callable

from pytest_slamsqueeze.core.procs import stat_fields


def threads(pid: int | str = "self") -> set[int]:
    """The process's thread ids (empty when the process is gone)."""
    try:
        return {int(t) for t in os.listdir(f"/proc/{pid}/task")}
    except OSError:
        return set()


def wait_for_quiet_threads(baseline: set[int], quiet_s: float = 0.1, timeout_s: float = 5.0,
                           poll_s: float = 0.02) -> set[int]:
    """Wait until every thread not in ``baseline`` has exited or sleeps without using CPU for ``quiet_s``.

    Not until they exit: a system's thread pools (OpenCV's) live on. A thread
    that runs (state R: working, or throttled by a CPU cap) may hold a lock;
    one asleep that long sits in its idle wait. Returns those not quiet at
    the timeout.
    """
    deadline = time.monotonic() + timeout_s
    since: dict[int, tuple[tuple[str, int], float]] = {}
    while True:
        now = time.monotonic()
        busy: set[int] = set()
        for tid in threads() - baseline:
            seen = _stat(tid)
            if seen is None:  # gone
                continue
            first = since.get(tid)
            if first is None or first[0] != seen or seen[0] != "S":
                since[tid] = (seen, now)
                busy.add(tid)
            elif now - first[1] < quiet_s:
                busy.add(tid)
        if not busy or now >= deadline:
            return busy
        time.sleep(poll_s)


@dataclass(frozen=True)
class ChildOutcome:
    """How the child ended: ``exited`` (its status), ``signal`` (its name), ``deadlock`` or ``timeout``."""

    how: str
    detail: str
    seconds: float

    @property
    def ok(self) -> bool:
        return self.how == "exited" and self.detail == "0"


def _stat(pid: int) -> tuple[str, int] | None:
    """(state letter, CPU ticks: utime + stime) of a process or a thread."""
    fields = stat_fields(pid)
    return (fields[0], int(fields[11]) + int(fields[12])) if fields else None


def _wchan(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/wchan", encoding="ascii", errors="replace") as fh:
            return fh.read().strip()
    except OSError:
        return ""


def deadlocked(pid: int, previous: tuple[str, int] | None) -> tuple[bool, tuple[str, int] | None]:
    """A single-threaded child asleep on a futex, no CPU since ``previous``: nothing can wake it."""
    now = _stat(pid)
    if now is None or previous is None:
        return False, now
    stuck = now[0] == "S" and previous[0] == "S" and now[1] == previous[1] and "futex" in _wchan(pid)
    return stuck and len(threads(pid)) == 1, now


def call_in_child(fn: Callable[[], None], timeout_s: float, stuck_s: float = 0.3,
                  poll_s: float = 0.02) -> ChildOutcome:
    """Run ``fn`` in a forked child; kill it when it deadlocks (``stuck_s`` asleep on a futex) or times out."""
    start = time.monotonic()
    pid = os.fork()
    if pid == 0:  # child: a segfault or a hang here must not take the caller down
        code = 1
        try:
            faulthandler.disable()  # its crash is an outcome, told by its signal, not a traceback
            signal.alarm(max(1, int(timeout_s)))
            fn()
            code = 0
        finally:
            os._exit(code)
    how = ""
    seen: tuple[str, int] | None = None
    next_look = start + stuck_s
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        now = time.monotonic()
        if now - start > timeout_s + 5:
            how = "timeout"
        elif now >= next_look:
            next_look = now + stuck_s
            stuck, seen = deadlocked(pid, seen)
            how = "deadlock" if stuck else ""
        if how:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return ChildOutcome(how, f"after {now - start:.1f} s", time.monotonic() - start)
        time.sleep(poll_s)
    seconds = time.monotonic() - start
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        name = signal.Signals(sig).name
        return ChildOutcome("timeout" if sig == signal.SIGALRM else "signal", name, seconds)
    return ChildOutcome("exited", str(os.WEXITSTATUS(status)), seconds)
