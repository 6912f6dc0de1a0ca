"""Plots from a results folder: the PNGs exist and are images, missing files are skipped, gaps stay open.

The folder is built here in the layout a session writes (``cells/*.json``,
``runs/<cell>/r<k>/``) with numbers shaped like a real E1/E6 run: 30 Hz frames,
telemetry for the SLAM group and one workload, three phases, drops, and a
stretch of the trajectory without poses.
"""

from __future__ import annotations

import json
import math
import struct
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pytest_slamsqueeze.reporting import plots, report

RATE = 30.0
FRAMES = 60
T0 = 100.3  # monotonic clock start
STAMP0 = 1000.0  # dataset stamps
GAP = range(20, 36)  # frames whose poses are missing in successful runs
PHASES = [
    {"phase": "clean", "t": T0, "caps": {}, "first_frame": 0, "last_frame": 19, "frames": 20,
     "received_pct": 100.0, "posed_pct": 85.0},
    {"phase": "squeeze", "t": T0 + 0.7, "caps": {"cpu": 0.5}, "first_frame": 20, "last_frame": 39, "frames": 20,
     "received_pct": 35.0, "posed_pct": 0.0},
    {"phase": "released", "t": T0 + 1.3, "caps": {}, "first_frame": 40, "last_frame": 59, "frames": 20,
     "received_pct": 100.0, "posed_pct": 100.0},
]


# --------------------------------------------------------------------------- a fake results folder


def _tum(path: Path, stamps: np.ndarray, xyz: np.ndarray) -> None:
    lines = [f"{t:.6f} {x:.6f} {y:.6f} {z:.6f} 0 0 0 1" for t, (x, y, z) in zip(stamps, xyz)]
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


def _circle(stamps: np.ndarray) -> np.ndarray:
    a = (stamps - STAMP0) * 1.5
    return np.stack([np.cos(a), np.sin(a), 0.1 * a], axis=1)


def _write_telemetry(path: Path) -> None:
    rows = ["t,group,cpu_s,cpu_cores,throttled_s,nr_throttled,mem_mb,read_mb,write_mb,gpu_util_pct,gpu_mem_mb"]
    cum = {"slam": 0.0, "stress-cpu": 0.0}
    thr = 0.0
    for k in range(60):
        t = T0 - 0.4 + 0.05 * k
        squeezed = PHASES[1]["t"] <= t < PHASES[2]["t"]
        cum["slam"] += 0.05 * (0.5 if squeezed else 1.6)
        thr += 0.03 if squeezed else 0.0
        rows.append(f"{t:.6f},slam,{cum['slam']:.6f},,{thr:.6f},{k},{20 + k:.3f},0.000,0.000,,")
        if squeezed:  # the workload only exists in its phase
            cum["stress-cpu"] += 0.05 * 2.0
            rows.append(f"{t:.6f},stress-cpu,{cum['stress-cpu']:.6f},2.0,0,0,5.000,0.000,0.000,,")
    path.write_text("\n".join(rows) + "\n")


def _frames(failed: bool) -> tuple[list[int], list[int]]:
    delivered = [i for i in range(FRAMES) if i % 3 == 0 or not (20 <= i < 40)]
    delivered = [i for i in delivered if not failed or i < 30]
    return delivered, [i for i in range(FRAMES) if i not in delivered]


