#!/usr/bin/env python3
"""Near real time: a session's wall time against the camera time it replays, in one run.

Runs the quick start (``pytest suites/e1_cpu.py``, by default with
``--squeeze-repeats 1``) as a subprocess and reads its results folder. Printed:

- session wall / sum of the replayed sequences' durations (selected frames /
  camera rate, per run): the issue's figure, 1.25 before this work;
- the same with the session's one-off set-up (rendering, vocabulary: the time
  before the first run starts) left out;
- the per-run start-up (run start to the system ready for its first frame:
  spawn, imports, adapter start, vocabulary and settings load), summed, as a
  share of the camera time.

usage: python benchmarks/bench_session.py [--repeats N] [-- extra pytest args]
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
    ap.add_argument("extra", nargs="*")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "results"
        cmd = [sys.executable, "-m", "pytest", args.suite, f"--squeeze-repeats={args.repeats}",
               f"--squeeze-results={results}", "-p", "no:cacheprovider", "-q", *args.extra]
        started = time.monotonic()
        subprocess.run(cmd, cwd=REPO, check=False)
        wall = time.monotonic() - started
        camera = startup = runs_wall = 0.0
        n = 0
        for cell_file in sorted((results / "cells").glob("*.json")):
            for run in json.loads(cell_file.read_text()).get("run_results") or []:
                folder = Path(run["artifacts"]["summary"]).parent
                rate = json.loads((folder / "spec.json").read_text())["deadline"]["rate_hz"]
                camera += run["selected"] / rate
                runs_wall += run["wall_s"]
                startup += run.get("startup_s") or 0.0
                n += 1
    if not n:
        print("no runs in the session", file=sys.stderr)
        return 1
    print(f"{args.suite}, {n} runs, repeats {args.repeats}: session wall {wall:.1f} s, camera time {camera:.1f} s")
    print(f"session wall / camera time: {wall / camera:.3f}")
    print(f"sum of run walls / camera time: {runs_wall / camera:.3f} (session minus pytest, set-up and reporting)")
    print(f"per-run start-up (run start to system ready): {startup / n:.2f} s mean, {startup / camera:.3f} of camera time")
    return 0


if __name__ == "__main__":
    sys.exit(main())
