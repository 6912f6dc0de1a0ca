"""Merge gating: store a session's cells as a named baseline, compare later sessions with it.

A baseline is one JSON file of cells keyed by cell id (system, sensor,
dataset, constraint), so the same test run later, with a changed system or a
changed camera rate, is compared cell for cell. Each stored cell keeps every
repeat's values, their median and MAD (median absolute deviation), and the
cell's fingerprint: what it was measured on (dataset and ground-truth hashes,
system version and settings, caps, host cores and CPU model). Comparing with
a cell whose fingerprint differs is an error unless forced: the numbers would
not be about the same thing.

Thresholds (``--squeeze-tolerance``), per metric (loss, ate, spe, rpe, poses,
coverage):

* ``ate=0.01`` absolute: the median may get worse by at most 0.01 m;
* ``ate%=20`` relative: ... by at most 20 % of the baseline's median;
* ``spread=3``: ... by at most 3 robust standard deviations of the baseline's
  repeats (1.4826 x MAD), so a change within the noise never fails;
* ``ate<0.05`` an absolute ceiling (``coverage>90``, ``poses>100``: a floor
  for the metrics where more is better), failed whatever the baseline was.

A metric regresses when it is worse than the baseline by more than every
tolerance given for it (absolute, relative and spread together: beyond the
noise *and* material), or when it is beyond its ceiling; a cell also
regresses when it succeeded then and fails now. Only metrics with a
threshold are compared.

Runs that carried the quiet-host warning (``results.NOT_QUIET``: others' CPU,
steal, a slower host) measured the host's contention too. A baseline stores
how many of its runs did, and a comparison where either side has such runs
says so in a ``caution`` line (and in the summary's verdict): the verdict
stands, but a pass may hide a regression and a failure may be the host.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.evaluation.results import Cell, not_quiet, spread_stats

# (tolerance key, attribute, unit, higher is worse)
METRICS = (("loss", "frame_loss_pct", "%", True), ("ate", "ate_m", "m", True), ("spe", "spe_m", "m", True),
           ("rpe", "rpe_m", "m", True), ("poses", "poses", "", False), ("coverage", "coverage_pct", "%", False))
KEYS = tuple(m[0] for m in METRICS)
MAD_TO_SD = 1.4826  # MAD x this estimates the standard deviation of normal noise
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")
FORMAT = 2


def baseline_path(folder: Path, name: str) -> Path:
    if not _NAME.match(name):
        raise ValueError(f"baseline name {name!r}: use letters, digits, '_', '-', '.'")
    return Path(folder) / f"{name}.json"


def parse_tolerance(text: str) -> dict[str, float]:
    """``loss=5,ate=0.01,ate%=20,spread=3,ate<0.05,coverage>90`` into ``{"loss": 5, "ate%": 20, ...}``."""
    out: dict[str, float] = {}
    higher_worse = {k: hw for k, _, _, hw in METRICS}
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"(spread|[a-z]+%?)\s*(=|<|>)\s*([^=<>]+)", part)
        if m is None:
            raise ValueError(f"{part!r}: expected METRIC=N, METRIC%=P, METRIC<MAX, METRIC>MIN or spread=K "
                             f"(metrics: {', '.join(KEYS)})")
        key, op, value = m.groups()
        metric = key.rstrip("%")
        if key != "spread" and metric not in higher_worse:
            raise ValueError(f"{part!r}: unknown metric {metric!r} (metrics: {', '.join(KEYS)})")
        if key == "spread" and op != "=" or key.endswith("%") and op != "=":
            raise ValueError(f"{part!r}: use {key}=N")
        if op in "<>" and (op == "<") != higher_worse[metric]:
            raise ValueError(f"{part!r}: {metric} is {'worse higher' if higher_worse[metric] else 'better higher'}; "
                             f"its bound is {metric}{'<' if higher_worse[metric] else '>'}N")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{part!r}: {value!r} is not a number") from None
        if not (v == v and abs(v) != float("inf")) or (op == "=" and v < 0):
            raise ValueError(f"{part!r}: tolerance must be a finite number >= 0")
        out[key if op == "=" else f"{metric}{op}"] = v
    return out


def stored_cell(cell: dict[str, Any]) -> dict[str, Any]:
    """What a baseline keeps of a cell: outcome, means, every repeat, median and MAD, fingerprint."""
    runs = cell.get("run_results") or []
    ok = [r for r in runs if r.get("outcome") == "succeeded"]
    data = {k: cell.get(k) for k in ("failed", "frame_loss_pct", "ate_m", "spe_m", "rpe_m", "poses", "coverage_pct",
                                     "entry")}
    data["fingerprint"] = (cell.get("labels") or {}).get("fingerprint") or {}
    data["not_quiet_runs"] = sum(not_quiet(r.get("warnings")) for r in runs)
    data["runs"] = [{k: r.get(k) for k in ("outcome", "frame_loss_pct", "ate_m", "spe_m", "rpe_m", "poses",
                                            "coverage_pct")} for r in runs]
    data["stats"] = {}
    for _, attr, _, _ in METRICS:
        chosen = runs if attr == "frame_loss_pct" else ok
        st = spread_stats([r.get(attr) for r in chosen])
        data["stats"][attr] = {k: st[k] for k in ("n", "median", "mad", "min", "max")}
    return data


def save(cells: list[dict[str, Any]], folder: Path, name: str) -> Path:
    path = baseline_path(folder, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"name": name, "format": FORMAT, "saved": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "cells": {c.get("uid", c["key"]): stored_cell(c) for c in cells}}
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
    mismatches: list[str] = field(default_factory=list)  # fingerprint fields that differ
    cautions: list[str] = field(default_factory=list)  # sides measured on a host that was not quiet
    forced: bool = False

    @property
    def regressed(self) -> bool:
        return bool(self.regressions)

    @property
    def refused(self) -> bool:
        """The baseline was measured on something else, and the comparison was not forced."""
        return bool(self.mismatches) and not self.forced

    def message(self) -> str:
        head = f"{self.key}: regressed against the baseline ({', '.join(self.regressions)})"
        return "\n".join([head] + self.lines)

    def refusal(self) -> str:
        return "\n".join([f"{self.key}: the baseline cell was measured on something else "
                          f"({', '.join(self.mismatches)}); compare anyway with --squeeze-force-compare"]
                         + [ln for ln in self.lines if "fingerprint" in ln])

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "lines": self.lines, "regressions": self.regressions,
                "mismatches": self.mismatches, "forced": self.forced, "cautions": self.cautions}


def fingerprint_diff(old: dict[str, Any], new: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """(field, stored, now) for every fingerprint field both sides have and that differs."""
    return [(k, old[k], new[k]) for k in sorted(set(old) & set(new)) if old[k] != new[k]]


def _median_now(cell: Cell, attr: str) -> float | None:
    return spread_stats(cell.values(attr))["median"]


def compare(cell: Cell, stored: dict[str, Any] | None, tolerance: dict[str, float],
            force: bool = False) -> Comparison:
    cmp = Comparison(cell.key, forced=force)
    if stored is None:
        cmp.lines.append("  not in the baseline: nothing to compare")
        return cmp
    for name, old, new in fingerprint_diff(stored.get("fingerprint") or {}, cell.labels.get("fingerprint") or {}):
        cmp.mismatches.append(name)
        cmp.lines.append(f"  fingerprint {name}: baseline {old!r}, now {new!r}" + ("  (forced)" if force else ""))
    if cmp.refused:
        return cmp
    sides = (("the baseline", stored.get("not_quiet_runs") or 0, len(stored.get("runs") or [])),
             ("now", sum(not_quiet(r.warnings) for r in cell.runs), len(cell.runs)))
    for side, marked, runs in sides:
        if marked:
            cmp.cautions.append(side)
            cmp.lines.append(f"  caution     {side}: {marked} of {runs} runs carried the quiet-host warning, so its "
                             "figures include the host's contention")
    if cell.failed and not stored.get("failed"):
        cmp.regressions.append("outcome")
        cmp.lines.append(f"  outcome     succeeded -> failed ({cell.failure})  REGRESSED")
    k_spread = tolerance.get("spread")
    for key, attr, unit, higher_worse in METRICS:
        abs_tol, rel_tol = tolerance.get(key), tolerance.get(f"{key}%")
        bound = tolerance.get(f"{key}<" if higher_worse else f"{key}>")
        if abs_tol is None and rel_tol is None and bound is None:
            continue
        st = (stored.get("stats") or {}).get(attr) or {}
        old = st.get("median", stored.get(attr)) if st.get("n") else stored.get(attr)
        new = _median_now(cell, attr)
        if new is None:
            continue
        rules, bad = [], []
        if old is not None and (abs_tol is not None or rel_tol is not None):
            delta = new - old if higher_worse else old - new
            limits = []
            if abs_tol is not None:
                limits.append((abs_tol, f"{abs_tol:g}{unit}"))
            if rel_tol is not None:
                limits.append((rel_tol / 100.0 * abs(old), f"{rel_tol:g}% = {rel_tol / 100.0 * abs(old):.4g}{unit}"))
            if k_spread is not None and st.get("n", 0) > 1:
                sd = MAD_TO_SD * (st.get("mad") or 0.0)
                limits.append((k_spread * sd, f"{k_spread:g} x spread {sd:.4g}{unit}"))
            regressed = all(delta > lim for lim, _ in limits)
            rules.append(f"worse by {delta:+.4g}{unit}, allowed {' and '.join(t for _, t in limits)}")
            if regressed:
                bad.append("tolerance")
        if bound is not None:
            beyond = new > bound if higher_worse else new < bound
            rules.append(f"{'ceiling' if higher_worse else 'floor'} {bound:g}{unit}")
            if beyond:
                bad.append("bound")
        if bad:
            cmp.regressions.append(key)
        shown_old = f"{old:.4g}{unit}" if old is not None else "n/a"
        cmp.lines.append(f"  {key:<10} {shown_old} -> {new:.4g}{unit} (median; {'; '.join(rules)})  "
                         f"{'REGRESSED' if bad else 'ok'}")
    return cmp