def _write_events(run: Path, failed: bool) -> None:
    delivered, dropped = _frames(failed)
    ev = ["event,index,stamp,arrival_s,time_s,state,pose_valid", f"ready,,,,{T0:.6f},,"]
    log = ["index,stamp,status,arrival_s,handoff_s,next_request_s,state,pose_valid"]
    for i in range(FRAMES):
        stamp, arrival = STAMP0 + i / RATE, T0 + i / RATE
        if i in delivered:
            ev += [f"deliver,{i},{stamp:.6f},{arrival:.6f},{arrival:.6f},,",
                   f"done,{i},{stamp:.6f},,{arrival + 0.02:.6f},OK,1"]
            log.append(f"{i},{stamp:.9f},delivered,{i / RATE:.6f},{i / RATE:.6f},{i / RATE + 0.02:.6f},OK,1")
        else:
            ev.append(f"drop,{i},{stamp:.6f},{arrival:.6f},{arrival + 2 / RATE:.6f},,")
            log.append(f"{i},{stamp:.9f},dropped,{i / RATE:.6f},{i / RATE + 2 / RATE:.6f},,,0")
    ev.append(f"end,,,,{T0 + FRAMES / RATE + 0.1:.6f},,")
    (run / "events.csv").write_text("\n".join(ev) + "\n")
    (run / "droplog.csv").write_text("\n".join(log) + "\n")


def _run_result(key: str, column: str, repeat: int, failed: bool) -> dict[str, Any]:
    delivered, dropped = _frames(failed)
    return {
        "run_id": f"1-2-{repeat}", "system": "fakeslam", "sensor": "rgbd", "dataset": "synthetic:/data/syn",
        "labels": {"cell": key, "column": column, "experiment": "E6", "repeat": repeat},
        "outcome": "failed" if failed else "succeeded", "failure": "lost tracking for good" if failed else None,
        "selected": FRAMES, "delivered": len(delivered), "dropped": len(dropped),
        "frame_loss_pct": 100.0 * len(dropped) / FRAMES, "poses": 0 if failed else len(delivered) - 5,
        "ate_m": None if failed else 0.04, "spe_m": None if failed else 0.05,
        "caps": {"cpu": 0.5}, "cap_binding": {"cpu": True},
        "telemetry": {"slam": {"cpu_mean_cores": 1.2}}, "phases": PHASES,
        # absolute paths from the machine that ran it: the plots must not follow them
        "artifacts": {"summary": f"/elsewhere/.slamsqueeze/old/runs/{key}/r{repeat}/summary.json"},
    }


def _write_run(run: Path, result: dict[str, Any], failed: bool, complete: bool = True) -> None:
    run.mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps(result))
    (run / "spec.json").write_text(json.dumps({"deadline": {"rate_hz": RATE, "enabled": True}}))
    if not complete:  # a run that died before streaming anything
        return
    _write_telemetry(run / "telemetry.csv")
    _write_events(run, failed)
    sel = STAMP0 + np.arange(FRAMES) / RATE
    gt_t = np.arange(STAMP0 - 1.0, sel[-1] + 1.0, 0.01)
    _tum(run / "groundtruth.txt", gt_t, _circle(gt_t))
    posed = np.array([] if failed else [sel[i] for i in _frames(False)[0] if i not in GAP and i >= 3])
    est = _circle(posed) + 0.01 if len(posed) else np.zeros((0, 3))
    _tum(run / "trajectory.txt", posed, est - 0.5)
    _tum(run / "trajectory_aligned.txt", posed, est)


def _cell(key: str, column: str, index: int, failed: bool) -> dict[str, Any]:
    runs = [_run_result(key, column, k, failed) for k in (1, 2)]
    return {
        "key": key, "system": "fakeslam", "dataset": "synthetic:syn", "column": column,
        "labels": {"experiment": "E6", "column_index": index, "sensor": "rgbd", "caps": {"cpu": 0.5},
                   "deadline": True, "cap_binding": {"cpu": True}},
        "failed": failed, "frame_loss_pct": runs[0]["frame_loss_pct"],
        "ate_m": None if failed else 0.04, "spe_m": None if failed else 0.05, "poses": runs[0]["poses"],
        "cpu_mean_cores": 1.2, "entry": "", "failures": [], "runs": [r["run_id"] for r in runs], "run_results": runs,
    }


