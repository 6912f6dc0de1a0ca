"""Plots of a results folder: per run a resource timeline and the trajectory
against ground truth; per experiment frame loss, ATE and SPE against the
constraint, one line per system.

Like the tables, everything is read back from the files a session wrote
(``cells/*.json`` and ``runs/<cell>/r<k>/``), so ``slamsqueeze report DIR``
redraws exactly the same pictures from a copied folder. Optional files that an
older or interrupted run lacks are skipped, never an error.

Figures are built with matplotlib's object API (``Figure`` saved through the
Agg canvas), never pyplot: drawing at the end of a pytest session then neither
switches the user's backend nor leaves figures open.
"""

from __future__ import annotations

import csv
import json
import math
import textwrap
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.transforms import blended_transform_factory

from pytest_slamsqueeze.reporting.tables import tables
from pytest_slamsqueeze.evaluation.results import FrameEvents, read_events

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
        return _read_json(self.path / "spec.json")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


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


def _caps_steps(phases: list[dict[str, Any]], key: str, t0: float,
                span: tuple[float, float]) -> tuple[np.ndarray, np.ndarray] | None:
    """A cap as a step over the run: each phase's value from its start; None when no phase caps ``key``.

    The first phase's caps are in force from the start of the telemetry, since
    the orchestrator applies them before the runner starts.
    """
    timed = [p for p in phases if isinstance(p.get("t"), (int, float))]
    values = [(p.get("caps") or {}).get(key) for p in timed]
    if not any(isinstance(v, (int, float)) for v in values):
        return None
    xs = [span[0]] + [p["t"] - t0 for p in timed[1:]] + [span[1]]
    ys = [v if isinstance(v, (int, float)) else math.nan for v in values]
    return np.array(xs, dtype=float), np.array(ys + ys[-1:], dtype=float)


def _fmt(v: Any, unit: str = "", digits: int = 3) -> str:
    return "n/a" if not isinstance(v, (int, float)) or not math.isfinite(v) else f"{v:.{digits}f}{unit}"


COLLAPSED = "constrained_layout not applied"


def _save(fig: Figure, path: Path) -> Path:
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


def short_label(text: str, width: int = 40) -> str:
    """A tick label of at most ``width`` characters (cut with an ellipsis): the table keeps the full one."""
    text = str(text)
    return text if len(text) <= width else text[: width - 1] + "\u2026"


def _stem(text: str) -> str:
    """The same file-name form as the tables' (report.write_all), so a plot sits beside its table by name."""
    return text.replace(":", "_").replace("/", "_").replace(" ", "_")


# --------------------------------------------------------------------------- per run: resource timeline


@dataclass
class Timeline:
    """What the timeline draws, on one time axis: seconds since the deadline clock's start."""

    t0: float
    groups: dict[str, dict[str, np.ndarray]]
    phases: list[dict[str, Any]]
    delivered: np.ndarray
    dropped: np.ndarray
    end: float | None


def _timeline_data(run: RunFolder) -> Timeline | None:
    telemetry = read_telemetry(run.path / "telemetry.csv")
    ev = read_events(run.path / "events.csv") if (run.path / "events.csv").is_file() else FrameEvents()
    phases = list(run.result.get("phases") or [])
    timed = [p["t"] for p in phases if isinstance(p.get("t"), (int, float))]
    first_sample = min((float(g["t"][0]) for g in telemetry.values() if len(g["t"])), default=None)
    t0 = ev.clock_start or ev.ready or (timed[0] if timed else None) or first_sample
    if t0 is None:
        return None
    if ev.delivered or ev.dropped:
        delivered = np.array([d["t"] - t0 for d in ev.delivered.values() if d["t"] is not None])
        dropped = np.array([d["t"] - t0 for d in ev.dropped.values() if d["t"] is not None])
    else:  # no events.csv: the droplog's times are already relative to the clock's start
        log = read_droplog(run.path / "droplog.csv")
        delivered, dropped = (np.array([r["handoff_s"] for r in log
                                        if r["status"] == status and math.isfinite(r["handoff_s"])])
                              for status in ("delivered", "dropped"))
    if not telemetry and not len(delivered) and not len(dropped):
        return None
    return Timeline(t0=t0, groups=telemetry, phases=phases, delivered=delivered, dropped=dropped,
                    end=(ev.end - t0) if ev.end is not None else None)


