"""Sessions of cgroups: one tree per pytest process, owned by its pid, removed when it ends.

Every group lives at ``<our cgroup>/slamsqueeze/s<pid>-<starttime>/<name>``.
The session name holds the owning pytest process's pid and its start time
(clock ticks since boot, field 22 of ``/proc/PID/stat``), so a later session
can tell a tree whose owner died (``kill -9``, a crashed CI job) from one that
is alive, even when the pid has been reused. ``remove_stale`` kills what such
trees still hold and removes them; ``slamsqueeze cleanup`` does the same from
the shell.
"""

from __future__ import annotations

import argparse
import atexit
import os
import sys
import time
from typing import Iterator

from pytest_slamsqueeze.core.procs import stat_fields
from pytest_slamsqueeze.constraints.cgroups.backends import (
    V2Backend,
    detect,
    stale_reader,
)
from pytest_slamsqueeze.constraints.cgroups.fs import (
    CgroupError,
    CgroupFS,
    CgroupUnavailable,
    kill_tree,
    pids_below,
    rmdir_retry,
    walk_dirs,
)
from pytest_slamsqueeze.constraints.cgroups.tree import (
    Backend,
    DEFAULT_ROOT,
    Group,
    NAME_RE,
    SESSION_RE,
    TREE,
    V1_CONTROLLERS,
    V2_CONTROLLERS,
)

# --------------------------------------------------------------------------- processes


def proc_starttime(pid: int) -> int | None:
    """Start time in clock ticks since boot, or None when the process is gone or a zombie."""
    fields = stat_fields(pid)
    if not fields or fields[0] in ("Z", "X"):
        return None
    return int(fields[19])


