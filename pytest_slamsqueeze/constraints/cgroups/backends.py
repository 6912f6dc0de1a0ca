"""The cgroup versions: finding v1 or v2 on this host, its hierarchies, controllers and where our tree goes.

On a systemd host with cgroup v2 our tree goes only into the delegated unit
pytest runs in (``systemd-run --scope -p Delegate=yes``, or a service with
``Delegate=yes``), found by systemd's ``trusted.delegate``/``user.delegate``
xattr or ``systemctl show -p Delegate``; systemd's slices and undelegated
units are never written. Elsewhere ``detect`` refuses, naming the unit, the
missing controller or the unwritable file, and the command that fixes it.
Checked on a real 6.1 kernel under systemd 252 by ``tests/vm/cgroup2_vm.py``.
"""

from __future__ import annotations

import errno
import os
import re
import shutil
import subprocess
from typing import Callable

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
    """cgroup v2: one hierarchy; our tree hangs below ``bases[UNIFIED]``.

    ``top`` is the highest cgroup this process may change: the v2 root on a
    host without systemd (or a container's own cgroup namespace), the
    delegated unit (``Delegate=yes``) on a systemd host. Controllers are
    enabled from ``top`` down and nothing above it is ever written: systemd
    owns its slices and undelegated units. ``unit`` names the delegated unit
    (None without systemd); its own processes are moved into ``top/LEAF``
    before controllers are enabled there (v2's no-internal-processes rule),
    which is what systemd asks a delegatee to do.
    """

    version = 2
    group_class = V2Group

    def __init__(self, fs: CgroupFS, mounts: dict[str, str], bases: dict[str, str],
                 controllers: frozenset[str], missing: dict[str, str], *,
                 top: str | None = None, unit: str | None = None) -> None:
        super().__init__(fs, mounts, bases, controllers, missing)
        self.top = os.path.normpath(top or mounts[UNIFIED])
        self.unit = unit

    def init_dir(self, parent: str, path: str) -> None:
        pass

    def owns(self, path: str) -> bool:
        """``path`` is ``top`` or below it: ours to change."""
        path = os.path.normpath(path)
        return path == self.top or path.startswith(self.top.rstrip("/") + "/")

    def vacate_top(self) -> None:
        """Move the processes of the delegated unit's own cgroup into ``top/LEAF``.

        v2 lets a non-root cgroup enable controllers for its children only while
        it holds no processes; in a delegated scope pytest itself sits there.
        Retried because a process may fork into it while we move the others.
        """
        if self.unit is None:
            return
        procs = os.path.join(self.top, "cgroup.procs")
        for _ in range(5):
            pids = self.fs.read(procs).split()
            if not pids:
                return
            leaf = self.make_dir(self.top, LEAF)
            for pid in pids:
                try:
                    self.fs.write(os.path.join(leaf, "cgroup.procs"), pid)
                except ProcessLookupError:
                    continue
                except OSError as e:
                    if e.errno == errno.ESRCH:
                        continue
                    raise CgroupUnavailable(
                        unavailable_reason(e, f"move process {pid} of {self.unit} into {leaf}")
                        + f" (v2 lets {self.top} enable controllers only once it holds no processes)") from e

    def enable_controllers(self, path: str) -> None:
        """Enable our controllers in ``path``'s subtree_control so its children get them.

        One write for all first (the common case); if the kernel refuses it,
        one at a time so a single unavailable controller (cpu with realtime
        tasks, cpuset) does not cost the others, which are recorded as missing.
        Never above ``top``: a systemd slice or an undelegated unit is not ours.
        """
        if not self.owns(path):
            raise CgroupUnavailable(f"refusing to enable controllers in {path}: it is above {self.top}, "
                                    "the highest cgroup delegated to this process")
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
                    f"e.g. `{ROOT_FIX}`") from e
            if e.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
                raise CgroupUnavailable(unavailable_reason(e, f"write {ctl_file}")) from e
        for c in want:
            try:
                self.fs.write(ctl_file, "+" + c)
            except OSError as e:
                self.controllers = self.controllers - {c}
                self.missing[c] = f"cgroup v2 controller '{c}' cannot be enabled in {path}: {e.strerror or e}"


# --------------------------------------------------------------------------- systemd delegation