@pytest.fixture
def results(tmp_path: Path) -> Path:
    root = tmp_path / "session"
    (root / "cells").mkdir(parents=True)
    for key, column, index, failed in (("fakeslam-rgbd-syn-clean", "clean", 0, False),
                                       ("fakeslam-rgbd-syn-squeeze", "squeeze", 1, True)):
        cell = _cell(key, column, index, failed)
        (root / "cells" / f"{key}.json").write_text(json.dumps(cell))
        for k, result in enumerate(cell["run_results"], 1):
            _write_run(root / "runs" / key / f"r{k}", result, failed, complete=not (failed and k == 2))
    return root


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _plot_warnings(record: list[warnings.WarningMessage]) -> list[str]:
    return [str(w.message) for w in record if str(w.message).startswith("slamsqueeze plots")]


# --------------------------------------------------------------------------- the folder


def test_write_all_draws_every_kind(results: Path) -> None:
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        written = plots.write_all(results, report.load_cells(results))
    assert _plot_warnings(record) == []
    names = {p.relative_to(results).as_posix() for p in written}
    ok, bad = "runs/fakeslam-rgbd-syn-clean", "runs/fakeslam-rgbd-syn-squeeze"
    assert names == {
        f"{ok}/r1/timeline.png", f"{ok}/r1/trajectory.png", f"{ok}/r2/timeline.png", f"{ok}/r2/trajectory.png",
        f"{bad}/r1/timeline.png", f"{bad}/r1/trajectory.png",  # r2 died before writing anything
        "plots/E6-synthetic_syn-metrics.png",
    }
    for path in written:
        w, h = _png_size(path)
        assert 600 <= w <= 2500 and 300 <= h <= 2000, (path, w, h)
        assert path.stat().st_size > 10_000


def test_a_session_draws_only_the_runs_worth_a_look(results: Path) -> None:
    """--squeeze-plots failed (the default): the failed cell's runs and a succeeded run with a warning get
    their pair; a clean succeeded run gets none; the metrics plot is always drawn; none draws nothing."""
    ok, bad = "runs/fakeslam-rgbd-syn-clean", "runs/fakeslam-rgbd-syn-squeeze"
    cell = json.loads((results / "cells" / "fakeslam-rgbd-syn-clean.json").read_text())
    cell["run_results"][1]["warnings"] = ["host not quiet: 0.40 cores used outside the run's groups"]
    (results / "cells" / "fakeslam-rgbd-syn-clean.json").write_text(json.dumps(cell))
    written = plots.write_all(results, report.load_cells(results), "failed")
    assert {p.relative_to(results).as_posix() for p in written} == {
        f"{ok}/r2/timeline.png", f"{ok}/r2/trajectory.png", f"{bad}/r1/timeline.png", f"{bad}/r1/trajectory.png",
        "plots/E6-synthetic_syn-metrics.png",
    }
    assert not (results / ok / "r1" / "timeline.png").exists()
    assert plots.write_all(results, report.load_cells(results), "none") == []
    with pytest.raises(ValueError, match="runs_drawn: 'some' is not one of all, failed, none"):
        plots.write_all(results, [], "some")
    # the report CLI draws every run later, from the same files
    assert report.report_main([str(results)]) == 0
    assert (results / ok / "r1" / "timeline.png").is_file()


def test_report_write_all_includes_the_plots(results: Path) -> None:
    written = report.write_all(results)
    assert results / "plots" / "E6-synthetic_syn-metrics.png" in written
    assert results / "runs" / "fakeslam-rgbd-syn-clean" / "r1" / "timeline.png" in written


