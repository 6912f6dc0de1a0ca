"""Telemetry cost: CPU time the sampling thread spends, at 10 ms and 100 ms intervals.

Three groups are sampled (the SLAM runner's and two workloads'), each with a
busy process in it, for ``--seconds`` per interval; the cost is the sampling
thread's own CPU time (``time.thread_time``) as a share of one core.

    .venv/bin/python benchmarks/bench_telemetry.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pytest_slamsqueeze.constraints.cgroups import Session
from pytest_slamsqueeze.run.telemetry import GpuProbe, Sampler

SPIN = "import time\nwhile True:\n    time.sleep(0.001)\n"


def measure(cg: Session, interval: float, seconds: float, tmp: Path) -> tuple[float, int]:
    groups = {name: cg.group(f"bench-{name}-{int(interval * 1000)}") for name in ("slam", "w1", "w2")}
    procs = [subprocess.Popen([sys.executable, "-c", SPIN], preexec_fn=g.preexec()) for g in groups.values()]
    try:
        sampler = Sampler(groups, interval, tmp / f"telemetry-{interval}.csv", gpu=GpuProbe()).start()
        time.sleep(seconds)
        sampler.stop()
        samples = len(sampler.series["slam"].samples)
    finally:
        for p in procs:
            p.kill()
            p.wait()
        for g in groups.values():
            g.remove()
    return sampler.overhead_s / seconds, samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    with Session() as cg, tempfile.TemporaryDirectory() as tmp:
        for interval in (0.1, 0.01):
            share, samples = measure(cg, interval, args.seconds, Path(tmp))
            print(f"interval {interval * 1000:g} ms: {samples} samples per group in {args.seconds:g} s, "
                  f"sampling thread {100 * share:.2f} % of one core (3 groups)")


if __name__ == "__main__":
    main()
