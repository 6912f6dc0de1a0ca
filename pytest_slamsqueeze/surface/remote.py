"""Cells from other hosts: every worker's cells travel back to the controller over xdist's channel.

A pytest-xdist worker on another machine (``--tx ssh=...``) cannot write into
the controller's results folder, so each worker keeps its own and, when it
finishes, hands its cells (with every run's result and the run folders' small
files: events, drop log, telemetry, trajectories) to the controller through
``config.workeroutput``. The controller writes them into its one results
folder, so the table, JUnit and plots hold every host's cells, each labelled
with its host (``SLAMSQUEEZE_HOST``, else the machine's name; a ``--tx``
spec can set it: ``popen//chdir=/tmp/a//env:SLAMSQUEEZE_HOST=board1``).
A worker on the controller's own host writes into the shared folder directly.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any

KEY = "slamsqueeze_cells"
HOST_KEY = "slamsqueeze_host"
MAX_FILE = 4 * 2**20  # larger artifacts stay on their host (their paths are in the run result)
SENT = ("summary.json", "spec.json", "status.json", "events.csv", "droplog.csv", "telemetry.csv", "trajectory.txt",
        "trajectory_aligned.txt", "groundtruth.txt", "poses_live.txt", "runner.log")


def host_label() -> str:
    return os.environ.get("SLAMSQUEEZE_HOST") or platform.node()


def _run_folder(results_dir: Path, run: dict[str, Any]) -> Path | None:
    summary = (run.get("artifacts") or {}).get("summary")
    if not summary:
        return None
    path = Path(summary).parent
    try:
        path.relative_to(results_dir / "runs")
    except ValueError:
        return None
    return path


def payload(results_dir: Path, cells: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """What a worker sends: each cell's dict and, per run, its small files by path under ``runs/``."""
    results_dir = Path(results_dir)
    out = []
    for cell in cells:
        files: dict[str, bytes] = {}
        for run in cell.get("run_results") or []:
            folder = _run_folder(results_dir, run)
            if folder is None:
                continue
            for name in SENT:
                p = folder / name
                if p.is_file() and p.stat().st_size <= MAX_FILE:
                    files[str(p.relative_to(results_dir))] = p.read_bytes()
        out.append({"cell": cell, "files": files})
    return out


def receive(results_dir: Path, items: list[dict[str, Any]], host: str) -> list[str]:
    """Write a worker's cells and run files into the controller's folder; returns the cell files written.

    The cells and run folders of another host get ``@host`` in their names, so the same cell from
    two hosts (``--dist each``) keeps both; the run results' artifact paths are pointed at the copies.
    """
    results_dir = Path(results_dir)
    root = results_dir.resolve()
    tag = "@" + "".join(c if c.isalnum() or c in "._-" else "-" for c in host)
    written = []
    for item in items:
        cell = item["cell"]
        moved: dict[str, str] = {}
        for rel, data in (item.get("files") or {}).items():
            parts = Path(rel).parts  # runs/<cell folder>/r<k>/<file>
            new_rel = Path(parts[0], parts[1] + tag, *parts[2:]) if len(parts) >= 3 and parts[0] == "runs" else Path(rel)
            target = (results_dir / new_rel).resolve()
            if root not in target.parents:  # a path that would leave the results folder
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
            moved[rel] = str(target)
        for run in cell.get("run_results") or []:
            arts = run.get("artifacts") or {}
            for name, path in list(arts.items()):
                p = Path(path)
                if "runs" in p.parts:
                    i = len(p.parts) - 1 - p.parts[::-1].index("runs")
                    rel = str(Path(*p.parts[i:]))
                    if rel in moved:
                        arts[name] = moved[rel]
        folder = results_dir / "cells"
        folder.mkdir(parents=True, exist_ok=True)
        name = f"{cell.get('uid') or cell['key']}{tag}.json"
        tmp = folder / f".{name}.part"
        tmp.write_text(json.dumps(cell, indent=2, sort_keys=True))
        tmp.replace(folder / name)
        written.append(name)
    return written
