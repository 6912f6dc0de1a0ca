"""cgroup v2 on a faked cgroupfs: this machine family has only v1, most users have v2.

The fake is a plain directory tree behind a ``CgroupFS`` that does what the
kernel does where it matters: ``mkdir`` populates a cgroup's interface files
(only those of controllers its parent enabled), ``cgroup.subtree_control``
merges ``+ctrl`` tokens and refuses controllers the parent lacks, ``io.max``
merges per-device keys and prints all four, ``cgroup.freeze`` updates
``cgroup.events``. Every write is logged so tests can assert the exact v2
syntax that reached each file.
"""

from __future__ import annotations

import errno
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pytest_slamsqueeze.constraints import caps, cgroups as cg

CONTROLLERS = "cpuset cpu io memory pids"


class FakeV2FS(cg.CgroupFS):
    def __init__(self, root: Path, controllers: str = CONTROLLERS) -> None:
        self.root = root
        self.writes: list[tuple[str, str]] = []  # (path relative to root, text)
        self.made: list[str] = []  # dirs created through the fs, relative to root
        self.xattrs: dict[str, dict[str, str]] = {}  # relative dir -> {name: value} (systemd's delegate marks)
        self.unwritable: set[str] = set()  # relative files another user owns
        root.mkdir(exist_ok=True)
        self._populate(root, controllers)

    def xattr(self, path: str, name: str) -> str | None:
        return self.xattrs.get(self.rel(path), {}).get(name)

    def writable(self, path: str) -> bool:
        return self.rel(path) not in self.unwritable

    def rel(self, path: str) -> str:
        return os.path.relpath(path, self.root)

    def _populate(self, d: Path, controllers: str) -> None:
        files = {
            "cgroup.controllers": controllers + "\n",
            "cgroup.subtree_control": "\n",
            "cgroup.procs": "",
            "cgroup.events": "populated 0\nfrozen 0\n",
            "cgroup.freeze": "0\n",
            "cgroup.kill": "",
            "cpu.stat": "usage_usec 0\nuser_usec 0\nsystem_usec 0\n",
        }
        have = set(controllers.split())
        if "cpu" in have:
            files.update({"cpu.max": "max 100000\n", "cpu.max.burst": "0\n", "cpu.weight": "100\n"})
            files["cpu.stat"] += "nr_periods 0\nnr_throttled 0\nthrottled_usec 0\nnr_bursts 0\nburst_usec 0\n"
        if "memory" in have:
            files.update({"memory.max": "max\n", "memory.swap.max": "max\n", "memory.current": "0\n",
                          "memory.peak": "0\n",
                          "memory.events": "low 0\nhigh 0\nmax 0\noom 0\noom_kill 0\noom_group_kill 0\n"})
        if "io" in have:
            files.update({"io.max": "", "io.stat": ""})
        if "pids" in have:
            files.update({"pids.max": "max\n", "pids.current": "0\n"})
        for name, text in files.items():
            (d / name).write_text(text)

    def _populate_missing(self, d: Path, controllers: str) -> None:
        keep = {f.name: f.read_text() for f in d.iterdir() if f.is_file()}
        self._populate(d, controllers)
        for name, text in keep.items():
            if name != "cgroup.controllers":
                (d / name).write_text(text)

    # the kernel's side of the interface
    def mkdir(self, path: str) -> None:
        os.mkdir(path)
        self.made.append(self.rel(path))
        parent = Path(path).parent
        self._populate(Path(path), " ".join((parent / "cgroup.subtree_control").read_text().split()))

    def rmdir(self, path: str) -> None:
        p = Path(path)
        if any(c.is_dir() for c in p.iterdir()):
            raise OSError(errno.EBUSY, "Device or resource busy", path)
        if (p / "cgroup.procs").read_text().split():
            raise OSError(errno.EBUSY, "Device or resource busy", path)
        shutil.rmtree(p)

    def write(self, path: str, text: str) -> None:
        self.writes.append((self.rel(path), text))
        p = Path(path)
        name = p.name
        if name == "cgroup.procs":  # a process is in exactly one cgroup: moving it takes it out of the old one
            pid = text.strip()
            for procs in self.root.rglob("cgroup.procs"):
                pids = procs.read_text().split()
                if pid in pids:
                    procs.write_text("".join(f"{x}\n" for x in pids if x != pid))
            p.write_text(p.read_text() + pid + "\n")
            return
        if name == "cgroup.subtree_control":
            available = set((p.parent / "cgroup.controllers").read_text().split())
            enabled = set(p.read_text().split())
            if p.parent != self.root and (p.parent / "cgroup.procs").read_text().split() and \
                    any(t.startswith("+") for t in text.split()):
                raise OSError(errno.EBUSY, "Device or resource busy", path)  # no internal processes
            for tok in text.split():
                ctl = tok[1:]
                if ctl not in available:
                    raise OSError(errno.ENOENT, "No such file or directory", path)
                enabled = enabled | {ctl} if tok[0] == "+" else enabled - {ctl}
            text = " ".join(c for c in CONTROLLERS.split() if c in enabled)
            p.write_text(text + "\n")
            for child in p.parent.iterdir():  # children see the parent's choice at once
                if child.is_dir():
                    self._populate_missing(child, text)
        elif name == "cpu.max":
            quota, _, period = text.strip().partition(" ")
            p.write_text(f"{quota} {period or 100000}\n")
        elif name == "memory.max":
            page = 4096
            v = text.strip()
            p.write_text((v if v == "max" else str(int(v) // page * page)) + "\n")
        elif name == "io.max":
            dev, *pairs = text.split()
            lines = {ln.split()[0]: ln.split()[1:] for ln in p.read_text().splitlines() if ln.strip()}
            keys = dict(kv.split("=") for kv in lines.get(dev, []))
            for k in ("rbps", "wbps", "riops", "wiops"):
                keys.setdefault(k, "max")
            keys.update(kv.split("=") for kv in pairs)
            if all(v == "max" for v in keys.values()):
                lines.pop(dev, None)
            else:
                lines[dev] = [f"{k}={keys[k]}" for k in ("rbps", "wbps", "riops", "wiops")]
            p.write_text("".join(f"{d} {' '.join(v)}\n" for d, v in lines.items()))
        elif name == "cgroup.freeze":
            (p.parent / "cgroup.events").write_text(f"populated 0\nfrozen {int(text.strip())}\n")
            p.write_text(text.strip() + "\n")
        else:
            p.write_text(text)

    def last_write(self, filename: str) -> str:
        return [t for path, t in self.writes if path.endswith("/" + filename) or path == filename][-1]


@pytest.fixture
def fake(tmp_path: Path) -> FakeV2FS:
    return FakeV2FS(tmp_path / "cgroup")


@pytest.fixture
def backend(fake: FakeV2FS) -> cg.Backend:
    return cg.detect(str(fake.root), fs=fake, self_cgroup="0::/\n")


@pytest.fixture
def group(backend: cg.Backend):
    with cg.Session(backend, register_atexit=False) as session:
        yield session.group("slam")


# ---------------------------------------------------------------- detection and layout


def test_detects_v2_from_controllers(backend: cg.Backend, fake: FakeV2FS) -> None:
    assert backend.version == 2
    assert backend.controllers == frozenset({"cpu", "memory", "io", "pids", "cpuset"})
    assert backend.bases == {cg.UNIFIED: str(fake.root)}


@pytest.mark.parametrize("controllers", ["", "hugetlb"])  # hybrid hosts' "unified" mount
def test_v2_without_our_controllers_falls_through_and_says_why(tmp_path: Path, controllers: str) -> None:
    fake = FakeV2FS(tmp_path / "cg", controllers=controllers)
    with pytest.raises(cg.CgroupUnavailable) as e:
        cg.detect(str(fake.root), fs=fake, self_cgroup="0::/\n")
    assert f"cgroup.controllers: {controllers or 'empty'}" in str(e.value)
    assert "cpuacct" in str(e.value)  # and which v1 hierarchies it looked for


def test_nothing_mounted_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(cg.CgroupUnavailable, match=r"neither cgroup v2 .* nor cgroup v1 hierarchies"):
        cg.detect(str(tmp_path))


def test_base_moves_up_past_a_cgroup_that_holds_processes(fake: FakeV2FS) -> None:
    """No systemd (plain v2 host, a container's own cgroup namespace): the tree is ours from the root."""
    job = fake.root / "ci" / "job-1"
    fake.mkdir(str(fake.root / "ci"))
    fake.mkdir(str(job))
    (job / "cgroup.procs").write_text("4242\n")  # our shell and pytest live here
    b = cg.detect(str(fake.root), fs=fake, self_cgroup="0::/ci/job-1\n", systemctl=no_systemctl)
    assert b.bases[cg.UNIFIED] == str(fake.root / "ci") and b.top == str(fake.root)
    with cg.Session(b, register_atexit=False) as s:
        g = s.group("slam")
        assert g.dir("cpu").startswith(str(fake.root / "ci" / "slamsqueeze" / s.id))
        # the controllers were enabled all the way down from the root
        for d in (fake.root, fake.root / "ci", fake.root / "ci" / "slamsqueeze"):
            assert {"cpu", "memory", "io"} <= set((d / "cgroup.subtree_control").read_text().split())
    assert (job / "cgroup.procs").read_text() == "4242\n"  # nobody was moved


# ---------------------------------------------------------------- systemd hosts: delegation


def no_systemctl(unit: str, user: bool) -> str | None:
    return None


def asked(answers: dict[str, str]):
    """A ``systemctl show -p Delegate`` stand-in answering per unit, recording what it was asked."""
    calls: list[tuple[str, bool]] = []

    def query(unit: str, user: bool) -> str | None:
        calls.append((unit, user))
        return answers.get(unit)

    query.calls = calls  # type: ignore[attr-defined]
    return query


def systemd_unit(fake: FakeV2FS, path: str, *, procs: str = "4242\n", controllers: str = CONTROLLERS,
                 xattr: dict[str, str] | None = None) -> Path:
    """What systemd sets up before our process starts: the slices and the unit, controllers enabled down
    to the unit's parent (as systemd does for the unit's Delegate= or its own accounting), our pid in it.
    Written straight to the files, so ``fake.writes`` holds only what the plugin wrote."""
    d = fake.root
    for part in path.strip("/").split("/"):
        (d / "cgroup.subtree_control").write_text(controllers + "\n")
        child = d / part
        if not child.exists():
            child.mkdir()
            fake._populate(child, controllers)
        d = child
    (d / "cgroup.procs").write_text(procs)
    if xattr:
        fake.xattrs[fake.rel(str(d))] = dict(xattr)
    return d


def subtree_controls(fake: FakeV2FS) -> dict[str, str]:
    return {fake.rel(str(p.parent)): p.read_text() for p in fake.root.rglob("cgroup.subtree_control")}


SCOPE = "system.slice/slamsqueeze-1.scope"


@pytest.mark.parametrize("how", ["xattr", "systemctl"])  # systemd 251+ marks the cgroup; older ones only say so
def test_inside_a_delegated_scope_the_tree_goes_into_the_scope(fake: FakeV2FS, how: str) -> None:
    scope = systemd_unit(fake, SCOPE, xattr={"trusted.delegate": "1"} if how == "xattr" else None)
    query = asked({"slamsqueeze-1.scope": "yes"})
    before = subtree_controls(fake)
    b = cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{SCOPE}\n", systemctl=query)
    assert query.calls == ([] if how == "xattr" else [("slamsqueeze-1.scope", False)])
    assert b.bases[cg.UNIFIED] == str(scope) and b.top == str(scope) and b.unit == "slamsqueeze-1.scope"
    assert b.controllers == frozenset({"cpu", "memory", "io", "pids", "cpuset"}) and not b.missing
    with cg.Session(b, register_atexit=False) as s:
        g = s.group("slam")
        assert g.paths == {cg.UNIFIED: str(scope / "slamsqueeze" / s.id / "slam")}
        # pytest left the scope's own cgroup for a leaf, so the scope could enable controllers
        assert (scope / "cgroup.procs").read_text() == ""
        assert (scope / "slamsqueeze-pytest" / "cgroup.procs").read_text() == "4242\n"
        assert {"cpu", "memory", "io", "pids"} <= set((scope / "cgroup.subtree_control").read_text().split())
        caps.CpuCap().apply(g, 0.5)
        caps.MemoryCap().apply(g, 100)
        assert caps.CpuCap().read_back(g) == 0.5 and caps.MemoryCap().read_back(g) == 100
        # nothing above the scope was written or created: systemd's slices are systemd's
        assert all(p.startswith(SCOPE + "/") for p, _ in fake.writes), fake.writes
        assert all(p.startswith(SCOPE + "/") for p in fake.made), fake.made
        after = subtree_controls(fake)
        assert {k: v for k, v in after.items() if not k.startswith(SCOPE)} == \
            {k: v for k, v in before.items() if not k.startswith(SCOPE)}
    assert not (scope / "slamsqueeze").exists()
    # a second session of the same scope (an xdist worker, now in the leaf) shares the scope's tree
    b2 = cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{SCOPE}/slamsqueeze-pytest\n", systemctl=query)
    assert b2.top == str(scope)
    with cg.Session(b2, register_atexit=False) as s2:
        assert s2.group("slam").dir("cpu").startswith(str(scope / "slamsqueeze"))


@pytest.mark.parametrize("unit, path, fix", [
    ("ci-runner.service", "system.slice/ci-runner.service", "systemctl edit ci-runner.service"),
    ("session-3.scope", "user.slice/user-0.slice/session-3.scope", "systemd-run --scope -p Delegate=yes"),
])
def test_a_systemd_unit_without_delegation_is_refused_and_nothing_is_written(fake: FakeV2FS, unit: str,
                                                                              path: str, fix: str) -> None:
    systemd_unit(fake, path)
    before = subtree_controls(fake)
    with pytest.raises(cg.CgroupUnavailable) as e:
        cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{path}\n", systemctl=asked({unit: "no"}))
    msg = str(e.value)
    assert f"runs in {unit} (/{path}), which is not delegated" in msg, msg
    assert f"`systemctl show -p Delegate {unit}`: Delegate=no" in msg, msg
    assert "never enables controllers in systemd's own groups" in msg
    assert f"{fake.root / os.path.dirname(path)}/cgroup.subtree_control" in msg
    assert "systemd-run --scope -p Delegate=yes --unit=slamsqueeze-$$ -- .venv/bin/pytest" in msg and fix in msg
    assert fake.writes == [] and fake.made == [] and subtree_controls(fake) == before


def test_a_delegated_manager_above_us_is_not_a_delegation_to_us(fake: FakeV2FS) -> None:
    """user@UID.service is delegated to the user's systemd; its init.scope (or app.slice) is not ours."""
    systemd_unit(fake, "user.slice/user-1000.slice/user@1000.service", procs="", xattr={"trusted.delegate": "1"})
    systemd_unit(fake, "user.slice/user-1000.slice/user@1000.service/init.scope")
    with pytest.raises(cg.CgroupUnavailable, match=r"runs in init.scope .* not delegated .*systemd-run --user "
                                                   r"--scope -p Delegate=yes.*user@.service.d/delegate.conf"):
        cg.detect(str(fake.root), fs=fake, systemctl=no_systemctl,
                  self_cgroup="0::/user.slice/user-1000.slice/user@1000.service/init.scope\n")
    assert fake.writes == []


def test_a_slice_is_never_ours(fake: FakeV2FS) -> None:
    systemd_unit(fake, "machine.slice")
    with pytest.raises(cg.CgroupUnavailable, match="a slice, not in a unit of its own"):
        cg.detect(str(fake.root), fs=fake, self_cgroup="0::/machine.slice\n", systemctl=no_systemctl)


def test_a_user_scope_without_io_says_which_controller_and_the_drop_in(fake: FakeV2FS) -> None:
    """systemd-run --user --scope -p Delegate=yes: the user manager passes on only what user@.service got."""
    path = "user.slice/user-1000.slice/user@1000.service/app.slice/run-r1.scope"
    scope = systemd_unit(fake, path, controllers="cpu memory pids", xattr={"user.delegate": "1"})
    b = cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{path}\n", systemctl=no_systemctl)
    assert b.controllers == frozenset({"cpu", "memory", "pids"})
    assert "'io' is not delegated to run-r1.scope" in b.missing["io"]
    assert "(" + str(scope / "cgroup.controllers") + ": cpu memory pids)" in b.missing["io"]
    assert "user@.service.d/delegate.conf" in b.missing["io"] and "Delegate=cpu cpuset io memory pids" in b.missing["io"]
    with cg.Session(b, register_atexit=False) as s:
        g = s.group("slam")
        caps.CpuCap().apply(g, 1)  # what is delegated works
        with pytest.raises(caps.CapUnavailable, match=r"disk cap unavailable: .*'io' is not delegated to run-r1.scope"):
            caps.DiskIOCap("/data", device="254:0").apply(g, caps.IORate(10))
        assert all(p.startswith(path + "/") for p, _ in fake.writes)


def test_a_delegated_scope_we_cannot_write_names_the_file(fake: FakeV2FS) -> None:
    scope = systemd_unit(fake, SCOPE, xattr={"trusted.delegate": "1"})
    fake.unwritable.add(fake.rel(str(scope / "cgroup.subtree_control")))
    with pytest.raises(cg.CgroupUnavailable) as e:
        cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{SCOPE}\n", systemctl=no_systemctl)
    assert f"{scope / 'cgroup.subtree_control'} is not writable by uid {os.geteuid()}" in str(e.value)
    assert "xattr trusted.delegate=1" in str(e.value)


def test_controllers_are_never_enabled_above_the_delegated_unit(fake: FakeV2FS) -> None:
    scope = systemd_unit(fake, SCOPE, xattr={"trusted.delegate": "1"})
    b = cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{SCOPE}\n", systemctl=no_systemctl)
    with pytest.raises(cg.CgroupUnavailable, match="refusing to enable controllers in .*system.slice: it is above"):
        b.enable_controllers(str(scope.parent))
    assert fake.writes == []


def test_session_layout_and_subtree_control(backend: cg.Backend, fake: FakeV2FS) -> None:
    with cg.Session(backend, register_atexit=False) as s:
        # owner pid and start time; a second session of one process gets a counter
        assert re.fullmatch(rf"s{os.getpid()}-{cg.proc_starttime(os.getpid())}(-\d+)?", s.id)
        assert cg.session_owner_alive(s.id) is True
        g = s.group("slam")
        leaf = fake.root / "slamsqueeze" / s.id / "slam"
        assert g.paths == {cg.UNIFIED: str(leaf)}
        for d in (fake.root, fake.root / "slamsqueeze", fake.root / "slamsqueeze" / s.id):
            enabled = (d / "cgroup.subtree_control").read_text().split()
            assert {"cpu", "memory", "io", "pids"} <= set(enabled), d
        # the leaf got its controllers' files, and holds no subtree controllers of its own
        assert (leaf / "cpu.max").exists() and (leaf / "io.max").exists()
        assert (leaf / "cgroup.subtree_control").read_text().split() == []
        root_write = [t for p, t in fake.writes if p == "cgroup.subtree_control"][0]
        assert root_write.split() == ["+cpu", "+memory", "+io", "+pids", "+cpuset"]
    assert not (fake.root / "slamsqueeze").exists()


def test_busy_parent_is_reported_not_swallowed(fake: FakeV2FS) -> None:
    class Busy(FakeV2FS):
        def write(self, path: str, text: str) -> None:
            if path.endswith("cgroup.subtree_control"):
                raise OSError(errno.EBUSY, "Device or resource busy", path)
            super().write(path, text)

    busy = Busy(fake.root)
    b = cg.detect(str(busy.root), fs=busy, self_cgroup="0::/\n")
    with pytest.raises(cg.CgroupUnavailable, match="no-internal-processes"):
        cg.Session(b, register_atexit=False)
    assert not (fake.root / "slamsqueeze").exists() or not list((fake.root / "slamsqueeze").iterdir())


def test_not_root_is_a_clear_unavailable(fake: FakeV2FS) -> None:
    class NotRoot(FakeV2FS):
        def mkdir(self, path: str) -> None:
            raise PermissionError(errno.EACCES, "Permission denied", path)

    nr = NotRoot(fake.root)
    b = cg.detect(str(nr.root), fs=nr, self_cgroup="0::/\n")
    with pytest.raises(cg.CgroupUnavailable, match="permission denied"):
        cg.Session(b, register_atexit=False)


# ---------------------------------------------------------------- caps: exact v2 syntax


def test_cpu_cap_syntax_read_back_and_remove(group: cg.Group, fake: FakeV2FS) -> None:
    cpu = caps.CpuCap()
    cpu.apply(group, 0.5)
    assert fake.last_write("cpu.max") == "50000 100000"
    assert fake.last_write("cpu.max.burst") == "0"
    assert cpu.read_back(group) == 0.5
    cpu.change(group, 1.25)
    assert fake.last_write("cpu.max") == "125000 100000"
    assert cpu.read_back(group) == 1.25
    cpu.remove(group)
    assert fake.last_write("cpu.max") == "max 100000"
    assert cpu.read_back(group) is None


def test_memory_cap_syntax_swap_and_remove(group: cg.Group, fake: FakeV2FS) -> None:
    mem = caps.MemoryCap()
    mem.apply(group, 200)
    assert fake.last_write("memory.max") == "209715200"
    assert fake.last_write("memory.swap.max") == "0"
    assert mem.read_back(group) == 200.0
    mem.apply(group, 1.001)  # not page aligned: the kernel rounds down, which still counts as applied
    assert int(Path(group.file("memory", "memory.max")).read_text()) % 4096 == 0
    mem.remove(group)
    assert fake.last_write("memory.max") == "max" and fake.last_write("memory.swap.max") == "max"
    assert mem.read_back(group) is None


def test_io_cap_syntax_read_back_and_remove(group: cg.Group, fake: FakeV2FS) -> None:
    disk = caps.DiskIOCap("/data", device="254:0")
    disk.apply(group, caps.IORate(read_mbps=10))
    assert fake.last_write("io.max") == "254:0 rbps=10485760 wbps=max"
    # the kernel prints all four keys; read_back must parse that form
    assert Path(group.file("io", "io.max")).read_text() == "254:0 rbps=10485760 wbps=max riops=max wiops=max\n"
    assert disk.read_back(group) == caps.IORate(10.0, None)
    disk.change(group, caps.IORate(5, 2.5))
    assert fake.last_write("io.max") == "254:0 rbps=5242880 wbps=2621440"
    assert disk.read_back(group) == caps.IORate(5.0, 2.5)
    disk.remove(group)
    assert fake.last_write("io.max") == "254:0 rbps=max wbps=max"
    assert Path(group.file("io", "io.max")).read_text() == ""
    assert disk.read_back(group) is None


def test_io_cap_ignores_other_devices(group: cg.Group) -> None:
    Path(group.file("io", "io.max")).write_text("8:0 rbps=1 wbps=max riops=max wiops=max\n")
    disk = caps.DiskIOCap("/data", device="254:0")
    assert disk.read_back(group) is None
    disk.apply(group, caps.IORate(write_mbps=1))
    assert disk.read_back(group) == caps.IORate(None, 1.0)


def test_cap_set_applies_phases_and_removes_omitted_caps(group: cg.Group, fake: FakeV2FS) -> None:
    cs = caps.CapSet(group, disk_path="/data")
    cs.disk = caps.DiskIOCap("/data", device="254:0")
    got = cs.set({"cpu": 0.5, "memory_mb": 200, "disk_read_mbps": 10, "gpu_sm_pct": 50})
    assert got == {"cpu": 0.5, "memory_mb": 200.0, "disk": caps.IORate(10.0, None)}
    assert cs.set({"cpu": 1.0}) == {"cpu": 1.0}
    assert fake.last_write("memory.max") == "max" and fake.last_write("io.max") == "254:0 rbps=max wbps=max"
    cs.clear()
    assert fake.last_write("cpu.max") == "max 100000"
    with pytest.raises(ValueError, match="unknown cap"):
        cs.set({"cpus": 1})


# ---------------------------------------------------------------- caps that do not take


def test_cpu_cap_not_applied_when_file_reads_back_differently(fake: FakeV2FS) -> None:
    class Clamping(FakeV2FS):  # e.g. a parent limit or an LSM silently rewriting the value
        def write(self, path: str, text: str) -> None:
            if path.endswith("/cpu.max"):
                text = "max 100000"
            super().write(path, text)

    fs = Clamping(fake.root)
    with cg.Session(cg.detect(str(fs.root), fs=fs, self_cgroup="0::/\n"), register_atexit=False) as s:
        g = s.group("slam")
        with pytest.raises(caps.CapNotApplied) as e:
            caps.CpuCap().apply(g, 0.5)
        assert "CPU cap 0.5 cores" in str(e.value) and "cpu.max reads 'max 100000'" in str(e.value)


def test_memory_and_io_not_applied(fake: FakeV2FS) -> None:
    class Wrong(FakeV2FS):
        def write(self, path: str, text: str) -> None:
            if path.endswith("/memory.max"):
                text = "104857600"
            if path.endswith("/io.max"):
                text = text.replace("10485760", "1048576")
            super().write(path, text)

    fs = Wrong(fake.root)
    with cg.Session(cg.detect(str(fs.root), fs=fs, self_cgroup="0::/\n"), register_atexit=False) as s:
        g = s.group("slam")
        with pytest.raises(caps.CapNotApplied, match=r"memory cap 200 MB not applied: memory.max reads '104857600'"):
            caps.MemoryCap().apply(g, 200)
        with pytest.raises(caps.CapNotApplied, match=r"disk cap read 10 MB/s.*254:0 rbps=1048576"):
            caps.DiskIOCap("/data", device="254:0").apply(g, caps.IORate(10))


def test_kernel_refusal_is_not_applied(fake: FakeV2FS) -> None:
    class Refusing(FakeV2FS):
        def write(self, path: str, text: str) -> None:
            if path.endswith("/memory.max"):
                raise OSError(errno.EBUSY, "Device or resource busy", path)
            super().write(path, text)

    fs = Refusing(fake.root)
    with cg.Session(cg.detect(str(fs.root), fs=fs, self_cgroup="0::/\n"), register_atexit=False) as s:
        with pytest.raises(caps.CapNotApplied, match="refused"):
            caps.MemoryCap().apply(s.group("slam"), 10)


def test_missing_controller_is_unavailable(tmp_path: Path) -> None:
    fs = FakeV2FS(tmp_path / "cg", controllers="cpu memory pids")
    b = cg.detect(str(fs.root), fs=fs, self_cgroup="0::/\n")
    with cg.Session(b, register_atexit=False) as s:
        g = s.group("slam")
        caps.CpuCap().apply(g, 1)
        with pytest.raises(caps.CapUnavailable, match=r"disk cap unavailable: .*'io'"):
            caps.DiskIOCap("/data", device="254:0").apply(g, caps.IORate(10))
        assert isinstance(pytest.raises(cg.CgroupUnavailable, g.io_bytes).value, cg.CgroupUnavailable)


def test_read_only_cgroupfs_is_unavailable(group: cg.Group, fake: FakeV2FS, monkeypatch) -> None:
    def ro(path: str, text: str) -> None:
        raise OSError(errno.EROFS, "Read-only file system", path)

    monkeypatch.setattr(fake, "write", ro)
    with pytest.raises(caps.CapUnavailable, match="read-only"):
        caps.CpuCap().apply(group, 1)


@pytest.mark.parametrize("value", [-1, 0, 0.0, math.nan, math.inf, "2", True, None])
def test_bad_values_name_the_cap(group: cg.Group, value: object) -> None:
    for cap, name in ((caps.CpuCap(), "CPU"), (caps.MemoryCap(), "memory")):
        with pytest.raises(ValueError, match=f"{name} cap"):
            cap.apply(group, value)  # type: ignore[arg-type]
    if value is None:  # IORate(read_mbps=None) means "read unlimited"; covered below
        return
    with pytest.raises(ValueError, match="disk read cap"):
        caps.DiskIOCap("/data", device="254:0").apply(group, caps.IORate(read_mbps=value))  # type: ignore[arg-type]


def test_disk_cap_needs_a_rate(group: cg.Group) -> None:
    with pytest.raises(ValueError, match="read or a write rate"):
        caps.DiskIOCap("/data", device="254:0").apply(group, caps.IORate())


def test_cpu_cap_below_kernel_minimum(group: cg.Group) -> None:
    with pytest.raises(ValueError, match="minimum quota"):
        caps.CpuCap().apply(group, 0.005)


# ---------------------------------------------------------------- readings


def test_readings_parse_kernel_files(group: cg.Group) -> None:
    d = Path(group.dir("cpu"))
    (d / "cpu.stat").write_text("usage_usec 1500000\nuser_usec 1200000\nsystem_usec 300000\n"
                                "nr_periods 30\nnr_throttled 12\nthrottled_usec 450000\n"
                                "nr_bursts 0\nburst_usec 0\n")
    (d / "memory.current").write_text("123456789\n")
    (d / "memory.peak").write_text("223456789\n")
    (d / "memory.events").write_text("low 0\nhigh 0\nmax 17\noom 2\noom_kill 1\noom_group_kill 0\n")
    (d / "io.stat").write_text("254:0 rbytes=1048576 wbytes=4096 rios=3 wios=1 dbytes=0 dios=0\n"
                               "7:0 rbytes=10 wbytes=0 rios=1 wios=0 dbytes=0 dios=0\n")
    assert group.cpu_usage_ns() == 1_500_000_000
    assert group.throttling() == cg.Throttling(30, 12, 450_000_000)
    assert group.memory_current() == 123456789
    assert group.memory_peak() == 223456789
    assert group.oom_counts() == cg.OomCounts(oom=2, oom_kill=1, limit_hits=17)
    assert caps.oom_killed(group) and caps.oom_kills(group) == 1
    assert group.io_bytes() == cg.IoBytes(read=1048586, written=4096)
    (d / "memory.peak").unlink()  # kernels before 5.19
    assert group.memory_peak() is None


def test_no_oom_reads_false(group: cg.Group) -> None:
    assert not caps.oom_killed(group)


def test_freeze_and_thaw_use_cgroup_freeze(group: cg.Group, fake: FakeV2FS) -> None:
    group.freeze()
    assert fake.last_write("cgroup.freeze") == "1" and group.frozen()
    group.thaw()
    assert fake.last_write("cgroup.freeze") == "0" and not group.frozen()


def test_kill_all_uses_cgroup_kill(group: cg.Group, fake: FakeV2FS) -> None:
    Path(group.file("cgroup", "cgroup.procs")).write_text("999999999\n")  # a pid that cannot exist

    def kernel_kill(path: str, text: str) -> None:
        FakeV2FS.write(fake, path, text)
        if path.endswith("cgroup.kill"):
            Path(path).with_name("cgroup.procs").write_text("")

    fake.write = kernel_kill  # type: ignore[method-assign]
    assert group.kill_all() == [999999999]
    assert fake.last_write("cgroup.kill") == "1"
    assert group.pids() == []


def test_stale_session_in_fake_tree_is_removed(backend: cg.Backend, fake: FakeV2FS) -> None:
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    sid = f"s{dead.stdout.strip()}-1"
    stale = cg.Session(backend, session_id=sid, register_atexit=False)
    stale.group("slam")
    stale.group("workload-0")
    with cg.Session(backend, register_atexit=False) as live:
        live.group("slam")
        messages = cg.remove_stale(backend)
        assert len(messages) == 1 and sid in messages[0] and "slam, workload-0" in messages[0]
        assert not (fake.root / "slamsqueeze" / sid).exists()
        assert (fake.root / "slamsqueeze" / live.id / "slam").exists()
    stale.close()  # idempotent after someone else removed it


def test_cleanup_from_an_undelegated_shell_still_removes_a_dead_sessions_tree(fake: FakeV2FS, monkeypatch,
                                                                              capsys) -> None:
    """kill -9 of pytest in a delegated scope: the scope lives on while leftovers run in our groups; root's
    `slamsqueeze cleanup` from a plain ssh session (refused for sessions of its own) must still reach them."""
    scope = systemd_unit(fake, SCOPE, xattr={"trusted.delegate": "1"})
    b = cg.detect(str(fake.root), fs=fake, self_cgroup=f"0::/{SCOPE}\n", systemctl=no_systemctl)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    stale = cg.Session(b, session_id=f"s{dead.stdout.strip()}-1", register_atexit=False)
    stale.group("slam")
    systemd_unit(fake, "user.slice/user-0.slice/session-3.scope")
    shell = "0::/user.slice/user-0.slice/session-3.scope\n"
    with pytest.raises(cg.CgroupUnavailable, match="not delegated"):
        cg.detect(str(fake.root), fs=fake, self_cgroup=shell, systemctl=no_systemctl)
    from pytest_slamsqueeze.constraints.cgroups import sessions

    monkeypatch.setattr(sessions, "detect", lambda root: cg.detect(root, fs=fake, self_cgroup=shell,
                                                                 systemctl=no_systemctl))
    monkeypatch.setattr(sessions, "stale_reader", lambda root: cg.stale_reader(root, fs=fake))
    assert cg.cleanup_main(["--root", str(fake.root)]) == 0
    assert f"removed stale session {stale.id}" in capsys.readouterr().out
    assert not (scope / "slamsqueeze").exists()
    assert (scope / "slamsqueeze-pytest").exists()  # the scope's own leaf is systemd's to remove with the scope


def test_kill_all_thaws_a_frozen_group(group: cg.Group, fake: FakeV2FS) -> None:
    """v2 kills through the freezer, but the emptied group would stay frozen (seen on a real 6.1 kernel)."""
    Path(group.file("cgroup", "cgroup.procs")).write_text("999999999\n")
    group.freeze()

    def kernel_kill(path: str, text: str) -> None:
        FakeV2FS.write(fake, path, text)
        if path.endswith("cgroup.kill"):
            Path(path).with_name("cgroup.procs").write_text("")

    fake.write = kernel_kill  # type: ignore[method-assign]
    group.kill_all()
    assert not group.frozen() and fake.last_write("cgroup.freeze") == "0"
