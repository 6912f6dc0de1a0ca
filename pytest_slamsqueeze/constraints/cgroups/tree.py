"""Control groups for runs and workloads: one interface over cgroup v1 and v2.

Caps, the freezer and CPU accounting all come from cgroups, and the two
versions disagree on nearly every file name. Everything version-specific lives
here, so ``caps``, telemetry and the orchestrator see one ``Group`` whatever the
host runs:

- v2 (most machines): one directory per group; controllers are enabled for it
  in every parent's ``cgroup.subtree_control``.
- v1 (this machine family): one directory per controller hierarchy (cpu,
  cpuacct, memory, blkio, freezer, pids, cpuset), mounted separately; a group
  is the same relative path in each of them.

Ownership (which session a tree belongs to, and removing the trees of dead
sessions) is ``sessions`` beside this module.

All file access goes through ``CgroupFS`` so tests can point the backend at a
faked cgroupfs (a plain directory tree) and model what the kernel does on
``mkdir`` and ``write``.
"""

from __future__ import annotations

import errno
import os
import re
import signal
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Callable

DEFAULT_ROOT = "/sys/fs/cgroup"
TREE = "slamsqueeze"
V1_CONTROLLERS = ("cpu", "cpuacct", "memory", "blkio", "freezer", "pids", "cpuset")
V2_CONTROLLERS = ("cpu", "memory", "io", "pids", "cpuset")
UNIFIED = "unified"  # the one hierarchy key of a v2 backend

SESSION_RE = re.compile(r"^s(\d+)-(\d+)(?:-\d+)?$")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
# v1 reports "no limit" as the largest page-aligned 64-bit value.
V1_UNLIMITED = 1 << 62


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


def _unavailable_reason(err: OSError, what: str) -> str:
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


# --------------------------------------------------------------------------- groups


