"""A killed harness takes its containers with it: a watchdog process per pytest (or xdist worker).

A local runner dies with pytest by itself (``PR_SET_PDEATHSIG``, ``core/procs.py``). A container
cannot: its processes are children of conmon, which podman detaches from the ``podman run`` CLI, and
the CLI runs in a session of its own. After ``kill -9`` of pytest the container ran on until its
sequence ended (a hung system: until its timeout), measuring into whatever ran next on the host.

**Why a watchdog on the host, tied to the harness's pid by a pidfd**, and not the runner inside
polling its parent through a mounted file, a pipe whose EOF means the harness is gone, or conmon's
exit command:

- the kernel says when the harness is gone: a pidfd (``pidfd_open``) becomes readable the moment
  that one process exits, whatever killed it, with no polling; it names the process, not the number
  (its start time is checked once the pidfd is open), so pid reuse cannot fool it. A pipe's EOF
  waits for every process that inherited its write end (a fork without exec keeps it).
- it does not depend on what runs in the container: the Python or the C++ runner, a system that
  hangs with its signals blocked, a container still being created. ``podman rm --force --time 0``
  SIGKILLs through runc whatever the container holds. A guard in the runner would be needed in both
  runners and would not exist before the runner starts; conmon's exit command runs when the
  container ends, not when the harness does.
- nothing is added to the container or the run's cgroup, so what a run measures is unchanged.
- it runs in a session of its own (``setsid``): a signal to pytest's process group (Ctrl-C, a CI
  runner killing the job's group) does not reach it; and it is in no run's group, so removing a
  group never kills it.

The harness tells it, one JSON line on its stdin, about each container *before* its ``podman
run`` starts (so a harness killed before the container exists is covered too), and about each one
that ended. When the harness dies with containers outstanding, the watchdog removes them and keeps
removing until no ``podman run`` of theirs is alive (a CLI still creating its container makes it
after the first sweep). It never signals the CLI: a podman killed in the middle of an operation can
leave a container's lock held. Then it removes the dead harness's cgroup trees (every session named
after its pid and start time, ``s<pid>-<start>``, in every hierarchy: what ``remove_stale`` removes
at the next session's start, limited to this one harness, so no other session's groups are touched),
so a killed run leaves no empty group behind either. What it removed goes into each run's folder
(``watchdog.txt``) and into a note that the next session's reaper reports (:func:`reported`, from
``podman.reap_stale``). If the watchdog itself is killed, the reaper still removes the containers by
their session label, and the groups as stale sessions.
"""

from __future__ import annotations

import atexit
import json
import os
import select
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterable

from pytest_slamsqueeze.constraints.cgroups.sessions import proc_starttime as _starttime

#: how long the watchdog keeps removing: a ``podman run`` that has not made its container by then is stuck
SWEEP_S = 60.0


def note_stem(pid: int, start: int | None) -> str:
    return f"{pid}-{start}"


# --------------------------------------------------------------------------- the harness's side


class Watchdog:
    """This process's watchdog: started on the first container, told about each one, stopped at exit.

    One per process (``for_this_process``): a fork gets its own, since the watchdog watches the
    pid that started it.
    """

    _mine: dict[int, "Watchdog"] = {}
    _made = threading.Lock()

    def __init__(self) -> None:
        self._owner = os.getpid()  # a fork that runs atexit must not stop its parent's watchdog
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: Path | None = None
        self._outstanding: dict[str, dict[str, str]] = {}

    @classmethod
    def for_this_process(cls) -> "Watchdog":
        with cls._made:
            dog = cls._mine.get(os.getpid())
            if dog is None:
                dog = cls._mine[os.getpid()] = cls()
                atexit.register(dog.close)
            return dog

    def arm(self, notes: Path) -> None:
        """Start the watchdog now (it idles until told), so its start-up is not inside the first run."""
        with self._lock:
            if self._proc is None or self._proc.poll() is not None:
                self._spawn(notes)

    def watch(self, name: str, session: str, out_dir: Path, notes: Path, exe: str) -> None:
        """Before ``podman run --name name`` starts: remove it if this process dies."""
        msg = {"op": "run", "name": name, "session": session, "out": str(out_dir), "notes": str(notes), "podman": exe}
        with self._lock:
            self._outstanding[name] = msg
            self._send(msg, notes)

    def release(self, name: str) -> None:
        """The container ended and was removed by the harness: nothing to do for it any more."""
        with self._lock:
            if self._outstanding.pop(name, None) is not None and self._proc is not None:
                self._send({"op": "end", "name": name}, None)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None and self._proc.poll() is None else None

    def _send(self, msg: dict[str, str], notes: Path | None) -> None:
        """One line to the watchdog; one that died (it should not) is started again and told everything."""
        for _ in range(2):
            if self._proc is None or self._proc.poll() is not None:
                if notes is None:
                    return
                self._spawn(notes)
                msg = {"op": "none"}  # _spawn sent every outstanding container, this one included
            assert self._proc is not None and self._proc.stdin is not None
            try:
                self._proc.stdin.write((json.dumps(msg) + "\n").encode())
                self._proc.stdin.flush()
                return
            except (BrokenPipeError, OSError):
                self._proc = None

    def _spawn(self, notes: Path) -> None:
        me = os.getpid()
        notes.mkdir(parents=True, exist_ok=True)
        self._log = notes / f"{note_stem(me, _starttime(me))}.log"
        with open(self._log, "ab") as log:
            # stdout/stderr to a log beside the notes: the harness's own may be pytest's capture file
            self._proc = subprocess.Popen(
                [sys.executable, "-m", __name__, str(me), str(_starttime(me)), str(notes)],
                stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                cwd="/")
        assert self._proc.stdin is not None
        for m in self._outstanding.values():
            self._proc.stdin.write((json.dumps(m) + "\n").encode())
        self._proc.stdin.flush()

    def close(self) -> None:
        """At exit: with nothing outstanding the watchdog just ends; with containers still running
        (an exit in the middle of a run) the pipe closes without ``exit`` and it removes them once
        this process is gone."""
        if os.getpid() != self._owner:
            return
        with self._lock:
            proc, self._proc = self._proc, None
            if proc is None or proc.stdin is None:
                return
            try:
                if not self._outstanding:
                    proc.stdin.write(b'{"op": "exit"}\n')
                proc.stdin.close()
            except OSError:
                pass
            if not self._outstanding:
                try:
                    proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()
                try:  # an empty log says nothing; one with a traceback stays for the reaper to show
                    if self._log is not None and self._log.stat().st_size == 0:
                        self._log.unlink()
                except OSError:
                    pass


