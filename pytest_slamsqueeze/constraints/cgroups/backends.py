"""The cgroup versions: finding v1 or v2 on this host, its hierarchies, controllers and where our tree goes."""

from __future__ import annotations

import errno
import os
import re

from pytest_slamsqueeze.constraints.cgroups.fs import CgroupFS, CgroupUnavailable, unavailable_reason
from pytest_slamsqueeze.constraints.cgroups.tree import (
    Backend,
    DEFAULT_ROOT,
    UNIFIED,
    V1Group,
    V1_CONTROLLERS,
    V2Group,
    V2_CONTROLLERS,
)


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


def block_devices(sys_block: str = "/sys/block") -> list[tuple[str, str]]:
    """(``MAJ:MIN``, disk sequence number) of every whole block device the kernel lists.

    The sequence number (kernel 5.15+; "" before) tells a device apart from an
    earlier one that had the same number (a loop device detached and attached again).
    """
    out = []
    try:
        names = sorted(os.listdir(sys_block))
    except OSError:
        return out
    for name in names:
        try:
            with open(os.path.join(sys_block, name, "dev")) as f:
                dev = f.read().strip()
        except OSError:
            continue
        try:
            with open(os.path.join(sys_block, name, "diskseq")) as f:
                seq = f.read().strip()
        except OSError:
            seq = ""
        out.append((dev, seq))
    return out


# Far above any device's rate: a rule that never throttles, set only to start blk-throttle.
NEVER_BINDING_BPS = 1 << 62


class V1Backend(Backend):
    version = 1
    group_class = V1Group

    def __init__(self, fs: CgroupFS, mounts: dict[str, str], bases: dict[str, str],
                 controllers: frozenset[str], missing: dict[str, str]) -> None:
        super().__init__(fs, mounts, bases, controllers, missing)
        self.armed: set[tuple[str, str]] = set()  # devices whose blk-throttle this process has started

    def init_dir(self, parent: str, path: str) -> None:
        # A new v1 cpuset has no cpus and no mems and refuses tasks until given some.
        if self.mounts.get("cpuset") and path.startswith(self.mounts["cpuset"] + os.sep):
            for name in ("cpuset.cpus", "cpuset.mems"):
                mine = os.path.join(path, name)
                if self.fs.exists(mine) and not self.fs.read(mine).strip():
                    self.fs.write(mine, self.fs.read(os.path.join(parent, name)).strip())
        if self.mounts.get("blkio") and path.startswith(self.mounts["blkio"] + os.sep):
            self.arm_io_accounting(path)

    def arm_io_accounting(self, path: str) -> None:
        """Make the blkio counters count on every block device, so telemetry's read/written MB are real.

        Since kernel 6.10 blk-throttle starts on a device's queue only when a
        throttle rule is first set on it; until then every group's
        ``blkio.throttle.io_service_bytes`` stays 0 for that device, so a fresh
        machine's first uncapped runs reported 0 MB read. Setting a rule that
        never binds and removing it at once starts it for good (until the
        device goes away). Done in a group of ours before it holds a process,
        once per device per process; a device that refuses (no queue) is skipped.
        """
        rule = os.path.join(path, "blkio.throttle.read_bps_device")
        if not self.fs.exists(rule):
            return
        for dev, seq in block_devices():
            if (dev, seq) in self.armed:
                continue
            self.armed.add((dev, seq))
            try:
                self.fs.write(rule, f"{dev} {NEVER_BINDING_BPS}")
                self.fs.write(rule, f"{dev} 0")
            except OSError:
                continue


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
                raise CgroupUnavailable(unavailable_reason(e, f"write {ctl_file}")) from e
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
