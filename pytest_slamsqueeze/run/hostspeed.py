"""The host's speed on the day: a fixed CPU probe around and during each run, against the session's typical run.

The quiet-host check (``watch.HostLoad``) counts other programs' CPU time and
steal. Neither moves when a shared host runs slower for reasons it cannot
see (a busy hyperthread sibling on the hypervisor's side, a lower clock): on
this project's machine the same 500 frames with no deadline took 25.8 s in
one hour and 59.8 s in the next, with under 0.3 % steal. Frame loss is a race
against the camera, so such a run measures the host as much as the system.

The probe is a fixed pure-Python loop (the harness's own kind of work, one
core). What it reads on this project's 2-vCPU KVM guest (issue 19, item 7;
84 runs and interleaved micro-benchmarks, no cycle counters in the guest):

- two modes, about 0.46 and 0.75 ms (1.6x apart), on either vCPU, in spells
  of under a second to minutes, mostly on both vCPUs at once;
- not the guest's scheduler: wall time is the thread's CPU time (median
  ratio 0.997); not steal (at most 0.5 %); not the run's teardown (the probe
  after a run is in the slow mode as often as the one before it, 49 against
  51 %); not our other vCPU (busy or idle in interleaved blocks: 57 against
  72 % slow); not a clock ramp (a 10-200 ms busy warm-up changes nothing).
  What is left is the hypervisor's side: a busy sibling thread or a lower
  clock of the physical core, which the guest cannot tell apart;
- it is real for the runs: within a cell, the runs' figures rank with their
  frame loss in all 12 cells that lost frames (Spearman 0.17-0.90, median
  0.67; stereo under 1 core lost 15-34.5 % over figures of 0.51-0.81 ms).

The old rule (the mean of two 5-ms probes, before and after the run, above
1.5x the session's *fastest* probe) took two instants of that process and
compared them with the fast mode's best instant: it marked every run whose
two ends fell in the slow mode, 12 of 36 runs in three sessions here (and 45
of 72 in issue 19's), whether or not the run stood out from its peers.

So now:

- each try is timed by the thread's CPU clock as well as the wall clock; the
  figure is the CPU time (a try the scheduler preempted read 4.6 ms of wall
  for 0.6 ms of CPU: that measured the scheduler, not the core);
- the orchestrator also samples the probe (one try) about once a second
  while the run goes (``sample``), so a run's figure is the (10 % trimmed)
  mean of every probe of it: its exposure over its whole length rather than
  its two ends;
- a run is judged against the session's typical run: the median of the runs'
  figures, with a robust spread (1.4826 x the median absolute deviation). It
  is marked only when its figure exceeds ``max_ratio`` times that median and
  lies more than ``SPREADS`` spreads above it, and only once the session has
  ``MIN_RUNS`` runs (a median of fewer says nothing);
- at the session's end ``rejudge`` judges every run again against all of
  them (a session's first runs could never be marked before), rewrites the
  cell files and summaries, and says in a note when the host's speed varied
  by more than ``max_ratio`` over the session (a session half in a slower
  spell has no run that stands out, yet its cells measured at different
  times differ by that).

Measured in the same sitting (three sessions each, 12 runs each, E1's
ORB-SLAM3 deadline and 1-core cells at 100 frames): the old code marked 12 of
36 runs by the probe; the new one 0 of 36, live and at the sessions' ends
(the old rule on the same runs' end probes: 14 of 36).

The figures go into the summary (``telemetry.host_speed``) either way, so
sessions can be compared on the host's speed too.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

from pytest_slamsqueeze.evaluation.results import NOT_QUIET

DEFAULT_MAX_RATIO = 1.5
ITERATIONS = 10_000  # 0.5-0.8 ms on this project's KVM guest
TRIES = 5
MIN_RUNS = 3  # runs in the session before one can be told apart from the others
SPREADS = 3.0  # how many robust spreads above the session's median a marked run must lie
SAMPLE_EVERY_S = 1.0  # in-run samples: one try a second, ~0.06 % of a core
PROBE_WARNING = f"{NOT_QUIET}: a fixed CPU probe took"  # how this module's warning begins (``rejudge`` replaces it)


@dataclass(frozen=True)
class Probe:
    """The fastest of a few tries of the fixed loop: by the wall clock and by the thread's CPU clock (ms)."""

    wall_ms: float
    cpu_ms: float


def probe(iterations: int | None = None, tries: int = TRIES) -> Probe:
    """``tries`` timings of the fixed loop (``ITERATIONS`` long): the lowest wall and the lowest CPU time."""
    iterations = ITERATIONS if iterations is None else iterations
    wall = cpu = float("inf")
    for _ in range(max(1, tries)):
        c0, t0 = time.thread_time(), time.perf_counter()
        acc = 0
        for i in range(iterations):
            acc += i * i
        t1, c1 = time.perf_counter(), time.thread_time()
        wall, cpu = min(wall, t1 - t0), min(cpu, c1 - c0)
    return Probe(wall * 1e3, cpu * 1e3)