def test_missing_optional_files_are_skipped(results: Path) -> None:
    run = results / "runs" / "fakeslam-rgbd-syn-clean" / "r1"
    for name in ("groundtruth.txt", "trajectory_aligned.txt", "events.csv"):
        (run / name).unlink()
    run2 = results / "runs" / "fakeslam-rgbd-syn-clean" / "r2"
    (run2 / "trajectory_aligned.txt").unlink()
    (run2 / "telemetry.csv").unlink()
    (results / "runs" / "fakeslam-rgbd-syn-squeeze" / "r1" / "droplog.csv").write_text("index,stamp\n")
    (results / "runs" / "empty-cell" / "r1").mkdir(parents=True)
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        written = plots.write_all(results, report.load_cells(results))
    assert _plot_warnings(record) == []
    names = {p.relative_to(results).as_posix() for p in written}
    # events.csv gone: the droplog's times still give the drops; no ground truth: the estimate alone
    assert {"runs/fakeslam-rgbd-syn-clean/r1/timeline.png", "runs/fakeslam-rgbd-syn-clean/r1/trajectory.png",
            "runs/fakeslam-rgbd-syn-clean/r2/timeline.png", "runs/fakeslam-rgbd-syn-clean/r2/trajectory.png"} <= names
    assert not any(n.startswith("runs/empty-cell") for n in names)
    data = plots.trajectory_data(plots.RunFolder(run2, {"sensor": "rgbd"}))
    assert data is not None and data.est_label == "estimate (aligned here)"
    # trajectory.txt is shifted by 0.5 m; aligned here it lies on the ground truth again
    assert np.allclose(data.est[:, 1:4], _circle(data.est[:, 0]), atol=5e-3)


def test_no_cells_and_no_runs_writes_nothing(tmp_path: Path) -> None:
    (tmp_path / "cells").mkdir()
    assert plots.write_all(tmp_path, []) == []


def test_runs_without_a_cell_are_still_drawn(results: Path) -> None:
    orphan = results / "runs" / "cut-short" / "r1"
    orphan.mkdir(parents=True)
    _write_telemetry(orphan / "telemetry.csv")
    runs = {r.path: r for r in plots.find_runs(results, [])}
    assert orphan in runs and runs[orphan].cell == "cut-short" and runs[orphan].repeat == 1
    assert plots.plot_timeline(runs[orphan]) == orphan / "timeline.png"


def test_run_folders_are_found_inside_the_results_folder(results: Path) -> None:
    runs = plots.find_runs(results, report.load_cells(results))
    assert all(results in r.path.parents for r in runs)
    assert {(r.cell, r.repeat) for r in runs} == {("fakeslam-rgbd-syn-clean", 1), ("fakeslam-rgbd-syn-clean", 2),
                                                  ("fakeslam-rgbd-syn-squeeze", 1), ("fakeslam-rgbd-syn-squeeze", 2)}


# --------------------------------------------------------------------------- helpers


def test_split_at_gaps() -> None:
    dt = 1 / RATE
    stamps = np.array([0, 1, 2, 3, 8, 9, 20]) * dt
    parts = plots.split_at_gaps(stamps, 2.5 * dt)
    assert [(s.start, s.stop) for s in parts] == [(0, 4), (4, 6), (6, 7)]
    assert plots.split_at_gaps(np.array([]), 0.1) == []
    assert [(s.start, s.stop) for s in plots.split_at_gaps(np.array([5.0]), 0.1)] == [(0, 1)]
    # two frames apart (one lost frame) is still one segment; three is a gap
    assert len(plots.split_at_gaps(np.array([0, 2, 4]) * dt, 2.5 * dt)) == 1
    assert len(plots.split_at_gaps(np.array([0, 3]) * dt, 2.5 * dt)) == 2


def test_with_breaks_puts_nan_in_each_gap() -> None:
    t, y = plots.with_breaks(np.array([0.0, 0.1, 1.0, 1.1]), np.arange(8.0).reshape(4, 2), 0.25)
    assert np.isnan(t[2]) and np.isnan(y[2]).all() and len(t) == 5
    assert np.array_equal(y[[0, 1, 3, 4]], np.arange(8.0).reshape(4, 2))


def test_pose_gaps_include_the_ends_of_the_selection() -> None:
    stamps = np.array([1.0, 1.1, 2.0, 2.1])
    assert plots.pose_gaps(stamps, 0.25, window=(0.0, 3.0)) == [(0.0, 1.0), (1.1, 2.0), (2.1, 3.0)]
    assert plots.pose_gaps(stamps, 0.25) == [(1.1, 2.0)]
    assert plots.pose_gaps(np.array([]), 0.25, window=(0.0, 3.0)) == [(0.0, 3.0)]


