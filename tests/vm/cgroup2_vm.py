#!/usr/bin/env python3
"""Run the cgroup tests on a real cgroup v2 kernel: a Debian 12 guest with systemd under qemu (TCG).

This machine family is cgroup v1 only; users run cgroup v2 under systemd. The
script makes a Debian 12 root file system with ``mmdebstrap`` (the host's apt
sources, as the container base image is made), puts this checkout, its
``.venv`` and the Python the venv was made from at the same paths inside,
writes it into an ext4 image without mounting anything (``mkfs.ext4 -d``),
and boots it with the host's Debian kernel under plain emulation (a KVM guest
hung on this machine family, see DESIGN.md). Inside, a oneshot systemd unit
runs the chosen tests twice as root:

1. ``systemd-run --scope -p Delegate=yes``: a delegated scope, where the
   plugin must work (the capped cells really run under cgroup v2);
2. straight from the unit (``system.slice/slamsqueeze-vmtest.service``, no
   delegation), where the plugin must refuse and say what to run instead.

The JUnit XML and logs come back on a second raw disk (a tar written to
``/dev/vdb``); then the guest powers off. qemu is killed after
``--timeout-min`` minutes whatever happens. It prints the build and boot
times and the test counts of both runs.

    sudo .venv/bin/python tests/vm/cgroup2_vm.py            # build if needed, boot, report
    sudo .venv/bin/python tests/vm/cgroup2_vm.py --rebuild  # a fresh rootfs too

Needs root, ``mmdebstrap``, ``e2fsprogs``, ``qemu-system-x86`` and
``linux-image-amd64`` (``apt-get install mmdebstrap qemu-system-x86 linux-image-amd64``).
Not part of the product, and too slow for a small CI budget (see the report it prints).
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tarfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
VENV = REPO / ".venv"

# systemd for a systemd host; stress-ng for the workload tests; g++/make/nlohmann for the C++ trivial
# runner (the host's build is copied, make only checks it is up to date); the shared libraries the
# venv's interpreter and wheels link against (pyenv's CPython, numpy/scipy/cv2 bundle the rest).
DEBS = [
    "systemd", "systemd-sysv", "dbus", "udev", "procps", "stress-ng", "make", "g++", "nlohmann-json3-dev",
    "ca-certificates", "libssl3", "libsqlite3-0", "libffi8", "libbz2-1.0", "liblzma5", "libreadline8",
    "libncursesw6", "libuuid1", "libexpat1", "zlib1g", "libtirpc3", "libnsl2", "libgssapi-krb5-2",
    "libgomp1", "libgl1", "libegl1", "libopengl0", "libsm6", "libice6", "libx11-6", "libxext6",
]

# tests/test_cleanup.py is left out: it needs ORB-SLAM3 and renders the 500-frame embedded sequence first,
# which under TCG took minutes and then segfaulted inside numpy (qemu 7.2's emulation of -cpu max's vector
# instructions); its cgroup side (stale trees after kill -9) is covered by test_cgroups.py.
# Five tests time the host, not cgroups, and fail only because emulation is slow (seen in the guest, they
# pass on the host): a telemetry sample took 11 ms against a 1 ms budget; `python -c` took 1.1 s of CPU to
# start, so the late-join control (joins after 0.2 s) caught most of it; the pytester xdist session
# needs ~130 s just to start its two workers, past that test's 300 s timeout with a worker restart; the
# 1 s stall guard fired once on the first frame (one run in two), before the fault at frame 10; and the
# fault table's hang row (22 Dec) timed out while the Python runner was still importing, before it had
# written events.csv, so the row's "files kept" failed.
EMULATION_SLOW = [
    "tests/test_fault_table.py::test_fault[host-py-hang]",
    "tests/test_fault_table.py::test_fault[host-py-hang-with-child]",
    "tests/test_cgroups.py::test_readings_are_cheap_and_sane",
    "tests/test_cgroups.py::test_preexec_joins_before_exec",
    "tests/test_faults.py::test_xdist_worker_crash_fails_that_test_only",
]
# the fault table's host/Python column only (the guest has no Podman; the C++ column would build another runner
# under emulation): --deselect takes node id prefixes
FAULT_TABLE_ELSEWHERE = [f"tests/test_fault_table.py::test_fault[{p}-" for p in ("host-cpp", "container-py",
                                                                                  "container-cpp")]
DEFAULT_TESTS = [
    "tests/test_cgroups_v2.py", "tests/vm/test_vm_cell.py", "tests/test_cgroups.py", "tests/test_caps.py",
    "tests/test_telemetry.py", "tests/test_start_gate.py", "tests/test_faults.py", "tests/test_fault_table.py",
] + [f"--deselect={t}" for t in EMULATION_SLOW + FAULT_TABLE_ELSEWHERE]
# the run without delegation: only what touches real cgroups, to show the refusal (they skip, saying why)
PLAIN_TESTS = ["tests/test_cgroups.py", "tests/test_caps.py", "tests/vm/test_vm_cell.py"]

UNIT = """\
[Unit]
Description=slamsqueeze cgroup v2 tests
After=basic.target
[Service]
Type=oneshot
ExecStart=/opt/vmtest/run.sh
ExecStopPost=/bin/systemctl --no-block poweroff
StandardOutput=journal+console
StandardError=journal+console
TimeoutStartSec=infinity
[Install]
WantedBy=multi-user.target
"""

RUN_SH = """\
#!/bin/sh
# In the guest, as root, from slamsqueeze-vmtest.service (cgroup: system.slice/slamsqueeze-vmtest.service)
up() { cut -d' ' -f1 /proc/uptime; }
mkdir -p /results
echo "unit_start_uptime $(up)" > /results/times
echo "VMTEST: unit started at uptime $(up) s"
save() { sync; tar cf /dev/vdb -C /results . && sync; }
cd /work/main
export HOME=/root LANG=C.UTF-8 PYTHONUNBUFFERED=1
{
  echo "== kernel"; uname -a
  echo "== cgroup2 mount"; grep cgroup /proc/mounts
  echo "== root cgroup.controllers"; cat /sys/fs/cgroup/cgroup.controllers
  echo "== root cgroup.subtree_control"; cat /sys/fs/cgroup/cgroup.subtree_control
  echo "== this unit's cgroup"; cat /proc/self/cgroup
  echo "== systemctl show -p Delegate slamsqueeze-vmtest.service"; systemctl show -p Delegate slamsqueeze-vmtest.service
  echo "== in a delegated scope"
  systemd-run --scope -p Delegate=yes --unit=slamsqueeze-probe -q sh -c 'cat /proc/self/cgroup; \
    d=/sys/fs/cgroup$(cut -d: -f3 /proc/self/cgroup); echo controllers: $(cat $d/cgroup.controllers); \
    .venv/bin/python -c "import os,sys; print(\\"trusted.delegate:\\", os.getxattr(sys.argv[1], \\"trusted.delegate\\"))" $d 2>&1; \
    systemctl show -p Delegate -p DelegateControllers slamsqueeze-probe.scope'
} > /results/info.txt 2>&1
cat /results/info.txt
save
echo "VMTEST: delegated run starts at uptime $(up) s"
echo "delegated_start_uptime $(up)" >> /results/times
{ systemd-run --scope -p Delegate=yes --unit=slamsqueeze-delegated -q -- \\
    .venv/bin/python -m pytest -v -p no:cacheprovider -rsfE --junitxml=/results/delegated.xml @DELEGATED@ 2>&1
  echo "delegated_rc $?" >> /results/times; } | tee /results/delegated.log
