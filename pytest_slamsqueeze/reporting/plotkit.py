"""What the plots share: reading a run folder's files back, and the drawing helpers and styles.

Every plot is drawn from files (``summary.json``, ``telemetry.csv``,
``droplog.csv``, the trajectories), so ``slamsqueeze report DIR`` redraws a
copied folder. Optional files an older or interrupted run lacks read as empty.
"""

from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from pytest_slamsqueeze.core.files import read_json


GAP_FRAMES = 2.5  # an estimate is not drawn across more than this many frame intervals without a pose
SHADE_FRAMES = 10.0  # ...and a stretch this long without one is shaded (see plot_trajectory)
DISK_PANEL_MB = 10.0  # below this much I/O, and without a disk cap, a disk panel would be an empty strip
RATE_WINDOW_S = 0.1  # CPU and throttling rates are drawn as means over at least this long
DPI = 110
STYLE = {"font.size": 8.5, "axes.titlesize": 9, "axes.labelsize": 8.5, "legend.fontsize": 7.5,
         "xtick.labelsize": 8, "ytick.labelsize": 8, "axes.grid": True, "grid.alpha": 0.3}
DROP_COLOUR = "#d62728"
CAP_COLOUR = "#d62728"
GT_COLOUR = "0.15"
EST_COLOUR = "#1f77b4"
GROUP_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22"]


# --------------------------------------------------------------------------- reading


@dataclass
class RunFolder:
    """One run's folder with what is known about it from its cell (or, lacking one, its summary)."""

    path: Path
    result: dict[str, Any] = field(default_factory=dict)
    cell: str = ""
    column: str = ""
    repeat: int | None = None

    @property
    def name(self) -> str:
        rep = f" \u00b7 run {self.repeat}" if self.repeat is not None else ""
        col = f" \u00b7 {self.column}" if self.column else ""
        return f"{self.cell}{col}{rep}"

    def spec(self) -> dict[str, Any]:
        return read_json(self.path / "spec.json")


def _float(text: str | None) -> float:
    try:
        return float(text) if text not in (None, "") else math.nan
    except ValueError:
        return math.nan


def read_telemetry(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per group, each column as a float array (NaN where a sample left it empty), sorted by time.

    Groups keep the order they first appear in, with ``slam`` first, so colours
    stay the same from one run's plot to the next. Columns are converted with
    numpy, not row by row: a 15-minute run sampled every 10 ms has 90,000 rows
    per group.
    """
    rows: dict[str, list[list[str]]] = {}
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, [])
            if "group" not in header or "t" not in header:
                return {}
            gi = header.index("group")
            for row in reader:
                if len(row) == len(header) and row[gi] and row[0]:  # a line cut short by a kill is skipped
                    rows.setdefault(row[gi], []).append(row)
    except OSError:
        return {}
    order = sorted(rows, key=lambda g: (g != "slam", list(rows).index(g)))
    out: dict[str, dict[str, np.ndarray]] = {}
    for group in order:
        table = np.array(rows[group], dtype=str)
        cols = {name: _column(table[:, j]) for j, name in enumerate(header) if j != gi}
        keep = np.argsort(cols["t"], kind="stable")
        out[group] = {k: v[keep] for k, v in cols.items()}
    return out


def _column(text: np.ndarray) -> np.ndarray:
    text = np.where(text == "", "nan", text)
    try:
        return text.astype(float)
    except ValueError:  # a stray word in a number column: that cell alone becomes NaN
        return np.array([_float(v) for v in text])


def read_droplog(path: Path) -> list[dict[str, Any]]:
    """The droplog's rows with numbers parsed; times stay relative to the deadline clock's start."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            return [{"index": int(r["index"]), "stamp": _float(r.get("stamp")), "status": r.get("status", ""),
                     "handoff_s": _float(r.get("handoff_s"))} for r in csv.DictReader(fh) if r.get("index")]
    except (OSError, ValueError, KeyError):
        return []


def read_tum_file(path: Path) -> np.ndarray | None:
    """A TUM file as an (N, 8) array sorted by stamp; None when absent or unreadable.

    Read leniently (comments, blank and short lines skipped): a plot should show
    what a half-written file holds rather than refuse it.
    """
    if not path.is_file():
        return None
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        parts = line.split()
        if len(parts) < 8 or line.lstrip().startswith("#"):
            continue
        try:
            rows.append([float(p) for p in parts[:8]])
        except ValueError:
            continue
    arr = np.array(rows, dtype=float).reshape(-1, 8)
    return arr[np.argsort(arr[:, 0], kind="stable")]


# --------------------------------------------------------------------------- helpers shared by the plots


