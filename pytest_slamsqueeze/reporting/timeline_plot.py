"""Per run: the resource timeline (CPU, memory, disk, GPU, throttling per group) with caps, phases and drops."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.transforms import blended_transform_factory

from pytest_slamsqueeze.evaluation.results import FrameEvents, read_events
from pytest_slamsqueeze.reporting.plotkit import (CAP_COLOUR, DISK_PANEL_MB, DROP_COLOUR, RunFolder, STYLE, colour,
                                                  counter_rate, fit_margins, fmt, read_droplog, read_telemetry, save,
                                                  with_breaks)


def caps_steps(phases: list[dict[str, Any]], key: str, t0: float,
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


def _plot_levels(ax: Axes, tl: Timeline, col: str) -> None:
    """A level (memory, GPU use) per group, broken where a group has no samples for a while."""
    for i, (name, g) in enumerate(tl.groups.items()):
        v = g.get(col)
        if v is None or not np.isfinite(v).any():
            continue
        t = g["t"] - tl.t0
        gap = 3 * float(np.median(np.diff(t))) if len(t) > 1 else math.inf
        tt, vv = with_breaks(t, v, gap)
        ax.plot(tt, vv, color=colour(i), lw=1.2, label=name)


def _plot_rates(ax: Axes, tl: Timeline, col: str, fallback: str | None = None) -> None:
    for i, (name, g) in enumerate(tl.groups.items()):
        t, rate = counter_rate(g["t"], g.get(col, np.full(len(g["t"]), np.nan)))
        if not np.isfinite(rate).any() and fallback and fallback in g:
            t, rate = g["t"], g[fallback]
        if len(t):
            ax.plot(t - tl.t0, rate, color=colour(i), lw=1.2, label=name,
                    drawstyle="steps-pre")


def _plot_cap(ax: Axes, tl: Timeline, key: str, span: tuple[float, float], label: str) -> bool:
    steps = caps_steps(tl.phases, key, tl.t0, span)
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
        fig = Figure(figsize=(11, 1.25 + sum(heights)))
        axes = list(fig.subplots(len(heights), 1, sharex=True, height_ratios=heights))
        for kind, ax in zip(kinds, axes):
            _draw_panel(kind, ax, tl, span, binding)
        _frame_strip(axes[-1], tl)
        _mark_phases(axes, tl)
        axes[-1].set_xlabel("time since the deadline clock's start (s)")
        axes[0].set_xlim(*span)
        axes[0].legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0, frameon=False)
        fig.suptitle(f"{run.name}: resource timeline\n{_run_line(run.result)}", fontsize=10)
        fit_margins(fig)
        return save(fig, path or run.path / "timeline.png")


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
                    ax.plot(t - tl.t0, rate, color=colour(i), ls=ls, lw=1.1, drawstyle="steps-pre",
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
                    twin.plot(g["t"] - tl.t0, g["gpu_mem_mb"], color=colour(i), ls=":", lw=1.1)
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
    parts.append(f"ATE {fmt(result.get('ate_m'), ' m')}")
    parts.append(f"SPE {fmt(result.get('spe_m'), ' m')}")
    caps = result.get("caps") or {}
    if caps:
        parts.append("caps " + ", ".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                                          for k, v in caps.items()))
    line = "; ".join(parts)
    if result.get("failure"):
        line += f"\nfailure: {str(result['failure'])[:110]}"
    return line
