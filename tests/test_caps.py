"""The caps measured for real: CPU use, OOM kills and disk read rates under cgroup caps.

These are the acceptance figures of the "Resource Caps" issue: CPU use under
0.5 cores within 5 % of 0.5 cores, a 200 MB cap that kills a 500 MB process
(and says so from the OOM counters), a 10 MB/s read cap that holds uncached
reads within 15 %. Each test prints what it measured (``-s`` shows it).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

import capability
from pytest_slamsqueeze.constraints import caps, cgroups as cg, pagecache

MIB = 1 << 20
# n processes that spin until killed; processes, not threads, so the GIL cannot hide a core
SPINNER = """
import os, sys
for _ in range(int(sys.argv[1]) - 1):
    if os.fork() == 0:
        break
while True:
    pass
"""


def need(cap: caps.Cap, group: cg.Group) -> None:
    try:
        cap._require(group)
    except caps.CapUnavailable as e:  # the session's cgroups lack the cap's controller
        capability.skip("cgroups", str(e))


def cores_used(group: cg.Group, seconds: float) -> float:
    u0, t0 = group.cpu_usage_ns(), time.monotonic()
    time.sleep(seconds)
    u1, t1 = group.cpu_usage_ns(), time.monotonic()
    return (u1 - u0) / 1e9 / (t1 - t0)


def test_block_device_of_a_path() -> None:
    try:
        major, minor = caps.block_device("/")
    except caps.CapUnavailable as e:  # a container's overlay root
        pytest.skip(str(e))
    sysdir = f"/sys/dev/block/{major}:{minor}"
    assert os.path.isdir(sysdir) and not os.path.exists(f"{sysdir}/partition")  # a whole disk
    with pytest.raises(caps.CapUnavailable, match="/proc is on proc"):
        caps.block_device("/proc")


def test_binding() -> None:
    n = caps.available_cores()
    assert caps.binding(0.5) is (n > 0.5)
    assert not caps.binding(n) and not caps.binding(n + 2)


def measure(group: cg.Group, seconds: float, tries: int = 3) -> tuple[float, float]:
    """Cores used and the share of periods throttled, retried while the cap does not bind.

    A cap binds when the group hits its quota in (nearly) every period. On a
    host busy with other work the group may not even get its quota, and then
    the figure measures the neighbours, not the cap: ``require_binding`` tells
    that apart from a cap that does not bind.
    """
    for _ in range(tries):
        t0 = group.throttling()
        cores = cores_used(group, seconds)
        t1 = group.throttling()
        periods = t1.nr_periods - t0.nr_periods
        share = (t1.nr_throttled - t0.nr_throttled) / periods if periods else 0.0
        if share >= 0.9:
            break
    return cores, share


def require_binding(cap: float, cores: float, share: float) -> None:
    """Go on only where the cap is what limits the group: fail where it is not, skip where the host starved it.

    The group's spinners want more than the cap (two processes under a 0.5-core
    cap), so a cap that binds throttles the group in (nearly) every period. Fewer
    than 90 % of periods throttled has two causes, which the cores used tell apart:

    - the group used more than the cap (by over 5 %): the quota is not what holds
      it. A cap that does nothing (not written, written to another group, not
      enforced) looks just so: the spinners take what the host gives, far above
      0.5 cores, and are never throttled. That is a failure, never "host too busy".
    - it used no more than the cap: other work on the host took the CPU in some
      periods (a starved period is not throttled, so a working cap can read
      0.49 cores with half its periods throttled), and the figure measures the
      neighbours, not the cap. That says nothing either way: a skip tagged
      ``cgroups``, so a user's busy host skips with the honest reason while CI,
      which requires cgroups (SLAMSQUEEZE_REQUIRE), fails it.
    """
    if share >= 0.9:
        return
    figures = (f"{cores:.3f} cores with only {share:.0%} of periods throttled "
               f"(load average {os.getloadavg()[0]:.2f})")
    if cores > 1.05 * cap:
        pytest.fail(f"the {cap}-core cap does not limit the group: {figures}; a binding cap throttles "
                    "(nearly) every period and holds the group at the cap")
    capability.skip("cgroups", f"host too busy for a {cap}-core cap to bind: the group got no more than its "
                    f"quota in some periods, {figures}")


@pytest.fixture
def spinning(session: cg.Session) -> Iterator[cg.Group]:
    """A group with a 0.5-core cap and two processes spinning in it."""
    # Other work on the host (another session, a CI neighbour) must not starve the
    # spinners below their cap: a larger weight for our own session dir wins the
    # contention inside the slamsqueeze tree, the quota still caps.
    for key, d in session.backend.unique(session.dirs).items():
        name = "cpu.shares" if session.backend.version == 1 else "cpu.weight"
        if key in ("cpu", cg.UNIFIED) and os.path.exists(os.path.join(d, name)):
            cg.CgroupFS().write(os.path.join(d, name), "10240" if name == "cpu.shares" else "1000")
    g = session.group("slam")
    cpu = caps.CpuCap()
    need(cpu, g)
    cpu.apply(g, 0.5)
    assert cpu.read_back(g) == 0.5
    p = subprocess.Popen([sys.executable, "-c", SPINNER, "2"], preexec_fn=g.preexec())
    try:
        time.sleep(0.3)
        yield g
        assert p.poll() is None  # caps slow the process; they never stop it
    finally:
        g.kill_all()
        p.wait()


def test_cpu_cap_half_a_core(spinning: cg.Group) -> None:
    g, cpu = spinning, caps.CpuCap()
    t0 = g.throttling()
    capped, share = measure(g, 3.0)
    print(f"\nCPU under 0.5-core cap: {capped:.4f} cores over 3 s ({share:.0%} of periods throttled)")
    require_binding(0.5, capped, share)
    assert abs(capped - 0.5) <= 0.05 * 0.5, f"{capped:.3f} cores under a 0.5-core cap"
    assert g.throttling().throttled_ns > t0.throttled_ns

    cpu.remove(g)
    assert cpu.read_back(g) is None
    time.sleep(0.2)
    t1 = g.throttling()
    free = cores_used(g, 1.5)
    print(f"CPU uncapped: {free:.4f} cores (2 spinners, {caps.available_cores()} cores; "
          f"load average {os.getloadavg()[0]:.2f})")
    # ~min(2, cores) on an idle host; a busy one gives less, but not the cap's 0.5
    assert free > 1.3 * capped
    assert g.throttling().nr_throttled == t1.nr_throttled


def test_cpu_cap_changes_in_place(spinning: cg.Group) -> None:
    if caps.available_cores() < 2:
        pytest.skip("changing 0.5 to 1 core needs 2 cores to show")
    half, share = measure(spinning, 1.5)
    require_binding(0.5, half, share)
    caps.CpuCap().change(spinning, 1.0)  # the same processes, a new quota
    assert caps.CpuCap().read_back(spinning) == 1.0
    time.sleep(0.2)
    one, share = measure(spinning, 2.0)
    print(f"\nCPU 0.5 core: {half:.4f}; after change() to 1.0 core: {one:.4f} ({share:.0%} throttled)")
    assert one <= 1.05, f"{one:.3f} cores under a 1-core cap"
    if share >= 0.9 or one > 1.6 * half:  # the change shows, even where neighbours keep it below 1
        assert one > 1.6 * half
    else:
        require_binding(1.0, one, share)
    if share >= 0.9:
        assert abs(one - 1.0) <= 0.05, f"{one:.3f} cores after change() to a 1-core cap"


ALLOC = "import sys; b = b'\\x01' * (int(sys.argv[1]) << 20); print('survived', len(b) >> 20, flush=True)"


def test_memory_cap_kills_above_and_spares_below(session: cg.Session) -> None:
    mem = caps.MemoryCap()
    big = session.group("big")
    need(mem, big)
    mem.apply(big, 200)
    assert mem.read_back(big) == 200.0
    p = subprocess.run([sys.executable, "-c", ALLOC, "500"], preexec_fn=big.preexec(),
                       capture_output=True, text=True, timeout=60)
    counts = big.oom_counts()
    print(f"\n500 MB under a 200 MB cap: exit {p.returncode}, oom_kill {counts.oom_kill}, "
          f"limit hits {counts.limit_hits}, peak {(big.memory_peak() or 0) / MIB:.1f} MB")
    assert p.returncode == -signal.SIGKILL and "survived" not in p.stdout
    assert caps.oom_killed(big) and counts.oom_kill >= 1
    assert (big.memory_peak() or 0) <= 200 * MIB

    small = session.group("small")
    mem.apply(small, 200)
    p = subprocess.run([sys.executable, "-c", ALLOC, "100"], preexec_fn=small.preexec(),
                       capture_output=True, text=True, timeout=60)
    print(f"100 MB under a 200 MB cap: exit {p.returncode}, oom_kill {small.oom_counts().oom_kill}, "
          f"peak {(small.memory_peak() or 0) / MIB:.1f} MB")
    assert p.returncode == 0 and "survived 100" in p.stdout
    assert not caps.oom_killed(small)
    assert 100 * MIB <= (small.memory_peak() or 0) <= 200 * MIB


def drop_from_page_cache(path: Path) -> None:
    """Evict a file's pages so the next read goes to the disk; fail here if the kernel kept them."""
    left = pagecache.evict([path])
    assert left == 0, f"{left} bytes of {path} stayed in the page cache after eviction"


