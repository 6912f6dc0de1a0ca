"""SqueezeGPU: a GPU workload whose share of GPU time is set, not just "on".

gpu-burn and friends multiply matrices without pause, so they can only say
"the GPU is taken". The paper's E3 needs a neighbour that takes a chosen share
of it: SqueezeGPU multiplies two ``matmul_n`` x ``matmul_n`` matrices for
``duty_cycle`` of every 100 ms period and sleeps for the rest, and reports the
share it achieved, so a result says what load stood beside the SLAM system
rather than what was asked for.

``python -m pytest_slamsqueeze.constraints.workloads.squeezegpu --matmul-n 4096
--duty-cycle 0.5 --vram-mb 0 [--device cuda|cpu] [--period-s 0.1]
[--duration-s S] [--report FILE]``

The timing logic is ``DutyCycler``: it takes the clock, the sleep and "do one
multiplication" as arguments, so its arithmetic is tested exactly with a
virtual clock (``tests/test_squeezegpu.py``). The rules:

- Periods sit on a fixed grid ``t0 + k * period``, so late wake-ups never make
  the schedule drift.
- In each period SqueezeGPU starts another multiplication while the busy time
  that falls inside the period is below the period's budget and the period has
  not ended. The last multiplication may run past the budget (a
  multiplication cannot be cut short), so each period may overshoot by up to
  one multiplication.
- Overshoot is debt: the next periods' budgets shrink by it until it is
  repaid, so the long-run share is the duty cycle even when a multiplication
  is long against the budget (``matmul_n`` 8192 at a small duty) or longer
  than a whole period. Busy time is counted in the periods it overlaps, so a
  300 ms multiplication shows up as three busy periods, not one 300 % period.
- Shortfall is forgiven, never made up: after a stall (a frozen cgroup, a
  throttled CPU, a slow wake-up) SqueezeGPU resumes at the duty cycle instead
  of bursting at 100 % to catch up, which is what a real co-tenant does and
  what keeps a phase change from producing a spike.

A multiplication is timed from launch to ``torch.cuda.synchronize()``, so busy
time is time the GPU spent on it. Without PyTorch, ``--device cpu`` multiplies
with numpy, so the real process runs (and is tested) on machines without a
GPU; ``--device cuda`` then exits with status 3 and says what is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.constraints.workloads.base import BACKENDS, DTYPES, PERIOD_S
from pytest_slamsqueeze.constraints.workloads.gpuload import BackendUnavailable, make_backend

REPORT_EVERY_S = 1.0
#: exit status when the backend cannot run here (no torch, no GPU), as the co-tenant uses
EXIT_UNAVAILABLE = 3
#: comparisons of floating-point times allow one microsecond, far below a multiplication
_EPS = 1e-6


# --------------------------------------------------------------------------- timing


def percentile(values: list[float], q: float) -> float | None:
    """numpy's (linear) percentile, None for no values."""
    if not values:
        return None
    import numpy as np  # here, not at import: the torch backend's start-up need not wait for it

    return float(np.percentile(values, q))


@dataclass
class DutyStats:
    """What the cycler achieved: overall, and per complete grid period."""

    duty_cycle: float
    period_s: float
    started: float = 0.0
    now: float = 0.0
    busy_s: float = 0.0
    units: int = 0
    late_periods: int = 0  # periods the loop entered after they had ended (stall, freeze, overrun)
    shares: list[float] = field(default_factory=list)

    @property
    def elapsed_s(self) -> float:
        return max(0.0, self.now - self.started)

    def summary(self) -> dict[str, Any]:
        elapsed = self.elapsed_s
        return {
            "duty_cycle": self.duty_cycle,
            "period_s": self.period_s,
            "elapsed_s": round(elapsed, 6),
            "busy_s": round(self.busy_s, 6),
            "busy_share": round(self.busy_s / elapsed, 6) if elapsed > 0 else None,
            "periods": len(self.shares),
            "period_share_mean": round(sum(self.shares) / len(self.shares), 6) if self.shares else None,
            "period_share_p5": _round(percentile(self.shares, 5)),
            "period_share_p95": _round(percentile(self.shares, 95)),
            "late_periods": self.late_periods,
            "multiplications": self.units,
        }


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 6)


