"""Plots of a results folder: per run a resource timeline and the trajectory
against ground truth; per experiment frame loss, ATE and SPE against the
constraint, one line per system.

Like the tables, everything is read back from the files a session wrote
(``cells/*.json`` and ``runs/<cell>/r<k>/``), so ``slamsqueeze report DIR``
redraws exactly the same pictures from a copied folder. Optional files that an
older or interrupted run lacks are skipped, never an error.

The per-run timeline (``timeline_plot``), trajectory (``trajectory_plot``) and
per-experiment metrics (``experiment_plot``) each have a module; ``plotkit``
reads the files back and holds the shared helpers; this module finds the runs
and writes every plot of a folder.

Figures are built with matplotlib's object API (``Figure`` saved through the
Agg canvas), never pyplot: drawing at the end of a pytest session then neither
switches the user's backend nor leaves figures open.
"""


from __future__ import annotations

import multiprocessing
import os
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, Callable

from pytest_slamsqueeze.reporting import PLOTS
from pytest_slamsqueeze.reporting.experiment_plot import plot_experiment, run_points
from pytest_slamsqueeze.core.files import read_json
from pytest_slamsqueeze.reporting.plotkit import (GAP_FRAMES, RunFolder, counter_rate, frame_interval, pose_gaps,
                                                  read_telemetry, split_at_gaps, stem, with_breaks)
from pytest_slamsqueeze.reporting.timeline_plot import caps_steps, plot_timeline
from pytest_slamsqueeze.reporting.trajectory_plot import plot_trajectory, trajectory_data


# --------------------------------------------------------------------------- the whole folder

RUNS_PER_JOB = 8  # a worker process costs ~1 s to start (matplotlib's import): worth it from 8 runs each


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
            summary = read_json(path / "summary.json")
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


def _draw_run(run: RunFolder) -> tuple[list[Path], list[str]]:
    """One run's timeline and trajectory (in a worker process, or here): the files, and what failed."""
    paths = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for draw in (plot_timeline, plot_trajectory):
            if (path := _attempt(draw, run, what=f"{draw.__name__} {run.path}")) is not None:
                paths.append(path)
    return paths, [str(w.message) for w in caught]


def _attempt(draw: Callable[..., Path | None], *args: Any, what: str) -> Path | None:
    """A plot that fails is reported and skipped: the tables and the other plots still get written."""
    try:
        return draw(*args)
    except Exception as exc:  # noqa: BLE001 - never let a picture fail a session
        warnings.warn(f"slamsqueeze plots: {what}: {type(exc).__name__}: {exc}", stacklevel=2)
        return None


def worth_a_look(run: RunFolder) -> bool:
    """A run someone will open the pictures of: it failed, was invalid, or carries a warning."""
    r = run.result
    return r.get("outcome") != "succeeded" or r.get("valid") is False or bool(r.get("warnings"))


def write_all(results_dir: Path, cells: list[dict[str, Any]], runs_drawn: str = "all") -> list[Path]:
    """Each experiment's metrics, and the runs' timelines and trajectories, into the results folder.

    ``runs_drawn`` says which runs get their pair: ``all``; ``failed``, only
    those ``worth_a_look`` (a session's default: the pair costs about 1.5 s of
    CPU per run, 6 % of a 25-second run's wall time, after the last test);
    ``none`` draws nothing, not even the metrics. ``slamsqueeze report DIR``
    draws the rest later from the same files. Returns the files written; runs
    or experiments without the files a plot needs are skipped.
    """
    if runs_drawn not in PLOTS:
        raise ValueError(f"runs_drawn: {runs_drawn!r} is not one of {', '.join(PLOTS)}")
    results_dir = Path(results_dir)
    written: list[Path] = []
    if runs_drawn == "none":
        return written
    runs = find_runs(results_dir, cells)
    if runs_drawn == "failed":
        runs = [run for run in runs if worth_a_look(run)]
    jobs = min(len(runs) // RUNS_PER_JOB, len(os.sched_getaffinity(0)))
    if jobs > 1:  # the session's runs are over: its cores are free, and each run's pair takes ~1 s
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            drawn = list(pool.map(_draw_run, runs, chunksize=max(1, len(runs) // (4 * jobs))))
    else:
        drawn = [_draw_run(run) for run in runs]
    for paths, problems in drawn:
        written += paths
        for problem in problems:
            warnings.warn(problem, stacklevel=2)
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for cell in cells:
        exp = (cell.get("labels") or {}).get("experiment") or "results"
        groups.setdefault((exp, str(cell.get("dataset", ""))), []).append(cell)
    for (exp, dataset), group in sorted(groups.items()):
        path = results_dir / "plots" / f"{stem(f'{exp}-{dataset}')}-metrics.png"
        if (out := _attempt(plot_experiment, group, path, what=f"plot_experiment {path}")) is not None:
            written.append(out)
    return written


__all__ = [
    "GAP_FRAMES", "PLOTS", "RunFolder", "caps_steps", "counter_rate", "find_runs", "frame_interval", "plot_experiment",
    "plot_timeline", "plot_trajectory", "pose_gaps", "read_telemetry", "run_points", "split_at_gaps",
    "trajectory_data", "with_breaks", "worth_a_look", "write_all",
]
