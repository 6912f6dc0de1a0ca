"""What every subprocess workload shares (stress-ng, SqueezeGPU, the co-tenant).

Start in a new session inside the workload's cgroup, stop the whole process
group with SIGTERM then SIGKILL, report the pids. Specs are checked by the
workload schema (``schema.parse``), whose messages name the field.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Callable

import psutil

from pytest_slamsqueeze.constraints.workloads.base import WorkloadContext, WorkloadError

STOP_GRACE_S = 3.0


class SpecError(WorkloadError, ValueError):
    """A workload spec that cannot be run as written; the message names the field."""


# --------------------------------------------------------------------------- processes


class ProcessWorkload:
    """A workload that is one subprocess (and whatever it forks), logged to ``workload-<name>.log``.

    The process starts a new session, so it and its children form one process
    group that ``stop`` can signal at once, even after the leader has died and
    left its workers to init. ``preexec`` (the cgroup join) runs in the child
    before exec, so no instruction of the workload runs outside its group.
    """

    def __init__(self, name: str, ctx: WorkloadContext) -> None:
        self.name = name
        self.ctx = ctx
        self.log_path = Path(ctx.out_dir) / f"workload-{name}.log"
        self.cmd: list[str] = []
        self._proc: subprocess.Popen[bytes] | None = None
        self._started_at: float | None = None
        self._stopped_at: float | None = None
        self._killed = False

    def command(self) -> list[str]:
        raise NotImplementedError

    def checked(self, spec: dict[str, Any], kind: str) -> Any:
        """``spec`` as the workload schema's model of ``kind`` (defaults filled in); SpecError names the field.

        Sets ``spec`` and ``where`` (how messages name this workload).
        """
        from pytest_slamsqueeze.constraints.workloads import schema  # not at import: subprocesses need no pydantic

        self.spec = spec
        self.where = f"workload {self.name!r} ({kind})"
        return schema.parse({**spec, "kind": kind}, self.where, SpecError)

    def start(self, preexec: Callable[[], None] | None) -> None:
        if self._proc is not None:
            raise WorkloadError(f"workload {self.name} was already started")
        self.cmd = self.command()
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "wb") as log:
            try:
                self._proc = subprocess.Popen(
                    self.cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                    preexec_fn=preexec, start_new_session=True, cwd=self.log_path.parent,
                    close_fds=True)
            except FileNotFoundError as e:
                raise WorkloadError(f"workload {self.name}: cannot run {self.cmd[0]}: {e}") from e
            except subprocess.SubprocessError as e:  # preexec failed: the cgroup join did not work
                raise WorkloadError(f"workload {self.name}: could not start in its cgroup: {e}") from e
        self._started_at = time.monotonic()

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def _group_alive(self) -> bool:
        if self._proc is None:
            return False
        try:
            os.killpg(self._proc.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return bool(self._group_members())

    def _group_members(self) -> set[int]:
        """Live (non-zombie) processes of our process group, the leader excluded."""
        if self._proc is None:
            return set()
        pgid = self._proc.pid
        out: set[int] = set()
        for p in psutil.process_iter(["status"]):
            try:
                if p.pid != pgid and os.getpgid(p.pid) == pgid and p.info["status"] != psutil.STATUS_ZOMBIE:
                    out.add(p.pid)
            except (ProcessLookupError, psutil.Error, OSError):
                continue
        return out

    def _signal_group(self, sig: int) -> None:
        assert self._proc is not None
        try:
            os.killpg(self._proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """SIGTERM to the whole group, up to ``grace_s`` to exit, then SIGKILL; idempotent.

        A workload whose cgroup is frozen cannot act on either signal (v1
        freezer); the orchestrator thaws the group before it calls this.
        """
        proc = self._proc
        if proc is None or (self._stopped_at is not None and not self._group_alive()):
            return
        if proc.poll() is None or self._group_alive():
            self._signal_group(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            try:
                proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                pass
            while self._group_alive() and time.monotonic() < deadline:
                time.sleep(0.02)
            if proc.poll() is None or self._group_alive():
                self._killed = True
                self._signal_group(signal.SIGKILL)
                try:
                    proc.wait(timeout=grace_s)
                except subprocess.TimeoutExpired:
                    pass
                deadline = time.monotonic() + grace_s
                while self._group_alive() and time.monotonic() < deadline:
                    time.sleep(0.01)
        self._stopped_at = time.monotonic()

    def pids(self) -> set[int]:
        """The leader and all its descendants; after the leader died, what is left of its group."""
        if self._proc is None:
            return set()
        if self._proc.poll() is None:
            try:
                leader = psutil.Process(self._proc.pid)
                return {leader.pid} | {c.pid for c in leader.children(recursive=True)}
            except psutil.NoSuchProcess:
                pass
        return self._group_members()

    def exit_info(self) -> dict[str, Any]:
        out: dict[str, Any] = {"command": shlex.join(self.cmd) if self.cmd else None, "log": str(self.log_path)}
        if self._proc is None:
            out["state"] = "not started"
            return out
        out["pid"] = self._proc.pid
        code = self._proc.poll()
        if code is None:
            out["state"] = "running"
        else:
            out["state"] = "exited"
            out["exit_code"] = code
            if code < 0:
                out["signal"] = signal.Signals(-code).name
            out["killed"] = self._killed
        if self._started_at is not None:
            end = self._stopped_at if self._stopped_at is not None else time.monotonic()
            out["ran_s"] = round(end - self._started_at, 3)
        return out

    def log_tail(self, lines: int = 20) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])
