"""The C++ runner's own cost per frame, and per-frame times of any finished runs.

    .venv/bin/python benchmarks/bench_native.py overhead [--frames N]
    .venv/bin/python benchmarks/bench_native.py frame-times RESULTS_OR_RUN_DIR...

``overhead`` runs the trivial system (no work per frame, no image reads in
C++) through the C++ runner and its Python twin through the Python runner,
every frame on request (no deadline), on the embedded synthetic sequence, and
reports from ``events.csv``: the runner's time between a frame's ``done``
and the next ``deliver`` (the loop, event writes, IMU selection), and
deliver -> done (in Python this includes reading the two images, which the
Python runner does for the system). ``frame-times`` prints deliver -> done
(the system's time per frame, what a deadline is measured against) for every
run found: mean, median, p95.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def _stats(ms: list[float]) -> str:
    if not ms:
        return "no frames"
    s = sorted(ms)
    return (f"mean {statistics.fmean(s):7.2f}  median {statistics.median(s):7.2f}  "
            f"p95 {s[int(0.95 * (len(s) - 1))]:7.2f} ms  ({len(s)} frames)")


def frame_times(events: Path) -> tuple[list[float], list[float]]:
    """(deliver -> done, done -> next deliver) in ms, from one events.csv."""
    rows = list(csv.DictReader(open(events)))
    deliver = {r["index"]: float(r["time_s"]) for r in rows if r["event"] == "deliver"}
    done = [(float(r["time_s"]), r["index"]) for r in rows if r["event"] == "done"]
    work = [1000 * (t - deliver[i]) for t, i in done if i in deliver]
    starts = sorted(deliver.values())
    gaps = []
    for t, _ in done:
        later = [s for s in starts if s >= t]
        if later:
            gaps.append(1000 * (later[0] - t))
    return work, gaps


def overhead(frames: int | None) -> None:
    import trivial_system
    from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, RunSpec, SystemSpec
    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.datasets.synthetic import ensure_rendered
    from pytest_slamsqueeze.run.build import default_cache
    from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

    subprocess.run(["make", "-C", str(REPO / "native"), "build/trivial_system"], check=True, capture_output=True)
    root = ensure_rendered(default_cache() / "synthetic" / "embedded-seed0-500", frames=500, seed=0)
    seq = open_dataset("synthetic", root)
    selection = seq.select(0, frames)
    with tempfile.TemporaryDirectory() as tmp:
        for which in ("cpp", "py"):
            native = which == "cpp"
            spec = RunSpec(
                run_id=which,
                system=SystemSpec("trivial", "stereo-inertial", adapter="" if native else "trivial_system:TrivialPython",
                                  options={"first_stamp": seq.frames[0].stamp},
                                  runner=[str(trivial_system.BINARY)] if native else []),
                dataset=DatasetSpec("synthetic", str(root), count=len(selection)), deadline=DeadlineSpec(enabled=False),
                out_dir=f"{tmp}/{which}", env={"PYTHONPATH": str(REPO / "tests")})
            Orchestrator(None).execute(spec, RunContext(seq, selection))
            work, gaps = frame_times(Path(spec.out_dir) / "events.csv")
            name = "C++ runner   " if native else "Python runner"
            print(f"{name} done -> next deliver: {_stats(gaps)}")
            print(f"{name} deliver -> done:      {_stats(work)}"
                  + ("" if native else "  (includes reading the stereo pair)"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("overhead")
    o.add_argument("--frames", type=int, default=None)
    f = sub.add_parser("frame-times")
    f.add_argument("dirs", nargs="+", type=Path)
    args = ap.parse_args()
    if args.cmd == "overhead":
        overhead(args.frames)
        return
    for d in args.dirs:
        for events in sorted(d.rglob("events.csv")) if d.is_dir() else [d]:
            work, _ = frame_times(events)
            print(f"{events.parent}: deliver -> done {_stats(work)}")


if __name__ == "__main__":
    main()
