"""Merge gating: store a session's cells as a named baseline, compare later sessions with it.

A baseline is one JSON file of cell metrics keyed by cell id (system, sensor,
dataset, constraint), so the same test run later, with a changed system or a
changed camera rate, is compared cell for cell. A regression is a metric worse
than the stored one by more than its tolerance (frame loss in percentage
points, ATE and SPE in metres, poses in poses), or a cell that succeeded then
and fails now. Only metrics with a tolerance are compared (poses: none by default).
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.evaluation.results import Cell

METRICS = (("loss", "frame_loss_pct", "%", True), ("ate", "ate_m", "m", True), ("spe", "spe_m", "m", True),
           ("poses", "poses", "", False))  # (tolerance key, attribute, unit, higher is worse)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


def baseline_path(folder: Path, name: str) -> Path:
    if not _NAME.match(name):
        raise ValueError(f"baseline name {name!r}: use letters, digits, '_', '-', '.'")
    return Path(folder) / f"{name}.json"


def save(cells: list[dict[str, Any]], folder: Path, name: str) -> Path:
    path = baseline_path(folder, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"name": name, "saved": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "cells": {c.get("uid", c["key"]): {k: c.get(k) for k in ("failed", "frame_loss_pct", "ate_m", "spe_m", "poses", "entry")}
                      for c in cells}}
    return write_json_atomic(path, data)


def load(folder: Path, name: str) -> dict[str, dict[str, Any]]:
    path = baseline_path(folder, name)
    if not path.is_file():
        raise FileNotFoundError(f"no baseline {name!r} at {path} (store one with --squeeze-save {name})")
    return json.loads(path.read_text())["cells"]


@dataclass
class Comparison:
    key: str
    lines: list[str] = field(default_factory=list)
    regressions: list[str] = field(default_factory=list)

    @property
    def regressed(self) -> bool:
        return bool(self.regressions)

    def message(self) -> str:
        head = f"{self.key}: regressed against the baseline ({', '.join(self.regressions)})"
        return "\n".join([head] + self.lines)

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "lines": self.lines, "regressions": self.regressions}


def compare(cell: Cell, stored: dict[str, Any] | None, tolerance: dict[str, float]) -> Comparison:
    cmp = Comparison(cell.key)
    if stored is None:
        cmp.lines.append("  not in the baseline: nothing to compare")
        return cmp
    if cell.failed and not stored.get("failed"):
        cmp.regressions.append("outcome")
        cmp.lines.append(f"  outcome     succeeded -> failed ({cell.failure})  REGRESSED")
    for key, attr, unit, higher_worse in METRICS:
        old, new = stored.get(attr), getattr(cell, attr)
        if old is None or new is None or key not in tolerance:
            continue
        tol = tolerance[key]
        delta = new - old if higher_worse else old - new
        bad = delta > tol
        if bad:
            cmp.regressions.append(key)
        cmp.lines.append(f"  {key:<10} {old:.4g}{unit} -> {new:.4g}{unit} (worse by {delta:+.4g}{unit}, "
                         f"tolerance {tol:g}{unit})  {'REGRESSED' if bad else 'ok'}")
    return cmp
