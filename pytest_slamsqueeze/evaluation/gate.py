"""The gate: two sides' runs of one cell compared metric by metric, with ``verdict``'s comparison.

Both gating modes use it: the stored baseline (side A: the runs saved
earlier) and the interleaved A/B session (side A: the reference variant's
runs of the same cell, run alternately with B's). A side is a list of run
records (``run_record``): the figures of each valid run, so a stored side and
a live one are read alike. Runs whose constraint was not in force
(``valid`` false) measure nothing and are on neither side.

Tolerances (``--squeeze-tolerance``) are the *practical* sizes of a change,
per metric: ``loss=5`` (points), ``ate%=20`` (of A's mean; with both given the
larger counts), ``ate<0.05`` (a ceiling: B's mean is beyond it with
confidence, whatever A was; ``coverage>90``, ``poses>100``: floors). The noise
is no longer a tolerance (``spread=`` is gone): the comparison judges it from
the repeats. Every metric named gets a verdict, and so does the success
count (k of n runs succeeded), always.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import Any

from pytest_slamsqueeze.evaluation import verdict as vd
from pytest_slamsqueeze.evaluation.results import spread_stats

EVERY, SUCCEEDED = "every valid run", "succeeded runs"
# (tolerance key, run-record field, unit, higher is worse, which runs)
METRICS = (
    ("loss", "frame_loss_pct", "%", True, EVERY),
    ("ate", "ate_m", "m", True, SUCCEEDED),
    ("spe", "spe_m", "m", True, SUCCEEDED),
    ("rpe", "rpe_m", "m", True, SUCCEEDED),
    ("poses", "poses", "", False, SUCCEEDED),
    ("coverage", "coverage_pct", "%", False, SUCCEEDED),
    ("memory", "mem_peak_mb", "MB", True, EVERY),
    ("cpu", "cpu_mean_cores", " cores", True, EVERY),
    ("cpu_peak", "cpu_peak_cores", " cores", True, EVERY),
    ("cpu_frame", "cpu_ms_per_frame", "ms", True, EVERY),
    ("handoff", "handoff_p99_ms", "ms", True, EVERY),
    ("startup", "startup_s", "s", True, EVERY),
)
KEYS = tuple(m[0] for m in METRICS)
#: ``--squeeze-tolerance``'s default: 5 points of loss, 1 cm of ATE, 2 cm of SPE, and a frame's CPU cost
#: 10 % (at least 1 ms) over A's, the regression that loss cannot see in a saturated cell
DEFAULT_TOLERANCE = "loss=5,ate=0.01,spe=0.02,cpu_frame=1,cpu_frame%=10"
SUCCESS = "success"
RECORD_FIELDS = ("outcome", "valid", *(m[1] for m in METRICS))


def run_record(run: dict[str, Any]) -> dict[str, Any]:
    """What the gate reads of a run (a ``RunResult.to_dict()`` or a stored record): the metrics, flat."""
    if "mem_peak_mb" in run or "telemetry" not in run:  # already a record
        return {k: run.get(k, True if k == "valid" else None) for k in RECORD_FIELDS}
    tel = run.get("telemetry") or {}
    slam = tel.get("slam") or {}
    rec = {k: run.get(k) for k in ("outcome", "frame_loss_pct", "ate_m", "spe_m", "rpe_m", "poses", "coverage_pct",
                                   "handoff_p99_ms", "startup_s")}
    rec["valid"] = run.get("valid", True) is not False
    rec["mem_peak_mb"] = tel.get("memory_peak_kernel_mb") or slam.get("mem_peak_mb")
    rec["cpu_mean_cores"] = slam.get("cpu_mean_cores")
    rec["cpu_peak_cores"] = slam.get("cpu_peak_cores_1s")
    rec["cpu_ms_per_frame"] = cpu_ms_per_frame(slam.get("cpu_s"), run.get("delivered"))
    return rec


def cpu_ms_per_frame(cpu_s: float | None, delivered: int | None) -> float | None:
    """The system's CPU time over the run per frame handed to it: what a frame costs.

    Loss cannot see a cost once a cap saturates the system: at 0.5 cores ORB-SLAM3 drops 84-88 % of the
    frames, and 30 ms more CPU a frame moves that by 2-3 points, inside any practical loss tolerance,
    while each frame it still takes costs 20-25 % more (measured: 150-170 ms -> 200-210 ms a frame, the
    same cell). The group's CPU seconds (first to last telemetry sample) include the runner's image
    loading inside the caps, alike on both sides."""
    return 1e3 * cpu_s / delivered if cpu_s and delivered else None


def side_values(records: list[dict[str, Any]], field_name: str, which: str) -> list[float | None]:
    valid = [r for r in records if r.get("valid", True) is not False]
    chosen = valid if which == EVERY else [r for r in valid if r.get("outcome") == "succeeded"]
    return [r.get(field_name) for r in chosen]


def success_count(records: list[dict[str, Any]]) -> tuple[int, int]:
    valid = [r for r in records if r.get("valid", True) is not False]
    return sum(r.get("outcome") == "succeeded" for r in valid), len(valid)


def parse_tolerance(text: str) -> dict[str, float]:
    """``loss=5,ate=0.01,ate%=20,ate<0.05,coverage>90,memory%=10`` into ``{"loss": 5, "ate%": 20, ...}``."""
    out: dict[str, float] = {}
    higher_worse = {m[0]: m[3] for m in METRICS}
    for part in filter(None, (p.strip() for p in text.split(","))):
        m = re.fullmatch(r"([a-z_]+%?)\s*(=|<|>)\s*([^=<>]+)", part)
        if m is None:
            raise ValueError(f"{part!r}: expected METRIC=N, METRIC%=P, METRIC<MAX or METRIC>MIN "
                             f"(metrics: {', '.join(KEYS)})")
        key, op, value = m.groups()
        metric = key.rstrip("%")
        if metric == "spread":
            raise ValueError(f"{part!r}: spread= is gone: the comparison judges the noise from the repeats "
                             "themselves; give only the practical size of a change (loss=5, ate=0.01, ...)")
        if metric not in higher_worse:
            raise ValueError(f"{part!r}: unknown metric {metric!r} (metrics: {', '.join(KEYS)})")
        if key.endswith("%") and op != "=":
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


def gated(tolerance: dict[str, float]) -> list[tuple[str, str, str, bool, str]]:
    """The metrics a tolerance names (the success count is always gated, beside them)."""
    return [m for m in METRICS if any(k in tolerance for k in (m[0], f"{m[0]}%", f"{m[0]}<", f"{m[0]}>"))]


def comparisons_per_cell(tolerance: dict[str, float]) -> int:
    """How many verdicts one cell's comparison makes: the family's unit."""
    n = 1  # the success count
    for key, *_ in gated(tolerance):
        n += (key in tolerance or f"{key}%" in tolerance) + (f"{key}<" in tolerance or f"{key}>" in tolerance)
    return n


@dataclass
class Comparison:
    """One cell's comparison: a verdict per gated metric, the lines that show them, and what differs."""

    key: str
    mode: str = "baseline"  # baseline | ab
    verdicts: list[vd.Verdict] = field(default_factory=list)
    lines: list[str] = field(default_factory=list)
    mismatches: list[str] = field(default_factory=list)  # identity fields that differ: not compared
    changes: list[str] = field(default_factory=list)  # what the comparison is about (system version, settings)
    cautions: list[str] = field(default_factory=list)  # environment differences, a side on a busy host
    sides: tuple[str, str] = ("the baseline", "now")

    @property
    def regressions(self) -> list[str]:
        return [v.metric for v in self.verdicts if v.verdict == vd.REGRESSED]

    @property
    def inconclusive(self) -> list[str]:
        return [v.metric for v in self.verdicts if v.verdict == vd.INCONCLUSIVE]

    @property
    def regressed(self) -> bool:
        return bool(self.regressions)

    @property
    def refused(self) -> bool:
        """The two sides measured different things (another dataset, sensor, cap, scenario)."""
        return bool(self.mismatches)

    @property
    def summary(self) -> str:
        """The cell's verdict in one word or phrase: REGRESSED x, inconclusive x, improved x, no change."""
        if self.refused:
            return "NOT COMPARED: measured on another " + ", ".join(self.mismatches)
        words = {v.verdict for v in self.verdicts}
        if vd.REGRESSED in words:
            return "REGRESSED " + ", ".join(self.regressions)
        if vd.INCONCLUSIVE in words:
            return "inconclusive " + ", ".join(self.inconclusive)
        if vd.IMPROVED in words:
            return "improved " + ", ".join(v.metric for v in self.verdicts if v.verdict == vd.IMPROVED)
        return "no change" if self.verdicts else "nothing compared"

    def message(self) -> str:
        head = f"{self.key}: regressed against {self.sides[0]} ({', '.join(self.regressions)})"
        return "\n".join([head] + self.lines)

    def refusal(self) -> str:
        return "\n".join([f"{self.key}: {self.sides[0]}'s cell measured something else "
                          f"({', '.join(self.mismatches)}), so there is no difference to judge"]
                         + [ln for ln in self.lines if "identity" in ln])

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "mode": self.mode, "lines": self.lines, "regressions": self.regressions,
                "inconclusive": self.inconclusive, "summary": self.summary, "mismatches": self.mismatches,
                "changes": self.changes, "cautions": self.cautions, "sides": list(self.sides),
                "verdicts": [v.to_dict() for v in self.verdicts]}