echo "delegated_end_uptime $(up)" >> /results/times
save
echo "VMTEST: plain (not delegated) run starts at uptime $(up) s"
# what the plugin may not touch: every subtree_control outside delegated scopes, and any tree of ours there
snap() { for f in $(find /sys/fs/cgroup -name cgroup.subtree_control -not -path '*.scope/*'); do
  echo "$f: $(cat $f)"; done; find /sys/fs/cgroup -type d -name 'slamsqueeze*' -not -path '*.scope/*'; }
snap > /results/plain_before.txt
{ .venv/bin/python -m pytest -v -p no:cacheprovider -rsfE --junitxml=/results/plain.xml @PLAIN@ 2>&1
  echo "plain_rc $?" >> /results/times; } | tee /results/plain.log
echo "plain_end_uptime $(up)" >> /results/times
snap > /results/plain_after.txt
# `slamsqueeze cleanup` from the same undelegated unit: it may still look for (and remove) dead sessions' trees
.venv/bin/slamsqueeze cleanup --list > /results/plain_cleanup.txt 2>&1; echo "plain_cleanup_rc $?" >> /results/times
cat /results/plain_cleanup.txt
if cmp -s /results/plain_before.txt /results/plain_after.txt; then echo "plain_cgroupfs_unchanged 1" >> /results/times
else echo "plain_cgroupfs_unchanged 0" >> /results/times; diff /results/plain_before.txt /results/plain_after.txt; fi
journalctl -b --no-pager > /results/journal.txt 2>&1
save
echo "VMTEST: done at uptime $(up) s"
"""


def log(msg: str) -> None:
    print(f"[cgroup2-vm {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def run(cmd: list[str], nice: int, **kw) -> None:
    full = (["nice", "-n", str(nice)] if nice else []) + cmd
    log("$ " + " ".join(shlex.quote(c) for c in full))
    subprocess.run(full, check=True, **kw)


def need(tool: str, package: str) -> str:
    path = shutil.which(tool)
    if path is None:
        sys.exit(f"cgroup2-vm: {tool} is missing: apt-get install {package}")
    return path


def kernel() -> tuple[str, str]:
    for vmlinuz in sorted(glob.glob("/boot/vmlinuz-*"), reverse=True):
        initrd = vmlinuz.replace("vmlinuz-", "initrd.img-")
        if os.path.isfile(initrd):
            return vmlinuz, initrd
    sys.exit("cgroup2-vm: no /boot/vmlinuz-* with its initrd.img-*: apt-get install linux-image-amd64")


def base_rootfs(work: Path, nice: int, rebuild: bool) -> tuple[Path, float]:
    """Debian 12 with systemd, by mmdebstrap; kept between runs (keyed by the package list)."""
    key = hashlib.sha256(" ".join(DEBS).encode()).hexdigest()[:12]
    base = work / f"base-{key}"
    if (base / "etc" / "os-release").exists() and not rebuild:
        log(f"base rootfs {base} is there (delete it or --rebuild for a fresh one)")
        return base, 0.0
    need("mmdebstrap", "mmdebstrap")
    t0 = time.monotonic()
    tmp = work / f"base-{key}.part"  # no .tar suffix: mmdebstrap writes a directory
    for d in (tmp, base):
        if d.exists():
            shutil.rmtree(d)
    # no mirror argument: the host's apt sources, as pytest_slamsqueeze.run.images makes the container base
    run(["mmdebstrap", "--variant=minbase", "--include=" + ",".join(DEBS), "bookworm", str(tmp)], nice)
    tmp.rename(base)
    return base, time.monotonic() - t0


def copy_into(root: Path, src: Path, excludes: tuple[str, ...] = ()) -> None:
    dst = root / str(src).lstrip("/")
    dst.parent.mkdir(parents=True, exist_ok=True)
    cmd = ["tar", "-C", str(src.parent), "-cf", "-"] + [f"--exclude={e}" for e in excludes] + [src.name]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE) as p:
        subprocess.run(["tar", "-C", str(dst.parent), "-xf", "-"], stdin=p.stdout, check=True)
    if p.returncode:
        raise RuntimeError(f"tar of {src} failed")


def assemble(work: Path, base: Path, tests: list[str], plain: list[str], nice: int) -> Path:
    root = work / "root"
    if root.exists():
        shutil.rmtree(root)
    run(["cp", "-a", str(base), str(root)], nice)
    # the project: what git tracks or would track (other people's uncommitted edits included)
    files = subprocess.run(["git", "-C", str(REPO), "ls-files", "-co", "--exclude-standard", "-z"],
                           capture_output=True, check=True).stdout.split(b"\0")
    dst = root / str(REPO).lstrip("/")
    for f in files:
        if not f:
            continue
        src = REPO / os.fsdecode(f)
        if src.is_file():
            (dst / os.fsdecode(f)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / os.fsdecode(f))
    if (REPO / "native" / "build").is_dir():  # the host's C++ build: make finds it up to date
        shutil.copytree(REPO / "native" / "build", dst / "native" / "build", dirs_exist_ok=True)
    for egg in REPO.glob("*.egg-info"):
        shutil.copytree(egg, dst / egg.name, dirs_exist_ok=True)
    # the venv, and the interpreter it was made from (pyvenv.cfg's home), at the same paths
    copy_into(root, VENV)
    home = Path([ln.split("=", 1)[1].strip() for ln in (VENV / "pyvenv.cfg").read_text().splitlines()
                 if ln.startswith("home")][0]).parent
    if not str(home).startswith("/usr"):
        copy_into(root, home, ("python3.11/test", "python3.11/site-packages", "config-3.11-*", "idlelib",
                               "tkinter", "lib2to3"))
    # the unit that runs the tests and powers off
    (root / "opt" / "vmtest").mkdir(parents=True)
    script = RUN_SH.replace("@DELEGATED@", shlex.join(tests)).replace("@PLAIN@", shlex.join(plain))
    (root / "opt" / "vmtest" / "run.sh").write_text(script)
    os.chmod(root / "opt" / "vmtest" / "run.sh", 0o755)
    units = root / "etc" / "systemd" / "system"
    (units / "slamsqueeze-vmtest.service").write_text(UNIT)
    wants = units / "multi-user.target.wants"
    wants.mkdir(parents=True, exist_ok=True)
    (wants / "slamsqueeze-vmtest.service").symlink_to("/etc/systemd/system/slamsqueeze-vmtest.service")
    (root / "etc" / "hostname").write_text("cgroup2-vm\n")
    (root / "etc" / "fstab").write_text("/dev/vda / ext4 rw,relatime 0 1\n")
    (root / "etc" / "machine-id").write_text("")  # systemd makes one at boot
    return root


def make_image(work: Path, root: Path, nice: int) -> Path:
    img = work / "root.img"
    size = int(subprocess.run(["du", "-sb", str(root)], capture_output=True, text=True, check=True)
               .stdout.split()[0])
    img.unlink(missing_ok=True)
    with open(img, "wb") as f:
        f.truncate(size + size // 2 + (1 << 30))  # room for the tests' files
    run(["mkfs.ext4", "-q", "-F", "-L", "root", "-d", str(root), str(img)], nice)
    return img


def boot(work: Path, img: Path, smp: int, mem: int, timeout_s: float, nice: int) -> tuple[int | None, float]:
    qemu = need("qemu-system-x86_64", "qemu-system-x86")
    vmlinuz, initrd = kernel()
    out = work / "out.img"
    out.unlink(missing_ok=True)
    with open(out, "wb") as f:
        f.truncate(256 << 20)
    console = work / "console.log"
    cmd = (["nice", "-n", str(nice)] if nice else []) + [
        qemu, "-accel", "tcg", "-cpu", "max", "-smp", str(smp), "-m", str(mem), "-nographic", "-no-reboot",
        "-kernel", vmlinuz, "-initrd", initrd,
        "-append", "console=ttyS0 root=/dev/vda rw systemd.unified_cgroup_hierarchy=1 panic=-1 "
                   "systemd.show_status=0 quiet loglevel=4",
        "-drive", f"file={img},if=virtio,format=raw", "-drive", f"file={out},if=virtio,format=raw",
        "-netdev", "user,id=n0,restrict=on", "-device", "virtio-net-pci,netdev=n0"]
    log("$ " + " ".join(shlex.quote(c) for c in cmd))
    t0 = time.monotonic()
    with open(console, "wb") as con:
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=con, stderr=subprocess.STDOUT,
                             start_new_session=True)
        try:
            rc = p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log(f"qemu ran past {timeout_s / 60:.0f} min: killing it (the guest hung or the tests are too slow)")
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
            rc = None
    return rc, time.monotonic() - t0


def counts(xml: Path) -> dict[str, object]:
    if not xml.is_file():
        return {"missing": str(xml)}
    r = ET.parse(xml).getroot()
    suites = [r] if r.tag == "testsuite" else list(r)
    c = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    failed, skipped = [], {}
    props = {}
    for s in suites:
        for k in c:
            c[k] += int(s.get(k, 0))
        for case in s.iter("testcase"):
            name = f"{case.get('classname')}::{case.get('name')}"
            for tag in ("failure", "error"):
                el = case.find(tag)
                if el is not None:
                    failed.append(f"{name}: {(el.get('message') or '')[:300]}")
            el = case.find("skipped")
            if el is not None:
                skipped.setdefault((el.get("message") or "")[:240], []).append(case.get("name"))
            for p in case.iter("property"):
                props[f"{case.get('name')}.{p.get('name')}"] = p.get("value")
    c["passed"] = c["tests"] - c["failures"] - c["errors"] - c["skipped"]
    return {"counts": c, "failed": failed, "skip_reasons": {k: len(v) for k, v in skipped.items()},
            "properties": props}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/var/tmp/slamsqueeze-cgroup2-vm"))
    ap.add_argument("--rebuild", action="store_true", help="make the Debian rootfs afresh")
    ap.add_argument("--timeout-min", type=float, default=30.0, help="kill qemu after this long")
    ap.add_argument("--smp", type=int, default=1)
    ap.add_argument("--mem", type=int, default=2048, help="guest memory in MiB")
    ap.add_argument("--nice", type=int, default=19, help="run mmdebstrap, mkfs and qemu at this niceness")
    ap.add_argument("--tests", nargs="*", default=DEFAULT_TESTS, help="pytest arguments of the delegated run")
    ap.add_argument("--plain-tests", nargs="*", default=PLAIN_TESTS, help="pytest arguments of the run without delegation")
    ap.add_argument("--delegated-args", help="the delegated run's pytest arguments as one shell string "
                    "(overrides --tests; for options such as '-n 2 -k ...')")
    ap.add_argument("--no-boot", action="store_true", help="build the image only")
    args = ap.parse_args(argv)
    if args.delegated_args:
        args.tests = shlex.split(args.delegated_args)
    if os.geteuid() != 0:
        sys.exit("cgroup2-vm: run as root (mmdebstrap into a directory and mkfs of root-owned files)")
    need("mkfs.ext4", "e2fsprogs")
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    base, base_s = base_rootfs(args.work, args.nice, args.rebuild)
    t1 = time.monotonic()
    root = assemble(args.work, base, args.tests, args.plain_tests, args.nice)
    img = make_image(args.work, root, args.nice)
    build = {"mmdebstrap_s": round(base_s, 1), "assemble_and_mkfs_s": round(time.monotonic() - t1, 1),
             "total_s": round(time.monotonic() - t0, 1), "image": str(img),
             "image_used_mb": round(int(subprocess.run(["du", "-sm", str(root)], capture_output=True, text=True)
                                        .stdout.split()[0]))}
    log(f"build: {build}")
    shutil.rmtree(root)
    if args.no_boot:
        return 0
    rc, wall = boot(args.work, img, args.smp, args.mem, args.timeout_min * 60, args.nice)
    results = args.work / "results"
    if results.exists():
        shutil.rmtree(results)
    results.mkdir()
    try:
        with tarfile.open(args.work / "out.img") as tar:
            tar.extractall(results)
    except tarfile.TarError as e:
        log(f"no results came back from the guest ({e}); see {args.work / 'console.log'}")
    times = {}
    if (results / "times").is_file():
        for ln in (results / "times").read_text().splitlines():
            k, _, v = ln.partition(" ")
            times[k] = float(v)
    report = {"build": build, "qemu_rc": rc, "qemu_wall_s": round(wall, 1), "timed_out": rc is None,
              "guest_times": times, "delegated": counts(results / "delegated.xml"),
              "plain": counts(results / "plain.xml"), "results": str(results),
              "console": str(args.work / "console.log")}
    (args.work / "report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    ok = rc is not None and report["delegated"].get("counts", {}).get("failures", 1) == 0 \
        and report["delegated"].get("counts", {}).get("errors", 1) == 0
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
