"""A system's last call in a forked child: a deadlock is seen at once, not after the alarm."""

from __future__ import annotations

import ctypes
import os
import threading
import time

from pytest_slamsqueeze.core import isolated


def test_a_lock_held_by_another_thread_at_the_fork_is_a_deadlock_seen_in_a_second() -> None:
    """The child inherits the lock locked and no thread to release it: the ORB-SLAM3 save hang."""
    lock = threading.Lock()
    held, release = threading.Event(), threading.Event()

    def holder() -> None:
        with lock:
            held.set()
            release.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    held.wait(5)
    try:
        out = isolated.call_in_child(lambda: lock.acquire() and None, timeout_s=30)
    finally:
        release.set()
        t.join()
    assert out.how == "deadlock" and not out.ok
    assert out.seconds < 3, out


def test_a_healthy_call_a_crash_and_a_busy_loop_are_told_apart() -> None:
    path = f"/tmp/slamsqueeze-isolated-{os.getpid()}"
    ok = isolated.call_in_child(lambda: open(path, "w").write("saved"), timeout_s=5)
    assert ok.ok and open(path).read() == "saved"
    os.unlink(path)
    crash = isolated.call_in_child(lambda: ctypes.string_at(0), timeout_s=5)
    assert (crash.how, crash.detail) == ("signal", "SIGSEGV")
    raised = isolated.call_in_child(lambda: 1 / 0, timeout_s=5)
    assert (raised.how, raised.detail, raised.ok) == ("exited", "1", False)
    start = time.monotonic()
    busy = isolated.call_in_child(_spin, timeout_s=1)
    assert busy.how == "timeout", busy  # running, not asleep: the alarm ends it, not the deadlock check
    assert 0.9 < time.monotonic() - start < 4


def _spin() -> None:
    while True:
        pass


def _spin_until(stop: threading.Event) -> None:
    while not stop.is_set():
        pass


def test_the_fork_waits_for_the_systems_threads_to_be_quiet() -> None:
    before = isolated.threads()
    assert os.getpid() in before
    stop = threading.Event()
    spinner = threading.Thread(target=_spin_until, args=(stop,))  # it runs: it may hold a lock
    spinner.start()
    try:
        assert isolated.wait_for_quiet_threads(before, timeout_s=0.5), "a busy thread is reported at the timeout"
    finally:
        stop.set()
        spinner.join()
    idle = threading.Thread(target=threading.Event().wait, args=(3,))
    idle.start()  # a pool thread asleep in its wait: quiet, though it lives on
    start = time.monotonic()
    assert isolated.wait_for_quiet_threads(before, quiet_s=0.1, timeout_s=5) == set()
    assert time.monotonic() - start < 1.5
