"""Child processes that cannot outlive the process that started them.

After ``kill -9`` of pytest nothing is left to stop the runner or the
workloads; a hung system would run on until someone reaps it. A child armed
with ``PR_SET_PDEATHSIG`` gets SIGKILL from the kernel the moment its parent
(the thread that forked it) dies, so it ends by itself within milliseconds.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
from typing import Callable

PR_SET_PDEATHSIG = 1
PR_GET_PDEATHSIG = 2

try:
    _prctl = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl
    _prctl.restype = ctypes.c_int
except (OSError, AttributeError):  # not Linux
    _prctl = None


def parent_death_signal(sig: int = signal.SIGKILL) -> Callable[[], None]:
    """A ``preexec_fn`` part: the child gets ``sig`` when its parent dies (Linux; a no-op elsewhere).

    The parent may die between ``fork`` and ``prctl``; the child then sees a
    new parent and exits at once instead of running as an orphan.
    """
    parent = os.getpid()
    prctl = _prctl
    if prctl is None or not sys.platform.startswith("linux"):
        return lambda: None

    def arm() -> None:
        prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os._exit(128 + int(sig))

    return arm


def death_signal_of(pid: int | None = None) -> int:
    """The parent-death signal armed in this process (0: none); for tests of the children."""
    if _prctl is None:
        return 0
    out = ctypes.c_int(0)
    _prctl(PR_GET_PDEATHSIG, ctypes.byref(out), 0, 0, 0)
    return out.value


def stat_fields(pid: int | str) -> list[str] | None:
    """The fields of ``/proc/PID/stat`` after ``(comm)`` (which may hold spaces and ')'), from the state
    letter on; None when the process (or thread: /proc/TID is there, unlisted) is gone."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
    except OSError:
        return None
    return stat[stat.rfind(")") + 2:].split()
