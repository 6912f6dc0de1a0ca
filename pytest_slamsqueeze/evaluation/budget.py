"""The least budget: the fewest cores (or MB of memory, or share of a GPU) at which a cell still meets its
thresholds, found by a search whose every step is a decision from the repeats.

The question a robotics team asks ("will this system keep up on our board?")
and a SLAM developer asks ("how many cores does my merge need now?") is a
threshold crossing of a noisy response: frame loss, ATE or SPE against the
budget. This module holds the search and its judgement; it runs nothing (the
caller's ``measure`` runs a probe's repeats), so it is tested with made-up
responses and used with real runs alike. A search's record (``budgets/<search>.json``) is stored in
a baseline here too (``save``, ``load``), beside the baseline's cells of its host.

**A probe** (one budget on the search's grid) is judged threshold by threshold
with ``verdict.compare_runs`` against a constant side: the gate's ceiling
(``ate<0.05``) reused. ``regressed`` (the mean is beyond the bound, with
confidence) fails the probe, ``improved`` (within it, with confidence) or
``no change`` (exactly at a ``<=`` bound with no spread) passes the threshold,
``inconclusive`` leaves it undecided. The constant side is one value longer
than the probe's, so the comparison's degrees of freedom are the one-sample
``n - 1`` (Welch's, with a spread on one side only), not the pooled ``2n - 2``
an equal-sized side would claim. A metric undefined in every run (no run
succeeded, so no ATE) fails its threshold, as the gate's defined-to-undefined
rule says. A probe fails when any threshold fails, passes when every one
passes, and is undecided otherwise; an undecided probe gets ``repeats`` more
runs, up to ``max_repeats`` (fewer when the comparison says more runs than
that would not decide), and is then reported as undecided.

The success count (``success``: the share of a probe's runs that must
succeed) is the one threshold not decided from an interval: a share of 3 runs
confirms no rate above 0.37 (Clopper-Pearson), so a required 90 % could never
pass at confidence under 29 repeats. It fails at confidence (the exact
binomial test puts the rate below the share: any failed run, for a share of 1)
and passes on the observed share; between the two it is undecided.

**The search** is bisection over the grid ``lo, lo + step, ..., hi``. It first
probes ``hi``: if the thresholds do not hold there, no budget in the range
meets them (or it cannot tell), and it says so. Otherwise it keeps the lowest
grid point that passed (``H``) and the highest one below it that did not
(``L``, at first the empty budget below ``lo``) and probes their midpoint, until
they are neighbours on the grid. An undecided probe is treated as not passing:
the search moves up, so the budget it reports is always a probe that *passed*.

**Why it is sound when the response is noisy.** Assume only that each metric's
*expectation* is monotone in the budget (more cores never lose more frames on
average); single runs may cross. Each decision is a claim about that
expectation at confidence: a probe's wrong decision (a pass where the
expectation violates a threshold, or a fail where it meets it) has
probability at most ``level`` per threshold and look. The search makes at
most ``max_probes`` probes (1 + the bisection's ceil(log2(grid points)) ), each
with at most ``looks`` looks (3, 6, 9 runs: each look is a test on all runs so
far) over ``m`` thresholds, so with ``level = alpha / (max_probes x looks x m)``
(Bonferroni) the chance that *any* decision of the search is wrong is at most
``alpha``. When none is wrong, the reported budget passes in expectation, so
(monotone) the least budget is at or below it, and every failed probe fails in
expectation, so the least budget is above the highest failed one: the
bracket ``(highest fail below, budget]`` holds with probability at least
``1 - alpha``. Undecided probes never enter the claim, which is why they are
handled conservatively (as not passing) and listed: they are where the
expectation is too close to the threshold for the runs to tell, and the
bracket then spans them. The search stops at the grid's step (``resolved``:
the bracket is one step wide) or says how wide its bracket is.

A device profile's numbers can become a search's range later: ``Axis(lo, hi,
step)`` is all it needs.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.evaluation import gate
from pytest_slamsqueeze.evaluation import verdict as vd
from pytest_slamsqueeze.evaluation.results import spread_stats

PASS, FAIL, UNDECIDED = "pass", "fail", "undecided"
FOUND, NOT_MET, UNDECIDED_AT_TOP = "found", "not met in range", "undecided at the top of the range"
SUCCESS = "success"
#: the caps a search can lower: (unit, default step, default lowest value, default highest value; None: the
#: caller's, e.g. the host's cores)
AXES: dict[str, tuple[str, float, float | None, float | None]] = {
    "cpu": ("cores", 0.05, None, None),
    "memory_mb": ("MB", 32.0, None, 4096.0),
    "gpu_sm_pct": ("%", 5.0, None, 100.0),
    "gpu_memory_mb": ("MB", 64.0, None, 4096.0),
}
NOUN = {"cpu": "cores", "memory_mb": "memory", "gpu_sm_pct": "GPU share", "gpu_memory_mb": "GPU memory"}
FOLDER = "budgets"  # the search records: in a results folder, and in a baseline's host folder


class BudgetError(ValueError):
    """A search or threshold that cannot be run: the message names the key."""


# -- thresholds ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Threshold:
    """One requirement on a probe: a gate metric's bound (a ceiling, or a floor for poses and coverage),
    or the share of runs that must succeed."""

    key: str
    bound: float
    field: str = ""
    unit: str = ""
    higher_is_worse: bool = True
    which: str = gate.EVERY

    def text(self) -> str:
        if self.key == SUCCESS:
            return f"success >= {self.bound:g}"
        unit = self.unit.strip()
        return f"{self.key} {'<=' if self.higher_is_worse else '>='} {self.bound:g}{' ' + unit if unit else ''}"


def parse_thresholds(spec: Mapping[str, Any] | str) -> list[Threshold]:
    """``{"loss": 10, "ate": 0.05, "poses": 100, "success": 1}`` (or ``"loss=10,ate=0.05"``) into thresholds.

    Every gate metric may be named (``gate.METRICS``: loss, ate, spe, rpe, poses, coverage, memory, cpu,
    cpu_peak, cpu_frame, handoff, startup); a metric worse when higher gets a ceiling, the others a floor."""
    if isinstance(spec, str):
        pairs: dict[str, Any] = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            key, sep, value = part.partition("=")
            if not sep:
                raise BudgetError(f"threshold {part!r}: expected METRIC=BOUND")
            pairs[key.strip()] = value.strip()
        spec = pairs
    if not isinstance(spec, Mapping) or not spec:
        raise BudgetError("thresholds: give at least one, e.g. {'loss': 10, 'ate': 0.05}")
    by_key = {m[0]: m for m in gate.METRICS}
    out = []
    for key, value in spec.items():
        try:
            bound = float(value)
        except (TypeError, ValueError):
            raise BudgetError(f"threshold {key}={value!r}: not a number") from None
        if not math.isfinite(bound) or bound < 0:
            raise BudgetError(f"threshold {key}={value!r}: must be a finite number >= 0")
        if key == SUCCESS:
            if not 0 < bound <= 1:
                raise BudgetError(f"threshold success={value!r}: the share of runs that must succeed, in (0, 1]")
            out.append(Threshold(SUCCESS, bound))
            continue
        if key not in by_key:
            raise BudgetError(f"unknown threshold {key!r} (known: {', '.join(gate.KEYS)}, {SUCCESS})")
        _, attr, unit, higher_worse, which = by_key[key]
        out.append(Threshold(key, bound, attr, unit, higher_worse, which))
    return out


# -- one probe -------------------------------------------------------------------------------------
def _decision(v: vd.Verdict) -> str:
    return {vd.REGRESSED: FAIL, vd.IMPROVED: PASS, vd.NO_CHANGE: PASS}.get(v.verdict, UNDECIDED)


def judge_threshold(t: Threshold, records: list[dict[str, Any]], level: float) -> vd.Verdict:
    """``t`` on the probe's run records (``gate.run_record``), as the gate judges a ceiling or floor."""
    if t.key == SUCCESS:
        return _judge_success(t.bound, *gate.success_count(records), level)
    values = [x for x in gate.side_values(records, t.field, t.which) if x is not None]
    if not values and not gate.success_count(records)[1]:
        return vd.Verdict(t.key, vd.INCONCLUSIVE, alpha=level, reason="no valid run", unit=t.unit)
    out = vd.compare_runs(t.key, [t.bound] * (len(values) + 1), values, 0.0, t.higher_is_worse, level, t.unit)
    out.n_a, out.median_a = 0, t.bound
    if not values:
        out.reason = "undefined in every run (no run succeeded)"
    return out