def probe_ms(iterations: int | None = None, tries: int = TRIES) -> float:
    """The best wall time of ``tries`` timings of the fixed loop, in milliseconds."""
    return probe(iterations, tries).wall_ms


def figure(record: dict[str, Any]) -> float | None:
    """A run's speed figure (ms, lower is faster) from its ``telemetry.host_speed`` record.

    ``speed_ms`` where the record has it; a record written before it (the two ends' wall times
    only) gives their mean, as it was judged then.
    """
    if not record:
        return None
    if record.get("speed_ms") is not None:
        return float(record["speed_ms"])
    ends = [float(x) for x in record.get("probe_ms") or [] if x is not None]
    return sum(ends) / len(ends) if ends else None


def trimmed_mean(values: list[float], cut: float = 0.1) -> float:
    """The mean without the lowest and highest ``cut`` of the values: the run's exposure to a slower host
    (the share of its length in the slow mode moves it smoothly, where a median jumps between the
    modes), with a stray sample at either end left out."""
    v = sorted(values)
    k = int(len(v) * cut)
    v = v[k:len(v) - k] or v
    return sum(v) / len(v)


def robust(figures: Iterable[float]) -> tuple[float, float]:
    """(median, 1.4826 x median absolute deviation): the session's typical figure and its spread,
    neither moved by a few slow runs."""
    values = sorted(figures)
    mid = statistics.median(values)
    return mid, 1.4826 * statistics.median(abs(v - mid) for v in values)


def verdict(speed_ms: float, figures: list[float], max_ratio: float | None) -> tuple[dict[str, Any], str | None]:
    """The judgement of one run's figure against the session's (``figures``, this run's included)."""
    record: dict[str, Any] = {"runs": len(figures)}
    if len(figures) < MIN_RUNS:
        return record, None
    reference, spread = robust(figures)
    ratio = speed_ms / reference if reference > 0 else 1.0
    record.update(reference_ms=round(reference, 3), spread_ms=round(spread, 3), ratio=round(ratio, 3))
    if max_ratio is None or ratio <= max_ratio or speed_ms <= reference + SPREADS * spread:
        return record, None
    return record, (f"{PROBE_WARNING} {ratio:.2f}x the session's typical run ({speed_ms:.2f} ms against a median "
                    f"of {reference:.2f} ms, spread {spread:.2f} ms, over {len(figures)} runs; threshold "
                    f"{max_ratio:g}x): the host ran slower than it did for the other runs, which CPU steal and "
                    "others' CPU time do not show")


class HostSpeed:
    """Probes around and during each run; ``figures`` are the session's runs' so far, for the live judgement."""

    def __init__(self, max_ratio: float | None = DEFAULT_MAX_RATIO) -> None:
        self.max_ratio = max_ratio if max_ratio else None
        self.figures: list[float] = []
        self.samples: list[float] = []  # the run's in-run samples (CPU ms), since ``start``
        self._next_sample = 0.0

    @property
    def best_ms(self) -> float | None:
        """The session's fastest run figure so far (kept for the record; nothing is judged against it)."""
        return min(self.figures) if self.figures else None

    def probe(self) -> Probe:
        """A probe at one end of a run (``TRIES`` tries)."""
        return probe()

    def start(self) -> None:
        """A new run: no in-run samples yet, the first one a second from now."""
        self.samples = []
        self._next_sample = time.monotonic() + SAMPLE_EVERY_S

    def sample(self, now: float | None = None) -> None:
        """One try of the probe while the run goes, at most once per ``SAMPLE_EVERY_S`` (cheap to call often)."""
        now = time.monotonic() if now is None else now
        if now < self._next_sample:
            return
        self._next_sample = now + SAMPLE_EVERY_S
        self.samples.append(probe(tries=1).cpu_ms)

    def judge(self, before: Probe | float, after: Probe | float) -> tuple[dict[str, Any], str | None]:
        """The run's record, and the warning when it ran slower than the session's typical run so far."""
        ends = [p if isinstance(p, Probe) else Probe(float(p), float(p)) for p in (before, after)]
        speed_ms = trimmed_mean([p.cpu_ms for p in ends] + self.samples)
        self.figures.append(speed_ms)
        record: dict[str, Any] = {
            "probe_ms": [round(p.wall_ms, 3) for p in ends], "cpu_ms": [round(p.cpu_ms, 3) for p in ends],
            "samples_ms": [round(x, 3) for x in self.samples], "speed_ms": round(speed_ms, 3),
        }
        self.samples = []
        judged, warning = verdict(speed_ms, self.figures, self.max_ratio)
        record.update(judged)
        return record, warning