def _comm(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip()
    except OSError:
        return "?"


_sessions_made = 0


def session_id_for(pid: int | None = None) -> str:
    """``s<pid>-<starttime>``; a second session of the same process gets ``-2`` and so on."""
    global _sessions_made
    pid = os.getpid() if pid is None else pid
    start = proc_starttime(pid)
    if start is None:
        raise CgroupError(f"process {pid} does not exist")
    _sessions_made += 1
    return f"s{pid}-{start}" + (f"-{_sessions_made}" if _sessions_made > 1 else "")


def _owner_fate(session_id: str) -> str:
    m = SESSION_RE.match(session_id)
    pid = m.group(1) if m else "?"
    if m and os.path.exists(f"/proc/{pid}"):
        return f"owner pid {pid} now belongs to another process or is a zombie"
    return f"owner pid {pid} is gone"


def session_owner_alive(session_id: str) -> bool | None:
    """True/False for one of our session names, None for a name that is not ours."""
    m = SESSION_RE.match(session_id)
    if not m:
        return None
    pid, start = int(m.group(1)), int(m.group(2))
    return proc_starttime(pid) == start



# --------------------------------------------------------------------------- sessions


class Session:
    """This pytest process's tree of groups; ``close`` leaves nothing behind.

    ``close`` is idempotent and safe from ``atexit`` and signal handlers (no
    locks), and is registered with ``atexit`` so an interpreter that exits
    without the plugin's teardown (an exception in a hook, ``sys.exit`` from a
    test) still kills and removes everything.
    """

    def __init__(self, backend: Backend | None = None, *, session_id: str | None = None,
                 register_atexit: bool = True) -> None:
        self.backend = backend or detect()
        self.id = session_id or session_id_for()
        self.groups: dict[str, Group] = {}
        self.closed = False
        self.dirs: dict[str, str] = {}
        try:
            for key, base in self.backend.unique(self.backend.bases).items():
                if isinstance(self.backend, V2Backend):
                    self._enable_path(base)
                self.dirs[key] = self._make_session_dir(base)
            for key, base in self.backend.bases.items():  # co-mounted v1 keys share dirs
                self.dirs.setdefault(key, os.path.join(base, TREE, self.id))
        except BaseException:
            self._remove_dirs()
            for base in set(self.backend.bases.values()):
                _rmdir_quiet(self.backend.fs, os.path.join(base, TREE))
            raise
        self._atexit = register_atexit
        if register_atexit:
            atexit.register(self.close)

    def _enable_path(self, base: str) -> None:
        """Enable controllers from the backend's ``top`` (the v2 root, or the delegated
        systemd unit) down to ``base``, where our tree hangs; nothing above ``top``."""
        assert isinstance(self.backend, V2Backend)
        top = self.backend.top
        if not self.backend.owns(base):
            raise CgroupUnavailable(f"our cgroup tree would go under {base}, outside {top}, "
                                    "the highest cgroup delegated to this process")
        chain = [os.path.normpath(base)]
        while chain[-1] != top:
            chain.append(os.path.dirname(chain[-1]))
        self.backend.vacate_top()
        for d in reversed(chain):
            self.backend.enable_controllers(d)

    def _make_session_dir(self, base: str) -> str:
        """``base/slamsqueeze/<id>``; the shared middle dir may vanish under us once
        (a closing session removes it when empty), so try again."""
        for attempt in range(3):
            try:
                tree = self.backend.make_dir(base, TREE)
                if isinstance(self.backend, V2Backend):
                    self.backend.enable_controllers(tree)
                sdir = self.backend.make_dir(tree, self.id)
                if isinstance(self.backend, V2Backend):
                    self.backend.enable_controllers(sdir)
                return sdir
            except FileNotFoundError as e:
                if attempt == 2:
                    raise CgroupUnavailable(f"cannot create our cgroup tree under {base}: {e}") from e
        raise AssertionError("unreachable")

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def group(self, name: str) -> Group:
        """Create (or return) the group ``name`` of this session."""
        if self.closed:
            raise CgroupError(f"session {self.id} is closed")
        if name in self.groups:
            return self.groups[name]
        if not NAME_RE.match(name) or name.startswith("cgroup") or name.split(".")[0] in V1_CONTROLLERS + V2_CONTROLLERS:
            raise ValueError(f"bad cgroup name {name!r}: use letters, digits, '_', '-', '.', "
                             "not starting with a controller name")
        paths: dict[str, str] = {}
        try:
            for key, sdir in self.backend.unique(self.dirs).items():
                paths[key] = self.backend.make_dir(sdir, name)
        except BaseException:
            self.backend.group(name, paths).remove(kill=True)
            raise
        for key, sdir in self.dirs.items():
            paths.setdefault(key, os.path.join(sdir, name))
        group = self.backend.group(name, paths)
        self.groups[name] = group
        return group

    def close(self, timeout: float = 5.0) -> None:
        """Kill every process in every group and remove the whole session tree."""
        if self.closed:
            return
        self.closed = True
        errors: list[str] = []
        for group in list(self.groups.values()):
            try:
                group.remove(timeout=timeout, kill=True)
            except Exception as e:  # keep going: the other groups must go too
                errors.append(str(e))
        try:
            self._remove_dirs(timeout)
        except Exception as e:
            errors.append(str(e))
        if self._atexit:
            atexit.unregister(self.close)
        if errors:
            raise CgroupError(f"session {self.id} left something behind: " + "; ".join(errors))

    def _remove_dirs(self, timeout: float = 5.0) -> None:
        deadline = time.monotonic() + timeout
        for sdir in sorted(set(self.dirs.values())):
            kill_tree(self.backend.fs, [sdir], timeout)
            for sub in reversed(walk_dirs(self.backend.fs, sdir)):
                rmdir_retry(self.backend.fs, sub, deadline)
            _rmdir_quiet(self.backend.fs, os.path.dirname(sdir))


def _rmdir_quiet(fs: CgroupFS, path: str) -> None:
    """Remove the shared ``slamsqueeze`` dir when it is empty; another session may still use it."""
    try:
        fs.rmdir(path)
    except OSError:
        pass


# --------------------------------------------------------------------------- stale trees


def _find_trees(fs: CgroupFS, top: str, depth: int = 8) -> Iterator[str]:
    """Every ``slamsqueeze`` dir below ``top``; bounded, cgroup trees are shallow."""
    for name in fs.subdirs(top):
        path = os.path.join(top, name)
        if name == TREE:
            yield path
        elif depth > 0:
            yield from _find_trees(fs, path, depth - 1)


def _owned_by(session_id: str, owner: tuple[int, int] | None) -> bool:
    m = SESSION_RE.match(session_id)
    return owner is None or (m is not None and (int(m.group(1)), int(m.group(2))) == owner)


def stale_sessions(backend: Backend | None = None, owner: tuple[int, int] | None = None) -> dict[str, list[str]]:
    """Session id -> its dirs (all hierarchies), for sessions whose owner is gone (only those of ``owner``,
    a (pid, start time), when given)."""
    backend = backend or detect()
    found: dict[str, list[str]] = {}
    for top in backend.search_roots():
        for tree in _find_trees(backend.fs, top):
            for sid in backend.fs.subdirs(tree):
                if _owned_by(sid, owner) and session_owner_alive(sid) is False:
                    found.setdefault(sid, []).append(os.path.join(tree, sid))
    return found


def remove_stale(backend: Backend | None = None, *, timeout: float = 5.0,
                 owner: tuple[int, int] | None = None) -> list[str]:
    """Kill what dead sessions left running and remove their trees; say what was done.

    A session is stale when its owner pid no longer exists, is a zombie, or
    now belongs to a process with another start time (pid reuse). Live
    sessions, including other pytest processes running beside us, are left alone.
    ``owner`` (pid, start time) limits it to that one process's sessions: what a dead
    harness's watchdog removes (``run/podman_watchdog.py``).
    """
    backend = backend or detect()
    messages: list[str] = []
    for sid, dirs in sorted(stale_sessions(backend, owner).items()):
        fate = _owner_fate(sid)
        names: set[str] = set()
        killed: list[int] = []
        comms: dict[int, str] = {}
        errors: list[str] = []
        for sdir in dirs:
            names.update(backend.fs.subdirs(sdir))
        for p in pids_below(backend.fs, dirs):
            comms[p] = _comm(p)
        try:  # all hierarchies at once, so a process is killed wherever it is listed
            killed = kill_tree(backend.fs, dirs, timeout, label=sid)
        except CgroupError as e:
            errors.append(str(e))
        removed = 0
        deadline = time.monotonic() + timeout
        for sdir in dirs:
            for sub in reversed(walk_dirs(backend.fs, sdir)):
                try:
                    rmdir_retry(backend.fs, sub, deadline)
                    removed += 1
                except CgroupError as e:
                    errors.append(str(e))
            _rmdir_quiet(backend.fs, os.path.dirname(sdir))
        what = ", ".join(f"{p} ({comms.get(p, '?')})" for p in killed) or "no processes"
        msg = (f"slamsqueeze: removed stale session {sid} ({fate}): "
               f"killed {what}; groups {', '.join(sorted(names)) or '-'}; {removed} cgroup dirs removed")
        if errors:
            msg += "; PROBLEMS: " + "; ".join(errors)
        messages.append(msg)
    return messages


def cleanup_main(argv: list[str] | None = None) -> int:
    """``slamsqueeze cleanup``: remove stale cgroups and workloads of dead sessions."""
    ap = argparse.ArgumentParser(prog="slamsqueeze cleanup", description=cleanup_main.__doc__)
    ap.add_argument("--root", default=DEFAULT_ROOT, help="cgroup filesystem root (default: %(default)s)")
    ap.add_argument("--list", action="store_true", help="only list stale sessions, change nothing")
    args = ap.parse_args(argv)
    try:
        backend: Backend = detect(args.root)
    except CgroupUnavailable as e:
        reader = stale_reader(args.root)  # v2 under systemd, not in a delegated unit: stale trees can still go
        if reader is None:
            print(f"slamsqueeze cleanup: {e}", file=sys.stderr)
            return 2
        backend = reader
    if args.list:
        stale = stale_sessions(backend)
        for sid, dirs in sorted(stale.items()):
            print(f"{sid}: " + " ".join(dirs))
        if not stale:
            print("slamsqueeze cleanup: no stale sessions")
        return 0
    messages = remove_stale(backend)
    for m in messages:
        print(m)
    if not messages:
        print("slamsqueeze cleanup: no stale sessions")
    return 1 if any("PROBLEMS" in m for m in messages) else 0