# The reader reports what it fetched from storage itself (``read_bytes`` of /proc/self/io, the
# task's own I/O accounting): cgroup v1's blkio.throttle counters stay at 0 on a device no
# throttle rule was ever set on since boot (kernels >= 6.10 start blk-throttle lazily), which
# is what a fresh machine has before its first disk-cap test.
READER = """
import sys, time
t0 = time.monotonic(); n = 0
with open(sys.argv[1], "rb") as f:
    while chunk := f.read(1 << 20):
        n += len(chunk)
took = time.monotonic() - t0
disk = next(int(l.split()[1]) for l in open("/proc/self/io") if l.startswith("read_bytes:"))
print(n, took, disk)
"""


def read_rate(group: cg.Group, path: Path) -> tuple[float, int]:
    """MB/s the child saw reading the whole file with plain buffered reads; bytes it read from disk."""
    drop_from_page_cache(path)
    out = subprocess.run([sys.executable, "-c", READER, str(path)], preexec_fn=group.preexec(),
                         capture_output=True, text=True, check=True, timeout=60).stdout.split()
    n, seconds, from_disk = int(out[0]), float(out[1]), int(out[2])
    assert n == path.stat().st_size
    return n / MIB / seconds, from_disk


LOOP_CTL_ADD, LOOP_CTL_REMOVE = 0x4C80, 0x4C81