def compare_sides(cmp: Comparison, a: list[dict[str, Any]], b: list[dict[str, Any]], tolerance: dict[str, float],
                  alpha: float, sessions: list[list[dict[str, Any]]] | None = None, busy: str = "") -> Comparison:
    """Fill ``cmp`` with a verdict per gated metric (B against A) and its lines; ``alpha`` is per comparison.

    ``sessions``: A is a stored session, and these are the saved sessions' runs, oldest first, A's last:
    each metric's day-to-day spread is estimated from them (``verdict.between_sessions``). None: both
    sides ran in one session (interleaved A/B), where there is no such term. ``busy``: why the stored side's
    host and today's were not alike (a side with the quiet-host mark, another CPU speed): the metrics then
    decide nothing."""
    unsaved = {attr for _, attr, *_ in METRICS if a and all(_unsaved(r, attr) for r in a)}
    a = [run_record(r) for r in a]
    b = [run_record(r) for r in b]
    saved = [[run_record(r) for r in runs] for runs in sessions] if sessions is not None else None
    (ka, na), (kb, nb) = success_count(a), success_count(b)
    v = vd.compare_counts(SUCCESS, ka, na, kb, nb, alpha)
    cmp.verdicts.append(v)
    cmp.lines.append(f"  {SUCCESS:<10} {ka}/{na} -> {kb}/{nb} succeeded (Fisher's exact test, "
                     f"p={v.p if v.p is not None else float('nan'):.3g}, level {alpha:.3g})  "
                     f"{v.verdict.upper() if v.regressed else v.verdict}"
                     + (f" (needs {v.needs} repeats a side)" if v.needs and v.needs <= vd.MAX_REPEATS_SAID else "")
                     + (f": {v.reason}" if v.reason else ""))
    for key, attr, unit, higher_worse, which in gated(tolerance):
        if attr in unsaved:
            cmp.lines.append(f"  {key:<10} not compared: {cmp.sides[0]} was saved before it was recorded")
            continue
        va, vb = side_values(a, attr, which), side_values(b, attr, which)
        mean_a = spread_stats(va)["mean"]
        if key in tolerance or f"{key}%" in tolerance:
            tol = max(tolerance.get(key, 0.0),
                      tolerance.get(f"{key}%", 0.0) / 100.0 * abs(mean_a) if mean_a is not None else 0.0)
            between = (replace(vd.between_sessions([side_values(runs, attr, which) for runs in saved]), busy=busy)
                       if saved is not None else None)
            v = vd.compare_runs(key, va, vb, tol, higher_worse, alpha, unit, between)
            if v.reason == "undefined on both sides":
                continue
            cmp.verdicts.append(v)
            cmp.lines.append(f"  {key:<10} {v.line()}")
        bound_key = f"{key}<" if higher_worse else f"{key}>"
        if bound_key in tolerance and any(x is not None for x in vb):
            bound = tolerance[bound_key]
            v = vd.compare_runs(bound_key, [bound, bound], vb, 0.0, higher_worse, alpha, unit)
            v.n_a, v.median_a = 0, bound
            cmp.verdicts.append(v)
            word = "ceiling" if higher_worse else "floor"
            cmp.lines.append(f"  {bound_key:<10} {word} {bound:g}{unit}: now {_mean(vb, unit)}; "
                             f"{v.interval_text()} beyond it  "
                             f"{v.verdict.upper() if v.regressed else v.verdict}")
    return cmp


def _unsaved(run: dict[str, Any], attr: str) -> bool:
    """A stored record (``run_record``'s flat form) saved before ``attr`` was a field: the metric is not
    undefined there, just not kept, so B's value is no improvement over it."""
    return "telemetry" not in run and "mem_peak_mb" in run and attr not in run


def _mean(values: list[float | None], unit: str) -> str:
    v = [x for x in values if x is not None]
    return f"{sum(v) / len(v):.4g}{unit} (n={len(v)})" if v else "undefined"
