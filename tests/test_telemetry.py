"""The telemetry thread: an error while sampling is a warning of the run, and sampling goes on.

Before the watch work the thread caught only ``OSError``: a ``ValueError``
from a reading (a malformed ``cpu.stat`` line, a psutil quirk) ended the thread
silently, and the run's CPU and memory figures stopped at that moment with no
word in the result.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

from pytest_slamsqueeze.run.telemetry import Sampler


class Flaky:
    """A group whose CPU counter cannot be read for its first ``bad`` samples (not an OSError)."""

    def __init__(self, bad: int) -> None:
        self.bad = bad
        self.reads = 0

    def cpu_usage_ns(self) -> int:
        self.reads += 1
        if self.reads <= self.bad:
            raise ValueError("cpu.stat: usage_usec 'x' is not a number")
        return self.reads * 10_000_000

    def throttling(self) -> SimpleNamespace:
        return SimpleNamespace(nr_throttled=0, throttled_ns=0)

    def memory_current(self) -> int:
        return 50 * 2**20

    def io_bytes(self) -> SimpleNamespace:
        return SimpleNamespace(read=0, written=0)


def test_an_error_while_sampling_is_reported_once_and_sampling_goes_on(tmp_path: Path) -> None:
    group = Flaky(bad=3)
    sampler = Sampler({"slam": group}, 0.01, tmp_path / "telemetry.csv").start()
    deadline = time.monotonic() + 10
    while len(sampler.series["slam"].samples) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    sampler.stop()
    assert len(sampler.series["slam"].samples) >= 5, "sampling ended at the first error"
    assert sampler.errors == ["reading slam: ValueError: cpu.stat: usage_usec 'x' is not a number"]
    rows = (tmp_path / "telemetry.csv").read_text().splitlines()
    assert len(rows) - 1 == len(sampler.series["slam"].samples)
