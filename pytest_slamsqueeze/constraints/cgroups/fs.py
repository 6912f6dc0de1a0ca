"""The cgroup filesystem as the package reads and writes it: files, parsed readings, and the
processes and directories of a tree (kill all, walk, remove)."""

from __future__ import annotations

import errno
import os
import signal
import time
from dataclasses import dataclass
from typing import Callable


class CgroupUnavailable(RuntimeError):
    """This host cannot give us cgroups (or a controller); the plugin skips with this reason."""


class CgroupError(RuntimeError):
    """A cgroup operation that should work did not (e.g. a group would not empty)."""


# --------------------------------------------------------------------------- file layer


class CgroupFS:
    """The only place that touches cgroupfs, so a test can substitute a faked tree.

    Reads and writes are single small ``os.read``/``os.write`` calls: the kernel
    parses one write as one command (``cgroup.procs``, ``io.max``), and readings
    are sampled every 10 ms, so no buffering layers and no subprocesses.
    """

    def read(self, path: str) -> str:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        try:
            chunks = []
            while True:
                chunk = os.read(fd, 65536)
                if not chunk:
                    break
                chunks.append(chunk)
            return b"".join(chunks).decode()
        finally:
            os.close(fd)

    def write(self, path: str, text: str) -> None:
        fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
        try:
            os.write(fd, text.encode())
        finally:
            os.close(fd)

    def mkdir(self, path: str) -> None:
        os.mkdir(path)

    def rmdir(self, path: str) -> None:
        os.rmdir(path)

    def exists(self, path: str) -> bool:
        return os.path.exists(path)

    def isdir(self, path: str) -> bool:
        return os.path.isdir(path)

    def subdirs(self, path: str) -> list[str]:
        try:
            with os.scandir(path) as it:
                return sorted(e.name for e in it if e.is_dir(follow_symlinks=False))
        except FileNotFoundError:
            return []

    def xattr(self, path: str, name: str) -> str | None:
        """An extended attribute of a cgroup dir (systemd marks delegated units with
        ``trusted.delegate``/``user.delegate`` = 1, systemd 251+); None when absent or unreadable."""
        try:
            return os.getxattr(path, name).decode(errors="replace")
        except (OSError, AttributeError):
            return None

    def writable(self, path: str) -> bool:
        return os.access(path, os.W_OK)


class SamplingFS(CgroupFS):
    """Reads through file descriptors kept open: a telemetry sample is a few ``pread`` calls.

    cgroupfs files re-generate their content on every read from offset 0, so
    one open per file serves every sample; at 10 ms sampling that halves the
    cost. Only for reading: writes go to a fresh descriptor as ever.
    """

    def __init__(self) -> None:
        self._fds: dict[str, int] = {}
        self._exists: dict[str, bool] = {}

    def read(self, path: str) -> str:
        fd = self._fds.get(path)
        if fd is None:
            fd = self._fds[path] = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
        chunks, offset = [], 0
        while True:
            chunk = os.pread(fd, 65536, offset)
            if not chunk:
                break
            chunks.append(chunk)
            offset += len(chunk)
        return b"".join(chunks).decode()

    def exists(self, path: str) -> bool:
        if path not in self._exists:
            self._exists[path] = os.path.exists(path)
        return self._exists[path]

    def close(self) -> None:
        for fd in self._fds.values():
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()


def unavailable_reason(err: OSError, what: str) -> str:
    """Say why in the words a user acts on: not root, read-only mount, or the errno."""
    if err.errno in (errno.EACCES, errno.EPERM):
        return f"cannot {what}: permission denied (cgroups need root or a delegated cgroup)"
    if err.errno == errno.EROFS:
        return f"cannot {what}: the cgroup filesystem is mounted read-only (e.g. an unprivileged container)"
    return f"cannot {what}: {err.strerror or err}"


# --------------------------------------------------------------------------- readings


@dataclass(frozen=True)
class Throttling:
    nr_periods: int
    nr_throttled: int
    throttled_ns: int


@dataclass(frozen=True)
class OomCounts:
    """``oom_kill``: processes the kernel killed for this group's limit. ``oom``: times the
    limit was hit and reclaim failed. ``limit_hits``: v1 ``memory.failcnt`` / v2 ``max``."""

    oom: int
    oom_kill: int
    limit_hits: int


@dataclass(frozen=True)
class IoBytes:
    read: int
    written: int


