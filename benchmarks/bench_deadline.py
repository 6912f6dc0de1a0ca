#!/usr/bin/env python3
"""The deadline iterator's own cost per frame, Python and C++.

The iterator sits in every frame's path, so its overhead must be negligible
beside a SLAM system's tens of milliseconds per frame. This measures it under
a virtual clock (no real sleeping, so only the iterator's work is timed) for
two consumers at 20 Hz with capacity 2, drop_oldest:

- waiting:    the system needs no time, so every request waits for the
              camera (the sleep path; every frame delivered);
- overloaded: 2.5 frame periods of work per frame (the drop path; ~60 % lost).

ns/frame is the wall time of the whole loop (requests, the consumer's clock
advance, the drop log) divided by the frames in the selection; best of
--repeats. The C++ figures come from native/build/bench_deadline (built here
with `make -C native` if missing), which runs the same two consumers.

usage: python benchmarks/bench_deadline.py [--frames N] [--repeats R]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pytest_slamsqueeze.run.deadline import DeadlineIterator, VirtualClock  # noqa: E402

RATE = 20.0
CONSUMERS = {"waiting": 0.0, "overloaded": 2.5 / RATE}


def bench_python(frames: int, work: float, repeats: int) -> tuple[int, int, float]:
    best = (0, 0, float("inf"))
    for _ in range(repeats):
        clock = VirtualClock()
        t0 = time.perf_counter()
        it = DeadlineIterator(frames, RATE, 2, "drop_oldest", clock=clock, sleep=clock.sleep,
                              sleep_until=clock.sleep_until)
        request, advance = it.next, clock.advance
        while request() is not None:
            advance(work)
        elapsed = time.perf_counter() - t0
        if elapsed < best[2]:
            best = (len(it.log), len(it.dropped), elapsed)
    return best[0], best[1], best[2] * 1e9 / frames


def bench_cpp(frames: int, repeats: int, build: Path) -> dict[str, tuple[int, int, float]]:
    binary = build / "bench_deadline"
    subprocess.run(["make", "-s", "-C", str(REPO / "native"), f"BUILD={build}", str(binary)], check=True)
    out = subprocess.run([str(binary), str(frames), str(repeats)], check=True, capture_output=True, text=True).stdout
    result = {}
    for line in out.splitlines():
        name, _, delivered, dropped, ns = line.split()
        result[name] = (int(delivered), int(dropped), float(ns))
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--build", type=Path, default=REPO / "native" / "build", help="C++ build folder")
    args = ap.parse_args()
    cpp = bench_cpp(args.frames, args.repeats, args.build.resolve())
    print(f"deadline iterator overhead, {args.frames:,} frames at {RATE:g} Hz, capacity 2, drop_oldest, "
          f"best of {args.repeats}")
    print(f"{'consumer':<11} {'language':<8} {'delivered':>10} {'dropped':>10} {'ns/frame':>10}")
    for name, work in CONSUMERS.items():
        py = bench_python(args.frames, work, args.repeats)
        if (py[0], py[1]) != cpp[name][:2]:
            print(f"warning: {name}: Python and C++ disagree on the drop count", file=sys.stderr)
        for lang, (delivered, dropped, ns) in (("Python", py), ("C++", cpp[name])):
            print(f"{name:<11} {lang:<8} {delivered:>10,} {dropped:>10,} {ns:>10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