# --------------------------------------------------------------------------- the watchdog's side


def _open_pidfd(pid: int, start: int) -> int | None:
    """A pidfd for the harness, or None when it is already gone (or this kernel has no pidfds: -1)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return None
    except (AttributeError, OSError):
        return -1 if _starttime(pid) == start else None
    if _starttime(pid) != start:  # the number was reused before we looked: the harness is gone
        os.close(fd)
        return None
    return fd


def _apply(lines: Iterable[bytes], runs: dict[str, dict[str, str]]) -> bool:
    """Apply the harness's messages; True on ``exit`` (a clean stop)."""
    for line in lines:
        try:
            msg = json.loads(line)
        except ValueError:
            continue  # a line cut short by the harness's death
        op = msg.get("op")
        if op == "run":
            runs[msg["name"]] = msg
        elif op == "end":
            runs.pop(msg.get("name", ""), None)
        elif op == "exit":
            return True
    return False


def wait_for_death(pid: int, start: int, inp: int, runs: dict[str, dict[str, str]]) -> bool:
    """Block until the harness is gone (True) or says ``exit`` (False), keeping ``runs`` current."""
    fd = _open_pidfd(pid, start)
    poller = select.poll()
    poller.register(inp, select.POLLIN)
    if fd is not None and fd >= 0:
        poller.register(fd, select.POLLIN)
    buf, reading = b"", True
    while fd is not None:
        for ready, _ in poller.poll(None if fd >= 0 else 200):
            if ready == fd:
                fd = None
                break
            data = os.read(inp, 65536)
            if not data:  # the harness closed its end: it is exiting (or gone); the pidfd says which
                poller.unregister(inp)
                reading = False
                continue
            *lines, buf = (buf + data).split(b"\n")
            if _apply(lines, runs):
                return False
        if fd == -1 and _starttime(pid) != start:
            fd = None
    if reading:  # what the harness wrote before it died is still in the pipe
        os.set_blocking(inp, False)
        try:
            while data := os.read(inp, 65536):
                buf += data
        except BlockingIOError:
            pass
        if _apply(buf.split(b"\n"), runs):
            return False
    return True


