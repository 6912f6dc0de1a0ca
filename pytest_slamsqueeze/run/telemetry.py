"""Telemetry: what each process group (the SLAM runner, each workload) used, over time.

Sampled by a thread of the orchestrator from cgroup counters (cumulative CPU
time, throttled time, memory, I/O bytes), so the SLAM process pays nothing for
being watched and a sample costs a few small reads. CPU use in cores is the
difference of cumulative CPU time between samples, which makes a missed
sample harmless. GPU utilisation and memory come from NVML where a GPU exists.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Protocol

COLUMNS = ["t", "group", "cpu_s", "cpu_cores", "throttled_s", "nr_throttled", "mem_mb", "read_mb", "write_mb",
           "gpu_util_pct", "gpu_mem_mb"]


class Readable(Protocol):
    """What a sampled group offers: ``cgroups.Group``, or ``ProcessTree`` without cgroups."""

    def cpu_usage_ns(self) -> int: ...
    def throttling(self) -> Any: ...  # .nr_throttled, .throttled_ns
    def memory_current(self) -> int: ...
    def io_bytes(self) -> Any: ...  # .read, .written


@dataclass
class Sample:
    t: float
    cpu_s: float
    throttled_s: float
    nr_throttled: int
    mem_mb: float
    read_mb: float
    write_mb: float
    gpu_util_pct: float | None = None
    gpu_mem_mb: float | None = None


def read_sample(group: Readable, t: float) -> Sample:
    one_view = getattr(group, "one_view", None)  # a process tree: one walk of /proc for the sample's reads
    with one_view() if one_view is not None else contextlib.nullcontext():
        thr = group.throttling()
        io = group.io_bytes()
        return Sample(
            t=t, cpu_s=group.cpu_usage_ns() / 1e9, throttled_s=thr.throttled_ns / 1e9,
            nr_throttled=thr.nr_throttled, mem_mb=group.memory_current() / 2**20, read_mb=io.read / 2**20,
            write_mb=io.written / 2**20,
        )


@dataclass
class Series:
    samples: list[Sample] = field(default_factory=list)

    def cores_between(self, t0: float, t1: float) -> float | None:
        """Mean CPU use in cores over [t0, t1], from the samples nearest each end."""
        inside = [x for x in self.samples if t0 <= x.t <= t1]
        if len(inside) < 2:
            return None
        a, b = inside[0], inside[-1]
        return (b.cpu_s - a.cpu_s) / (b.t - a.t) if b.t > a.t else None

    def peak_cores(self, t0: float, t1: float, window_s: float = 1.0) -> float | None:
        """Highest mean CPU use over any ``window_s`` window inside [t0, t1]."""
        inside = [x for x in self.samples if t0 <= x.t <= t1]
        best: float | None = None
        j = 0
        for i, a in enumerate(inside):
            while j < len(inside) and inside[j].t - a.t < window_s:
                j += 1
            if j >= len(inside):
                break
            b = inside[j]
            rate = (b.cpu_s - a.cpu_s) / (b.t - a.t)
            best = rate if best is None else max(best, rate)
        return best

    def summary(self, t0: float, t1: float) -> dict[str, Any]:
        inside = [x for x in self.samples if t0 <= x.t <= t1] or self.samples
        if not inside:
            return {}
        first, last = inside[0], inside[-1]
        gpu_mem = [x.gpu_mem_mb for x in inside if x.gpu_mem_mb is not None]
        gpu_util = [x.gpu_util_pct for x in inside if x.gpu_util_pct is not None]
        return {
            "cpu_mean_cores": self.cores_between(t0, t1),
            "cpu_peak_cores_1s": self.peak_cores(t0, t1),
            "cpu_s": last.cpu_s - first.cpu_s,
            "throttled_s": last.throttled_s - first.throttled_s,
            "nr_throttled": last.nr_throttled - first.nr_throttled,
            "mem_mean_mb": sum(x.mem_mb for x in inside) / len(inside),
            "mem_peak_mb": max(x.mem_mb for x in inside),
            "read_mb": last.read_mb - first.read_mb,
            "write_mb": last.write_mb - first.write_mb,
            "gpu_util_mean_pct": sum(gpu_util) / len(gpu_util) if gpu_util else None,
            "gpu_mem_peak_mb": max(gpu_mem) if gpu_mem else None,
            "samples": len(inside),
        }


class ProcessTree:
    """A ``Readable`` for hosts without cgroups: the runner and its children, via psutil.

    CPU time of children that already exited is lost, and nothing is throttled
    without a cap, so this is for uncapped runs only.
    """

    @dataclass
    class _Zero:
        nr_throttled: int = 0
        throttled_ns: int = 0

    @dataclass
    class _Io:
        read: int = 0
        written: int = 0

    # A sample reads CPU, memory and I/O one after another, and finding the children walks all of /proc
    # (2.5 ms of CPU with 72 processes on the 2-core dev host): one walk serves one sample's reads, not
    # three (7 % of a core at the default 100 ms interval, taken from the system being measured). The
    # walk is held for the sample (``one_view``), not for a time: a sample slowed by a busy host took
    # longer than a 20 ms reuse once and walked three times.

    def __init__(self, pid: int) -> None:
        import psutil

        self._root = psutil.Process(pid)
        self._psutil = psutil
        self._held: list[Any] | None = None

    @contextlib.contextmanager
    def one_view(self) -> Iterator[None]:
        self._held = self._walk()
        try:
            yield
        finally:
            self._held = None

    def _walk(self) -> list[Any]:
        try:
            return [self._root, *self._root.children(recursive=True)]
        except self._psutil.Error:
            return []

    def _procs(self) -> list[Any]:
        return self._held if self._held is not None else self._walk()

    def cpu_usage_ns(self) -> int:
        total = 0.0
        for p in self._procs():
            try:
                t = p.cpu_times()
                total += t.user + t.system
            except self._psutil.Error:
                continue
        return int(total * 1e9)

    def throttling(self) -> "ProcessTree._Zero":
        return self._Zero()

    def memory_current(self) -> int:
        total = 0
        for p in self._procs():
            try:
                total += p.memory_info().rss
            except self._psutil.Error:
                continue
        return total

    def io_bytes(self) -> "ProcessTree._Io":
        io = self._Io()
        for p in self._procs():
            try:
                c = p.io_counters()
                io.read += c.read_bytes
                io.written += c.write_bytes
            except (self._psutil.Error, AttributeError):
                continue
        return io


class GpuProbe:
    """Per-process GPU memory and device utilisation through NVML; absent GPU means no GPU columns."""

    def __init__(self) -> None:
        self.available = False
        self.reason = ""
        try:
            import pynvml

            pynvml.nvmlInit()
            self._nvml = pynvml
            self._handles = [pynvml.nvmlDeviceGetHandleByIndex(i) for i in range(pynvml.nvmlDeviceGetCount())]
            self.available = bool(self._handles)
            self.reason = "" if self.available else "NVML reports no GPU"
        except Exception as exc:  # NVMLError_LibraryNotFound without a driver, ImportError without the package
            self.reason = f"no GPU telemetry ({type(exc).__name__}: {exc})"

    def read(self, pids: set[int]) -> tuple[float | None, float | None]:
        if not self.available:
            return None, None
        nv = self._nvml
        util, mem = 0.0, 0.0
        for h in self._handles:
            try:
                util = max(util, float(nv.nvmlDeviceGetUtilizationRates(h).gpu))
                for p in nv.nvmlDeviceGetComputeRunningProcesses(h):
                    if p.pid in pids and p.usedGpuMemory:
                        mem += p.usedGpuMemory / 2**20
            except nv.NVMLError:
                continue
        return util, mem


def _view(group: Any) -> Any:
    """A cgroup read through kept-open descriptors; anything else as it is."""
    view = getattr(group, "sampling_view", None)
    return view() if view is not None else group


def _close_view(group: Any) -> None:
    close = getattr(group, "close_view", None)
    if close is not None:
        close()


class Sampler:
    """Samples every group at a fixed interval on a background thread and streams a CSV."""

    def __init__(self, groups: dict[str, Readable], interval_s: float, csv_path: Path,
                 pids: Callable[[str], set[int]] | None = None, gpu: GpuProbe | None = None) -> None:
        if not interval_s > 0:
            raise ValueError(f"telemetry interval must be > 0 s, got {interval_s}")
        self.groups = {name: _view(g) for name, g in groups.items()}
        self.interval_s = interval_s
        self.series: dict[str, Series] = {name: Series() for name in self.groups}
        self._pids = pids
        self._gpu = gpu if gpu is not None and gpu.available else None
        self._csv = open(csv_path, "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._csv)
        self._writer.writerow(COLUMNS)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._loop, name="slamsqueeze-telemetry", daemon=True)
        self.overhead_s = 0.0  # CPU time the sampling thread spent
        self.errors: list[str] = []  # what went wrong while sampling, once per kind (warnings of the run)

    def add(self, name: str, group: Readable) -> None:
        with self._lock:
            self.groups[name] = _view(group)
            self.series.setdefault(name, Series())

    def remove(self, name: str) -> None:
        with self._lock:
            group = self.groups.pop(name, None)
        _close_view(group)

    def start(self) -> "Sampler":
        self._thread.start()
        return self

    def sample_once(self) -> None:
        t = time.monotonic()
        with self._lock:
            items = list(self.groups.items())
        for name, group in items:
            try:
                s = read_sample(group, t)
            except OSError as exc:
                if exc.errno not in (errno.ENOENT, errno.ENODEV):  # else: removed between listing and reading
                    self._error(f"reading {name}: {type(exc).__name__}: {exc}")
                continue
            except Exception as exc:  # anything else weakens the figures: say so, keep sampling
                self._error(f"reading {name}: {type(exc).__name__}: {exc}")
                continue
            if self._gpu is not None and self._pids is not None:
                try:
                    s.gpu_util_pct, s.gpu_mem_mb = self._gpu.read(self._pids(name))
                except Exception as exc:
                    self._error(f"GPU reading of {name}: {type(exc).__name__}: {exc}")
            series = self.series[name]
            prev = series.samples[-1] if series.samples else None
            cores = (s.cpu_s - prev.cpu_s) / (s.t - prev.t) if prev and s.t > prev.t else None
            series.samples.append(s)
            self._writer.writerow([
                f"{s.t:.6f}", name, f"{s.cpu_s:.6f}", "" if cores is None else f"{cores:.4f}",
                f"{s.throttled_s:.6f}", s.nr_throttled, f"{s.mem_mb:.3f}", f"{s.read_mb:.3f}", f"{s.write_mb:.3f}",
                "" if s.gpu_util_pct is None else f"{s.gpu_util_pct:.1f}",
                "" if s.gpu_mem_mb is None else f"{s.gpu_mem_mb:.1f}",
            ])

    def _error(self, text: str) -> None:
        kind = text.split(":", 2)[:2]
        if not any(e.split(":", 2)[:2] == kind for e in self.errors):
            self.errors.append(text)

    def _loop(self) -> None:
        cpu0 = time.thread_time()
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                self.sample_once()
            except Exception as exc:  # writing the CSV, a series: the thread must not end silently
                self._error(f"sampling: {type(exc).__name__}: {exc}")
            next_t += self.interval_s
            delay = next_t - time.monotonic()
            if delay < 0:  # fell behind (a loaded host): skip, do not burst
                next_t = time.monotonic()
                delay = 0
            time.sleep(delay)  # a plain sleep wakes cheaper than Event.wait; stop() waits one interval at most
        self.overhead_s = time.thread_time() - cpu0

    def stop(self) -> None:
        """Stop sampling after one last sample, so the series covers the run's end."""
        if self._csv.closed:
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        self.sample_once()
        self._csv.close()
        for group in self.groups.values():
            _close_view(group)
