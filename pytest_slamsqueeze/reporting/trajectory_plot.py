"""Per run: the estimated trajectory against ground truth, aligned as the metrics align it, gaps shaded."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from pytest_slamsqueeze.reporting.plotkit import (DROP_COLOUR, EST_COLOUR, GAP_FRAMES, GT_COLOUR, RunFolder,
                                                  SHADE_FRAMES, STYLE, fit_margins, fmt, frame_interval, pose_gaps,
                                                  read_droplog, read_tum_file, save, with_breaks)


@dataclass
class TrajectoryData:
    gt: np.ndarray | None  # (N, 8) TUM rows
    est: np.ndarray | None
    est_label: str
    window: tuple[float, float] | None  # the selected frames' stamps
    interval: float  # seconds between selected frames

    @property
    def max_gap(self) -> float:
        return GAP_FRAMES * self.interval


def _align_here(gt: np.ndarray, est: np.ndarray, sensor: str) -> np.ndarray | None:
    """The estimate aligned onto ground truth as the metrics do, for runs written before
    ``trajectory_aligned.txt`` existed; None when it cannot be aligned."""
    from pytest_slamsqueeze.run.adapter import alignment_for
    from pytest_slamsqueeze.evaluation.metrics import evaluate
    from pytest_slamsqueeze.core.trajectory import Trajectory

    def traj(a: np.ndarray) -> Trajectory:
        return Trajectory(a[:, 0], a[:, 1:4], a[:, [7, 4, 5, 6]])

    ev = evaluate(traj(gt), traj(est), align=alignment_for(sensor or ""))
    if ev.transform is None or ev.ate_m is None:
        return None
    out = est.copy()
    out[:, 1:4] = ev.transform.apply(est[:, 1:4])
    return out


def trajectory_data(run: RunFolder) -> TrajectoryData | None:
    gt = read_tum_file(run.path / "groundtruth.txt")
    est = read_tum_file(run.path / "trajectory_aligned.txt")
    label = "estimate (aligned)"
    if est is None:
        raw = read_tum_file(run.path / "trajectory.txt")
        if raw is not None and len(raw) and gt is not None and len(gt):
            try:
                est = _align_here(gt, raw, str(run.result.get("sensor", "")))
                label = "estimate (aligned here)"
            except Exception:  # noqa: BLE001 - a plot draws what it can
                est = None
        if est is None and raw is not None:
            est, label = raw, "estimate (not aligned)"
            if gt is not None and len(gt) and len(raw):
                gt = None  # two frames that do not meet would mislead; show the estimate alone
    if (gt is None or not len(gt)) and (est is None or not len(est)):
        return None
    droplog = read_droplog(run.path / "droplog.csv")
    sel = [r["stamp"] for r in droplog if math.isfinite(r["stamp"])]
    window = (min(sel), max(sel)) if sel else None
    interval = frame_interval(droplog, run.spec(), est[:, 0] if est is not None else None) or 1 / 30
    return TrajectoryData(gt=gt, est=est, est_label=label, window=window, interval=interval)


def plot_trajectory(run: RunFolder, path: Path | None = None) -> Path | None:
    """``trajectory.png``: top view and x/y/z over time, ground truth against the estimate, gaps left open.

    The estimate is never joined across more than GAP_FRAMES frame intervals;
    stretches of more than SHADE_FRAMES without a pose are also shaded. Two
    thresholds because under heavy loss poses come every third frame or so:
    shading each of those short gaps would paint the whole panel and hide the
    stretches where the system had no pose at all. None when the folder holds
    no trajectory and no ground truth.
    """
    data = trajectory_data(run)
    if data is None:
        return None
    est = data.est if data.est is not None else np.zeros((0, 8))
    gt = data.gt
    origin = data.window[0] if data.window else (gt[0, 0] if gt is not None and len(gt) else est[0, 0])
    breaks = len(pose_gaps(est[:, 0], data.max_gap, data.window))
    gaps = pose_gaps(est[:, 0], SHADE_FRAMES * data.interval, data.window)
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(12, 5.6))
        grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25])
        top = fig.add_subplot(grid[:, 0])
        _top_view(top, gt, est, data)
        axes = [fig.add_subplot(grid[i, 1]) for i in range(3)]
        for i, (ax, name) in enumerate(zip(axes, "xyz")):
            if i:
                ax.sharex(axes[0])
            _time_panel(ax, gt, est, data, origin, gaps, 1 + i, name)
        for ax in axes[:-1]:
            ax.tick_params(labelbottom=False)
        axes[-1].set_xlabel("time since the first selected frame (s)")
        handles = [Line2D([], [], color=GT_COLOUR, lw=1.2, label="ground truth"),
                   Line2D([], [], color=EST_COLOUR, lw=1.4, marker=".", ms=3,
                          label=data.est_label if len(est) else "no estimated poses"),
                   Patch(color=DROP_COLOUR, alpha=0.18,
                         label=f"no pose for > {SHADE_FRAMES:g} frames ({SHADE_FRAMES * data.interval:.2f} s)")]
        if gt is None:
            handles = handles[1:]
        axes[0].legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.02), ncols=3, frameon=False,
                       borderaxespad=0)
        r = run.result
        longest = max((b - a for a, b in gaps), default=0.0)
        what = "trajectory against ground truth" if gt is not None else "trajectory (no ground truth in the run folder)"
        fig.suptitle(f"{run.name}: {what}\nATE {fmt(r.get('ate_m'), ' m')} \u00b7 "
                     f"SPE {fmt(r.get('spe_m'), ' m')} \u00b7 K {r.get('poses', len(est))} poses \u00b7 "
                     f"pose gaps: {breaks} over {GAP_FRAMES:g} frames (not joined), {len(gaps)} over "
                     f"{SHADE_FRAMES:g} (shaded), longest {longest:.2f} s" + _failure_note(r), fontsize=10)
        fit_margins(fig)
        return save(fig, path or run.path / "trajectory.png")


def _failure_note(result: dict[str, Any]) -> str:
    if result.get("outcome") != "failed":
        return ""
    return f"\nfailed: {str(result.get('failure') or 'no reason recorded')[:110]}"


def _top_view(ax: Axes, gt: np.ndarray | None, est: np.ndarray, data: TrajectoryData) -> None:
    if gt is not None and data.window is not None:  # the file keeps 1 s either side; the system saw only this
        inside = gt[(gt[:, 0] >= data.window[0]) & (gt[:, 0] <= data.window[1])]
        gt = inside if len(inside) else gt
    if gt is not None and len(gt):
        ax.plot(gt[:, 1], gt[:, 2], color=GT_COLOUR, lw=1.1)
        ax.plot(gt[:1, 1], gt[:1, 2], "o", color=GT_COLOUR, ms=5, mfc="white")
    if len(est):
        t, xy = with_breaks(est[:, 0], est[:, 1:3], data.max_gap)
        ax.plot(xy[:, 0], xy[:, 1], color=EST_COLOUR, lw=1.4, marker=".", ms=3)
        ax.plot(est[:1, 1], est[:1, 2], "o", color=EST_COLOUR, ms=5, mfc="white")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("top view (x\u2013y); \u25cb = start")


def _time_panel(ax: Axes, gt: np.ndarray | None, est: np.ndarray, data: TrajectoryData, origin: float,
                gaps: list[tuple[float, float]], col: int, name: str) -> None:
    for a, b in gaps:
        ax.axvspan(a - origin, b - origin, color=DROP_COLOUR, alpha=0.18, lw=0)
    if gt is not None and len(gt):
        ax.plot(gt[:, 0] - origin, gt[:, col], color=GT_COLOUR, lw=1.1)
    if len(est):
        t, v = with_breaks(est[:, 0] - origin, est[:, col], data.max_gap)
        ax.plot(t, v, color=EST_COLOUR, lw=1.4, marker=".", ms=3)
    if data.window:
        ax.set_xlim(data.window[0] - origin, data.window[1] - origin)
    ax.set_ylabel(f"{name} (m)")