def _span(tl: Timeline) -> tuple[float, float]:
    ts = [g["t"] - tl.t0 for g in tl.groups.values() if len(g["t"])] + [a for a in (tl.delivered, tl.dropped) if len(a)]
    if not ts:
        return 0.0, 1.0
    lo = min(float(np.nanmin(a)) for a in ts)
    hi = max(float(np.nanmax(a)) for a in ts)
    return lo, max(hi, lo + 1e-3)


def _has(groups: dict[str, dict[str, np.ndarray]], col: str, threshold: float = 0.0) -> bool:
    for g in groups.values():
        v = g.get(col)
        if v is not None and np.isfinite(v).any() and float(np.nanmax(v) - min(0.0, np.nanmin(v))) > threshold:
            return True
    return False


def _any_cap(phases: list[dict[str, Any]], keys: Iterable[str]) -> bool:
    return any(k in (p.get("caps") or {}) for p in phases for k in keys)


def _colour(i: int) -> str:
    return GROUP_COLOURS[i % len(GROUP_COLOURS)]


def _plot_levels(ax: Axes, tl: Timeline, col: str) -> None:
    """A level (memory, GPU use) per group, broken where a group has no samples for a while."""
    for i, (name, g) in enumerate(tl.groups.items()):
        v = g.get(col)
        if v is None or not np.isfinite(v).any():
            continue
        t = g["t"] - tl.t0
        gap = 3 * float(np.median(np.diff(t))) if len(t) > 1 else math.inf
        tt, vv = with_breaks(t, v, gap)
        ax.plot(tt, vv, color=_colour(i), lw=1.2, label=name)


def _plot_rates(ax: Axes, tl: Timeline, col: str, fallback: str | None = None) -> None:
    for i, (name, g) in enumerate(tl.groups.items()):
        t, rate = counter_rate(g["t"], g.get(col, np.full(len(g["t"]), np.nan)))
        if not np.isfinite(rate).any() and fallback and fallback in g:
            t, rate = g["t"], g[fallback]
        if len(t):
            ax.plot(t - tl.t0, rate, color=_colour(i), lw=1.2, label=name,
                    drawstyle="steps-pre")


def _plot_cap(ax: Axes, tl: Timeline, key: str, span: tuple[float, float], label: str) -> bool:
    steps = _caps_steps(tl.phases, key, tl.t0, span)
    if steps is None:
        return False
    ax.plot(*steps, drawstyle="steps-post", color=CAP_COLOUR, ls="--", lw=1.3, label=label)
    return True


def _mark_phases(axes: list[Axes], tl: Timeline) -> None:
    """A vertical line at each phase's start on every panel, named once at the top."""
    top = axes[0]
    trans = blended_transform_factory(top.transData, top.transAxes)
    for p in tl.phases:
        if not isinstance(p.get("t"), (int, float)):
            continue
        x = p["t"] - tl.t0
        for ax in axes:
            ax.axvline(x, color="0.35", lw=0.9, ls=":")
        top.text(x, 1.02, f" {p.get('phase', '')}", transform=trans, fontsize=8, color="0.2", ha="left",
                 va="bottom", clip_on=False)
    if tl.end is not None:
        for ax in axes:
            ax.axvline(tl.end, color="0.6", lw=0.8, ls="-.")
        top.text(tl.end, 1.02, "end ", transform=trans, fontsize=7.5, color="0.45", ha="right", va="bottom")


