#!/usr/bin/env python3
"""Start-up parsing: the IMU file by NumPy against the line parser, and the files each run writes.

Every runner of an inertial system parses the IMU file before its first
frame, and the controller writes each run's ground truth beside it; both
sit between one run and the next. Measured in one process, best of
``--repeats``, each against its peer: the embedded synthetic sequence
(rendered into the cache if needed) and, where present, the shared EuRoC
recording.

    .venv/bin/python benchmarks/bench_parsers.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from pytest_slamsqueeze.core.trajectory import TUM_LINE, Trajectory, format_tum_line, write_tum
from pytest_slamsqueeze.datasets import euroc, synthetic
from pytest_slamsqueeze.run.build import default_cache

REPO = Path(__file__).resolve().parents[1]


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def line_parser(path: Path) -> np.ndarray:
    fast, euroc._imu_fast = euroc._imu_fast, lambda p: None  # the fallback alone
    try:
        return euroc.read_imu_csv(path)[0]
    finally:
        euroc._imu_fast = fast


def write_per_line(path: Path, traj: Trajectory) -> None:
    """The writer before: one f-string per row of NumPy scalars."""
    with open(path, "w", encoding="utf-8") as fh:
        for i in range(len(traj)):
            fh.write(format_tum_line(traj.stamps[i], traj.xyz[i], traj.quat_wxyz[i]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    seq = synthetic.ensure_rendered(default_cache() / "synthetic" / "embedded-seed0-500", frames=500, seed=0)
    files = [("synthetic 25 s", seq / "mav0" / "imu0" / "data.csv")]
    shared = REPO.parent / "shared" / "data" / "euroc" / "V1_01_easy" / "mav0" / "imu0" / "data.csv"
    if shared.is_file():
        files.append(("EuRoC V1_01", shared))
    for name, path in files:
        fast, slow = euroc._imu_fast(path), line_parser(path)
        same = fast is not None and np.array_equal(fast, slow)
        tf, ts = best(lambda: euroc._imu_fast(path), args.repeats), best(lambda: line_parser(path), args.repeats)
        print(f"IMU {name} ({len(slow)} rows): NumPy {tf * 1e3:.1f} ms, line parser {ts * 1e3:.1f} ms: "
              f"{ts / tf:.1f}x; same doubles: {same}")
    gt = euroc.EurocSequence(seq).groundtruth()
    out = Path("/tmp") / f"bench-parsers-{time.time_ns()}"
    out.mkdir()
    try:
        tn = best(lambda: write_tum(out / "a.txt", gt), args.repeats)
        to = best(lambda: write_per_line(out / "b.txt", gt), args.repeats)
        same = (out / "a.txt").read_bytes() == (out / "b.txt").read_bytes()
        print(f"ground truth written per run ({len(gt)} rows, '{TUM_LINE.strip()}'): {tn * 1e3:.1f} ms, per-line "
              f"f-strings {to * 1e3:.1f} ms: {to / tn:.1f}x; same bytes: {same}")
    finally:
        for p in out.iterdir():
            p.unlink()
        out.rmdir()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
