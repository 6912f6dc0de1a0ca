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

This module holds the groups and the backend base they belong to; finding
the version on a host is ``backends``, the file layer (``CgroupFS``, through
which all access goes, so tests can point a backend at a faked cgroupfs) is
``fs``, and ownership (which session a tree belongs to, removing the trees of
dead sessions) is ``sessions``.
"""

from __future__ import annotations

import os
import re
import time
from abc import ABC, abstractmethod
from typing import Callable

from pytest_slamsqueeze.constraints.cgroups.fs import (
    CgroupError,
    CgroupFS,
    CgroupUnavailable,
    IoBytes,
    OomCounts,
    SamplingFS,
    Throttling,
    kill_tree,
    parse_blkio_service_bytes,
    parse_flat_keyed,
    parse_io_stat,
    pids_below,
    rmdir_retry,
    unavailable_reason,
    wait_for,
    walk_dirs,
)

from pytest_slamsqueeze.core.procs import parent_death_signal

DEFAULT_ROOT = "/sys/fs/cgroup"
TREE = "slamsqueeze"
V1_CONTROLLERS = ("cpu", "cpuacct", "memory", "blkio", "freezer", "pids", "cpuset")
V2_CONTROLLERS = ("cpu", "memory", "io", "pids", "cpuset")
UNIFIED = "unified"  # the one hierarchy key of a v2 backend

SESSION_RE = re.compile(r"^s(\d+)-(\d+)(?:-\d+)?$")
NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
# v1 reports "no limit" as the largest page-aligned 64-bit value.
V1_UNLIMITED = 1 << 62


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

    def preexec(self, die_with_parent: bool = True) -> Callable[[], None]:
        """A ``preexec_fn`` that moves the forked child into the group before it execs.

        The child then runs its very first instruction of the new program under
        the caps and in the accounting, so no start-up CPU escapes. It only uses
        ``os.open``/``os.write`` on precomputed paths: after ``fork`` in a
        threaded parent, nothing that takes locks is safe. With
        ``die_with_parent`` (the default) the child is also armed with
        ``PR_SET_PDEATHSIG``: after ``kill -9`` of the process that started it,
        it ends by itself instead of running on as an orphan.
        """
        files = [os.fsencode(p) for p in self._procs_files]
        write_flags = os.O_WRONLY | os.O_CLOEXEC
        arm = parent_death_signal() if die_with_parent else None

        def join() -> None:
            if arm is not None:
                arm()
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
        if not wait_for(lambda: self.fs.read(path).strip() == "FROZEN", timeout):
            raise CgroupError(f"cgroup {self.name} did not freeze within {timeout} s "
                              f"(freezer.state: {self.fs.read(path).strip()})")

    def thaw(self, timeout: float = 2.0) -> None:
        path = self.file("freezer", "freezer.state")
        self.fs.write(path, "THAWED")
        if not wait_for(lambda: self.fs.read(path).strip() == "THAWED", timeout):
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
        if not wait_for(lambda: self._events().get("frozen") == 1, timeout):
            raise CgroupError(f"cgroup {self.name} did not freeze within {timeout} s")

    def thaw(self, timeout: float = 2.0) -> None:
        self.write("cgroup", "cgroup.freeze", "0")
        if not wait_for(lambda: self._events().get("frozen", 0) == 0, timeout):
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
            raise CgroupUnavailable(unavailable_reason(e, f"create cgroup {path}")) from e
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