def _frame_strip(ax: Axes, tl: Timeline) -> None:
    """Delivered hand-offs (light) and drops (red) as ticks on the shared time axis."""
    lanes = [tl.dropped, tl.delivered]
    ax.eventplot(lanes, lineoffsets=[0, 1], linelengths=0.75, linewidths=[0.9, 0.6],
                 colors=[DROP_COLOUR, "0.6"])
    ax.set_yticks([0, 1], [f"dropped ({len(tl.dropped)})", f"delivered ({len(tl.delivered)})"])
    ax.set_ylim(-0.6, 1.6)
    ax.grid(False, axis="y")


def plot_timeline(run: RunFolder, path: Path | None = None) -> Path | None:
    """``timeline.png``: CPU, memory and throttling per group over the run, with caps, phases and drops.

    None when the run folder holds neither telemetry nor frame events.
    """
    tl = _timeline_data(run)
    if tl is None:
        return None
    span = _span(tl)
    binding = (run.result.get("cap_binding") or {}).get("cpu", True)
    gpu = _has(tl.groups, "gpu_util_pct") or _has(tl.groups, "gpu_mem_mb")
    disk = _any_cap(tl.phases, ("disk_read_mbps", "disk_write_mbps")) or _has(tl.groups, "read_mb", DISK_PANEL_MB) \
        or _has(tl.groups, "write_mb", DISK_PANEL_MB)
    kinds = ["cpu", "mem", "thr"] + (["disk"] if disk else []) + (["gpu"] if gpu else [])
    heights = [2.2, 1.5, 1.1] + [1.2] * (len(kinds) - 3) + [0.55]
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(11, 1.25 + sum(heights)), layout="constrained")
        axes = list(fig.subplots(len(heights), 1, sharex=True, height_ratios=heights))
        for kind, ax in zip(kinds, axes):
            _draw_panel(kind, ax, tl, span, binding)
        _frame_strip(axes[-1], tl)
        _mark_phases(axes, tl)
        axes[-1].set_xlabel("time since the deadline clock's start (s)")
        axes[0].set_xlim(*span)
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0, frameon=False)
        fig.suptitle(f"{run.name}: resource timeline\n{_run_line(run.result)}", fontsize=10)
        return _save(fig, path or run.path / "timeline.png")


def _draw_panel(kind: str, ax: Axes, tl: Timeline, span: tuple[float, float], binding: bool) -> None:
    if kind == "cpu":
        _plot_rates(ax, tl, "cpu_s", fallback="cpu_cores")
        _plot_cap(ax, tl, "cpu", span, "CPU cap" + ("" if binding else " (above host cores)"))
        ax.set_ylabel("CPU (cores)")
        ax.set_ylim(bottom=0)
    elif kind == "mem":
        _plot_levels(ax, tl, "mem_mb")
        if _plot_cap(ax, tl, "memory_mb", span, "memory cap"):
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0, frameon=False)
        ax.set_ylabel("memory (MB)")
        ax.set_ylim(bottom=0)
    elif kind == "thr":
        _plot_rates(ax, tl, "throttled_s")
        ax.set_ylabel("throttled\n(s per s)")
        ax.set_ylim(bottom=0)
        if not _has(tl.groups, "throttled_s", 1e-6):
            ax.text(0.5, 0.5, "no CPU throttling", transform=ax.transAxes, ha="center", va="center", color="0.45")
    elif kind == "disk":
        for i, (name, g) in enumerate(tl.groups.items()):
            for col, ls in (("read_mb", "-"), ("write_mb", "--")):
                t, rate = counter_rate(g["t"], g.get(col, np.full(len(g["t"]), np.nan)))
                if len(t) and np.isfinite(rate).any():
                    ax.plot(t - tl.t0, rate, color=_colour(i), ls=ls, lw=1.1, drawstyle="steps-pre",
                            label=f"{name} {col[:-3]}")
        _plot_cap(ax, tl, "disk_read_mbps", span, "read cap")
        _plot_cap(ax, tl, "disk_write_mbps", span, "write cap")
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0, frameon=False)
        ax.set_ylabel("disk (MB/s)")
        ax.set_ylim(bottom=0)
    elif kind == "gpu":
        _plot_levels(ax, tl, "gpu_util_pct")
        ax.set_ylabel("GPU use (%)")
        ax.set_ylim(0, 105)
        if _has(tl.groups, "gpu_mem_mb"):
            twin = ax.twinx()
            for i, (name, g) in enumerate(tl.groups.items()):
                if np.isfinite(g.get("gpu_mem_mb", np.zeros(0))).any():
                    twin.plot(g["t"] - tl.t0, g["gpu_mem_mb"], color=_colour(i), ls=":", lw=1.1)
            _plot_cap(twin, tl, "gpu_memory_mb", span, "GPU memory cap")
            twin.set_ylabel("GPU memory (MB, dotted)")
            twin.grid(False)