def rejudge(results_dir: Path, max_ratio: float | None = DEFAULT_MAX_RATIO) -> dict[str, Any]:
    """Judge every run of a results folder against all of the session's runs, and rewrite its warnings.

    During a session each run is judged against the runs before it, so its first runs could not be
    marked at all; at its end every run's figure is known. This reads each run's
    ``telemetry.host_speed`` from ``cells/*.json``, groups the runs by host (a multi-host session's
    cells carry ``labels.host``; hosts differ in speed), replaces each run's probe warning (and its
    record's judgement) by the one against its host's whole session, and writes the cell files back,
    and each run's ``summary.json`` where it exists, so the tables' ``!``, the findings and
    ``slamsqueeze report`` all read the same. A run that two cell files hold (a cell reused by
    another experiment) counts once.

    Returns ``{"runs": judged, "marked": marked, "hosts": {host: {median_ms, spread_ms, range_ms,
    note}}}``: ``note`` (else None) says when the host's speed varied by more than ``max_ratio`` over
    the session, which a bimodal session (half its runs in a slower spell) shows without any run
    standing out from the others. Call it once, at the session's end (on the controller, after
    every worker's cells are in), before anything reads the cells.
    """
    max_ratio = max_ratio if max_ratio else None
    folder = Path(results_dir) / "cells"
    cells: dict[Path, dict[str, Any]] = {}
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            cells[path] = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
    by_host: dict[str, dict[str, float]] = {}
    for cell in cells.values():
        host = str((cell.get("labels") or {}).get("host") or "")
        for run in cell.get("run_results") or []:
            f = figure((run.get("telemetry") or {}).get("host_speed") or {})
            if f is not None:
                by_host.setdefault(host, {})[_run_key(run)] = f
    judged = marked = 0
    for path, cell in cells.items():
        host = str((cell.get("labels") or {}).get("host") or "")
        changed = False
        for run in cell.get("run_results") or []:
            record = (run.get("telemetry") or {}).get("host_speed")
            f = figure(record or {})
            if record is None or f is None:
                continue
            update, warning = verdict(f, list(by_host[host].values()), max_ratio)
            warnings = [w for w in run.get("warnings") or [] if not str(w).startswith(PROBE_WARNING)]
            if warning:
                warnings.append(warning)
            new_record = {k: v for k, v in record.items() if k not in ("reference_ms", "spread_ms", "ratio", "runs",
                                                                       "best_ms")}
            new_record.update(update, judged="session")
            if warnings != run.get("warnings") or new_record != record:
                run["warnings"], run["telemetry"]["host_speed"] = warnings, new_record
                changed = True
                _rewrite_summary(run, Path(results_dir))
        if changed:
            path.write_text(json.dumps(cell, indent=2, sort_keys=True))
    hosts: dict[str, Any] = {}
    for host, runs in by_host.items():
        figures = list(runs.values())
        judged += len(figures)
        marked += sum(verdict(f, figures, max_ratio)[1] is not None for f in figures)
        median, spread = robust(figures)
        low, high = min(figures), max(figures)
        note = None
        if max_ratio is not None and low > 0 and high / low > max_ratio:
            note = (f"the host's speed varied {high / low:.2f}x over the session (the CPU probe's figure, run by "
                    f"run: {low:.2f}-{high:.2f} ms, median {median:.2f}): it ran slower for part of the session, "
                    "which CPU steal and others' CPU time do not show, so cells measured at different times may "
                    "differ by that; interleaved A/B runs put such drift on both sides")
        hosts[host] = {"median_ms": round(median, 3), "spread_ms": round(spread, 3),
                       "range_ms": [round(low, 3), round(high, 3)], "note": note}
    return {"runs": judged, "marked": marked, "hosts": hosts}


def _run_key(run: dict[str, Any]) -> str:
    """One run however many cell files hold it: its summary's path, else its id."""
    return str((run.get("artifacts") or {}).get("summary") or run.get("run_id"))


def _rewrite_summary(run: dict[str, Any], results_dir: Path) -> None:
    """The run's own ``summary.json`` gets the same warnings and record as its cell file; only one inside
    the results folder (a copied folder's cells still name the original's files, which are not ours)."""
    summary = Path(str((run.get("artifacts") or {}).get("summary") or ""))
    try:
        inside = summary.resolve().is_relative_to(results_dir.resolve())
    except OSError:
        inside = False
    if not summary.name or not inside or not summary.is_file():
        return
    try:
        data = json.loads(summary.read_text())
        data["warnings"] = run["warnings"]
        data.setdefault("telemetry", {})["host_speed"] = run["telemetry"]["host_speed"]
        summary.write_text(json.dumps(data, indent=2, sort_keys=True))
    except (OSError, ValueError):
        pass
