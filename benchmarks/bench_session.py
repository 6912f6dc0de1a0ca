#!/usr/bin/env python3
"""Near real time: a session's wall time against the camera time it replays, in one run.

Runs the quick start (``pytest suites/e1_cpu.py``, by default with
``--squeeze-repeats 1``) as a subprocess and reads its results folder. Printed:

- session wall / sum of the replayed sequences' durations (selected frames /
  camera rate, per run): the issue's figure, 1.25 before this work;
- the same with the session's one-off set-up (rendering, vocabulary: the time
  before the first run starts) left out, and where the rest goes: the runs'
  own walls, the gaps between runs (the orchestrator's evaluation, pytest),
  and the reporting after the last run (tables, plots, findings);
- the same against the *replayed* time, where a run without the deadline
  lasts as long as the system takes for its frames (no camera paces it: a
  system slower than the camera cannot finish it in camera time);
- the per-run start-up (run start to the system ready for its first frame:
  spawn, imports, adapter start, vocabulary and settings load), summed, as a
  share of the camera time.

usage: python benchmarks/bench_session.py [--repeats N] [--progress] [--keep DIR] [-- extra pytest args]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--suite", default="suites/e1_cpu.py")
    ap.add_argument("--progress", action="store_true",
                    help="without -q: pytest prints its progress (a line per finished run where not a terminal)")
    ap.add_argument("--keep", type=Path, help="keep the session's results folder here")
    ap.add_argument("extra", nargs="*")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results = args.keep or Path(tmp) / "results"
        cmd = [sys.executable, "-m", "pytest", args.suite, f"--squeeze-repeats={args.repeats}",
               f"--squeeze-results={results}", "-p", "no:cacheprovider", *([] if args.progress else ["-q"]),
               *args.extra]
        session_start, mono_start = time.time(), time.monotonic()
        subprocess.run(cmd, cwd=REPO, check=False)
        session_end, mono_end = time.time(), time.monotonic()
        runs = []
        for cell_file in sorted((results / "cells").glob("*.json")):
            for run in json.loads(cell_file.read_text()).get("run_results") or []:
                folder = Path(run["artifacts"]["summary"]).parent
                deadline = json.loads((folder / "spec.json").read_text())["deadline"]
                end = (folder / "summary.json").stat().st_mtime
                runs.append({"camera": run["selected"] / deadline["rate_hz"], "deadline": deadline["enabled"],
                             "wall": run["wall_s"], "startup": run.get("startup_s") or 0.0,
                             "tracking": run.get("tracking_s") or 0.0, "end": end,
                             "start": (folder / "spec.json").stat().st_mtime})
    if not runs:
        print("no runs in the session", file=sys.stderr)
        return 1
    wall = mono_end - mono_start
    frozen = (session_end - session_start) - wall
    if frozen > 1.0:  # a paused VM: the wall clock jumps, the monotonic clock (and every run's clock) does not
        print(f"the host was frozen for {frozen:.1f} s (the wall clock ran ahead of the monotonic clock); "
              "the session wall below is the monotonic one")
    camera = sum(r["camera"] for r in runs)
    replayed = sum(r["camera"] if r["deadline"] else max(r["camera"], r["tracking"]) for r in runs)
    first_start, last_end = min(r["start"] for r in runs), max(r["end"] for r in runs)
    setup, reporting = first_start - session_start, session_end - last_end
    runs_wall = sum(r["wall"] for r in runs)
    spans = sum(r["end"] - r["start"] for r in runs)
    n = len(runs)
    print(f"{args.suite}, {n} runs, repeats {args.repeats}: session wall {wall:.1f} s, camera time {camera:.1f} s, "
          f"replayed time {replayed:.1f} s (no-deadline runs as long as the system took)")
    print(f"session wall / camera time: {wall / camera:.3f}; without the set-up ({setup:.1f} s): "
          f"{(wall - setup) / camera:.3f}")
    print(f"session wall / replayed time: {wall / replayed:.3f}; without the set-up: {(wall - setup) / replayed:.3f}")
    print(f"where it went: set-up {setup:.1f} s; run walls {runs_wall:.1f} s ({runs_wall / camera:.3f} of camera "
          f"time); after each run's wall until its summary {(spans - runs_wall) / n:.2f} s per run (evaluation); "
          f"between runs {(last_end - first_start - spans) / max(n - 1, 1):.2f} s; "
          f"reporting after the last run {reporting:.1f} s")
    startup = sum(r["startup"] for r in runs)
    print(f"per-run start-up (run start to system ready): {startup / n:.2f} s mean, {startup / camera:.3f} of "
          "camera time")
    paced = [r for r in runs if r["deadline"]]
    tail = sum(max(r["tracking"] - r["camera"], 0.0) for r in paced) / max(len(paced), 1)
    after = sum(r["wall"] - r["startup"] - r["tracking"] for r in runs) / n
    print(f"per-run end: the last frames after the camera's end {tail:.2f} s mean (deadline runs); the system's "
          f"finish (shutdown, trajectory save), exit and the teardown {after:.2f} s mean; slowest run "
          f"{max(r['wall'] - r['camera'] for r in paced):.1f} s over its camera time" if paced else "")
    return 0

if __name__ == "__main__":
    sys.exit(main())