def _clis(names: set[str]) -> list[int]:
    """Pids of the ``podman run --name NAME`` processes still alive for ``names``."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                argv = fh.read().split(b"\0")
        except OSError:
            continue
        if not argv or os.path.basename(argv[0]) != b"podman" or b"--name" not in argv:
            continue
        at = argv.index(b"--name")
        if at + 1 < len(argv) and argv[at + 1].decode(errors="replace") in names and _starttime(int(entry)):
            found.append(int(entry))
    return found


def sweep(runs: dict[str, dict[str, str]], bound_s: float = SWEEP_S) -> tuple[list[str], list[str], float]:
    """Remove the containers of ``runs`` until none exists and no ``podman run`` of theirs is alive.

    Returns (removed names, problems, seconds taken)."""
    t0 = time.monotonic()
    names = set(runs)
    exe = next(iter(runs.values())).get("podman", "podman")
    removed: set[str] = set()
    problems: list[str] = []
    while True:
        clis = _clis(names)
        try:
            res = subprocess.run([exe, "rm", "--force", "--ignore", "--time", "0", *sorted(names)],
                                 capture_output=True, text=True, timeout=60)
            gone = {line.strip() for line in res.stdout.splitlines()} & names
            problems = [res.stderr.strip()[-300:]] if res.returncode != 0 else []
        except (OSError, subprocess.TimeoutExpired) as exc:
            gone, problems = set(), [str(exc)]
        removed |= gone
        if not clis and not gone and not problems:
            break
        if time.monotonic() - t0 > bound_s:
            problems.append(f"podman run still alive after {bound_s:.0f} s: pids {clis}" if clis else
                            "containers could not be removed")
            break
        time.sleep(0.05 if clis else 0.2)
    return sorted(removed), problems, time.monotonic() - t0


def remove_groups(pid: int, start: int) -> list[str]:
    """The dead harness's cgroup trees, once its containers are gone: ``remove_stale``'s messages."""
    from pytest_slamsqueeze.constraints.cgroups import CgroupUnavailable, detect, remove_stale
    from pytest_slamsqueeze.run.podman_setup import spanning

    try:
        return remove_stale(spanning(detect()), owner=(pid, start))
    except CgroupUnavailable:  # no cgroups here: no trees either
        return []
    except OSError as exc:
        return [f"PROBLEMS: its cgroup trees: {exc}"]


def report(pid: int, start: int, runs: dict[str, dict[str, str]], removed: list[str], problems: list[str],
           took: float, groups: Iterable[str] = (), notes: str | None = None) -> str:
    """Say what was done: in each run's folder and in a note per notes folder (the runs', ``notes``) for the
    next session. ``groups``: what :func:`remove_groups` said."""
    if runs:
        sessions = sorted({r.get("session", "?") for r in runs.values()})
        line = (f"the harness (pid {pid}, session {', '.join(sessions)}) died during a container run; its watchdog "
                f"removed {len(removed)} container(s) {took:.1f} s later: {', '.join(removed) or '-'}"
                + (f"; PROBLEMS: {'; '.join(problems)}" if problems else ""))
    else:
        line = f"the harness (pid {pid}) died with no container run outstanding"
    line += "".join(f"; then {m.removeprefix('slamsqueeze: ')}" for m in groups)
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    for folder in sorted({r["out"] for r in runs.values() if r.get("out")}):
        try:
            with open(Path(folder) / "watchdog.txt", "a") as fh:
                fh.write(f"{stamp} {line}\n")
        except OSError:
            pass
    for notes in sorted({r["notes"] for r in runs.values() if r.get("notes")} | ({notes} if notes else set())):
        try:
            Path(notes).mkdir(parents=True, exist_ok=True)
            with open(Path(notes) / f"{note_stem(pid, start)}.txt", "a") as fh:
                fh.write(line + "\n")
        except OSError:
            pass
    return line


def reported(notes: Path) -> list[str]:
    """What the watchdogs of harnesses that are gone did (and a watchdog's own error output), once:
    the notes are removed when read. For the next session's reaper."""
    messages: list[str] = []
    try:
        entries = sorted(Path(notes).iterdir())
    except OSError:
        return messages
    for path in entries:
        pid, _, start = path.stem.partition("-")
        if path.suffix not in (".txt", ".log") or not pid.isdigit() or str(_starttime(int(pid))) == start:
            continue  # not a note, or its harness is alive
        try:
            text = path.read_text(errors="replace").strip()
            path.unlink()
        except OSError:
            continue
        if path.suffix == ".txt":
            messages += [f"slamsqueeze: {line}" for line in text.splitlines()]
        elif text:
            messages.append(f"slamsqueeze: the watchdog of harness pid {pid} wrote (PROBLEMS): {text[-300:]}")
    return messages


def main(argv: list[str] | None = None) -> int:
    """``python -m pytest_slamsqueeze.run.podman_watchdog PID STARTTIME [NOTES]``, started by :class:`Watchdog`."""
    args = list(sys.argv[1:] if argv is None else argv)
    pid, start = int(args[0]), int(args[1])
    runs: dict[str, Any] = {}
    if not wait_for_death(pid, start, sys.stdin.fileno(), runs):
        return 0
    removed, problems, took = sweep(runs) if runs else ([], [], 0.0)
    groups = remove_groups(pid, start)  # after the containers: podman no longer holds any of them
    if runs or groups:  # the log stays for tracebacks: the reaper shows one
        report(pid, start, runs, removed, problems, took, groups, args[2] if len(args) > 2 else None)
    return 1 if problems or any("PROBLEMS" in m for m in groups) else 0


if __name__ == "__main__":
    sys.exit(main())