def parse_flat_keyed(text: str) -> dict[str, int]:
    """``key value`` lines (cpu.stat, memory.events, memory.oom_control)."""
    out: dict[str, int] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 2:
            try:
                out[parts[0]] = int(parts[1])
            except ValueError:
                pass
    return out


def parse_io_stat(text: str) -> IoBytes:
    """v2 ``io.stat``: ``MAJ:MIN rbytes=N wbytes=N rios=N ...`` per device, summed."""
    read = written = 0
    for line in text.splitlines():
        for field in line.split()[1:]:
            key, _, value = field.partition("=")
            if key == "rbytes":
                read += int(value)
            elif key == "wbytes":
                written += int(value)
    return IoBytes(read, written)


def parse_blkio_service_bytes(text: str) -> IoBytes:
    """v1 ``blkio.throttle.io_service_bytes``: ``MAJ:MIN Read N`` lines plus a ``Total``."""
    read = written = 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1] == "Read":
            read += int(parts[2])
        elif len(parts) == 3 and parts[1] == "Write":
            written += int(parts[2])
    return IoBytes(read, written)


# --------------------------------------------------------------------------- processes and directories of a tree


def _sigkill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def pids_below(fs: CgroupFS, dirs: list[str]) -> list[int]:
    found: set[int] = set()
    for top in dirs:
        for d in walk_dirs(fs, top):
            try:
                found.update(int(x) for x in fs.read(os.path.join(d, "cgroup.procs")).split())
            except OSError:
                continue
    return sorted(found)


def kill_tree(fs: CgroupFS, dirs: list[str], timeout: float = 5.0, label: str = "") -> list[int]:
    """SIGKILL every process in ``dirs`` and below, and wait until they are all gone.

    Works on whatever the directories offer, so it serves both live groups and
    the stale trees of dead sessions: v2's ``cgroup.kill`` kills a subtree in
    the kernel; on v1 the freezer is used first so nothing can fork while the
    loop runs, and every frozen cgroup below is thawed afterwards, because a
    frozen v1 task does not die until thawed (a paused workload). On v2 the
    kill goes through a frozen group, but the group would stay frozen (empty,
    ``cgroup.freeze`` 1) and freeze whatever joins it next: it is thawed too.
    """
    if not pids_below(fs, dirs):
        return []
    killed: set[int] = set()
    frozen: list[str] = []
    for top in dirs:
        kill_file = os.path.join(top, "cgroup.kill")
        state = os.path.join(top, "freezer.state")
        try:
            if fs.exists(kill_file):  # Linux 5.14+
                killed.update(pids_below(fs, [top]))
                fs.write(kill_file, "1")
            elif fs.exists(state):
                fs.write(state, "FROZEN")
                frozen.append(state)
        except OSError:
            pass
    for state in frozen:
        wait_for(lambda: fs.read(state).strip() == "FROZEN", 1.0)
    deadline = time.monotonic() + timeout
    while True:
        left = pids_below(fs, dirs)
        for pid in left:
            _sigkill(pid)
            killed.add(pid)
        for top in dirs:
            for d in walk_dirs(fs, top):
                state = os.path.join(d, "freezer.state")
                freeze = os.path.join(d, "cgroup.freeze")  # v2: a killed group would stay frozen, empty
                try:
                    if fs.exists(state) and fs.read(state).strip() != "THAWED":
                        fs.write(state, "THAWED")
                    if fs.exists(freeze) and fs.read(freeze).strip() == "1":
                        fs.write(freeze, "0")
                except OSError:
                    pass
        if not left:
            return sorted(killed)
        if time.monotonic() > deadline:
            raise CgroupError(f"cgroup {label or dirs[0]}: processes {left} survived SIGKILL "
                              f"for {timeout:.1f} s")
        time.sleep(0.005)


def walk_dirs(fs: CgroupFS, top: str) -> list[str]:
    """``top`` and every cgroup below it, parents before children."""
    if not fs.isdir(top):
        return []
    out = [top]
    for name in fs.subdirs(top):
        out.extend(walk_dirs(fs, os.path.join(top, name)))
    return out


def rmdir_retry(fs: CgroupFS, path: str, deadline: float) -> None:
    while True:
        try:
            fs.rmdir(path)
            return
        except FileNotFoundError:
            return
        except OSError as e:
            if e.errno not in (errno.EBUSY, errno.ENOTEMPTY) or time.monotonic() > deadline:
                raise CgroupError(f"cannot remove cgroup {path}: {e.strerror or e}") from e
            time.sleep(0.01)


def wait_for(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