class Group(ABC):
    """One logical cgroup, spanning every hierarchy the backend has.

    ``paths`` maps a hierarchy key (a v1 controller name, or ``UNIFIED``) to
    this group's directory in it.
    """

    version: int

    def __init__(self, backend: "Backend", name: str, paths: dict[str, str]) -> None:
        self.backend = backend
        self.fs = backend.fs
        self.name = name
        self.paths = dict(paths)
        self.removed = False
        self._procs_files = sorted({os.path.join(p, "cgroup.procs") for p in self.paths.values()})

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name} {sorted(set(self.paths.values()))}>"

    def sampling_view(self) -> "Group":
        """The same group, reading through kept-open descriptors (``SamplingFS``); ``close_view`` ends it."""
        view = type(self)(self.backend, self.name, self.paths)
        view.fs = SamplingFS()
        return view

    def close_view(self) -> None:
        close = getattr(self.fs, "close", None)
        if close is not None and self.fs is not self.backend.fs:
            close()

    # -- files
    @abstractmethod
    def dir(self, controller: str) -> str:
        """The directory holding ``controller``'s files; CgroupUnavailable if the host lacks it."""

    def has(self, controller: str) -> bool:
        return controller in self.backend.controllers

    def file(self, controller: str, name: str) -> str:
        return os.path.join(self.dir(controller), name)

    def read(self, controller: str, name: str) -> str:
        return self.fs.read(self.file(controller, name))

    def write(self, controller: str, name: str, text: str) -> None:
        self.fs.write(self.file(controller, name), text)

    def exists(self, controller: str, name: str) -> bool:
        return controller in self.backend.controllers and self.fs.exists(self.file(controller, name))

    # -- membership
    def add_pid(self, pid: int) -> None:
        """Move a running process (all its threads) into the group in every hierarchy."""
        for path in self._procs_files:
            self.fs.write(path, str(pid))

    def preexec(self) -> Callable[[], None]:
        """A ``preexec_fn`` that moves the forked child into the group before it execs.

        The child then runs its very first instruction of the new program under
        the caps and in the accounting, so no start-up CPU escapes. It only uses
        ``os.open``/``os.write`` on precomputed paths: after ``fork`` in a
        threaded parent, nothing that takes locks is safe.
        """
        files = [os.fsencode(p) for p in self._procs_files]
        write_flags = os.O_WRONLY | os.O_CLOEXEC

        def join() -> None:
            pid = str(os.getpid()).encode()
            for path in files:
                fd = os.open(path, write_flags)
                try:
                    os.write(fd, pid)
                finally:
                    os.close(fd)

        return join

    def pids(self, recursive: bool = True) -> list[int]:
        """Processes in the group (union over hierarchies; with sub-groups if recursive)."""
        dirs = sorted(set(self.paths.values()))
        if recursive:
            return pids_below(self.fs, dirs)
        found: set[int] = set()
        for d in dirs:
            try:
                found.update(int(x) for x in self.fs.read(os.path.join(d, "cgroup.procs")).split())
            except OSError:
                continue
        return sorted(found)

    procs = pids

    def kill_all(self, timeout: float = 5.0) -> list[int]:
        """SIGKILL every process in the group (sub-groups too) and wait until none is left.

        Returns the pids killed; raises CgroupError if some survive ``timeout``
        (a task stuck in the kernel, D state).
        """
        return kill_tree(self.fs, sorted(set(self.paths.values())), timeout, label=self.name)

    # -- freezer
    @abstractmethod
    def freeze(self, timeout: float = 2.0) -> None:
        """Stop every process in the group (a workload paused by a scenario)."""

    @abstractmethod
    def thaw(self, timeout: float = 2.0) -> None: ...

    @abstractmethod
    def frozen(self) -> bool: ...

    # -- readings (cheap: one or two small file reads each)
    @abstractmethod
    def cpu_usage_ns(self) -> int: ...

    @abstractmethod
    def throttling(self) -> Throttling: ...

    @abstractmethod
    def memory_current(self) -> int: ...

    @abstractmethod
    def memory_peak(self) -> int | None:
        """High-water mark in bytes; None where the kernel lacks it (v2 before 5.19)."""

    @abstractmethod
    def oom_counts(self) -> OomCounts: ...

    @abstractmethod
    def io_bytes(self) -> IoBytes: ...

    # -- removal
    def remove(self, timeout: float = 5.0, kill: bool = True) -> None:
        """Remove the group's directories in every hierarchy (sub-groups first).

        With ``kill`` (the default) whatever still runs inside is killed first,
        so a removed group never leaves a process behind; rmdir is retried
        briefly because a killed task leaves the cgroup a moment after it dies.
        """
        if self.removed:
            return
        if kill:
            self.kill_all(timeout=timeout)
        deadline = time.monotonic() + timeout
        for d in sorted(set(self.paths.values())):
            for sub in reversed(walk_dirs(self.fs, d)):
                rmdir_retry(self.fs, sub, deadline)
        self.removed = True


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
    frozen v1 task does not die until thawed (a paused workload).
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
        _wait_for(lambda: fs.read(state).strip() == "FROZEN", 1.0)
    deadline = time.monotonic() + timeout
    while True:
        left = pids_below(fs, dirs)
        for pid in left:
            _sigkill(pid)
            killed.add(pid)
        for top in dirs:
            for d in walk_dirs(fs, top):
                state = os.path.join(d, "freezer.state")
                try:
                    if fs.exists(state) and fs.read(state).strip() != "THAWED":
                        fs.write(state, "THAWED")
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