def _run_line(result: dict[str, Any]) -> str:
    """One line of the run's numbers, so a plot read on its own says how the run ended."""
    if not result:
        return "no summary"
    parts = [str(result.get("outcome", "?"))]
    if isinstance(result.get("frame_loss_pct"), (int, float)):
        parts.append(f"frame loss {result['frame_loss_pct']:.1f} % ({result.get('dropped', '?')} of "
                     f"{result.get('selected', '?')} dropped)")
    parts.append(f"K {result.get('poses', '?')} poses")
    parts.append(f"ATE {_fmt(result.get('ate_m'), ' m')}")
    parts.append(f"SPE {_fmt(result.get('spe_m'), ' m')}")
    caps = result.get("caps") or {}
    if caps:
        parts.append("caps " + ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                                          for k, v in caps.items()))
    line = "; ".join(parts)
    if result.get("failure"):
        line += f"\nfailure: {str(result['failure'])[:110]}"
    return line


# --------------------------------------------------------------------------- per run: trajectory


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


def _trajectory_data(run: RunFolder) -> TrajectoryData | None:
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
    data = _trajectory_data(run)
    if data is None:
        return None
    est = data.est if data.est is not None else np.zeros((0, 8))
    gt = data.gt
    origin = data.window[0] if data.window else (gt[0, 0] if gt is not None and len(gt) else est[0, 0])
    breaks = len(pose_gaps(est[:, 0], data.max_gap, data.window))
    gaps = pose_gaps(est[:, 0], SHADE_FRAMES * data.interval, data.window)
    with matplotlib.rc_context(STYLE):
        fig = Figure(figsize=(12, 5.6), layout="constrained")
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
        fig.suptitle(f"{run.name}: {what}\nATE {_fmt(r.get('ate_m'), ' m')} \u00b7 "
                     f"SPE {_fmt(r.get('spe_m'), ' m')} \u00b7 K {r.get('poses', len(est))} poses \u00b7 "
                     f"pose gaps: {breaks} over {GAP_FRAMES:g} frames (not joined), {len(gaps)} over "
                     f"{SHADE_FRAMES:g} (shaded), longest {longest:.2f} s" + _failure_note(r), fontsize=10)
        return _save(fig, path or run.path / "trajectory.png")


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


