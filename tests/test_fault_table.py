"""The fault table: every fault through every path a system runs on, with the same outcome and reason.

Rows are faults (``FAULTS``: a segfault, an abort, a hang, a hang with a
child, an exception, an OOM kill, a corrupt image, a full disk), columns the
paths (``PATHS``): the Python runner on the host with ``crashing_system.FaultSystem``,
the C++ runner on the host with its twin ``native/examples/fault_system.cpp``,
and both inside a container (the Podman runtime: the Python one in the
ORB-SLAM3 image, the host-built C++ one mounted into the base image, as
OKVIS2 and OpenVINS run). Each cell runs the fault through the real
orchestrator, cgroups and telemetry on a small fake TUM folder
(``test_faults``' helpers) and checks: the outcome and reason are the
host/Python ones (C++ class names read as Python's, as in
``test_runner_differential``), the run's files are kept with the poses tracked
before the fault (``test_faults.kept``), nothing is left running (no process
of the run, none in the session's groups, no container), and a clean run on
the same path right after it succeeds with every pose.

Every path gives the host/Python outcome and reason. What differs on the way:
a hung C++ system does not end on the SIGTERM that ends the Python runner (the
C++ runner's handler only sets a flag it reads between frames), so the hang
rows end it with SIGKILL after the 5 s grace; the reason is the timeout or the
stall all the same, and the forked child goes with the runner's group (host)
or its container. In a container an OOM kill is counted in the container's own
memory group, which runc deletes at the stop: the runtime reads it while the
run goes (``podman.PodmanProcess``), so the reason is the host's. The full disk
is the one row with no fixed reason on any path: which write meets it first
(the runner's files, telemetry, the evaluation) depends on how long the run
took, so the row asserts what it always gives, a failed run that says "No
space left on device", and the table shows the words each path gave; its
files are what fitted.

The observed table is printed at the module's end (``-s`` shows it) and each
cell goes to the JUnit XML as the test's ``fault_cell`` property.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import pytest

import capability
from pytest_slamsqueeze.run import images, podman

sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, kept, runners_of, spec_for  # noqa: E402
from test_native_runner import build_native  # noqa: E402
from test_podman import containers_of, spanning_session  # noqa: E402
from test_runner_differential import CXX_CLASSES  # noqa: E402
import trivial_system  # noqa: E402

PATHS = ("host-py", "host-cpp", "container-py", "container-cpp")
FAULT_BINARY = trivial_system.NATIVE / "build" / "fault_system"
IMAGES = {"py": "orbslam3", "cpp": "base"}  # where each runner runs in a container
HANG_S = 5.0  # the hang row's timeout: short, the table's time is mostly its waits; long enough for a busy
# host to start the Python runner (under emulation it was still importing at 3 s, tests/vm/cgroup2_vm.py)
FILES = ("spec.json", "events.csv", "poses_live.txt", "telemetry.csv", "summary.json", "runner.log")


@dataclass(frozen=True)
class Fault:
    """A row: ``spec`` are ``spec_for``'s keywords, ``orch`` the orchestrator's, ``reason`` the host/Python
    failure (``{bad}``: the corrupt image's path; the full disk's: words it holds), ``live`` the poses
    tracked before the fault."""

    id: str
    reason: str
    live: int
    spec: dict[str, Any] = field(default_factory=dict)
    orch: dict[str, Any] = field(default_factory=dict)
    within_s: float | None = None  # the run ends this soon (the stall guard, not the timeout)


FAULTS = [
    Fault("segfault", "killed by SIGSEGV after 11 delivered frames", 10, {"fault": "segfault"}),
    Fault("abort", "killed by SIGABRT after 11 delivered frames", 10, {"fault": "abort"}),
    Fault("hang", f"timeout after {HANG_S:g} s", 0, {"fault": "hang", "at": 0, "timeout": HANG_S},
          {"stall_s": None}),
    # the hung child goes with the runner's group (host) or its container
    Fault("hang-with-child", "stalled: no frame progress for 1 s (after frame 10)", 10,
          {"fault": "spawn-and-hang", "timeout": 120.0}, {"stall_s": 1.0}, within_s=30.0),
    Fault("throw", "exit code 3 after 11 delivered frames: RuntimeError: injected fault at frame 10", 10,
          {"fault": "exception"}),
    Fault("oom", "out of memory (cap 150 MB)", 10, {"fault": "oom", "allocate_mb": 400, "caps": {"memory_mb": 150}}),
    Fault("corrupt-image", "exit code 3 after 6 delivered frames: DatasetError: image {bad} is unreadable or corrupt",
          5),
    Fault("disk-full", "No space left on device", 0, {"work_ms": 1}),
]

TABLE: dict[tuple[str, str], dict[str, str]] = {}


# --------------------------------------------------------------------------- where a cell runs


@pytest.fixture(scope="module")
def fault_binary() -> Path:
    build_native("faults")  # one program: about 11 s on 2 idle cores
    return FAULT_BINARY


@pytest.fixture(scope="module")
def podman_ready() -> None:
    reason = podman.missing() or images.status("orbslam3") or images.status("base")
    if reason:
        capability.skip("podman", reason)


@pytest.fixture(scope="module")
def podman_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("podman-cache")  # the staged code, once for the module


@pytest.fixture
def container_session(podman_ready):
    with spanning_session() as s:  # test_podman's
        yield s


@dataclass
class Place:
    """One path: the session, the orchestrator's runtime and the spec's runner for a cell."""

    session: Any
    runtime: Any = None
    runner: tuple[str, ...] = ()

    def run(self, out: Path, tum: Path, fault: Fault | None = None):
        spec = spec_for(out, tum, runner=self.runner, **(fault.spec if fault else {}))
        orch = dict(fault.orch if fault else {}, **({"runtime": self.runtime} if self.runtime else {}))
        return execute(self.session, spec, tum, **orch)

    def left_running(self, out: Path) -> list[str]:
        """What of the run is still there: its processes, processes in the session's groups, its container."""
        left = [f"{p.pid} {p.name()}" for p in runners_of(out)]
        left += [f"group {n}: {g.pids()}" for n, g in self.session.groups.items() if not g.removed and g.pids()]
        if self.runtime is not None:
            left += [f"container {c}" for c in containers_of(f"{podman.LABEL_RUN}={out.name}")]
        return left