def _wait_for(predicate: Callable[[], bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)


class V1Group(Group):
    version = 1

    def dir(self, controller: str) -> str:
        if controller == "io":
            controller = "blkio"
        try:
            return self.paths[controller]
        except KeyError:
            raise CgroupUnavailable(
                f"cgroup v1 hierarchy '{controller}' is not mounted on this host") from None

    def freeze(self, timeout: float = 2.0) -> None:
        path = self.file("freezer", "freezer.state")
        self.fs.write(path, "FROZEN")
        if not _wait_for(lambda: self.fs.read(path).strip() == "FROZEN", timeout):
            raise CgroupError(f"cgroup {self.name} did not freeze within {timeout} s "
                              f"(freezer.state: {self.fs.read(path).strip()})")

    def thaw(self, timeout: float = 2.0) -> None:
        path = self.file("freezer", "freezer.state")
        self.fs.write(path, "THAWED")
        if not _wait_for(lambda: self.fs.read(path).strip() == "THAWED", timeout):
            raise CgroupError(f"cgroup {self.name} did not thaw within {timeout} s")

    def frozen(self) -> bool:
        return self.read("freezer", "freezer.state").strip() == "FROZEN"

    def cpu_usage_ns(self) -> int:
        return int(self.read("cpuacct", "cpuacct.usage"))

    def throttling(self) -> Throttling:
        s = parse_flat_keyed(self.read("cpu", "cpu.stat"))
        return Throttling(s.get("nr_periods", 0), s.get("nr_throttled", 0), s.get("throttled_time", 0))

    def memory_current(self) -> int:
        return int(self.read("memory", "memory.usage_in_bytes"))

    def memory_peak(self) -> int | None:
        return int(self.read("memory", "memory.max_usage_in_bytes"))

    def oom_counts(self) -> OomCounts:
        ctl = parse_flat_keyed(self.read("memory", "memory.oom_control"))
        failcnt = int(self.read("memory", "memory.failcnt"))
        memsw = os.path.join(self.dir("memory"), "memory.memsw.failcnt")
        if self.fs.exists(memsw):  # with memsw = limit, the memsw counter is the one that trips
            failcnt = max(failcnt, int(self.fs.read(memsw)))
        # v1 counts only kills (kernel 4.13+); failcnt counts every time the limit was hit.
        kills = ctl.get("oom_kill", 0)
        return OomCounts(oom=kills, oom_kill=kills, limit_hits=failcnt)

    def io_bytes(self) -> IoBytes:
        d = self.dir("blkio")
        recursive = os.path.join(d, "blkio.throttle.io_service_bytes_recursive")
        path = recursive if self.fs.exists(recursive) else os.path.join(d, "blkio.throttle.io_service_bytes")
        return parse_blkio_service_bytes(self.fs.read(path))


class V2Group(Group):
    version = 2

    def dir(self, controller: str) -> str:
        if controller == "blkio":
            controller = "io"
        if controller not in ("cgroup", "cpuacct") and controller not in self.backend.controllers:
            raise CgroupUnavailable(self.backend.missing.get(
                controller, f"cgroup v2 controller '{controller}' is not available"))
        return self.paths[UNIFIED]

    def has(self, controller: str) -> bool:
        return controller in ("cgroup", "cpuacct", "freezer") or controller in self.backend.controllers

    def _events(self) -> dict[str, int]:
        return parse_flat_keyed(self.read("cgroup", "cgroup.events"))

    def freeze(self, timeout: float = 2.0) -> None:
        self.write("cgroup", "cgroup.freeze", "1")
        if not _wait_for(lambda: self._events().get("frozen") == 1, timeout):
            raise CgroupError(f"cgroup {self.name} did not freeze within {timeout} s")

    def thaw(self, timeout: float = 2.0) -> None:
        self.write("cgroup", "cgroup.freeze", "0")
        if not _wait_for(lambda: self._events().get("frozen", 0) == 0, timeout):
            raise CgroupError(f"cgroup {self.name} did not thaw within {timeout} s")

    def frozen(self) -> bool:
        return self._events().get("frozen") == 1

    def _cpu_stat(self) -> dict[str, int]:
        # cpu.stat's usage lines exist even without the cpu controller enabled.
        return parse_flat_keyed(self.read("cgroup", "cpu.stat"))

    def cpu_usage_ns(self) -> int:
        return self._cpu_stat()["usage_usec"] * 1000

    def throttling(self) -> Throttling:
        s = self._cpu_stat()
        return Throttling(s.get("nr_periods", 0), s.get("nr_throttled", 0), s.get("throttled_usec", 0) * 1000)

    def memory_current(self) -> int:
        return int(self.read("memory", "memory.current"))

    def memory_peak(self) -> int | None:
        path = self.file("memory", "memory.peak")
        return int(self.fs.read(path)) if self.fs.exists(path) else None

    def oom_counts(self) -> OomCounts:
        ev = parse_flat_keyed(self.read("memory", "memory.events"))
        return OomCounts(oom=ev.get("oom", 0), oom_kill=ev.get("oom_kill", 0), limit_hits=ev.get("max", 0))

    def io_bytes(self) -> IoBytes:
        return parse_io_stat(self.read("io", "io.stat"))


# --------------------------------------------------------------------------- backends


def _read_self_cgroup() -> str:
    with open("/proc/self/cgroup") as f:
        return f.read()


def _mountinfo() -> list[tuple[str, str, str, str]]:
    """(mount root, mount point, fs type, super options) per mount."""
    out = []
    try:
        with open("/proc/self/mountinfo") as f:
            for line in f:
                left, _, right = line.partition(" - ")
                lf, rf = left.split(), right.split()
                if len(lf) >= 5 and len(rf) >= 3:
                    out.append((_unescape(lf[3]), _unescape(lf[4]), rf[0], rf[2]))
    except OSError:
        pass
    return out


def _unescape(s: str) -> str:
    return re.sub(r"\\([0-7]{3})", lambda m: chr(int(m.group(1), 8)), s)


class Backend(ABC):
    """A detected cgroup version, the hierarchies it uses and where our tree goes."""

    version: int
    group_class: type[Group]

    def __init__(self, fs: CgroupFS, mounts: dict[str, str], bases: dict[str, str],
                 controllers: frozenset[str], missing: dict[str, str]) -> None:
        self.fs = fs
        self.mounts = mounts  # hierarchy key -> mount point
        self.bases = bases  # hierarchy key -> the cgroup dir our tree goes under
        self.controllers = controllers
        self.missing = missing  # controller -> why it is unavailable

    def __repr__(self) -> str:
        return f"<cgroup v{self.version} {sorted(self.controllers)} under {sorted(set(self.bases.values()))}>"

    def tree_dirs(self) -> dict[str, str]:
        return {k: os.path.join(b, TREE) for k, b in self.bases.items()}

    def unique(self, dirs: dict[str, str]) -> dict[str, str]:
        """One key per distinct directory (v1 co-mounts such as ``cpu,cpuacct``)."""
        seen: dict[str, str] = {}
        for k, d in dirs.items():
            if d not in seen.values():
                seen[k] = d
        return seen

    def make_dir(self, parent: str, name: str) -> str:
        """Create one cgroup below ``parent`` (exists_ok), initialised for use."""
        path = os.path.join(parent, name)
        try:
            self.fs.mkdir(path)
        except FileExistsError:
            pass
        except FileNotFoundError:
            raise  # the parent went away (another session removed the shared tree): retry
        except OSError as e:
            raise CgroupUnavailable(_unavailable_reason(e, f"create cgroup {path}")) from e
        self.init_dir(parent, path)
        return path

    @abstractmethod
    def init_dir(self, parent: str, path: str) -> None:
        """What a fresh cgroup needs before it can hold processes."""

    def group(self, name: str, paths: dict[str, str]) -> Group:
        return self.group_class(self, name, paths)

    def search_roots(self) -> list[str]:
        """Where stale trees of other sessions may hide: every hierarchy's mount point."""
        return sorted(set(self.mounts.values()))


class V1Backend(Backend):
    version = 1
    group_class = V1Group

    def init_dir(self, parent: str, path: str) -> None:
        # A new v1 cpuset has no cpus and no mems and refuses tasks until given some.
        if self.mounts.get("cpuset") and path.startswith(self.mounts["cpuset"] + os.sep):
            for name in ("cpuset.cpus", "cpuset.mems"):
                mine = os.path.join(path, name)
                if self.fs.exists(mine) and not self.fs.read(mine).strip():
                    self.fs.write(mine, self.fs.read(os.path.join(parent, name)).strip())


class V2Backend(Backend):
    version = 2
    group_class = V2Group

    def init_dir(self, parent: str, path: str) -> None:
        pass

    def enable_controllers(self, path: str) -> None:
        """Enable our controllers in ``path``'s subtree_control so its children get them.

        One write for all first (the common case); if the kernel refuses it,
        one at a time so a single unavailable controller (cpu with realtime
        tasks, cpuset) does not cost the others, which are recorded as missing.
        """
        available = set(self.fs.read(os.path.join(path, "cgroup.controllers")).split())
        ctl_file = os.path.join(path, "cgroup.subtree_control")
        enabled = set(self.fs.read(ctl_file).split())
        for c in sorted(self.controllers - available):
            self.controllers = self.controllers - {c}
            self.missing[c] = (f"cgroup v2 controller '{c}' is not delegated to {path} "
                               "(its parent's cgroup.subtree_control lacks it)")
        want = [c for c in V2_CONTROLLERS if c in self.controllers and c not in enabled]
        if not want:
            return
        try:
            self.fs.write(ctl_file, " ".join("+" + c for c in want))
            return
        except OSError as e:
            if e.errno == errno.EBUSY:
                raise CgroupUnavailable(
                    f"cannot enable cgroup v2 controllers in {path}: it holds processes "
                    "(v2's no-internal-processes rule); run pytest in a delegated cgroup, "
                    "e.g. `systemd-run --scope -p Delegate=yes pytest ...`") from e
            if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                raise CgroupUnavailable(_unavailable_reason(e, f"write {ctl_file}")) from e
        for c in want:
            try:
                self.fs.write(ctl_file, "+" + c)
            except OSError as e:
                self.controllers = self.controllers - {c}
                self.missing[c] = f"cgroup v2 controller '{c}' cannot be enabled in {path}: {e.strerror or e}"


def detect(root: str = DEFAULT_ROOT, *, fs: CgroupFS | None = None,
           self_cgroup: str | None = None) -> Backend:
    """Find the cgroup version this host uses and where our tree goes.

    v2 when ``root`` holds a ``cgroup.controllers`` naming any of ours (a real
    cgroup2 mount, or a faked tree handed in by a test); a cgroup2 mount
    without them (hybrid hosts mount one at ``unified``, here with only
    hugetlb) does not count. Otherwise v1 when the per-controller hierarchies
    are mounted. ``self_cgroup`` stands in for ``/proc/self/cgroup`` (tests).
    """
    fs = fs or CgroupFS()
    text = _read_self_cgroup() if self_cgroup is None else self_cgroup
    controllers_file = os.path.join(root, "cgroup.controllers")
    v2_note = ""
    if fs.exists(controllers_file):
        available = set(fs.read(controllers_file).split())
        if available & set(V2_CONTROLLERS):
            return _detect_v2(root, fs, text, available)
        v2_note = (f"{root} is cgroup v2 without cpu, memory, io or pids "
                   f"(cgroup.controllers: {' '.join(sorted(available)) or 'empty'}); ")
    try:
        return _detect_v1(root, fs, text)
    except CgroupUnavailable as e:
        raise CgroupUnavailable(v2_note + str(e)) from None


def _detect_v2(root: str, fs: CgroupFS, self_text: str, available: set[str]) -> V2Backend:
    path = "/"
    for line in self_text.splitlines():
        hid, _, rest = line.partition(":")
        ctrls, _, p = rest.partition(":")
        if hid == "0" and ctrls == "":
            path = p or "/"
    missing = {c: f"cgroup v2 controller '{c}' is not in {root}/cgroup.controllers"
               for c in V2_CONTROLLERS if c not in available}
    base = os.path.normpath(os.path.join(root, path.lstrip("/")))
    # v2 forbids controllers below a non-root cgroup that holds processes, and ours
    # always does (this process is in it): go up to the nearest one that does not.
    while base != os.path.normpath(root):
        procs = fs.read(os.path.join(base, "cgroup.procs")).split() if fs.exists(
            os.path.join(base, "cgroup.procs")) else []
        if not procs:
            break
        base = os.path.dirname(base)
    return V2Backend(fs, {UNIFIED: root}, {UNIFIED: base},
                     frozenset(c for c in V2_CONTROLLERS if c in available), missing)


def _detect_v1(root: str, fs: CgroupFS, self_text: str) -> V1Backend:
    own: dict[str, str] = {}
    for line in self_text.splitlines():
        parts = line.split(":", 2)
        if len(parts) == 3 and parts[1]:
            for c in parts[1].split(","):
                own[c] = parts[2]
    mounts: dict[str, tuple[str, str]] = {}  # controller -> (mount point, mount root)
    for mroot, mp, fstype, opts in _mountinfo():
        if fstype != "cgroup" or not (mp == root or mp.startswith(root.rstrip("/") + "/")):
            continue
        for opt in opts.split(","):
            if opt in V1_CONTROLLERS:
                mounts.setdefault(opt, (mp, mroot))
    for c in V1_CONTROLLERS:  # a faked or unusual layout without mountinfo entries
        p = os.path.join(root, c)
        if c not in mounts and fs.exists(os.path.join(p, "cgroup.procs")):
            mounts[c] = (p, "/")
    if not mounts:
        raise CgroupUnavailable(
            f"no usable cgroups under {root}: neither cgroup v2 (no cgroup.controllers with controllers) "
            f"nor cgroup v1 hierarchies ({', '.join(V1_CONTROLLERS)}) are mounted there")
    bases: dict[str, str] = {}
    mount_points: dict[str, str] = {}
    for c, (mp, mroot) in mounts.items():
        rel = own.get(c, "/")
        if mroot != "/" and (rel == mroot or rel.startswith(mroot.rstrip("/") + "/")):
            rel = rel[len(mroot):]
        bases[c] = os.path.normpath(os.path.join(mp, rel.lstrip("/")))
        mount_points[c] = mp
    missing = {c: f"cgroup v1 hierarchy '{c}' is not mounted under {root}"
               for c in V1_CONTROLLERS if c not in mounts}
    return V1Backend(fs, mount_points, bases, frozenset(mounts), missing)