@pytest.fixture
def fresh_device(tmp_path: Path) -> Iterator[Path]:
    """A folder on a loop device made for this test and removed after it.

    A new device has a block queue that no throttle rule ever touched, as every
    disk of a freshly booted machine has before its first disk-cap test.
    """
    if os.geteuid() != 0 or not shutil.which("losetup") or not shutil.which("mkfs.ext4") \
            or not os.path.exists("/dev/loop-control"):
        pytest.skip("a loop device needs root, /dev/loop-control, losetup and mkfs.ext4")
    import fcntl

    img, mnt = tmp_path / "disk.img", tmp_path / "mnt"
    mnt.mkdir()
    with open(img, "wb") as f:
        f.truncate(96 * MIB)
    subprocess.run(["mkfs.ext4", "-q", "-F", str(img)], check=True, capture_output=True)
    ctl = os.open("/dev/loop-control", os.O_RDWR)
    try:
        n = next(i for i in range(200, 1000) if not os.path.exists(f"/sys/block/loop{i}"))
        fcntl.ioctl(ctl, LOOP_CTL_ADD, n)
        dev = f"/dev/loop{n}"
        deadline = time.monotonic() + 5
        while not os.path.exists(dev) and time.monotonic() < deadline:
            time.sleep(0.05)
        attached = subprocess.run(["losetup", dev, str(img)], capture_output=True, text=True)
        mounted = not attached.returncode and not subprocess.run(["mount", dev, str(mnt)], capture_output=True).returncode
        try:
            if not mounted:
                pytest.skip(f"cannot attach and mount a loop device here: {attached.stderr.strip()}")
            yield mnt
        finally:
            if mounted:
                subprocess.run(["umount", str(mnt)], capture_output=True)
            subprocess.run(["losetup", "-d", dev], capture_output=True)
            for _ in range(50):
                try:
                    fcntl.ioctl(ctl, LOOP_CTL_REMOVE, n)
                    break
                except OSError:  # EBUSY while the detach settles
                    time.sleep(0.1)
    finally:
        os.close(ctl)


