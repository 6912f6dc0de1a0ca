"""The host's speed on the day: a fixed CPU probe before and after each run, against the session's fastest.

The quiet-host check (``watch.HostLoad``) counts other programs' CPU time and
steal. Neither moves when a shared host runs slower for reasons it cannot
see (a busy hyperthread sibling, a lower clock): on this project's machine
the same 500 frames with no deadline took 25.8 s in one hour and 59.8 s in
the next, with under 0.3 % steal. Frame loss is a race against the camera,
so such a run measures the host as much as the system.

The probe is a fixed pure-Python loop (the harness's own kind of work, one
core), timed as the best of a few tries: the best is what the core could do,
not what the scheduler gave. A run whose probes, before and after it, take
on the mean more than ``max_ratio`` times the session's fastest probe carries
the quiet-host warning. The figures go into the summary
(``telemetry.host_speed``) either way, so runs of different sessions can be
compared on the host's speed too.
"""

from __future__ import annotations

import time
from typing import Any

from pytest_slamsqueeze.evaluation.results import NOT_QUIET

DEFAULT_MAX_RATIO = 1.5
ITERATIONS = 10_000  # about 1 ms on a quiet 3 GHz core, 3-4 ms on this project's busy one
TRIES = 5


def probe_ms(iterations: int | None = None, tries: int = TRIES) -> float:
    """The best of ``tries`` timings of the fixed loop (``ITERATIONS`` long), in milliseconds."""
    iterations = ITERATIONS if iterations is None else iterations
    best = float("inf")
    for _ in range(max(1, tries)):
        t0 = time.perf_counter()
        acc = 0
        for i in range(iterations):
            acc += i * i
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


class HostSpeed:
    """Probes around each run; ``best_ms`` is the session's fastest, kept across runs."""

    def __init__(self, max_ratio: float | None = DEFAULT_MAX_RATIO) -> None:
        self.max_ratio = max_ratio if max_ratio else None
        self.best_ms: float | None = None

    def probe(self) -> float:
        ms = probe_ms()
        self.best_ms = ms if self.best_ms is None else min(self.best_ms, ms)
        return ms

    def judge(self, before_ms: float, after_ms: float) -> tuple[dict[str, Any], str | None]:
        """The run's record, and the warning when the host ran slower than the session's fastest."""
        best = min(x for x in (self.best_ms, before_ms, after_ms) if x is not None)
        mean = (before_ms + after_ms) / 2
        ratio = mean / best if best > 0 else 1.0
        record = {"probe_ms": [round(before_ms, 3), round(after_ms, 3)], "best_ms": round(best, 3),
                  "ratio": round(ratio, 3)}
        if self.max_ratio is None or ratio <= self.max_ratio:
            return record, None
        return record, (f"{NOT_QUIET}: a fixed CPU probe took {ratio:.2f}x the session's fastest "
                        f"({mean:.2f} against {best:.2f} ms; threshold {self.max_ratio:g}x): the host ran slower "
                        "than it can, which CPU steal and others' CPU time do not show")
