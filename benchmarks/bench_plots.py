#!/usr/bin/env python3
"""Per-run plots: the one-pass layout (plotkit.fit_margins) against constrained layout, in one run.

Draws each run's timeline and trajectory of a kept results folder (for
example ``bench_session.py --keep DIR``) both ways, alternating, into a
temporary folder, and prints the seconds per pair and the ratio. Constrained
layout measures every axes twice before it draws; the one-pass layout
measures the decorations once. The pictures are the same (compare the PNGs
with ``--out DIR``).

usage: python benchmarks/bench_plots.py RESULTS_DIR [--runs N] [--out DIR]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pytest_slamsqueeze.reporting import plots, timeline_plot, trajectory_plot  # noqa: E402
from pytest_slamsqueeze.reporting.plotkit import fit_margins  # noqa: E402
from pytest_slamsqueeze.reporting.report import load_cells  # noqa: E402


def constrained(fig: Any) -> None:
    """What the per-run plots did before: constrained layout, laid out as the figure is saved."""
    fig.set_layout_engine("constrained")


def draw(run: plots.RunFolder, out: Path, layout: Any) -> float:
    for module in (timeline_plot, trajectory_plot):
        module.fit_margins = layout
    name = run.path.parent.name + "-" + run.path.name
    start = time.perf_counter()
    timeline_plot.plot_timeline(run, out / f"{name}-timeline.png")
    trajectory_plot.plot_trajectory(run, out / f"{name}-trajectory.png")
    return time.perf_counter() - start


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("results_dir", type=Path)
    ap.add_argument("--runs", type=int, default=6, help="how many runs to draw (default 6)")
    ap.add_argument("--out", type=Path, help="keep the PNGs here (one-pass/ and constrained/)")
    args = ap.parse_args()
    runs = plots.find_runs(args.results_dir, load_cells(args.results_dir))[: args.runs]
    if not runs:
        print(f"{args.results_dir}: no run folders", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        times: dict[str, list[float]] = {"one-pass": [], "constrained": []}
        draw(runs[0], root / "warm-up", fit_margins)  # matplotlib's fonts and caches, once
        for run in runs:
            for kind, layout in (("constrained", constrained), ("one-pass", fit_margins)):
                (root / kind).mkdir(parents=True, exist_ok=True)
                times[kind].append(draw(run, root / kind, layout))
    one, con = statistics.median(times["one-pass"]), statistics.median(times["constrained"])
    print(f"{len(runs)} runs, timeline + trajectory per run: one-pass {one:.2f} s median "
          f"({min(times['one-pass']):.2f}-{max(times['one-pass']):.2f}), constrained {con:.2f} s "
          f"({min(times['constrained']):.2f}-{max(times['constrained']):.2f}); constrained / one-pass {con / one:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