def split_at_gaps(stamps: np.ndarray, max_gap: float) -> list[slice]:
    """Runs of consecutive poses no further apart than ``max_gap`` seconds.

    A line drawn across a longer gap would invent poses the system never
    produced, which is exactly what frame loss hides; so each run is drawn on
    its own. ``stamps`` must be sorted.
    """
    stamps = np.asarray(stamps, dtype=float).reshape(-1)
    if len(stamps) == 0:
        return []
    cuts = np.flatnonzero(np.diff(stamps) > max_gap) + 1
    bounds = [0, *cuts.tolist(), len(stamps)]
    return [slice(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def pose_gaps(stamps: np.ndarray, max_gap: float,
              window: tuple[float, float] | None = None) -> list[tuple[float, float]]:
    """Intervals with no pose for longer than ``max_gap``, including before the first and after the last
    pose of ``window`` (the selected frames' span): a run that lost track at the end has a gap there too."""
    stamps = np.asarray(stamps, dtype=float).reshape(-1)
    if len(stamps) == 0:
        return [window] if window is not None else []
    gaps = [(stamps[s.stop - 1], stamps[s.stop]) for s in split_at_gaps(stamps, max_gap)[:-1]]
    if window is not None:
        if stamps[0] - window[0] > max_gap:
            gaps.insert(0, (window[0], stamps[0]))
        if window[1] - stamps[-1] > max_gap:
            gaps.append((stamps[-1], window[1]))
    return [(float(a), float(b)) for a, b in gaps]


def with_breaks(t: np.ndarray, y: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
    """``t`` and ``y`` with a NaN row between samples further apart than ``max_gap``: one plot call, no bridge."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    cuts = np.flatnonzero(np.diff(t) > max_gap) + 1
    if len(cuts) == 0:
        return t, y
    nan_row = np.full((len(cuts),) + y.shape[1:], np.nan)
    return np.insert(t, cuts, np.nan), np.insert(y, cuts, nan_row, axis=0)


def frame_interval(droplog: list[dict[str, Any]], spec: dict[str, Any],
                   stamps: np.ndarray | None = None) -> float | None:
    """Seconds between consecutive selected frames, in stamp time.

    The droplog's stamps are the selection itself, so they are preferred to the
    deadline's rate (which may deliver a 30 Hz sequence at another rate); the
    estimate's own spacing is the last resort and overestimates under loss.
    """
    sel = np.array([r["stamp"] for r in droplog if math.isfinite(r["stamp"])])
    if len(sel) > 1 and (d := float(np.median(np.diff(np.sort(sel))))) > 0:
        return d
    rate = (spec.get("deadline") or {}).get("rate_hz")
    if isinstance(rate, (int, float)) and rate > 0:
        return 1.0 / rate
    if stamps is not None and len(stamps) > 1 and (d := float(np.median(np.diff(stamps)))) > 0:
        return d
    return None


def counter_rate(t: np.ndarray, counter: np.ndarray, min_dt: float = RATE_WINDOW_S) -> tuple[np.ndarray, np.ndarray]:
    """Rate of a cumulative counter over strides of at least ``min_dt``, as (end time, rate).

    Differences of the counter are exact means, so 10 ms sampling draws as the
    same level as 100 ms rather than as quantisation noise. A negative step
    (a workload's cgroup made anew) and a stride across missing samples (a
    group absent in a phase) are NaN, not a made-up rate.
    """
    ok = np.isfinite(t) & np.isfinite(counter)
    t, counter = t[ok], counter[ok]
    if len(t) < 2:
        return np.zeros(0), np.zeros(0)
    dt_med = float(np.median(np.diff(t))) or min_dt
    k = max(1, int(round(min_dt / dt_med)))
    idx = np.arange(0, len(t), k)
    if idx[-1] != len(t) - 1:
        idx = np.append(idx, len(t) - 1)
    dt = np.diff(t[idx])
    dc = np.diff(counter[idx])
    with np.errstate(divide="ignore", invalid="ignore"):
        rate = np.where(dt > 0, dc / dt, np.nan)
    rate[(dc < 0) | (dt > 3 * k * dt_med)] = np.nan
    return t[idx][1:], rate


def fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    return "n/a" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.{digits}f}{unit}"


MARGIN_PAD_IN = 0.1  # between a decoration and the figure's edge or the next axes
MIN_AXES_IN = 0.4  # an axes thinner than this leaves its data no room: the figure grows instead


def _labelled(axis: Any) -> bool:
    params = axis.get_tick_params(which="major")
    return bool(axis.label.get_text()) or any(params.get(k, False) for k in
                                              ("labelbottom", "labeltop", "labelleft", "labelright"))


def fit_margins(fig: Figure) -> None:
    """Lay out a grid of axes in one pass: each side's margin is what its decorations reach beyond the axes.

    Constrained layout measures every axes twice and then draws; this measures
    the decorations (tick labels, axis labels, titles, legends, the suptitle)
    once (not the axes that show no labels) and sets the grid's margins and
    gaps from them: constrained layout takes 1.33-1.35x as long for the same
    pair (benchmarks/bench_plots.py). For figures whose grid is fixed (the
    timeline, the trajectory); the experiment plot, whose columns vary, keeps
    constrained layout. Where the decorations leave an axes under
    MIN_AXES_IN, the figure grows until they fit.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.legend import Legend
    from matplotlib.transforms import Bbox

    renderer = FigureCanvasAgg(fig).get_renderer()
    dpi = fig.dpi
    grids = {ax.get_subplotspec().get_gridspec() for ax in fig.axes if ax.get_subplotspec() is not None}
    if len(grids) != 1:
        raise ValueError("fit_margins lays out one grid of axes")
    grid = next(iter(grids))
    nrows, ncols = grid.get_geometry()
    # the narrowest column and the lowest row, as a share of the mean: each must keep MIN_AXES_IN
    widths, heights = np.asarray(grid.get_width_ratios() or [1.0] * ncols, float), \
        np.asarray(grid.get_height_ratios() or [1.0] * nrows, float)
    min_w, min_h = widths.min() / widths.mean(), heights.min() / heights.mean()
    # per grid line, the furthest any decoration reaches past an axes edge on it (inches)
    left, right = [0.0] * (ncols + 1), [0.0] * (ncols + 1)
    below, above = [0.0] * (nrows + 1), [0.0] * (nrows + 1)
    for ax in fig.axes:
        spec = ax.get_subplotspec()
        ax.apply_aspect()  # an equal-aspect axes sets its limits, and so its tick labels, as it draws
        # an axis with neither tick labels nor a label (the upper panels of a shared x) reaches no
        # further than its ticks: not measuring it saves the tick layout, the costly part
        parts = [axis.get_tightbbox(renderer) for axis in (ax.xaxis, ax.yaxis) if _labelled(axis)]
        parts += [t.get_window_extent(renderer) for t in (ax.title, ax._left_title, ax._right_title) if t.get_text()]
        parts += [c.get_window_extent(renderer) for c in ax.get_children() if isinstance(c, Legend)]
        parts += [t.get_window_extent(renderer) for t in ax.texts if t.get_text()]  # e.g. phase names above
        box = ax.get_window_extent(renderer)
        reach = Bbox.union([box] + [b for b in parts if b is not None and b.width > 0])
        cols, rows = spec.colspan, spec.rowspan
        left[cols.start] = max(left[cols.start], (box.x0 - reach.x0) / dpi)
        right[cols.stop] = max(right[cols.stop], (reach.x1 - box.x1) / dpi)
        above[rows.start] = max(above[rows.start], (reach.y1 - box.y1) / dpi)
        below[rows.stop] = max(below[rows.stop], (box.y0 - reach.y0) / dpi)
    title = fig._suptitle  # its height, and the gap above it (suptitle's y)
    title_in = 0.0
    if title is not None and title.get_text():
        title_in = title.get_window_extent(renderer).height / dpi + (1 - title.get_position()[1]) * fig.get_figheight()
    pad = MARGIN_PAD_IN
    margin_l, margin_r = left[0] + pad, right[ncols] + pad
    margin_t, margin_b = above[0] + title_in + pad, below[nrows] + pad
    gap_w = max((right[c] + left[c] for c in range(1, ncols)), default=0.0) + pad
    gap_h = max((below[r] + above[r] for r in range(1, nrows)), default=0.0) + pad
    width, height = fig.get_size_inches()
    need_w = margin_l + margin_r + (ncols - 1) * gap_w + ncols * MIN_AXES_IN / min_w
    need_h = margin_t + margin_b + (nrows - 1) * gap_h + nrows * MIN_AXES_IN / min_h
    if need_w > width or need_h > height:
        fig.set_size_inches(max(width, need_w), max(height, need_h))
        width, height = fig.get_size_inches()
    axes_w = (width - margin_l - margin_r - (ncols - 1) * gap_w) / ncols
    axes_h = (height - margin_t - margin_b - (nrows - 1) * gap_h) / nrows
    fig.subplots_adjust(left=margin_l / width, right=1 - margin_r / width, bottom=margin_b / height,
                        top=1 - margin_t / height, wspace=gap_w / axes_w, hspace=gap_h / axes_h)


COLLAPSED = "constrained_layout not applied"


def save(fig: Figure, path: Path) -> Path:
    """Save; where the decorations (long labels, legends) leave the axes no room, grow the figure and try
    again, then lay out tightly: a figure fits whatever it holds, without a warning."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(4):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fig.savefig(path, dpi=DPI)
        collapsed = [w for w in caught if COLLAPSED in str(w.message)]
        for w in caught:
            if w not in collapsed:
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if not collapsed:
            return path
        width, height = fig.get_size_inches()
        fig.set_size_inches(width * 1.4, height * 1.4)
    fig.set_layout_engine("none")
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path


def colour(i: int) -> str:
    """The colour of a process group (the SLAM system, each workload) or a system's line."""
    return GROUP_COLOURS[i % len(GROUP_COLOURS)]


def short_label(text: str, width: int = 40) -> str:
    """A tick label of at most ``width`` characters (cut with an ellipsis): the table keeps the full one."""
    text = str(text)
    return text if len(text) <= width else text[: width - 1] + "\u2026"


def stem(text: str) -> str:
    """The same file-name form as the tables' (report.write_all), so a plot sits beside its table by name."""
    return text.replace(":", "_").replace("/", "_").replace(" ", "_")