def _judge_success(share: float, k: int, n: int, level: float) -> vd.Verdict:
    """k of n runs succeeded against the required share: fails by the exact binomial test, passes on the
    observed share (see the module)."""
    from scipy.stats import binom

    out = vd.Verdict(SUCCESS, vd.INCONCLUSIVE, alpha=level, n_b=n, mean_a=share, median_a=share,
                     mean_b=k / n if n else None, median_b=k / n if n else None)
    if not n:
        out.reason = "no valid run"
        return out
    out.effect = k / n - share
    out.p = float(binom.cdf(k, n, share))  # P(k or fewer succeed | the rate is the share)
    if out.p <= level * (1 + 1e-9):
        out.verdict, out.reason = vd.REGRESSED, f"{k}/{n} succeeded: the rate is below {share:g} at confidence"
    elif k / n >= share:
        out.verdict = vd.NO_CHANGE
    else:
        out.reason = f"{k}/{n} succeeded: below {share:g}, not at confidence"
    return out


@dataclass
class Probe:
    """One budget's runs and what they decided."""

    value: float
    decision: str
    records: list[dict[str, Any]] = field(default_factory=list)
    verdicts: list[vd.Verdict] = field(default_factory=list)
    looks: int = 0
    cells: list[str] = field(default_factory=list)  # the cells (uids) its runs were written to

    @property
    def runs(self) -> int:
        return len(self.records)

    @property
    def needs(self) -> int | None:
        """Runs a threshold's comparison says would decide it (the largest over the undecided ones)."""
        needs = [v.needs for v in self.verdicts if _decision(v) == UNDECIDED and v.needs is not None]
        return max(needs) if needs else None

    def why(self) -> str:
        return why(self.verdicts)

    def to_dict(self) -> dict[str, Any]:
        return {"value": self.value, "decision": self.decision, "runs": self.runs, "looks": self.looks,
                "needs": self.needs, "why": self.why(), "cells": self.cells, "records": self.records,
                "verdicts": [v.to_dict() for v in self.verdicts]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Probe":
        return cls(d["value"], d["decision"], d.get("records") or [],
                   [vd.to_verdict(v) for v in d.get("verdicts") or []], d.get("looks", 0), d.get("cells") or [])


def why(verdicts: Sequence[vd.Verdict]) -> str:
    """Each threshold's decision with the mean and interval it came from, in one line."""
    parts = []
    for v in verdicts:
        text = f"{v.metric} {_decision(v)}"
        if v.mean_b is not None:
            bound = f" against {v.median_a:g}{v.unit}" if v.median_a is not None else ""
            text += f": mean {v.mean_b:.4g}{v.unit}{bound}"
            text += f", mean - bound {v.interval_text()}" if v.lo is not None else ""
        if v.reason:
            text += f" ({v.reason})"
        parts.append(text)
    return "; ".join(parts)


def judge(records: list[dict[str, Any]], thresholds: Sequence[Threshold], level: float
          ) -> tuple[str, list[vd.Verdict]]:
    """A probe's decision (fail if any threshold fails, pass if all pass) and the verdict of each threshold,
    each at ``level``."""
    verdicts = [judge_threshold(t, records, level) for t in thresholds]
    decisions = [_decision(v) for v in verdicts]
    if FAIL in decisions:
        return FAIL, verdicts
    return (PASS if all(d == PASS for d in decisions) else UNDECIDED), verdicts


# -- the search ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Axis:
    """The cap a search lowers, and its grid: ``lo``, ``lo + step``, ... up to ``hi`` (inclusive)."""

    key: str
    lo: float
    hi: float
    step: float

    def __post_init__(self) -> None:
        if self.key not in AXES:
            raise BudgetError(f"search: cannot search {self.key!r} (searchable: {', '.join(AXES)})")
        for name in ("lo", "hi", "step"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise BudgetError(f"search {self.key}: {name} must be a number > 0, got {v!r}")
        if self.hi < self.lo:
            raise BudgetError(f"search {self.key}: hi {self.hi:g} is below lo {self.lo:g}")

    @property
    def unit(self) -> str:
        return AXES[self.key][0]

    @property
    def grid(self) -> list[float]:
        n = int(math.floor((self.hi - self.lo) / self.step + 1e-9))
        digits = max(0, -math.floor(math.log10(self.step)) + 2)
        values = [round(self.lo + i * self.step, digits) for i in range(n + 1)]
        return values if math.isclose(values[-1], self.hi) else values + [round(self.hi, digits)]


@dataclass(frozen=True)
class Plan:
    """What a search decides with: the thresholds, the repeats of a look and their limit, the family level."""

    axis: Axis
    thresholds: tuple[Threshold, ...]
    repeats: int = 3
    max_repeats: int = 9
    alpha: float = 0.05

    def __post_init__(self) -> None:
        if not self.thresholds:
            raise BudgetError("search: no thresholds")
        if self.repeats < vd.MIN_REPEATS:
            raise BudgetError(f"search: repeats must be at least {vd.MIN_REPEATS} (a probe's spread needs two runs)")
        if self.max_repeats < self.repeats:
            raise BudgetError(f"search: max_repeats {self.max_repeats} is below repeats {self.repeats}")
        if not 0 < self.alpha < 1:
            raise BudgetError(f"search: alpha must lie in (0, 1), got {self.alpha!r}")

    @property
    def looks(self) -> int:
        """Tests on one probe: at ``repeats`` runs, then after each ``repeats`` more, up to ``max_repeats``."""
        return 1 + math.ceil((self.max_repeats - self.repeats) / self.repeats)

    @property
    def max_probes(self) -> int:
        """The top of the range, then bisection over the grid points and the empty budget below them."""
        return 1 + math.ceil(math.log2(len(self.axis.grid)))

    @property
    def level(self) -> float:
        """Each threshold's level at each look: the family's ``alpha`` over every test the search can make."""
        return vd.bonferroni(self.alpha, self.max_probes * self.looks * len(self.thresholds))


#: runs ``n`` more runs at a budget and returns their run records (``gate.run_record``) and the cells written
Measure = Callable[[float, int, int], tuple[list[dict[str, Any]], str | None]]


@dataclass
class BudgetResult:
    """A search's answer: the least budget that passed, its bracket, every probe in the order run."""

    axis: str
    unit: str
    lo: float
    hi: float
    step: float
    thresholds: list[str]
    alpha: float
    level: float
    repeats: int
    max_repeats: int
    bounds: dict[str, float] = field(default_factory=dict)  # each threshold's bound, by key
    status: str = FOUND
    budget: float | None = None  # the lowest probe that passed
    below: float | None = None  # the highest probe below it that failed (0: none; the budget is the lowest)
    probes: list[Probe] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def resolution(self) -> float | None:
        """Width of the bracket ``(below, budget]`` the least budget lies in (with confidence 1 - alpha)."""
        if self.budget is None or self.below is None:
            return None
        return round(self.budget - self.below, 9)

    @property
    def resolved(self) -> bool:
        """The bracket is one grid step wide (or the budget is the lowest grid point)."""
        r = self.resolution
        return r is not None and (r <= self.step * (1 + 1e-9) or math.isclose(self.budget or 0.0, self.lo))

    @property
    def undecided(self) -> list[float]:
        return [p.value for p in self.probes if p.decision == UNDECIDED]

    @property
    def runs(self) -> int:
        return sum(p.runs for p in self.probes)

    def probe(self, value: float) -> Probe | None:
        return next((p for p in self.probes if math.isclose(p.value, value)), None)

    def line(self) -> str:
        """One line: the answer, its bracket and confidence, what it cost, what stayed undecided."""
        noun, unit = NOUN.get(self.axis, self.axis), self.unit
        cost = f"{len(self.probes)} probes, {self.runs} runs, {self.wall_s:.0f} s"
        if self.budget is None:
            top = self.probes[0] if self.probes else None
            why = f": {top.why()}" if top is not None else ""
            return f"least {noun} for {' and '.join(self.thresholds)}: none, {self.status} ({self.hi:g} {unit}{why}); {cost}"
        conf = f"{100 * (1 - self.alpha):.3g} %"
        if self.below:
            bracket = f"in ({self.below:g}, {self.budget:g}] {unit}"
        elif math.isclose(self.budget, self.lo):
            bracket = f"at most {self.budget:g} {unit} (the lowest probe passed)"
        else:
            bracket = f"in (0, {self.budget:g}] {unit} (no probe below it failed)"
        text = (f"least {noun} for {' and '.join(self.thresholds)}: {self.budget:g} {unit} "
                f"(the least budget lies {bracket} at {conf} confidence; "
                f"{'resolved to' if self.resolved else 'NOT resolved to'} the step {self.step:g}); {cost}")
        if self.undecided:
            text += f"; undecided at {', '.join(f'{v:g}' for v in self.undecided)} {unit}"
        return text

    def to_dict(self) -> dict[str, Any]:
        d = {k: v for k, v in asdict(self).items() if k != "probes"}
        d.update({"probes": [p.to_dict() for p in self.probes], "resolution": self.resolution,
                  "resolved": self.resolved, "undecided": self.undecided, "runs": self.runs, "line": self.line()})
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "BudgetResult":
        names = set(cls.__dataclass_fields__) - {"probes"}
        out = cls(**{k: v for k, v in d.items() if k in names})
        out.probes = [Probe.from_dict(p) for p in d.get("probes") or []]
        return out


def measure_probe(plan: Plan, value: float, measure: Measure) -> Probe:
    """One probe: ``repeats`` runs, then ``repeats`` more while undecided, up to ``max_repeats`` (stopping
    early when the comparison says even that many would not decide)."""
    probe = Probe(value, UNDECIDED)
    while True:
        more = min(plan.repeats, plan.max_repeats - probe.runs)
        records, cell = measure(value, more, probe.looks + 1)
        probe.records += [gate.run_record(r) for r in records]
        probe.cells += [cell] if cell else []
        probe.looks += 1
        probe.decision, probe.verdicts = judge(probe.records, plan.thresholds, plan.level)
        if probe.decision != UNDECIDED or probe.runs >= plan.max_repeats or probe.looks >= plan.looks:
            return probe
        if probe.needs is not None and probe.needs > plan.max_repeats:
            return probe  # more runs up to the limit would not decide: spend them elsewhere


def search(plan: Plan, measure: Measure, clock: Callable[[], float] | None = None) -> BudgetResult:
    """The least grid budget at which ``plan``'s thresholds hold, by bisection (see the module)."""
    clock = clock or time.monotonic
    started = clock()
    grid = plan.axis.grid
    out = BudgetResult(plan.axis.key, plan.axis.unit, plan.axis.lo, plan.axis.hi, plan.axis.step,
                       [t.text() for t in plan.thresholds], plan.alpha, plan.level, plan.repeats, plan.max_repeats,
                       {t.key: t.bound for t in plan.thresholds})

    def probe(i: int) -> str:
        p = measure_probe(plan, grid[i], measure)
        out.probes.append(p)
        return p.decision

    top = probe(len(grid) - 1)
    if top != PASS:
        out.status = NOT_MET if top == FAIL else UNDECIDED_AT_TOP
        failed = [p for p in out.probes if p.decision == FAIL]
        out.below = failed[0].value if failed else None
        out.wall_s = clock() - started
        return out
    low, high = -1, len(grid) - 1  # low: not passed (-1: the empty budget), high: passed
    while high - low > 1:
        mid = (low + high) // 2
        if probe(mid) == PASS:
            high = mid
        else:
            low = mid
    out.budget = grid[high]
    fails = [p.value for p in out.probes if p.decision == FAIL and p.value < out.budget]
    out.below = max(fails) if fails else 0.0
    out.wall_s = clock() - started
    return out


# -- the budget in a baseline -----------------------------------------------------------------------
def stored_path(folder: Path, name: str, host: str, uid: str) -> Path:
    """``<baselines>/<NAME>/<host>/budgets/<search>.json``: beside the baseline's cell files of that host
    (whose reader globs only its own folder's ``*.json``)."""
    from pytest_slamsqueeze.evaluation import baseline

    return baseline.cell_path(folder, name, host, uid).parent / FOLDER / f"{uid}.json"


def save(folder: Path, name: str, record: dict[str, Any]) -> Path:
    """One search into the baseline, with the earlier saves as its history (records of runs left out)."""
    path = stored_path(folder, name, record["host"], record["uid"])
    history: list[dict[str, Any]] = []
    if path.is_file():
        try:
            old = json.loads(path.read_text())
            history = (old.get("history") or []) + [_brief(old)]
        except (OSError, ValueError, KeyError):
            history = []
    path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(path, {**record, "saved": time.strftime("%Y-%m-%dT%H:%M:%S"), "history": history[-50:]})
    return path


def _brief(old: dict[str, Any]) -> dict[str, Any]:
    s = old.get("search") or {}
    return {k: s.get(k) for k in ("budget", "below", "status", "runs", "thresholds", "step")} | {"saved": old.get("saved")}


def load(folder: Path, name: str, host: str, uid: str) -> dict[str, Any] | None:
    path = stored_path(folder, name, host, uid)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# -- gating on a budget ----------------------------------------------------------------------------
def growth(now: BudgetResult, then: dict[str, Any], allowed: float, saved: Sequence[float | None] = ()
           ) -> vd.Verdict:
    """"The least budget did not grow by more than ``allowed``": this search against a stored one.

    Within a session, each search's bracket holds its least budget with confidence ``1 - alpha``, so the
    growth lies between ``now.below - then.budget`` and ``now.budget - then.below`` (both at once with
    confidence ``1 - 2 alpha``). A stored search ran in another session, though, and the host's speed
    moves from day to day (``verdict.between_sessions``): the budgets of the baseline's saves
    (``saved``, oldest first, the stored one last) estimate that drift, and the growth's bounds widen by
    its t-margin. As for a stored cell, fewer than ``verdict.MIN_SESSIONS`` saves decide nothing.
    ``regressed`` when even the smallest growth exceeds ``allowed``, ``no change`` when even the largest
    does not, ``improved`` when the budget fell by more than ``allowed``, else ``inconclusive`` (a finer
    step or more repeats narrow the brackets). A search that found no budget now has its bracket's top at
    infinity.
    """
    unit = f" {now.unit}"
    old_budget, old_below = then.get("budget"), then.get("below")
    out = vd.Verdict(f"{now.axis} budget", vd.INCONCLUSIVE, alpha=now.alpha, tolerance=allowed, unit=unit,
                     n_a=1, n_b=1, mean_a=old_budget, median_a=old_budget, mean_b=now.budget, median_b=now.budget)
    if old_budget is None:
        out.reason = "the stored search found no budget: nothing to grow from"
        return out
    between = vd.between_sessions([[b] for b in saved if b is not None])
    out.between_sd, out.sessions = math.sqrt(between.var), between.sessions
    low_now = now.below if now.below is not None else 0.0
    high_now = now.budget if now.budget is not None else math.inf
    margin = 0.0
    if between.df:
        from scipy.special import stdtrit

        margin = float(stdtrit(between.df, 1 - now.alpha)) * math.sqrt(2.0 * between.var)
    out.lo = low_now - old_budget - margin
    out.hi = high_now - (old_below or 0.0) + margin
    out.effect = (now.budget - old_budget) if now.budget is not None else low_now - old_budget
    eps = 1e-9 * max(1.0, abs(allowed))  # grid values differ by float rounding: 0.55 - 0.45 is not 0.1
    if not between.enough:
        out.reason = (f"the baseline holds {between.sessions} save(s) of this search: a stored budget against "
                      f"today's differs by the host's day-to-day drift too, which {vd.MIN_SESSIONS} saves are "
                      "needed to estimate (save more with --squeeze-save)")
    elif out.lo > allowed + eps:
        out.verdict = vd.REGRESSED
        out.reason = (f"the least {NOUN.get(now.axis, now.axis)} is now above {low_now:g}{unit}, "
                      f"the stored one at most {old_budget:g}{unit}")
    elif out.hi < -allowed - eps:
        out.verdict = vd.IMPROVED
    elif out.hi <= allowed + eps:
        out.verdict = vd.NO_CHANGE
    else:
        out.reason = (f"the brackets (stored ({old_below or 0:g}, {old_budget:g}], now ({low_now:g}, "
                      f"{high_now:g}]) and the day-to-day margin {margin:.3g} leave it open")
    return out


def interval(values: Sequence[float | None], level: float = 0.05) -> tuple[float | None, float | None, float | None]:
    """Mean and its two-sided ``1 - level`` t-interval over the defined values (the frontier's error bars)."""
    st = spread_stats(list(values))
    n, mean, sd = st["n"] or 0, st["mean"], st["sd"] or 0.0
    if mean is None:
        return None, None, None
    if n < 2:
        return mean, None, None
    from scipy.special import stdtrit

    half = float(stdtrit(n - 1, 1 - level / 2)) * sd / math.sqrt(n)
    return mean, mean - half, mean + half
