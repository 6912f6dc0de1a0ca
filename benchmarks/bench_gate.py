"""The gate's false alarms and power, measured: A/A and planted A/B sessions, with their verdicts counted.

    python benchmarks/bench_gate.py --mode ab --pairs 5 --out /tmp/gate      # interleaved A/A
    python benchmarks/bench_gate.py --mode baseline --saves 3 --pairs 5 --out /tmp/gate  # 3 saves, 5 compares
    python benchmarks/bench_gate.py --mode ab --burn-ms 30 --pairs 5 --out /tmp/gate  # planted regression

Each pair runs E1's deadline and binding cells of both ORB-SLAM3 rows on the
embedded sequence (``-k "not no-deadline and not cpu4" --squeeze-frames 200
--squeeze-repeats 3`` by default; ``--pytest-args`` replaces them) through
``benchmarks/planted.py``'s adapter, whose ``burn_ms`` is 0 on side A and
``--burn-ms`` on side B (0: the same code on both sides). ``--drift`` starts
a stress-ng CPU worker half-way through each compared session. It prints
and writes (``OUT/summary.json``) per pair the count of cells per verdict.

``--mode baseline`` saves ``--saves`` sessions (3: the fewest the stored
baseline decides with, since it needs the history's session-to-session
spread) into one baselines folder, as a user saving main after each run,
and then compares ``--pairs`` sessions of the same code with it, unsaved.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT = ["suites/e1_cpu.py", "-k", "not no-deadline and not cpu4", "--squeeze-frames", "200",
           "--squeeze-repeats", "3"]
SYSTEM = "planted:PlantedOrbSlam3"


def _pytest(args: list[str], log: Path, drift_after: float | None) -> int:
    env = dict(os.environ, PYTHONPATH=f"{REPO / 'benchmarks'}:{os.environ.get('PYTHONPATH', '')}")
    cmd = [sys.executable, "-m", "pytest", *args, "--squeeze-systems", SYSTEM, "-p", "no:cacheprovider", "-q"]
    stress: list[subprocess.Popen] = []
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT)
        timer = None
        if drift_after is not None:
            def start() -> None:
                stress.append(subprocess.Popen(["stress-ng", "--cpu", "1", "--cpu-method", "double", "--quiet"]))
            timer = threading.Timer(drift_after, start)
            timer.start()
        code = proc.wait()
        if timer is not None:
            timer.cancel()
        for p in stress:
            p.terminate()
            p.wait()
    return code


def _count(cells: list[dict[str, object]]) -> dict[str, object]:
    """Per-cell verdicts (the comparison's summary word), per-metric verdicts, and each cell's loss verdict."""
    by_cell = Counter("no change" if c["summary"].startswith("no change") else c["summary"].split(" ")[0]
                      for c in cells)
    return {"cells": len(cells), "by_cell": dict(by_cell),
            "by_metric": dict(Counter(v["verdict"] for c in cells for v in c.get("verdicts") or [])),
            "loss": [(c["key"], next((v["verdict"] for v in c.get("verdicts") or [] if v["metric"] == "loss"), None))
                     for c in cells]}


def _verdicts(results: Path, label: str) -> dict[str, object]:
    cells = [json.loads(p.read_text()).get("labels", {}).get(label) for p in sorted((results / "cells").glob("*.json"))]
    return _count([c for c in cells if c])


def rejudge(results: Path, tolerance: str | None = None, alpha: float = 0.05) -> dict[str, object]:
    """An interleaved session's verdicts again, with this checkout's comparison (and, by default, its
    default tolerance), from its cell files."""
    from pytest_slamsqueeze.evaluation import gate, verdict

    tolerance = gate.DEFAULT_TOLERANCE if tolerance is None else tolerance
    cells = {json.loads(p.read_text())["uid"]: json.loads(p.read_text()) for p in (results / "cells").glob("*.json")}
    pairs = [(cells[c["labels"]["reference"]], c) for c in cells.values() if c.get("labels", {}).get("ab")]
    tol = gate.parse_tolerance(tolerance)
    level = verdict.bonferroni(alpha, len(pairs) * gate.comparisons_per_cell(tol))
    return _count([gate.compare_sides(gate.Comparison(b["key"], mode="ab"), a["run_results"], b["run_results"], tol,
                                      level).to_dict() for a, b in pairs])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=("ab", "baseline"), default="ab")
    ap.add_argument("--pairs", type=int, default=1)
    ap.add_argument("--saves", type=int, default=3, help="--mode baseline: sessions saved before the compares")
    ap.add_argument("--burn-ms", type=float, default=0.0)
    ap.add_argument("--drift", action="store_true", help="stress-ng --cpu 1 from half-way through each compared session")
    ap.add_argument("--drift-after", type=float, default=300.0, help="seconds into the session for --drift")
    ap.add_argument("--out", type=Path)
    ap.add_argument("--rejudge", type=Path, help="print an interleaved session's verdicts again from its results "
                    "folder (this checkout's comparison) and exit")
    ap.add_argument("--pytest-args", nargs=argparse.REMAINDER, default=None)
    args = ap.parse_args()
    if args.rejudge:
        print(json.dumps(rejudge(args.rejudge)))
        return
    if args.out is None:
        ap.error("--out is required")
    extra = args.pytest_args or DEFAULT
    args.out.mkdir(parents=True, exist_ok=True)
    drift = args.drift_after if args.drift else None
    summary = []
    base = [*extra, f"--squeeze-baselines={args.out / 'baselines'}"]
    if args.mode == "baseline":
        if args.burn_ms:
            print("note: --burn-ms applies to A/B mode only", file=sys.stderr)
        for k in range(1, args.saves + 1):
            started = time.monotonic()
            code = _pytest([*base, f"--squeeze-results={args.out / f'save{k}'}", "--squeeze-save=main"],
                           args.out / f"save{k}.log", None)
            print(json.dumps({"save": k, "exit": code, "wall_s": round(time.monotonic() - started, 1)}), flush=True)
    for k in range(1, args.pairs + 1):
        pair = args.out / f"pair{k}"
        started = time.monotonic()
        if args.mode == "ab":
            code = _pytest([*extra, f"--squeeze-results={pair / 'ab'}", "--squeeze-variant=a:option.burn_ms=0",
                            f"--squeeze-variant=b:option.burn_ms={args.burn_ms:g}"], args.out / f"pair{k}-ab.log", drift)
            got = _verdicts(pair / "ab", "ab")
        else:
            code = _pytest([*base, f"--squeeze-results={pair / 'compare'}", "--squeeze-compare=main"],
                           args.out / f"pair{k}-compare.log", drift)
            got = _verdicts(pair / "compare", "comparison")
        got.update(pair=k, exit=code, wall_s=round(time.monotonic() - started, 1))
        summary.append(got)
        print(json.dumps(got), flush=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