def test_frame_interval_prefers_the_selection_stamps() -> None:
    log = [{"stamp": STAMP0 + i / 30} for i in range(10)]
    assert plots.frame_interval(log, {"deadline": {"rate_hz": 10}}) == pytest.approx(1 / 30)
    assert plots.frame_interval([], {"deadline": {"rate_hz": 10}}) == pytest.approx(0.1)
    assert plots.frame_interval([], {}, np.array([0.0, 0.05, 0.1])) == pytest.approx(0.05)
    assert plots.frame_interval([], {}) is None


def test_counter_rate_averages_fast_samples_and_refuses_resets() -> None:
    t = np.arange(0, 2.0, 0.01)
    cpu = 0.5 * t
    t_end, rate = plots.counter_rate(t, cpu, min_dt=0.1)
    assert np.allclose(rate, 0.5) and np.all(np.diff(t_end)[:-1] >= 0.099)  # the tail may be shorter
    cpu[100:] -= 0.6  # a new cgroup: the counter starts again
    _, rate = plots.counter_rate(t, cpu, min_dt=0.1)
    assert np.isnan(rate).sum() == 1 and np.allclose(rate[np.isfinite(rate)], 0.5)


def test_cap_steps_follow_the_phases() -> None:
    xs, ys = plots.caps_steps(PHASES, "cpu", T0, (-0.4, 2.5))
    assert xs.tolist() == pytest.approx([-0.4, 0.7, 1.3, 2.5])
    assert math.isnan(ys[0]) and ys[1] == 0.5 and math.isnan(ys[2])
    assert plots.caps_steps(PHASES, "memory_mb", T0, (0, 1)) is None


def test_read_telemetry_puts_slam_first(results: Path) -> None:
    groups = plots.read_telemetry(results / "runs" / "fakeslam-rgbd-syn-clean" / "r1" / "telemetry.csv")
    assert list(groups) == ["slam", "stress-cpu"]
    assert np.isnan(groups["slam"]["cpu_cores"]).all() and 10 <= len(groups["stress-cpu"]["t"]) <= 12
    assert plots.read_telemetry(results / "missing.csv") == {}


@pytest.mark.parametrize("columns, length", [(9, 24), (9, 120), (3, 120), (40, 20)])
def test_experiment_plot_fits_any_number_of_columns_without_warnings(tmp_path: Path, columns: int,
                                                                     length: int) -> None:
    """E2's nine-column search table (and longer labels, more columns): no layout warning, every tick."""
    cells = [_cell(f"k{i}", (f"{i} cores: {3 * i} workers " * 20)[:length], i, i == 4) for i in range(columns)]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        path = plots.plot_experiment(cells, tmp_path / "metrics.png")
    assert path is not None and _png_size(path)[0] >= 600


def test_experiment_plot_shows_every_run_beside_the_mean() -> None:
    cell = _cell("k", "clean", 0, False)
    for run, ate in zip(cell["run_results"], (0.02, 0.06)):
        run["ate_m"] = ate
    failed = _cell("f", "squeeze", 1, True)
    xs, ys = plots.run_points(np.arange(2), [cell, failed], "ate_m")
    assert sorted(ys) == [0.02, 0.06] and all(abs(x) < 0.2 for x in xs)  # a failed run has no accuracy
    xs, ys = plots.run_points(np.arange(2), [cell, failed], "frame_loss_pct")
    assert len(ys) == 4 and sum(1 for x in xs if x > 0.5) == 2  # ...but its frame loss counts


def _overlaps(a: Any, b: Any) -> bool:
    return a.x0 < b.x1 - 1 and b.x0 < a.x1 - 1 and a.y0 < b.y1 - 1 and b.y0 < a.y1 - 1