@pytest.fixture
def place(request, path: str) -> Place:
    where, runner = path.split("-")
    binary = (str(request.getfixturevalue("fault_binary")),) if runner == "cpp" else ()
    if where == "host":
        return Place(request.getfixturevalue("session"), runner=binary)
    session = request.getfixturevalue("container_session")
    image = images.image(IMAGES[runner])
    runtime = podman.PodmanRuntime(session.id, lambda spec: image, request.getfixturevalue("podman_cache"))
    return Place(session, runtime, binary)


@pytest.fixture
def tum(tmp_path):
    return fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)


@pytest.fixture(scope="module", autouse=True)
def table(request):
    """Prints the observed table once the module's cells have run."""
    yield TABLE
    if not TABLE:
        return
    columns = ("outcome", "reason", "files kept", "left running", "next test fine")
    lines = ["", "fault table (observed): " + "; ".join(columns), ""]
    for fault in FAULTS:
        for path in PATHS:
            cell = TABLE.get((fault.id, path))
            if cell:
                lines.append(f"{fault.id:16} {path:14} " + " | ".join(cell.get(c, "-") for c in columns))
    capture = request.config.pluginmanager.getplugin("capturemanager")
    with capture.global_and_fixture_disabled():
        print("\n".join(lines))


# --------------------------------------------------------------------------- the table


def _python_words(reason: str) -> str:
    """The C++ runner's class names as the Python runner's (``test_runner_differential.CXX_CLASSES``)."""
    for cxx, py in CXX_CLASSES.items():
        reason = reason.replace(f"{cxx}: ", f"{py}: ")
    return reason


def _files(out: Path) -> str:
    """The run's files that are there (summary.json whole), and how many poses streamed."""
    missing = [n for n in FILES if not (out / n).is_file()]
    try:
        json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        missing += [] if "summary.json" in missing else ["summary.json (cut short)"]
    live = len((out / "poses_live.txt").read_text().splitlines()) if (out / "poses_live.txt").is_file() else 0
    return f"{'all' if not missing else 'missing ' + ', '.join(missing)}; {live} live poses"


def _corrupt(tum: Path) -> Path:
    bad = sorted((tum / "rgb").iterdir())[5]
    bad.write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    return bad


@contextlib.contextmanager
def _full_disk(tmp_path: Path, name: str) -> Iterator[Path]:
    """The run folder ``name`` on a 96 KB tmpfs that holds the spec but not the run's files."""
    small = tmp_path / "small"
    small.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=96k", "tmpfs", str(small)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        (small / "ballast").write_bytes(b"\0" * (60 * 1024))  # the spec fits, the run's files do not
        yield small / name
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)


@pytest.mark.parametrize("fault", FAULTS, ids=[f.id for f in FAULTS])
@pytest.mark.parametrize("path", PATHS)
def test_fault(path, fault, place, tum, tmp_path, record_property):
    name = f"{os.getpid()}-{path}-{fault.id}"  # the run id: a container's name and label
    bad = _corrupt(tum) if fault.id == "corrupt-image" else None
    full = fault.id == "disk-full"
    with _full_disk(tmp_path, name) if full else contextlib.nullcontext(tmp_path / name) as out:
        started = time.monotonic()
        r = place.run(out, tum, fault)
        took = time.monotonic() - started
        left = place.left_running(out)
        files = _files(out)
    said = _python_words(r.failure or "")
    if full:  # the full disk is said in the failure or in a warning (summary.json's, which never fits)
        said = " | ".join([said] + [w for w in r.warnings if "No space left" in w])
    nxt = place.run(tmp_path / f"{name}-next", fake_tum(tmp_path / "clean" / tum.name, frames=FRAMES))
    cell = {"outcome": f"{r.outcome} (exit {r.exit_code})", "reason": said.replace(str(bad), "{bad}") if bad else said,
            "files kept": files, "left running": ", ".join(left) or "nothing",
            "next test fine": "yes" if nxt.outcome == "succeeded" and nxt.poses == FRAMES else f"NO: {nxt.failure}"}
    TABLE[(fault.id, path)] = cell
    record_property("fault_cell", json.dumps(cell))

    assert r.outcome == "failed"
    if full:  # nothing more is certain: which write meets the full disk first depends on the run's length
        assert fault.reason in said, (r.failure, r.warnings)
    else:
        assert said == fault.reason.format(bad=bad), r.failure
        kept(out, fault.live)
    if fault.within_s is not None:
        assert took < fault.within_s, f"{took:.1f} s"
    assert not left, left
    assert nxt.outcome == "succeeded" and nxt.poses == FRAMES and nxt.valid, nxt.failure
    assert nxt.ate_m == pytest.approx(0, abs=1e-6), nxt.metric_note