@pytest.fixture(params=["tmp", "fresh-device"])
def data_file(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    folder = request.getfixturevalue("fresh_device") if request.param == "fresh-device" else tmp_path
    path = folder / "frames.bin"
    with open(path, "wb") as f:
        for _ in range(40):
            f.write(os.urandom(MIB))
    return path


def test_read_cap_holds_uncached_reads(session: cg.Session, data_file: Path) -> None:
    disk = caps.DiskIOCap(str(data_file))
    free = session.group("free")
    need(disk, free)
    try:
        disk.device
    except caps.CapUnavailable as e:
        pytest.skip(str(e))
    uncapped, from_disk = read_rate(free, data_file)
    assert from_disk >= 0.9 * data_file.stat().st_size, "the file was still cached: the read did not hit the disk"

    g = session.group("slam")
    disk.apply(g, caps.IORate(read_mbps=10))
    assert disk.read_back(g) == caps.IORate(10.0, None)
    capped, from_disk = read_rate(g, data_file)
    print(f"\nread rate on {disk.device}: uncapped {uncapped:.1f} MB/s, under 10 MB/s cap {capped:.2f} MB/s "
          f"({from_disk / MIB:.1f} MB from disk)")
    assert from_disk >= 0.9 * data_file.stat().st_size
    assert abs(capped - 10) <= 0.15 * 10, f"{capped:.2f} MB/s under a 10 MB/s cap"
    assert uncapped > 3 * capped
    disk.remove(g)
    assert disk.read_back(g) is None


def test_group_counts_reads_on_a_fresh_device(session: cg.Session, fresh_device: Path) -> None:
    """Telemetry's read MB is the group's own counter, right from a machine's first run.

    On cgroup v1 with kernels >= 6.10 that counter stays 0 on a device no
    throttle rule was ever set on, so a fresh host's uncapped runs read 0 MB
    (the test failed so before the backend started blk-throttle on every device).
    """
    path = fresh_device / "frames.bin"
    with open(path, "wb") as f:
        for _ in range(24):
            f.write(os.urandom(MIB))
    g = session.group("slam")
    if not g.has("io" if g.version == 2 else "blkio"):
        capability.skip("cgroups", "no io/blkio controller in this session's cgroups")
    before = g.io_bytes().read
    _, from_disk = read_rate(g, path)
    counted = g.io_bytes().read - before
    print(f"\n{from_disk / MIB:.1f} MB read from {fresh_device}'s device, {counted / MIB:.1f} MB counted by the group")
    assert from_disk >= 0.9 * path.stat().st_size, "the file was still cached: the read did not hit the disk"
    assert counted >= 0.9 * from_disk, f"the group counted {counted} bytes of the {from_disk} read from disk"


def test_write_cap_binds_direct_writes(session: cg.Session, tmp_path: Path) -> None:
    """Direct I/O is throttled on both versions; buffered writes escape a v1 cap (see DiskIOCap)."""
    path = tmp_path / "out.bin"
    path.write_bytes(b"")
    disk = caps.DiskIOCap(str(path))
    g = session.group("writer")
    need(disk, g)
    disk.apply(g, caps.IORate(write_mbps=10))
    writer = (
        "import mmap, os, sys, time\n"
        "buf = mmap.mmap(-1, 1 << 20); buf.write(os.urandom(1 << 20))\n"
        "fd = os.open(sys.argv[1], os.O_WRONLY | os.O_DIRECT)\n"
        "t0 = time.monotonic()\n"
        "for _ in range(15): os.write(fd, buf)\n"
        "os.fsync(fd); print(time.monotonic() - t0)\n"
    )
    try:
        p = subprocess.run([sys.executable, "-c", writer, str(path)], preexec_fn=g.preexec(),
                           capture_output=True, text=True, timeout=60)
    finally:
        path.unlink(missing_ok=True)
    if p.returncode != 0 and "Invalid argument" in p.stderr:
        pytest.skip(f"{tmp_path} does not support O_DIRECT")
    assert p.returncode == 0, p.stderr
    rate = 15 / float(p.stdout)
    print(f"\nO_DIRECT write rate under a 10 MB/s write cap: {rate:.2f} MB/s")
    assert abs(rate - 10) <= 0.15 * 10
    assert disk.throttles_buffered_writes(g) is (g.version == 2)