UNIT_SUFFIXES = (".scope", ".service")
SYSTEMD_SUFFIXES = (".slice",) + UNIT_SUFFIXES
# the delegated unit's own processes (pytest) move here, so the unit may enable controllers
LEAF = "slamsqueeze-pytest"
ROOT_FIX = "systemd-run --scope -p Delegate=yes --unit=slamsqueeze-$$ -- .venv/bin/pytest ..."
USER_FIX = "systemd-run --user --scope -p Delegate=yes -- .venv/bin/pytest ..."
USER_DROPIN = ("/etc/systemd/system/user@.service.d/delegate.conf with `[Service]` and "
               "`Delegate=cpu cpuset io memory pids`, then `systemctl daemon-reload` and log in again")
SystemctlQuery = Callable[[str, bool], "str | None"]


def systemctl_delegate(unit: str, user: bool) -> str | None:
    """``systemctl [--user] show -p Delegate --value UNIT``: "yes", "no", or None when it cannot tell."""
    exe = shutil.which("systemctl")
    if exe is None:
        return None
    try:
        p = subprocess.run([exe] + (["--user"] if user else []) + ["show", "-p", "Delegate", "--value", unit],
                           capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    value = p.stdout.strip()
    return value if p.returncode == 0 and value in ("yes", "no") else None


def _user_manager(parts: list[str]) -> int | None:
    """The uid of the ``user@UID.service`` the path runs under, if any."""
    for part in parts:
        m = re.fullmatch(r"user@(\d+)\.service", part)
        if m:
            return int(m.group(1))
    return None


def _delegation(fs: CgroupFS, unit_dir: str, unit: str, user_uid: int | None,
                systemctl: SystemctlQuery | None) -> tuple[bool, str]:
    """Whether systemd delegated ``unit`` to its processes, and how that was told."""
    for name in ("trusted.delegate", "user.delegate"):
        if (fs.xattr(unit_dir, name) or "").strip() == "1":
            return True, f"xattr {name}=1 on {unit_dir}"
    query = systemctl_delegate if systemctl is None else systemctl
    user = user_uid is not None
    if user and user_uid != os.geteuid():
        return False, f"no delegate xattr on {unit_dir} (a unit of uid {user_uid}'s manager)"
    value = query(unit, user)
    if value is not None:
        return value == "yes", f"`systemctl{' --user' if user else ''} show -p Delegate {unit}`: Delegate={value}"
    return False, f"no trusted.delegate/user.delegate xattr on {unit_dir} and systemctl could not tell"


def _fix_for(user_uid: int | None) -> str:
    if user_uid is not None or os.geteuid() != 0:
        return (f"run pytest in a delegated scope of your user manager: `{USER_FIX}` (the io and cpuset "
                f"controllers reach a user's units only with a drop-in: {USER_DROPIN})")
    return f"run pytest in a delegated scope: `{ROOT_FIX}`"


def _detect_systemd_v2(root: str, fs: CgroupFS, path: str, available: set[str],
                       systemctl: SystemctlQuery | None) -> V2Backend:
    """A systemd host: our tree goes only into the delegated unit we run in; refuse anywhere else."""
    parts = [p for p in path.split("/") if p]
    user_uid = _user_manager(parts)
    units = [i for i, p in enumerate(parts) if p.endswith(UNIT_SUFFIXES)]
    own = "/" + "/".join(parts)
    if not units:
        raise CgroupUnavailable(
            f"cgroup v2 under systemd: this process runs in {own}, a slice, not in a unit of its own; "
            f"slamsqueeze never enables controllers in systemd's slices; {_fix_for(user_uid)}")
    i = units[-1]  # the innermost unit: a delegated ancestor (user@UID.service) is its manager's, not ours
    unit = parts[i]
    unit_dir = os.path.join(root, *parts[:i + 1])
    delegated, how = _delegation(fs, unit_dir, unit, user_uid, systemctl)
    if not delegated:
        parent = os.path.dirname(unit_dir)
        raise CgroupUnavailable(
            f"cgroup v2 under systemd: this process runs in {unit} ({own}), which is not delegated ({how}); "
            f"slamsqueeze creates its cgroups only inside a delegated unit and never enables controllers in "
            f"systemd's own groups ({parent}/cgroup.subtree_control, {root}/cgroup.subtree_control); "
            + _fix_for(user_uid)
            + (f", or give {unit} `Delegate=yes` (`systemctl edit {unit}`)" if unit.endswith(".service")
               and user_uid is None else ""))
    for name in ("cgroup.procs", "cgroup.subtree_control"):
        f = os.path.join(unit_dir, name)
        if fs.exists(f) and not fs.writable(f):
            raise CgroupUnavailable(
                f"cgroup v2 under systemd: {unit} is delegated ({how}) but {f} is not writable by uid "
                f"{os.geteuid()}: it is delegated to another user; {_fix_for(user_uid)}")
    here = set(fs.read(os.path.join(unit_dir, "cgroup.controllers")).split())
    missing: dict[str, str] = {}
    for c in V2_CONTROLLERS:
        if c in here:
            continue
        if c not in available:
            missing[c] = f"cgroup v2 controller '{c}' is not in {root}/cgroup.controllers (this kernel lacks it)"
            continue
        fix = (f"the user manager does not pass it on: add {USER_DROPIN}" if user_uid is not None else
               f"ask for it: `systemd-run --scope -p Delegate=yes ...` delegates every controller "
               f"(or `-p \"Delegate=cpu cpuset io memory pids\"`)")
        missing[c] = (f"cgroup v2 controller '{c}' is not delegated to {unit} ({unit_dir}/cgroup.controllers: "
                      f"{' '.join(sorted(here)) or 'empty'}); {fix}")
    return V2Backend(fs, {UNIFIED: root}, {UNIFIED: unit_dir},
                     frozenset(c for c in V2_CONTROLLERS if c in here), missing, top=unit_dir, unit=unit)


def detect(root: str = DEFAULT_ROOT, *, fs: CgroupFS | None = None,
           self_cgroup: str | None = None, systemctl: SystemctlQuery | None = None) -> Backend:
    """Find the cgroup version this host uses and where our tree goes.

    v2 when ``root`` holds a ``cgroup.controllers`` naming any of ours (a real
    cgroup2 mount, or a faked tree handed in by a test); a cgroup2 mount
    without them (hybrid hosts mount one at ``unified``, here with only
    hugetlb) does not count. Otherwise v1 when the per-controller hierarchies
    are mounted. ``self_cgroup`` stands in for ``/proc/self/cgroup`` (tests),
    ``systemctl`` for the ``systemctl show -p Delegate`` query (tests).

    On a systemd host (our cgroup path has ``.slice``/``.scope``/``.service``
    components) v2 works only inside a delegated unit: our own scope or service
    with ``Delegate=yes``; anywhere else it raises CgroupUnavailable naming the
    unit and the command that gives one, and writes nothing.
    """
    fs = fs or CgroupFS()
    text = _read_self_cgroup() if self_cgroup is None else self_cgroup
    controllers_file = os.path.join(root, "cgroup.controllers")
    v2_note = ""
    if fs.exists(controllers_file):
        available = set(fs.read(controllers_file).split())
        if available & set(V2_CONTROLLERS):
            return _detect_v2(root, fs, text, available, systemctl)
        v2_note = (f"{root} is cgroup v2 without cpu, memory, io or pids "
                   f"(cgroup.controllers: {' '.join(sorted(available)) or 'empty'}); ")
    try:
        return _detect_v1(root, fs, text)
    except CgroupUnavailable as e:
        raise CgroupUnavailable(v2_note + str(e)) from None


def _detect_v2(root: str, fs: CgroupFS, self_text: str, available: set[str],
               systemctl: SystemctlQuery | None = None) -> V2Backend:
    path = "/"
    for line in self_text.splitlines():
        hid, _, rest = line.partition(":")
        ctrls, _, p = rest.partition(":")
        if hid == "0" and ctrls == "":
            path = p or "/"
    if any(part.endswith(SYSTEMD_SUFFIXES) for part in path.split("/")):
        return _detect_systemd_v2(root, fs, path, available, systemctl)
    # No systemd (a plain v2 host, a container's own cgroup namespace): the tree is ours from the root.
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


def stale_reader(root: str = DEFAULT_ROOT, *, fs: CgroupFS | None = None) -> V2Backend | None:
    """A v2 backend for finding and removing stale trees only, where ``detect`` refuses (no delegation).

    ``slamsqueeze cleanup`` run as root from a plain shell of a systemd host must
    still reach the trees that dead sessions left in their delegated scopes; it
    only kills their processes and removes their dirs, it enables no controller.
    """
    fs = fs or CgroupFS()
    f = os.path.join(root, "cgroup.controllers")
    if not fs.exists(f) or not set(fs.read(f).split()) & set(V2_CONTROLLERS):
        return None
    return V2Backend(fs, {UNIFIED: root}, {UNIFIED: root}, frozenset(), {})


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