# --------------------------------------------------------------------------- per experiment: metrics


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
                _metric_line(ax, x, [by_col.get(c) for c in cols], key, _colour(i),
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
        notes = "; ".join(table.notes)
        fig.suptitle(f"{table.experiment} on {table.dataset}: frame loss, ATE and SPE against the constraint"
                     + (f"\n{notes}" if notes else ""), fontsize=10)
        return _save(fig, path)


def _metric_line(ax: Axes, x: np.ndarray, cells: list[dict[str, Any] | None], key: str, colour: str,
                 label: str | None, lane: int = 0) -> None:
    failed = np.array([bool(c and c.get("failed")) for c in cells])
    values = np.array([_num(c.get(key)) if c else math.nan for c in cells])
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
        vals = [_num(r.get(key)) for r in runs]
        vals = [v for v in vals if math.isfinite(v)]
        for j, v in enumerate(vals):
            xs.append(float(xi) + 0.05 * lane + (0.12 * (j - (len(vals) - 1) / 2) / max(len(vals) - 1, 1)))
            ys.append(v)
    return np.array(xs), np.array(ys)


def _num(v: Any) -> float:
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


# --------------------------------------------------------------------------- the whole folder


def find_runs(results_dir: Path, cells: list[dict[str, Any]]) -> list[RunFolder]:
    """Every run folder under ``results_dir/runs``: those the cells name, then any without a cell
    (a session cut short), described by their own ``summary.json``.

    Folders are found relative to ``results_dir``, never through the absolute
    paths in the results, so a copied folder redraws into itself.
    """
    results_dir = Path(results_dir)
    found: dict[Path, RunFolder] = {}
    for cell in cells:
        key = str(cell.get("key", ""))
        for k, result in enumerate(cell.get("run_results") or [], 1):
            repeat = (result.get("labels") or {}).get("repeat") or k
            path = _run_dir(results_dir, key, result, int(repeat))
            if path is not None and path not in found:
                found[path] = RunFolder(path, result, key, str(cell.get("column", "")), int(repeat))
    known = {p.resolve() for p in found}
    for path in sorted((results_dir / "runs").glob("*/*")):
        if path.is_dir() and path.resolve() not in known:
            summary = _read_json(path / "summary.json")
            labels = summary.get("labels") or {}
            repeat = labels.get("repeat") or _repeat_from_name(path.name)
            found[path] = RunFolder(path, summary, str(labels.get("cell") or path.parent.name),
                                    str(labels.get("column", "")), repeat)
    return list(found.values())


def _repeat_from_name(name: str) -> int | None:
    return int(name[1:]) if name.startswith("r") and name[1:].isdigit() else None


def _run_dir(results_dir: Path, key: str, result: dict[str, Any], repeat: int) -> Path | None:
    path = results_dir / "runs" / key / f"r{repeat}"
    if path.is_dir():
        return path
    summary = (result.get("artifacts") or {}).get("summary")
    if summary:
        parts = Path(summary).parts
        if "runs" in parts:
            i = len(parts) - 1 - parts[::-1].index("runs")
            path = results_dir.joinpath(*parts[i:-1])
            if path.is_dir():
                return path
    return None


def _attempt(draw: Callable[..., Path | None], *args: Any, what: str) -> Path | None:
    """A plot that fails is reported and skipped: the tables and the other plots still get written."""
    try:
        return draw(*args)
    except Exception as exc:  # noqa: BLE001 - never let a picture fail a session
        warnings.warn(f"slamsqueeze plots: {what}: {type(exc).__name__}: {exc}", stacklevel=2)
        return None


def write_all(results_dir: Path, cells: list[dict[str, Any]]) -> list[Path]:
    """Every run's timeline and trajectory, and each experiment's metrics, into the results folder.

    Returns the files written; runs or experiments without the files a plot
    needs are skipped.
    """
    results_dir = Path(results_dir)
    written: list[Path] = []
    for run in find_runs(results_dir, cells):
        for draw in (plot_timeline, plot_trajectory):
            if (path := _attempt(draw, run, what=f"{draw.__name__} {run.path}")) is not None:
                written.append(path)
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for cell in cells:
        exp = (cell.get("labels") or {}).get("experiment") or "results"
        groups.setdefault((exp, str(cell.get("dataset", ""))), []).append(cell)
    for (exp, dataset), group in sorted(groups.items()):
        path = results_dir / "plots" / f"{_stem(f'{exp}-{dataset}')}-metrics.png"
        if (out := _attempt(plot_experiment, group, path, what=f"plot_experiment {path}")) is not None:
            written.append(out)
    return written


__all__ = [
    "GAP_FRAMES", "RunFolder", "counter_rate", "find_runs", "frame_interval", "plot_experiment", "plot_timeline",
    "plot_trajectory", "pose_gaps", "read_telemetry", "split_at_gaps", "with_breaks", "write_all",
]
