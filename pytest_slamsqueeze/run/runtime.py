"""Where the runner lives: a runtime starts it from a spec file and hands back a process handle.

The orchestrator only ever passes a spec path and an artifact folder, so the
local runtime (a subprocess placed in the run's cgroup before it execs) and a
container runtime are interchangeable. Which program runs is the spec's
``system.runner`` (see :func:`runner_argv`): the Python runner, or a C++ one
built on ``native/slamsqueeze_runner.hpp``; a runtime does not care which.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from pytest_slamsqueeze.core.spec import RunSpec
from typing import TYPE_CHECKING, Callable, Protocol

if TYPE_CHECKING:
    from pytest_slamsqueeze.constraints.cgroups import Group

from pytest_slamsqueeze.core.procs import parent_death_signal


PYTHON_RUNNER = ("-m", "pytest_slamsqueeze.run.runner")


def runner_argv(spec_path: Path, python: str | None = None) -> list[str]:
    """The command that runs ``spec_path``: ``system.runner + [spec_path]``, or the Python runner.

    Every runtime starts exactly this (a container runtime maps its paths), so
    what runs does not depend on where it runs.
    """
    runner = list(RunSpec.read(spec_path).system.runner)
    if not runner:
        runner = [python or sys.executable, *PYTHON_RUNNER]
    return [*runner, str(spec_path)]


class RunnerHandle(Protocol):
    pid: int

    def poll(self) -> int | None: ...

    def terminate(self, grace_s: float = 5.0) -> int: ...


class Runtime(Protocol):
    """``start`` gets the run's group both ways: ``preexec`` joins a forked child to it (local),
    ``group`` is what a runtime that cannot fork the runner itself places it under (a
    container's ``--cgroup-parent``: ``pytest_slamsqueeze.run.podman``)."""

    name: str

    def start(self, spec_path: Path, out_dir: Path, env: dict[str, str],
              preexec: Callable[[], None] | None, group: "Group | None" = None) -> RunnerHandle: ...


class LocalProcess:
    """A runner subprocess in its own session, so a terminal's Ctrl-C reaches only pytest,
    which then stops the runner in order (SIGTERM, then SIGKILL)."""

    def __init__(self, popen: subprocess.Popen[bytes], log: object) -> None:
        self._popen = popen
        self._log = log
        self.pid = popen.pid

    def poll(self) -> int | None:
        code = self._popen.poll()
        if code is not None:
            self._close_log()
        return code

    def terminate(self, grace_s: float = 5.0) -> int:
        if self._popen.poll() is None:
            try:
                os.killpg(self._popen.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            deadline = time.monotonic() + grace_s
            while self._popen.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
            if self._popen.poll() is None:
                try:
                    os.killpg(self._popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        code = self._popen.wait()
        self._close_log()
        return code

    def _close_log(self) -> None:
        close = getattr(self._log, "close", None)
        if close:
            close()


class LocalRuntime:
    name = "local"

    def __init__(self, python: str | None = None) -> None:
        self.python = python or sys.executable

    def start(self, spec_path: Path, out_dir: Path, env: dict[str, str],
              preexec: Callable[[], None] | None, group: "Group | None" = None) -> LocalProcess:
        log = open(out_dir / "runner.log", "ab")
        full_env = dict(os.environ)
        full_env.update(env)
        full_env.setdefault("PYTHONUNBUFFERED", "1")
        popen = subprocess.Popen(
            runner_argv(spec_path, self.python),
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            env=full_env, cwd=str(out_dir), preexec_fn=preexec or parent_death_signal(), start_new_session=True,
        )
        return LocalProcess(popen, log)