class DutyCycler:
    """Runs ``work`` for ``duty`` of each period on a fixed grid; see the module docstring for the rules."""

    def __init__(self, duty: float, work: Callable[[], object], *, period_s: float = PERIOD_S,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], object] = time.sleep) -> None:
        if not (isinstance(duty, (int, float)) and 0.0 <= duty <= 1.0):
            raise ValueError(f"duty cycle must be within [0, 1], got {duty!r}")
        if not (isinstance(period_s, (int, float)) and period_s > 0 and math.isfinite(period_s)):
            raise ValueError(f"period must be a number of seconds > 0, got {period_s!r}")
        self.duty = float(duty)
        self.period_s = float(period_s)
        self.work = work
        self.clock = clock
        self.sleep = sleep
        self.stats = DutyStats(duty_cycle=self.duty, period_s=self.period_s)
        self.debt_s = 0.0
        self._busy_by_period: dict[int, float] = {}

    def _attribute(self, t0: float, start: float, end: float) -> None:
        """Book a busy interval to every grid period it overlaps."""
        p = self.period_s
        k = max(0, math.floor((start - t0) / p))
        while True:
            lo, hi = t0 + k * p, t0 + (k + 1) * p
            overlap = min(end, hi) - max(start, lo)
            if overlap > 0:
                self._busy_by_period[k] = self._busy_by_period.get(k, 0.0) + overlap
            if hi >= end:
                break
            k += 1

    def run(self, *, periods: int | None = None, should_stop: Callable[[], bool] = lambda: False,
            on_period: Callable[[DutyStats], object] | None = None) -> DutyStats:
        """Run ``periods`` complete periods (forever if None) or until ``should_stop()``.

        ``on_period`` is called after each complete period (the reporter), in
        time that belongs to no multiplication.
        """
        p, duty = self.period_s, self.duty
        st = self.stats
        t0 = self.clock()
        st.started = st.now = t0
        k = 0
        while periods is None or k < periods:
            if should_stop():
                break
            end = t0 + (k + 1) * p
            budget = duty * p - self.debt_s
            now = self.clock()
            if now >= end - _EPS:
                st.late_periods += 1
            while not should_stop():
                busy = self._busy_by_period.get(k, 0.0)
                if now >= end - _EPS or busy >= budget - _EPS:
                    break
                s = now
                self.work()
                now = self.clock()
                st.units += 1
                st.busy_s += now - s
                self._attribute(t0, s, now)
            if should_stop():
                break
            if end - now > _EPS:
                self.sleep(end - now)
                now = self.clock()
                if now < end - _EPS and should_stop():  # woken early to stop: an incomplete period
                    break
            busy = self._busy_by_period.pop(k, 0.0)
            st.shares.append(min(1.0, busy / p))
            self.debt_s = max(0.0, self.debt_s + busy - duty * p)
            st.now = now
            k += 1
            if on_period is not None:
                on_period(st)
        st.now = self.clock()
        return st


# --------------------------------------------------------------------------- the process


class Reporter:
    """Writes the achieved figures to the report file about once a second and at exit."""

    def __init__(self, path: Path | None, meta: dict[str, Any], every_s: float = REPORT_EVERY_S) -> None:
        self.path = path
        self.meta = meta
        self.every_s = every_s
        self._last = -math.inf
        self._cpu0 = time.process_time()

    def report(self, st: DutyStats, state: str) -> dict[str, Any]:
        data = dict(self.meta)
        data.update(st.summary())
        flops = self.meta["flops_per_multiplication"] * st.units
        data["gflops"] = round(flops / st.busy_s / 1e9, 3) if st.busy_s > 0 else None
        cpu = time.process_time() - self._cpu0
        data["cpu_s"] = round(cpu, 4)
        data["cpu_share"] = round(cpu / st.elapsed_s, 4) if st.elapsed_s > 0 else None
        data["state"] = state
        data["updated_unix"] = time.time()
        if self.path is not None:
            write_json_atomic(self.path, data)
        return data

    def maybe(self, st: DutyStats) -> None:
        now = time.monotonic()
        if now - self._last >= self.every_s:
            self._last = now
            data = self.report(st, "running")
            print(f"squeezegpu: t={data['elapsed_s']:.1f}s busy_share={data['busy_share']} "
                  f"multiplications={data['multiplications']} gflops={data['gflops']}", flush=True)


