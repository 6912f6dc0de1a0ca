"""ORB-SLAM3 tracking time per frame, uncapped, on the synthetic sequence (or any dataset).

Runs the adapter in this process, timing each ``track`` call alone (image
loading excluded), with every frame delivered (no deadline): the system's own
speed, which decides how much frame loss a deadline will cause.

    .venv/bin/python benchmarks/bench_orbslam3.py [--dataset synthetic:PATH] [--sensor stereo] [--frames N]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from pytest_slamsqueeze.run.adapter import load_adapter
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.datasets.synthetic import ensure_rendered


def dataset_arg(text: str | None, cache: Path) -> tuple[str, str]:
    """``KIND:PATH``, or the embedded synthetic sequence (rendered into the cache on first use)."""
    if text:
        kind, _, path = text.partition(":")
        return kind, path
    return "synthetic", str(ensure_rendered(cache / "synthetic" / "embedded-seed0-500", frames=500, seed=0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None, help="KIND:PATH (default: the embedded synthetic sequence)")
    ap.add_argument("--sensor", default=None)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "slamsqueeze"))
    args = ap.parse_args()
    cache = Path(args.cache)
    kind, path = dataset_arg(args.dataset, cache)
    sensor = args.sensor or ("rgbd" if kind == "tum" else "stereo")
    seq = open_dataset(kind, path)
    frames = seq.select(0, args.frames)
    adapter = load_adapter("orbslam3")()
    options = adapter.prepare(seq, frames, sensor, cache)
    adapter.start(options, sensor, seq.calibration())
    imu = seq.imu()
    times, ok, prev = [], 0, frames[0].stamp - 0.05
    for f in frames:
        images = seq.load(f, sensor)
        chunk = imu[(imu[:, 0] > prev) & (imu[:, 0] <= f.stamp)] if len(imu) else imu
        prev = f.stamp
        t0 = time.perf_counter()
        out = adapter.track(f, images, chunk)
        times.append(time.perf_counter() - t0)
        ok += out.pose_valid
    with tempfile.TemporaryDirectory() as tmp:
        adapter.finish(Path(tmp) / "trajectory.txt")
    ms = sorted(1000 * t for t in times)
    print(f"ORB-SLAM3 {sensor} on {kind}:{Path(path).name}, {len(frames)} frames, {ok} with a pose")
    print(f"track ms/frame: mean {statistics.fmean(ms):.1f}  median {statistics.median(ms):.1f}  "
          f"p95 {ms[int(0.95 * (len(ms) - 1))]:.1f}  max {ms[-1]:.1f}")
    print(f"=> sustains {1000 / statistics.fmean(ms):.0f} Hz on average (camera: {seq.calibration().rate_hz:g} Hz)")


if __name__ == "__main__":
    main()