def _assert_laid_out(fig: Any) -> None:
    """Every axes' decorations lie inside the figure and clear of every other axes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    renderer = FigureCanvasAgg(fig).get_renderer()
    page = fig.bbox
    boxes = [(ax, ax.get_window_extent(renderer), ax.get_tightbbox(renderer)) for ax in fig.axes]
    for ax, box, reach in boxes:
        assert reach.x0 >= page.x0 - 1 and reach.y0 >= page.y0 - 1, (ax, reach, page)
        assert reach.x1 <= page.x1 + 1 and reach.y1 <= page.y1 + 1, (ax, reach, page)
        assert box.width >= 0.4 * fig.dpi - 1 and box.height >= 0.4 * fig.dpi - 1, (ax, box)
        for other, other_box, _ in boxes:
            if other is not ax and not other_box.overlaps(box):  # a twin shares its box
                for part in (ax.yaxis.get_tightbbox(renderer), ax.xaxis.get_tightbbox(renderer), ax.get_legend()):
                    part = part.get_window_extent(renderer) if hasattr(part, "get_frame") else part
                    if part is not None:
                        assert not _overlaps(part, other_box), (ax, part, other, other_box)
    title = fig._suptitle.get_window_extent(renderer)
    assert all(not _overlaps(title, reach) for _, _, reach in boxes) and title.y1 <= page.y1 + 1


@pytest.mark.parametrize("label", ["x", "a much longer label " * 4])
def test_fit_margins_keeps_every_decoration_inside_the_figure_and_off_the_other_axes(label: str) -> None:
    """The per-run plots' one-pass layout: long tick labels, a legend beside and one above the axes, a
    three-line title and a spanning axes all fit; decorations too wide for the figure make it grow."""
    from matplotlib.figure import Figure

    from pytest_slamsqueeze.reporting.plotkit import fit_margins

    fig = Figure(figsize=(8, 5))
    grid = fig.add_gridspec(3, 2, width_ratios=[1.0, 1.25])
    span = fig.add_subplot(grid[:, 0])
    span.plot([0, 1e5], [0, 1e5], label=label)
    span.set_ylabel("y (m)\nsecond line")
    span.set_title("a title over the spanning axes")
    right = [fig.add_subplot(grid[i, 1]) for i in range(3)]
    for i, ax in enumerate(right):
        ax.plot([0, 1], [0, 10 ** (i + 3)], label=f"{label} {i}")
        ax.set_yticks([0, 10 ** (i + 3)], ["zero", f"{label} top"])
    right[0].legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), ncols=2, frameon=False)
    right[1].legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), frameon=False)
    right[-1].set_xlabel("time (s)")
    fig.suptitle("line one\nline two\n" + label)
    fit_margins(fig)
    _assert_laid_out(fig)
    if len(label) > 1:
        assert fig.get_size_inches()[0] > 8  # the long labels left the axes no room at 8 inches


def test_the_run_plots_fit_a_long_workload_name(results: Path) -> None:
    """A timeline's legend of long group names beside the axes, laid out without constrained layout."""
    import matplotlib.figure

    folder = results / "runs" / "fakeslam-rgbd-syn-clean" / "r1"
    text = (folder / "telemetry.csv").read_text().replace("stress-cpu", "stress-cpu-with-a-long-workload-name")
    (folder / "telemetry.csv").write_text(text)
    seen: list[Any] = []
    real = matplotlib.figure.Figure.savefig

    def keep(fig: Any, *args: Any, **kwargs: Any) -> None:
        seen.append(fig)
        real(fig, *args, **kwargs)

    run = next(r for r in plots.find_runs(results, report.load_cells(results)) if r.path == folder)
    with pytest.MonkeyPatch.context() as mp, warnings.catch_warnings():
        warnings.simplefilter("error")
        mp.setattr(matplotlib.figure.Figure, "savefig", keep)
        assert plots.plot_timeline(run) is not None and plots.plot_trajectory(run) is not None
    assert len(seen) == 2
    for fig in seen:
        assert fig.get_layout_engine() is None
        _assert_laid_out(fig)