def _unit_interval(name: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number within [0, 1], got {text!r}") from None
        if not (0.0 <= x <= 1.0):
            raise argparse.ArgumentTypeError(f"{name} must be within [0, 1], got {text}")
        return x
    return parse


def _int_at_least(name: str, minimum: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            x = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, got {text!r}") from None
        if x < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be an integer >= {minimum}, got {x}")
        return x
    return parse


def _positive_seconds(name: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number of seconds > 0, got {text!r}") from None
        if not (x > 0 and math.isfinite(x)):
            raise argparse.ArgumentTypeError(f"{name} must be a number of seconds > 0, got {text}")
        return x
    return parse


def parse_device(text: str) -> str:
    if text == "cpu" or text == "cuda" or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise argparse.ArgumentTypeError(f"--device must be cpu, cuda or cuda:N, got {text!r}")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m pytest_slamsqueeze.constraints.workloads.squeezegpu",
                                 description="Multiply matrices for a set share of every period (SqueezeGPU).",
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--matmul-n", type=_int_at_least("--matmul-n", 1), default=4096,
                    help="side of the square matrices")
    ap.add_argument("--duty-cycle", type=_unit_interval("--duty-cycle"), default=0.5,
                    help="share of each period spent multiplying")
    ap.add_argument("--vram-mb", type=_int_at_least("--vram-mb", 0), default=0,
                    help="extra device memory held beyond the matrices (MB)")
    ap.add_argument("--device", type=parse_device, default="cuda", help="cuda, cuda:N or cpu")
    ap.add_argument("--backend", choices=BACKENDS, default="auto",
                    help="auto: torch if installed, numpy for cpu without it")
    ap.add_argument("--dtype", choices=DTYPES, default="float32")
    ap.add_argument("--period-s", type=_positive_seconds("--period-s"), default=PERIOD_S)
    ap.add_argument("--duration-s", type=_positive_seconds("--duration-s"), default=None,
                    help="stop after this long (default: until SIGTERM)")
    ap.add_argument("--threads", type=_int_at_least("--threads", 1), default=None,
                    help="CPU threads for the cpu device (default: the library's)")
    ap.add_argument("--report", type=Path, default=None, help="JSON file for the achieved figures")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.threads is not None:  # before numpy/torch load their thread pools
        for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[var] = str(args.threads)
    try:
        backend = make_backend(args.device, args.matmul_n, args.vram_mb, args.dtype, args.backend)
    except BackendUnavailable as exc:
        print(f"squeezegpu: {exc}", file=sys.stderr, flush=True)
        if args.report is not None:
            write_json_atomic(args.report, {"state": "unavailable", "error": str(exc), "device": args.device,
                                            "pid": os.getpid()})
        return EXIT_UNAVAILABLE
    if args.threads is not None and backend.name == "torch":
        import torch

        torch.set_num_threads(args.threads)
    meta = {"matmul_n": args.matmul_n, "vram_mb": args.vram_mb, "device": backend.device,
            "backend": backend.name, "dtype": args.dtype, "pid": os.getpid(),
            "flops_per_multiplication": backend.flops_per_unit}
    reporter = Reporter(args.report, meta)
    cycler = DutyCycler(args.duty_cycle, backend.step, period_s=args.period_s, sleep=stop.wait)
    periods = None if args.duration_s is None else max(1, round(args.duration_s / args.period_s))
    try:
        st = cycler.run(periods=periods, should_stop=stop.is_set, on_period=reporter.maybe)
    except Exception as exc:  # a device error mid-run: say so in the report, exit non-zero
        data = reporter.report(cycler.stats, "error")
        data["error"] = f"{type(exc).__name__}: {exc}"
        if args.report is not None:
            write_json_atomic(args.report, data)
        print(f"squeezegpu: {data['error']}", file=sys.stderr, flush=True)
        return 1
    data = reporter.report(st, "terminated" if stop.is_set() else "finished")
    print(json.dumps(data, sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
