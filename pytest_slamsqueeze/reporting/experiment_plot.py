"""Per experiment: frame loss, ATE and SPE against the constraint, one line per system, each run a point."""

from __future__ import annotations

import math
import textwrap
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.transforms import blended_transform_factory

from pytest_slamsqueeze.reporting.tables import tables
from pytest_slamsqueeze.reporting.plotkit import STYLE, colour, save, short_label


def plot_experiment(cells: list[dict[str, Any]], path: Path) -> Path | None:
    """Frame loss, ATE and SPE against the constraint for one experiment on one dataset.

    The constraint axis is categorical, in the suite's column order, because
    columns mix kinds (no deadline, deadline, caps). A failed cell is a cross
    at its frame loss and a gap in ATE and SPE: its accuracy is undefined, not
    zero. Returns None for an empty list.
    """
    found = tables(cells)
    if not found:
        return None
    table = found[0]
    cols = table.columns
    x = np.arange(len(cols))
    rows = sorted(table.rows.items())
    ticks = [short_label(c) for c in cols]
    longest = max(len(t) for t in ticks)
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(max(10.0, 3 * 0.55 * len(cols) + 4), 3.6 + 0.045 * longest), layout="constrained")
        axes = fig.subplots(1, 3, sharex=True)
        specs = [("frame_loss_pct", "frame loss (%)"), ("ate_m", "ATE (m)"), ("spe_m", "SPE (m)")]
        for (key, label), ax in zip(specs, axes):
            for i, (row, by_col) in enumerate(rows):
                _metric_line(ax, x, [by_col.get(c) for c in cols], key, colour(i),
                             row if key == specs[0][0] else None, lane=i)
            ax.set_title(label.split(" (")[0])
            ax.set_ylabel(label)
            ax.set_xticks(x, ticks, rotation=30, ha="right", fontsize=8 if len(cols) <= 12 else 6.5)
            ax.set_xlim(-0.4, len(cols) - 0.6)
            _metric_scale(ax, key)
        axes[1].set_xlabel("constraint (column)")
        handles, _ = axes[0].get_legend_handles_labels()
        handles.append(Line2D([], [], ls="none", marker="o", ms=3.2, mfc="none", mew=0.9, color="0.3",
                              label="one run (line: mean over runs)"))
        handles.append(Line2D([], [], ls="none", marker="x", ms=8, mew=2, color="0.3",
                              label="failed cell (frame loss only)"))
        fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 6), frameon=False)
        # one note a line, wrapped to about the figure's width, so that none runs off its edges
        width = max(60, int(fig.get_figwidth() * 13))
        notes = "\n".join(textwrap.fill(n, width) for n in table.notes)
        fig.suptitle(f"{table.experiment} on {table.dataset}: frame loss, ATE and SPE against the constraint"
                     + (f"\n{notes}" if notes else ""), fontsize=10)
        return save(fig, path)


def _metric_line(ax: Axes, x: np.ndarray, cells: list[dict[str, Any] | None], key: str, colour: str,
                 label: str | None, lane: int = 0) -> None:
    failed = np.array([bool(c and c.get("failed")) for c in cells])
    values = np.array([num(c.get(key)) if c else math.nan for c in cells])
    if key != "frame_loss_pct":
        values[failed] = math.nan  # a failed cell's accuracy is undefined
    ax.plot(x, values, color=colour, lw=1.5, label=label, marker="o", ms=4.5, markevery=list(np.flatnonzero(~failed)))
    xs, ys = run_points(x, cells, key, lane)
    if len(xs):  # every run's own value beside the cell's mean, so the spread over repeats shows
        ax.plot(xs, ys, ls="none", marker="o", ms=3.2, mfc="none", mew=0.9, color=colour, alpha=0.75)
    if key == "frame_loss_pct":
        ax.plot(x[failed], values[failed], ls="none", marker="x", ms=9, mew=2.2, color=colour)
    elif failed.any():  # say why there is a gap, at the foot of the panel, one line up per system
        trans = blended_transform_factory(ax.transData, ax.transAxes)
        y = 0.04 + 0.08 * lane
        ax.plot(x[failed], np.full(failed.sum(), y), ls="none", marker="x", ms=6, mew=1.6, color=colour,
                transform=trans, clip_on=False)
        for xi in x[failed]:
            ax.text(xi + 0.06, y, "failed", transform=trans, color=colour, fontsize=7, va="center")


def run_points(x: np.ndarray, cells: list[dict[str, Any] | None], key: str, lane: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Each run's value of ``key`` at its cell's x, spread a little sideways (runs of one cell and systems
    apart); accuracy only from succeeded runs, as in the cell's mean."""
    xs: list[float] = []
    ys: list[float] = []
    for xi, cell in zip(x, cells):
        runs = (cell or {}).get("run_results") or []
        if key != "frame_loss_pct":
            runs = [r for r in runs if r.get("outcome") == "succeeded"]
        vals = [num(r.get(key)) for r in runs]
        vals = [v for v in vals if math.isfinite(v)]
        for j, v in enumerate(vals):
            xs.append(float(xi) + 0.05 * lane + (0.12 * (j - (len(vals) - 1) / 2) / max(len(vals) - 1, 1)))
            ys.append(v)
    return np.array(xs), np.array(ys)


def num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else math.nan


def _metric_scale(ax: Axes, key: str) -> None:
    """Loss on 0-100 %; accuracy linear from 0, or log when it spans more than a factor 30 (a lost system's
    metres beside another's centimetres)."""
    if key == "frame_loss_pct":
        ax.set_ylim(-3, 103)
        return
    ys = np.concatenate([ln.get_ydata() for ln in ax.get_lines() if ln.get_transform() == ax.transData] or [[]])
    ys = ys[np.isfinite(ys) & (ys > 0)]
    if len(ys) and ys.max() / ys.min() > 30:
        ax.set_yscale("log")
    else:
        ax.set_ylim(0, (ys.max() * 1.12) if len(ys) else 1.0)
