"""The paper's fourteen findings as checks on a session's cells, decided from the repeats.

Each finding is the paper's sentence, the criterion this module applies
(written next to its check, and in the README), the paper's own numbers, and
a check that reads the cell dicts a session wrote to ``cells/*.json``
(``Cell.to_dict`` plus ``run_results``). A check answers

* ``reproduced`` -- the cells show what the paper found, with the numbers;
* ``not reproduced`` -- the cells could show it and do not, with the numbers;
* ``not decidable here`` -- the cells cannot show it, and why (the experiment
  did not run, the host has too few cores for the cap to bind, the system is
  not installed, there is no GPU, or the repeats cannot tell: ``not
  decidable: needs N repeats``).

How a check decides, and why:

* **From comparisons of runs, never of two numbers.** The same cell moves a
  lot from run to run (issue 19 measured 32-55 % loss in one condition), so a
  threshold on two means reads noise as findings. Each "rises", "falls",
  "differs" or "unchanged" of a criterion is :func:`verdict.compare_runs` on
  the two cells' per-run values (Welch's interval, with a practical
  tolerance) or :func:`verdict.compare_counts` on their success counts
  (Fisher's exact test). "Rises"/"falls" is the comparison's ``regressed`` in
  the metric's bad direction (loss, ATE, SPE up; K down) beyond the
  tolerance; "unchanged" is ``no change`` (the whole interval inside the
  tolerance); "differs" is ``regressed`` or ``improved``; "no more than X
  worse" is the interval's bound (a non-inferiority test: the comparison
  against the reference shifted by X). A comparison that cannot tell
  (``inconclusive``) makes the finding not decidable, with the repeats a side
  that the observed spread says would decide; it never becomes "not
  reproduced".
* **At least MIN_RUNS valid runs a cell.** With fewer there is no spread to
  judge a difference by (or, for an outcome, one run is a coin), so no
  finding is decided from them: ``not decidable: needs 3 repeats``. Invalid
  runs (a constraint not in force) measure nothing and count on neither side.
* **The family.** A finding reproduced when *some* comparison shows the
  effect (some row, some cap) tests each of its m comparisons at ALPHA / m
  (Bonferroni), so a session that tries more rows is not likelier to read a
  false "reproduced"; one reproduced only when *every* comparison shows it
  tests each at ALPHA (the intersection-union principle: all must pass, so
  the family's level is one comparison's).
* **One failed cell.** :func:`failed` is the only definition: more than half
  of the cell's valid runs failed (two of three repeats). A cell whose one
  surviving run gave two poses failed; one fluke in three did not.
* **An error is an error.** A check that raises is a bug or a malformed cell
  file, not a verdict: :func:`evaluate` raises :class:`FindingCheckError`
  (naming the finding, with the outcomes of the others), never "not
  decidable".

Rows are ``system sensor`` as in the tables; the paper's rows are mapped by
:data:`PAPER_ROWS` (ORB-SLAM3 stereo is the paper's "orbslam3", stereo-inertial
its "orbslam3i", OKVIS2 stereo-inertial its "okvis2x"), and where the paper
states numbers for a row, they are shown beside the measured ones.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Iterable

from pytest_slamsqueeze.evaluation import verdict as vd

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
UNDECIDABLE = "not decidable here"
VERDICTS = (REPRODUCED, NOT_REPRODUCED, UNDECIDABLE)

# -- how sure, and how large (every criterion below names the ones it uses) ------------------
MIN_RUNS = 3  # valid runs a cell needs before any finding is decided from it (the paper repeats three times)
ALPHA = 0.05  # each finding's level: one-sided, so each comparison's interval is a 90 % one
# Practical sizes of a change: what a user would call a change, well above rounding, below the paper's effects.
LOSS_TOL = 5.0  # points of frame loss (25 of 500 frames); the paper's smallest loss effect is 15 points
K_REL = 0.10  # K falls: by more than 10 % of the reference cell's K
ERR_REL = 0.10  # ATE/SPE rise: by more than 10 % of the reference's value, and at least METRE_TOL
METRE_TOL = 0.002  # the paper's "within 0.002 m": ATE/SPE unchanged, or no more than this worse
K_STABLE_REL = 0.01  # E3.1's "nearly unchanged" K: the paper shows 0.2 % (499 of 500); see check_e3_1
KEPT_DIFF_PP = 10.0  # E3.2: two systems' shares of K kept at the heavier duty cycle differ by 10 points
CPU_MATCH = 0.25  # "similar average CPU use": within 25 % of each other (E2's search aims at 5 %)
USE_MARGIN = 0.25  # E1.2: a cap "above average CPU use" lies at least 25 % above it
MEMORY_MARGIN = 0.10  # E5.1: a peak within 10 % above a budget is borderline (the paper's DROID-SLAM: 8.3 / 8 GiB)
RECOVER_PP = 30.0  # E6.1: the released phase receives no more than 30 points fewer frames than the clean phase
POSED_PP = 10.0  # E6.1: and poses no more than 10 points fewer of them
# The paper's tracking failure (E1.3): lost without relocalisation, or a map reset; every adapter's failure text
# for these starts so. A crash while saving, an OOM kill or "never initialised" are failures too, of other kinds.
TRACKING_FAILURES = ("tracking lost", "map reset")

# the paper's rows that this project can run, and the (system, sensor) rows they are here
PAPER_ROWS = {("orbslam3", "stereo"): "orbslam3", ("orbslam3", "stereo-inertial"): "orbslam3i",
              ("okvis2", "stereo-inertial"): "okvis2x", ("cuvslam", "stereo"): "cuvslam"}
CLASSICAL = ("orbslam3", "okvis2", "okvis2x", "cuvslam", "openvins")

# The paper's tables (classical rows; the learning-based and Gaussian-splatting rows are not run here; the whole
# tables are in tests/data/paper_tables.json, which tests/test_findings_paper.py feeds through the criteria).
E1_COLUMNS = ["no deadline", "deadline", "4 cores", "2 cores", "1 core", "0.5 cores"]
PAPER_E1 = {
    "orbslam3i": "0/0.028/0.026 [397] | 0/0.027/0.026 [396] | 44/0.026/0.031 [230] | 74 / x | 88 / x | 94 / x",
    "orbslam3": "0/0.072/0.072 [500] | 15/0.073/0.073 [424] | 62/0.192/0.248 [200] | 76 / x | 91 / x | 94 / x",
    "okvis2x": "0/0.026/0.027 [499] | 0/0.027/0.028 [498] | 0/0.026/0.027 [497] | 1/0.027/0.028 [494] | "
               "58/0.025/0.038 [211] | 81/0.024/0.088 [95]",
    "cuvslam": "0/0.070/0.071 [500] | 0/0.070/0.071 [500] | 0/0.071/0.071 [499] | 0/0.070/0.071 [500] | "
               "0/0.070/0.071 [499] | 0/0.071/0.071 [499]",
}
E2_COLUMNS = ["4 cores", "2 cores", "1 core", "0.5 cores"]
PAPER_E2 = {
    "orbslam3i": "0/0.027/0.026 [396] (0) | 3/0.027/0.026 [382] (18) | 28/0.026/0.030 [271] (30) | 70 / x (161)",
    "orbslam3": "15/0.073/0.073 [424] (0) | 13/0.072/0.073 [433] (18) | 19/0.106/0.104 [404] (20) | "
                "56/0.163/0.179 [220] (86)",
    "okvis2x": "13/0.025/0.029 [436] (10) | 17/0.026/0.030 [415] (16) | 48/0.026/0.036 [260] (19) | "
               "68/0.025/0.059 [159] (63)",
}
E3_COLUMNS = ["duty 0.25", "duty 0.50", "duty 0.75", "duty 0.95", "8192 duty 0.95"]
PAPER_E3 = {
    "orbslam3i": "0/0.026/0.025 [397] | 0/0.027/0.026 [397] | 0/0.027/0.026 [397] | 0/0.027/0.026 [397] | "
                 "0/0.027/0.026 [397]",
    "orbslam3": "15/0.073/0.074 [427] | 13/0.072/0.072 [437] | 7/0.073/0.073 [464] | 6/0.070/0.071 [468] | "
                "7/0.119/0.120 [466]",
    "okvis2x": "0/0.027/0.028 [497] | 0/0.025/0.026 [497] | 1/0.026/0.028 [494] | 0/0.026/0.027 [499] | "
               "0/0.026/0.027 [498]",
    "cuvslam": "0/0.071/0.071 [499] | 0/0.070/0.071 [500] | 0/0.070/0.071 [500] | 0/0.070/0.071 [500] | "
               "0/0.070/0.071 [500]",
}
E4_COLUMNS = ["beside SAM 3"]
PAPER_E4 = {"orbslam3i": "0/0.027/0.026 [396]", "orbslam3": "6/0.072/0.072 [469]", "okvis2x": "0/0.026/0.027 [497]",
            "cuvslam": "0/0.070/0.071 [500]"}
E5_COLUMNS = ["uncapped", "8 / 16 / 8", "6 / 4 / 4"]
PAPER_E5 = {
    "orbslam3i": "0/0.027/0.026 [396] | 0/0.027/0.025 [397] | 12/0.026/0.026 [373]",
    "orbslam3": "15/0.073/0.073 [424] | 33/0.107/0.111 [333] | 48/0.148/0.164 [273]",
    "okvis2x": "0/0.027/0.028 [498] | 1/0.026/0.027 [492] | 1/0.026/0.027 [494]",
}
E3_DUTY_COLUMNS = E3_COLUMNS[:4]  # the 4096 matrices at duty 0.25 ... 0.95


def paper_entry(table: dict[str, str], columns: list[str], row: str, column: str) -> str | None:
    """The paper's entry for a row label of this project (``orbslam3 stereo``) and a column, or None."""
    system, _, sensor = row.partition(" ")
    name = PAPER_ROWS.get((system, sensor))
    if name not in table or column not in columns:
        return None
    return table[name].split(" | ")[columns.index(column)].strip()


def _paper(table: dict[str, str], columns: list[str], row: str, *labels: str) -> str:
    """"; paper A -> B" for the row's entries at ``labels`` (nothing when the paper has no such row)."""
    return _paper_across(row, *((table, columns, label) for label in labels))


def _paper_across(row: str, *where: tuple[dict[str, str], list[str], str]) -> str:
    """"; paper A -> B" for the row's entries in (table, columns, label) of several tables."""
    entries = [paper_entry(table, columns, row, label) for table, columns, label in where]
    return f"; paper {' -> '.join(e for e in entries if e)}" if entries and all(entries) else ""


def _pct(fraction: float) -> str:
    return f"{100 * fraction:g} %"


# -- the cells, indexed ------------------------------------------------------------------------
def row_of(cell: dict[str, Any]) -> str:
    sensor = cell.get("labels", {}).get("sensor")
    return f"{cell['system']} {sensor}" if sensor else cell["system"]


@dataclass
class Context:
    """What the host and the installation are, as far as the session knows (None: unknown)."""

    host_cores: int | None = None
    gpu: bool | None = None
    missing: dict[str, str] = field(default_factory=dict)  # system -> why it is not installed
    gpu_systems: tuple[str, ...] = ()  # systems that compute on the GPU
    gpu_reason: str = ""  # why there is no GPU
    # runs the quiet-host check marked (CPU used outside the run's groups, or steal), of the cells' runs;
    # reporting.findings.write counts them from the cells it evaluates
    not_quiet_runs: int = 0
    checked_runs: int = 0
    skips: dict[str, list[str]] = field(default_factory=dict)  # experiment -> the skip reasons of its points

    def busy(self) -> str | None:
        """A caveat when runs carried the quiet-host warning: their timing then measures others' contention too.

        Taken from each run's own check, not the load average: the load counts
        the session's own threads and workloads (E2's stress-ng workers), so on
        a 2-core host it exceeds the cores during any busy but undisturbed session.
        """
        if not self.not_quiet_runs:
            return None
        return (f"{self.not_quiet_runs} of {self.checked_runs} runs carried the quiet-host warning (other programs "
                "used CPU beside the run, the VM's host stole it, or its cores ran slower): their frame loss, CPU "
                "use and tracking failures include that contention")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Context":
        d = {k: v for k, v in (d or {}).items() if k in cls.__dataclass_fields__}
        d["gpu_systems"] = tuple(d.get("gpu_systems") or ())
        return cls(**d)


class View:
    """Cells by experiment, row and column label; the search and reference cells kept apart."""

    def __init__(self, cells: list[dict[str, Any]]) -> None:
        self.cells = cells
        self.by: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
        for c in cells:
            exp = c.get("labels", {}).get("experiment") or "results"
            self.by.setdefault(exp, {}).setdefault(row_of(c), {})[c["column"]] = c

    def rows(self, experiment: str) -> dict[str, dict[str, dict[str, Any]]]:
        return self.by.get(experiment, {})

    def by_uid(self, uid: str | None) -> dict[str, Any] | None:
        return next((c for c in self.cells if c.get("uid") == uid), None) if uid else None


def runs(cell: dict[str, Any]) -> list[dict[str, Any]]:
    return cell.get("run_results") or []


def valid_runs(cell: dict[str, Any]) -> list[dict[str, Any]]:
    """The runs whose constraint was in force: the only ones that measure anything."""
    return [r for r in runs(cell) if r.get("valid", True) is not False]


def run_succeeded(run: dict[str, Any]) -> bool:
    return run.get("outcome", "failed" if run.get("failure") else "succeeded") == "succeeded"


def failed_runs(cell: dict[str, Any]) -> tuple[int, int]:
    """(failed, valid) runs of the cell; a cell written without per-run records counts as one run."""
    valid = valid_runs(cell)
    if not valid:
        return (1, 1) if cell.get("failed") else (0, 1)
    return sum(not run_succeeded(r) for r in valid), len(valid)


def failed(cell: dict[str, Any]) -> bool:
    """The one definition of a failed cell, for every finding: more than half of its valid runs failed.

    Not "every run failed" (the table's cross, the mean over the survivors): a
    cell whose one surviving run of three gave two poses is a failure where it
    matters. Not "any run failed": one fluke in three is not the constraint's doing.
    """
    bad, n = failed_runs(cell)
    return 2 * bad > n


def short(*cells: dict[str, Any]) -> bool:
    """Some cell has fewer than MIN_RUNS valid runs: nothing is decided from it."""
    return any(len(valid_runs(c)) < MIN_RUNS for c in cells)


def cap(cell: dict[str, Any], key: str = "cpu") -> float | None:
    return (cell.get("labels", {}).get("caps") or {}).get(key)


def binding(cell: dict[str, Any]) -> bool:
    """A CPU cap that can bind on this host (4 cores on a 2-core host limits nothing, nor 2 on 2)."""
    b = cell.get("labels", {}).get("cap_binding") or {}
    return cap(cell) is not None and bool(b.get("cpu", False))


def _telemetry(run: dict[str, Any], key: str) -> Any:
    return ((run.get("telemetry") or {}).get("slam") or {}).get(key)


def peak(cell: dict[str, Any], key: str) -> float | None:
    """The highest of the valid runs' peaks: what the system may need."""
    values = [v for v in (_telemetry(r, key) for r in valid_runs(cell)) if v is not None]
    return max(values) if values else None


def mean_of(cell: dict[str, Any], key: str) -> float | None:
    """The mean over the valid runs of a telemetry figure, else the cell's own (older cell files)."""
    values = [v for v in (_telemetry(r, key) for r in valid_runs(cell)) if v is not None]
    if values:
        return sum(values) / len(values)
    return cell.get(key)


def frame_time_ms(cell: dict[str, Any]) -> float | None:
    """Mean time per delivered frame over the cell's runs (tracking window, else wall time)."""
    times = []
    for r in valid_runs(cell):
        span = r.get("tracking_s") or r.get("wall_s")
        if span and r.get("delivered"):
            times.append(1000.0 * span / r["delivered"])
    return sum(times) / len(times) if times else None


def fmt(cell: dict[str, Any] | None) -> str:
    """The table entry, with the CPU use beside it."""
    if cell is None:
        return "-"
    use = cell.get("cpu_mean_cores")
    return str(cell.get("entry", "?")) + (f" @ {use:.2f} cores" if use is not None else "")


def _f(v: float | None, spec: str = ".3f") -> str:
    return "?" if v is None else format(v, spec)


def _cores_reason(ctx: Context) -> str:
    if not ctx.host_cores:
        return "the host's cores are unknown"
    return f"this host has {ctx.host_cores} cores; a cap at or above them cannot bind"


# -- comparisons and what they say -------------------------------------------------------------
@dataclass(frozen=True)
class Metric:
    """A per-run figure of a cell: where it is, its unit, which way is worse, and which runs have it."""

    name: str
    key: str
    unit: str
    higher_is_worse: bool = True
    every_run: bool = False  # False: succeeded runs only (a failed run has no meaningful ATE, SPE or K)


LOSS = Metric("frame loss", "frame_loss_pct", " %", True, every_run=True)
ATE = Metric("ATE", "ate_m", " m")
SPE = Metric("SPE", "spe_m", " m")
POSES = Metric("K", "poses", "", higher_is_worse=False)


def values(cell: dict[str, Any], metric: Metric) -> list[float | None]:
    chosen = valid_runs(cell) if metric.every_run else [r for r in valid_runs(cell) if run_succeeded(r)]
    return [r.get(metric.key) for r in chosen]


def mean_value(cell: dict[str, Any], metric: Metric) -> float | None:
    v = [x for x in values(cell, metric) if x is not None]
    return sum(v) / len(v) if v else None


def err_tol(cell: dict[str, Any], metric: Metric) -> float:
    """ATE/SPE "rises": by more than ERR_REL of the reference's value and METRE_TOL."""
    return max(METRE_TOL, ERR_REL * (mean_value(cell, metric) or 0.0))


def k_tol(cell: dict[str, Any], rel: float = K_REL) -> float:
    """K "falls" (or moves): by more than ``rel`` of the reference's K, and at least one pose."""
    return max(1.0, rel * (mean_value(cell, POSES) or 0.0))


@dataclass
class Judgement:
    """What one comparison (or a conjunction of them) says of a criterion's clause.

    ``holds``: True, False, or None when the runs cannot tell; ``needs`` is then
    the repeats a side that would decide (None: more repeats may not help), and
    ``leaning`` what the point estimate says (so a finding that one clause
    suffices for can say how many repeats would decide its likeliest one)."""

    holds: bool | None
    line: str
    needs: int | None = None
    leaning: bool | None = None


def _needs_text(n: int) -> str:
    return f"more than {vd.MAX_REPEATS_SAID}" if n > vd.MAX_REPEATS_SAID else str(n)


def _side(mean: float | None, unit: str) -> str:
    return "undefined" if mean is None else f"{mean:.4g}{unit}"


def describe(v: vd.Verdict, word: str) -> str:
    """A comparison for the findings' lines: both sides, the effect and its interval, the tolerance, the word."""
    text = f"{_side(v.mean_a, v.unit)} -> {_side(v.mean_b, v.unit)} (n={v.n_a}/{v.n_b})"
    if v.effect is not None:
        text += f", {v.interval_text()}"
    if v.tolerance:
        text += f", tolerance {v.tolerance:.3g}{v.unit}"
    return f"{text}: {word}"


def _word(v: vd.Verdict, higher_is_worse: bool) -> str:
    if v.verdict == vd.REGRESSED:
        return "rises" if higher_is_worse else "falls"
    if v.verdict == vd.IMPROVED:
        return "falls" if higher_is_worse else "rises"
    if v.verdict == vd.NO_CHANGE:
        return "unchanged"
    return f"cannot tell (needs {_needs_text(v.needs or MIN_RUNS)} repeats a side)"


# what each kind of clause makes of a comparison's verdict
WORSE = {vd.REGRESSED: True, vd.NO_CHANGE: False, vd.IMPROVED: False}  # "rises" / "falls" (the bad way)
BETTER = {vd.IMPROVED: True, vd.NO_CHANGE: False, vd.REGRESSED: False}  # the good way
UNCHANGED = {vd.NO_CHANGE: True, vd.REGRESSED: False, vd.IMPROVED: False}
DIFFERS = {vd.REGRESSED: True, vd.IMPROVED: True, vd.NO_CHANGE: False}


def _lean(kind: dict[str, bool], v: vd.Verdict, higher_is_worse: bool) -> bool | None:
    """What the clause would say if the point estimate were exact."""
    if v.effect is None:
        return kind.get(v.verdict)
    worse = v.effect if higher_is_worse else -v.effect
    point = vd.REGRESSED if worse > v.tolerance else vd.IMPROVED if worse < -v.tolerance else vd.NO_CHANGE
    return kind.get(point)


def judge(kind: dict[str, bool], what: str, v: vd.Verdict, higher_is_worse: bool, few: bool) -> Judgement:
    """A clause from a comparison: ``kind`` maps its verdict to the clause; ``inconclusive`` (or too few
    runs, ``few``) leaves it open with the repeats that would decide."""
    line = f"{what}: {describe(v, _word(v, higher_is_worse))}"
    lean = _lean(kind, v, higher_is_worse)
    if few:
        return Judgement(None, f"{line} -- fewer than {MIN_RUNS} valid runs a cell", MIN_RUNS, lean)
    holds = kind.get(v.verdict)
    return Judgement(holds, line, None if holds is not None else (v.needs or MIN_RUNS), lean)


def compare(kind: dict[str, bool], what: str, metric: Metric, a: dict[str, Any], b: dict[str, Any],
            tolerance: float, alpha: float) -> Judgement:
    """Cell A's runs against cell B's on one metric, as a clause of ``kind``."""
    v = vd.compare_runs(metric.name, values(a, metric), values(b, metric), tolerance, metric.higher_is_worse,
                        alpha, metric.unit)
    return judge(kind, f"{what}, {metric.name}" if what else metric.name, v, metric.higher_is_worse, short(a, b))


def bound(what: str, name: str, a: list[float | None], b: list[float | None], margin: float, above: bool,
          alpha: float, unit: str = "", few: bool = False) -> Judgement:
    """B no more than ``margin`` above A (``above``), or no more than ``margin`` below it, with confidence.

    A non-inferiority test: the comparison of B with A shifted by the margin,
    at tolerance 0, must say B is on the allowed side; its ``regressed`` says
    B is beyond the margin; ``inconclusive`` gives the repeats that would
    decide. The line shows the unshifted comparison's interval."""
    shown = vd.compare_runs(name, a, b, margin, above, alpha, unit)
    shift = margin if above else -margin
    moved = [None if x is None else x + shift for x in a]
    test = vd.compare_runs(name, moved, b, 0.0, above, alpha, unit)
    side = "above" if above else "below"
    if shown.effect is None:  # a side undefined: what the comparison says of it (undefined now: worse)
        holds = {vd.REGRESSED: False, vd.IMPROVED: True}.get(shown.verdict)
    else:
        holds = {vd.IMPROVED: True, vd.NO_CHANGE: True, vd.REGRESSED: False}.get(test.verdict)
    word = {True: f"no more than {margin:.3g}{unit} {side}", False: f"more than {margin:.3g}{unit} {side}",
            None: f"cannot tell (needs {_needs_text(test.needs or MIN_RUNS)} repeats a side)"}[holds]
    line = f"{what + ', ' if what else ''}{name}: {describe(shown, word)}"
    lean = None if shown.effect is None else (shown.effect <= margin if above else shown.effect >= -margin)
    if few:
        return Judgement(None, f"{line} -- fewer than {MIN_RUNS} valid runs a cell", MIN_RUNS, lean)
    return Judgement(holds, line, None if holds is not None else (test.needs or MIN_RUNS), lean)


def bound_cells(what: str, metric: Metric, a: dict[str, Any], b: dict[str, Any], margin: float,
                above: bool, alpha: float) -> Judgement:
    return bound(what, metric.name, values(a, metric), values(b, metric), margin, above, alpha, metric.unit,
                 short(a, b))


def not_worse(what: str, metric: Metric, a: dict[str, Any], b: dict[str, Any], margin: float,
              alpha: float) -> Judgement:
    """B no more than ``margin`` worse than A (above for loss, ATE, SPE; below for K)."""
    return bound_cells(what, metric, a, b, margin, metric.higher_is_worse, alpha)


def success_counts(cell: dict[str, Any]) -> tuple[int, int]:
    bad, n = failed_runs(cell)
    return n - bad, n


def outcome_differs(what: str, a: dict[str, Any], b: dict[str, Any], alpha: float) -> Judgement:
    """The success counts (k of n valid runs) differ, by Fisher's exact test."""
    (ka, na), (kb, nb) = success_counts(a), success_counts(b)
    v = vd.compare_counts("success", ka, na, kb, nb, alpha)
    word = {vd.NO_CHANGE: "the same", vd.INCONCLUSIVE: f"cannot tell (needs {_needs_text(v.needs or MIN_RUNS)} "
                                                        "repeats a side)"}.get(v.verdict, "differ")
    line = f"{what}, runs succeeded: {ka} of {na} -> {kb} of {nb} (exact test, one-sided p {_f(v.p, '.3g')}): {word}"
    lean = v.effect is not None and v.effect != 0
    if short(a, b):
        return Judgement(None, f"{line} -- fewer than {MIN_RUNS} valid runs a cell", MIN_RUNS, lean)
    holds = DIFFERS.get(v.verdict)
    return Judgement(holds, line, None if holds is not None else (v.needs or MIN_RUNS), lean)


def _said(j: Judgement) -> bool | None:
    return j.holds if j.holds is not None else j.leaning


def all_of(parts: list[Judgement]) -> Judgement:
    """A conjunction of clauses: false if one is false, open if one is open, else true."""
    line = "; ".join(p.line for p in parts)
    return Judgement(tri_all(parts), line, needs_every(parts), all(_said(p) for p in parts))


def any_of(parts: list[Judgement]) -> Judgement:
    """A disjunction of clauses: true if one is true, open if one is open, else false."""
    line = "; ".join(p.line for p in parts)
    return Judgement(tri_any(parts), line, needs_some(parts), any(_said(p) for p in parts))


def tri_all(js: Iterable[Judgement]) -> bool | None:
    js = list(js)
    if any(j.holds is False for j in js):
        return False
    return None if any(j.holds is None for j in js) else True


def tri_any(js: Iterable[Judgement]) -> bool | None:
    js = list(js)
    if any(j.holds is True for j in js):
        return True
    return None if any(j.holds is None for j in js) else False


def _open(js: Iterable[Judgement]) -> list[Judgement]:
    return [j for j in js if j.holds is None]


def needs_some(js: Iterable[Judgement]) -> int | None:
    """Repeats a side that would decide "some clause holds": the fewest of an open clause leaning to hold
    (deciding it decides the whole), else the most of any (every one must be decided against)."""
    open_ = _open(js)
    toward = [j.needs for j in open_ if j.leaning and j.needs is not None]
    if toward:
        return min(toward)
    needs = [j.needs for j in open_ if j.needs is not None]
    return max(needs) if needs else None


def needs_every(js: Iterable[Judgement]) -> int | None:
    """Repeats a side that would decide "every clause holds": the fewest of an open clause leaning against
    (deciding it decides the whole), else the most of any (every one must be decided for)."""
    open_ = _open(js)
    against = [j.needs for j in open_ if j.leaning is False and j.needs is not None]
    if against:
        return min(against)
    needs = [j.needs for j in open_ if j.needs is not None]
    return max(needs) if needs else None


def open_reason(js: list[Judgement], why: str = "", every: bool = False, needs: int | None = None) -> str:
    """``not decidable: needs N repeats`` (with which comparisons could not tell), or why more will not help.

    ``every``: the finding needs every clause (else one suffices); ``needs`` overrides the count."""
    n = needs if needs is not None else needs_every(js) if every else needs_some(js)
    unsure = sum(j.holds is None for j in js)
    detail = f"{unsure} of {len(js)} comparisons cannot tell at this spread" + (f"; {why}" if why else "")
    if n is None:
        return f"not decidable: {why or detail}"
    return f"not decidable: needs {_needs_text(n)} repeats a side ({detail})"


Decision = tuple[str, list[str], str | None]  # verdict, measured lines, reason


def decide_some(js: list[Judgement], lines: list[str], yes: str, no: str, why: str = "") -> Decision:
    """Reproduced when some clause holds; not reproduced when every one is decided and none holds."""
    holds = tri_any(js)
    if holds:
        return REPRODUCED, lines, yes
    if holds is False:
        return NOT_REPRODUCED, lines, no
    return UNDECIDABLE, lines, open_reason(js, why)


def decide_every(js: list[Judgement], lines: list[str], yes: str | None, no: str, why: str = "") -> Decision:
    """Reproduced when every clause holds; not reproduced when one is decided against."""
    holds = tri_all(js)
    if holds:
        return REPRODUCED, lines, yes
    if holds is False:
        return NOT_REPRODUCED, lines, no
    return UNDECIDABLE, lines, open_reason(js, why, every=True)


def _family(n: int) -> float:
    """The level of each of ``n`` comparisons of which one suffices (Bonferroni)."""
    return vd.bonferroni(ALPHA, n)


# -- findings ----------------------------------------------------------------------------------
Check = Callable[["View", Context], Decision]


@dataclass(frozen=True)
class Finding:
    id: str
    experiment: str
    title: str  # the paper's sentence
    criterion: str  # what is checked here
    paper: str  # the paper's numbers
    check: Check = field(repr=False, compare=False)


@dataclass
class Outcome:
    id: str
    experiment: str
    title: str
    criterion: str
    verdict: str
    measured: list[str]
    paper: str
    reason: str | None = None  # why not decidable, or the one-line gist of the verdict

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class FindingCheckError(RuntimeError):
    """A finding's check raised: a bug or a malformed cell file, never a verdict.

    ``errors`` maps each finding that raised to its exception; ``outcomes``
    holds the findings that could be checked, so a report can still show them
    beside the error."""

    def __init__(self, errors: dict[str, BaseException], outcomes: list[Outcome]) -> None:
        self.errors = errors
        self.outcomes = outcomes
        what = "; ".join(f"{fid}: {type(e).__name__}: {e}" for fid, e in errors.items())
        super().__init__(f"the check of finding(s) {', '.join(errors)} raised ({what}): a bug in the check or a "
                         "malformed cell file, not a verdict")


def _not_run(view: View, ctx: Context, experiment: str, suite: str) -> str | None:
    if view.rows(experiment):
        return None
    if ctx.skips.get(experiment):
        return f"every {experiment} cell skipped: " + "; ".join(dict.fromkeys(ctx.skips[experiment]))
    return f"no {experiment} cells in this session (run {suite})"


def check_e1_1(view: View, ctx: Context) -> Decision:
    """Criterion: without the deadline no valid run of any row loses a frame; with it (uncapped), some
    row's frame loss rises over its no-deadline cell (by more than LOSS_TOL), and so does that of every
    row slower than the camera (mean time per frame without the deadline above the camera period).
    Not decidable when no row's loss rises and none is slower than the camera."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    rows = [(row, cols["no deadline"], cols["deadline"]) for row, cols in sorted(view.rows("E1").items())
            if "no deadline" in cols and "deadline" in cols]
    if not rows:
        return UNDECIDABLE, [], "no row has both the 'no deadline' and the 'deadline' cell"
    alpha = _family(len(rows))
    lines, js, slow, lost_free = [], [], [], []
    for row, free, dl in rows:
        ms, rate = frame_time_ms(free), free.get("labels", {}).get("rate_hz")
        period = 1000.0 / rate if rate else None
        j = compare(WORSE, f"{row}: no deadline -> deadline", LOSS, free, dl, LOSS_TOL, alpha)
        j.line += (f"; {_f(ms, '.1f')} ms per frame without the deadline against a {_f(period, '.1f')} ms camera "
                   f"period" + _paper(PAPER_E1, E1_COLUMNS, row, "no deadline", "deadline"))
        js.append(j)
        lines.append(j.line)
        if not short(free) and any((r.get("frame_loss_pct") or 0.0) > 0 for r in valid_runs(free)):
            lost_free.append(row)
        if ms is not None and period is not None and ms > period:
            slow.append((row, j))
    if lost_free:
        return NOT_REPRODUCED, lines, f"frames were lost without the deadline: {', '.join(lost_free)}"
    if any(j.holds is False for _, j in slow):
        return NOT_REPRODUCED, lines, ("slower than the camera yet the deadline does not raise its loss: "
                                       + ", ".join(r for r, j in slow if j.holds is False))
    if tri_any(js) and tri_all(j for _, j in slow):
        return REPRODUCED, lines, "the deadline alone loses frames for " + ", ".join(
            row for (row, _, _), j in zip(rows, js) if j.holds)
    if tri_any(js) is False and not slow:
        return UNDECIDABLE, lines, "every system here keeps up with the camera, so the deadline has nothing to drop"
    return UNDECIDABLE, lines, open_reason(js)


def check_e1_2(view: View, ctx: Context) -> Decision:
    """Criterion: for some row, a binding CPU cap at least USE_MARGIN above the row's mean CPU use in the
    uncapped deadline cell, with that cell's 1 s CPU peak above the cap (the paper: under 2 cores on
    average, peaks above 5, a 4-core cap), raises frame loss over the deadline cell (by more than
    LOSS_TOL): bursts exhaust the 100 ms quota. Not decidable when no binding cap lies that far above a
    row's mean use with the peak above it."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, cases = [], []
    for row, cols in sorted(view.rows("E1").items()):
        dl = cols.get("deadline")
        use = mean_of(dl, "cpu_mean_cores") if dl else None
        if not use:
            continue
        top = peak(dl, "cpu_peak_cores_1s")
        for label, c in cols.items():
            limit = cap(c)
            if not binding(c) or limit is None or limit < (1 + USE_MARGIN) * use - 1e-9:  # 1e-9: a mean's rounding
                continue
            if top is None or top <= limit:
                lines.append(f"{row} at {label}: the cap lies above the mean use {use:.2f} cores, but the 1 s peak "
                             f"{_f(top, '.2f')} does not exceed it (not tested: no burst to throttle)")
                continue
            cases.append((row, label, dl, c, use, top))
    if not cases:
        return UNDECIDABLE, lines, (f"no binding CPU cap lies {_pct(USE_MARGIN)} above a system's mean CPU use "
                                    f"with its 1 s peak above the cap ({_cores_reason(ctx)})")
    alpha = _family(len(cases))
    js = []
    for row, label, dl, c, use, top in cases:
        j = compare(WORSE, f"{row}: deadline -> {label} (mean use {use:.2f}, 1 s peak {top:.2f} cores)", LOSS, dl,
                    c, LOSS_TOL, alpha)
        j.line += _paper(PAPER_E1, E1_COLUMNS, row, "deadline", label)
        js.append(j)
        lines.append(j.line)
    raised = [f"{row} at {label}" for (row, label, *_), j in zip(cases, js) if j.holds]
    return decide_some(js, lines, f"loss rises under a cap above the mean use: {', '.join(raised)}",
                       "no cap above the mean use raised frame loss")


def _failure_kinds(cell: dict[str, Any]) -> tuple[list[str], list[str], int]:
    """(the paper's tracking failures, the other failures, valid runs) of the cell's valid runs."""
    tracking, other = [], []
    for r in valid_runs(cell):
        if run_succeeded(r):
            continue
        text = r.get("failure") or "failed, no reason recorded"
        (tracking if text.startswith(TRACKING_FAILURES) else other).append(text)
    return tracking, other, len(valid_runs(cell))


def tracking_failed(row: str, label: str, cell: dict[str, Any], free: dict[str, Any]) -> Judgement:
    """Most valid runs lost tracking the paper's way; open when other failures hide whether they did."""
    tracking, other, n = _failure_kinds(cell)
    lost_free, _, n_free = _failure_kinds(free)
    line = (f"{row}: tracking lost in {len(tracking)} of {n} runs at {label} ({cell.get('entry')}), in "
            f"{len(lost_free)} of {n_free} without a cap")
    if tracking:
        line += f": {'; '.join(dict.fromkeys(tracking))}"
    if other:
        line += f"; other failures, reported beside it and not counted: {'; '.join(dict.fromkeys(other))}"
    if short(cell):
        return Judgement(None, f"{line} -- fewer than {MIN_RUNS} valid runs a cell", MIN_RUNS)
    if 2 * len(tracking) > n:
        return Judgement(True, line)
    if 2 * (len(tracking) + len(other)) <= n:
        return Judgement(False, line)
    return Judgement(None, line + " (the other failures hide whether tracking was lost)", None)


def check_e1_3(view: View, ctx: Context) -> Decision:
    """Criterion: for some row whose uncapped deadline cell did not fail, most valid runs under a binding
    CPU cap fail by the paper's tracking failure: lost without relocalisation, or a map reset. Other
    failures (a crash while saving the trajectory, an OOM kill, never initialised) are reported beside
    it and not counted. Not reproduced when every such row keeps tracking in most runs under every
    binding cap. Not decidable without a binding cap."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, judged = [], []
    for row, cols in sorted(view.rows("E1").items()):
        dl = cols.get("deadline")
        capped = sorted((c for c in cols.values() if binding(c)), key=lambda c: -(cap(c) or 0.0))
        if dl is None or not capped:
            continue
        if short(dl):
            judged.append((row, Judgement(None, f"{row}: the deadline cell has {len(valid_runs(dl))} valid runs "
                                                f"(fewer than {MIN_RUNS})", MIN_RUNS)))
        elif failed(dl):
            lines.append(f"{row}: left out, its uncapped deadline cell failed ({dl.get('entry')})")
            continue
        else:
            each = [(c["column"], tracking_failed(row, c["column"], c, dl)) for c in capped]
            label, shown = next((e for e in each if e[1].holds), None) or \
                next((e for e in each if e[1].holds is None), each[-1])
            judged.append((row, Judgement(tri_any(j for _, j in each), shown.line + _paper(
                PAPER_E1, E1_COLUMNS, row, label), needs_some(j for _, j in each), any(_said(j) for _, j in each))))
        lines.append(judged[-1][1].line)
    if not judged:
        return UNDECIDABLE, lines, f"no binding CPU cap with a deadline cell that did not fail ({_cores_reason(ctx)})"
    js = [j for _, j in judged]
    hidden = any(j.holds is None and j.needs is None for j in js)
    return decide_some(js, lines, f"tight caps make tracking fail: {', '.join(r for r, j in judged if j.holds)}",
                       "tight caps only reduced pose output here (or made runs fail otherwise)",
                       "other failures hide whether tracking was lost" if hidden else "")


def check_e1_4(view: View, ctx: Context) -> Decision:
    """Criterion: for some row and binding CPU cap, against the uncapped deadline cell (neither failed):
    K falls (by more than K_REL), SPE rises (by more than ERR_REL and METRE_TOL), and ATE rises by no
    more than the larger of ERR_REL and METRE_TOL (unchanged or lower, the paper says)."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    cases = [(row, label, cols["deadline"], c) for row, cols in sorted(view.rows("E1").items())
             if "deadline" in cols and not failed(cols["deadline"])
             for label, c in cols.items() if binding(c) and not failed(c)]
    if not cases:
        return UNDECIDABLE, [], f"no cell under a binding CPU cap that did not fail ({_cores_reason(ctx)})"
    alpha = _family(len(cases))
    js = [all_of([compare(WORSE, f"{row}: deadline -> {label}", POSES, dl, c, k_tol(dl), alpha),
                  compare(WORSE, "", SPE, dl, c, err_tol(dl, SPE), alpha),
                  not_worse("", ATE, dl, c, err_tol(dl, ATE), alpha)]) for row, label, dl, c in cases]
    shown = [f"{row} at {label}" for (row, label, _, _), j in zip(cases, js) if j.holds]
    return decide_some(js, [j.line for j in js], f"SPE rises where ATE does not: {', '.join(shown)}",
                       "no binding cap made SPE rise without ATE")


def e2_pairs(view: View) -> list[tuple[str, str, dict[str, Any], dict[str, Any]]]:
    """(row, column, capped cell, workload cell): each E2 cell with the capped cell its search aimed at."""
    pairs = []
    for row, cols in sorted(view.rows("E2").items()):
        for label, wl in cols.items():
            labels = wl.get("labels", {})
            capped = view.by_uid(labels.get("e2_reference"))
            if capped is None:  # cells of an older session: the E1 cell of the same column
                capped = view.rows("E1").get(row, {}).get(label)
            if capped is not None:
                pairs.append((row, label, capped, wl))
    return pairs


def _e2_usable(view: View, ctx: Context) -> tuple[list[Any], list[str], str | None]:
    """The pairs whose CPU use was matched (within CPU_MATCH) under a binding cap; lines for every pair."""
    if reason := _not_run(view, ctx, "E2", "suites/e2_workload.py"):
        return [], [], reason
    usable, lines = [], []
    for row, label, capped, wl in e2_pairs(view):
        a, b = capped.get("cpu_mean_cores"), wl.get("cpu_mean_cores")
        matched = a is not None and b is not None and abs(a - b) <= CPU_MATCH * max(a, b)
        tag = "" if binding(capped) else " (cap not binding here)"
        p = paper_entry(PAPER_E2, E2_COLUMNS, row, label)
        lines.append(f"{row} at {label}{tag}: cap {fmt(capped)} vs workload ({wl.get('labels', {}).get('note', '?')} "
                     f"workers) {fmt(wl)}" + ("" if matched else " -- CPU use not matched")
                     + (f"; paper workload {p}, cap {paper_entry(PAPER_E1, E1_COLUMNS, row, label)}" if p else ""))
        if matched and binding(capped):
            usable.append((row, label, capped, wl))
    if not usable:
        return [], lines, (f"no binding cap whose workload run matched its CPU use ({_cores_reason(ctx)})"
                           if lines else "no E2 cell has its capped counterpart in this session")
    return usable, lines, None


def check_e2_1(view: View, ctx: Context) -> Decision:
    """Criterion: pair each E2 cell (uncapped, N stress-ng workers) with the capped cell its search
    aimed at (same row and cap; CPU use within CPU_MATCH of each other, cap binding). Reproduced when
    some pair differs in outcome (the success counts, by the exact test) or in frame loss (by more
    than LOSS_TOL); K alone is not a different outcome."""
    usable, lines, reason = _e2_usable(view, ctx)
    if reason:
        return UNDECIDABLE, lines, reason
    alpha = _family(2 * len(usable))
    js = [any_of([outcome_differs(f"{row} at {label}: cap -> workload", capped, wl, alpha),
                  compare(DIFFERS, "", LOSS, capped, wl, LOSS_TOL, alpha)]) for row, label, capped, wl in usable]
    differ = [f"{row} at {label}" for (row, label, _, _), j in zip(usable, js) if j.holds]
    return decide_some(js, lines + [j.line for j in js],
                       f"cap and workload differ at equal CPU use: {', '.join(differ)}",
                       "caps and workloads gave the same outcome and loss at equal CPU use")


def check_e2_2(view: View, ctx: Context) -> Decision:
    """Criterion: for some pair of E2.1 where neither cell failed, the workload cell reports fewer poses
    (K falls by more than K_REL) and higher ATE and SPE (each rises by more than ERR_REL and METRE_TOL)
    than the capped cell."""
    usable, lines, reason = _e2_usable(view, ctx)
    if reason:
        return UNDECIDABLE, lines, reason
    both = [(r, l, a, b) for r, l, a, b in usable if not failed(a) and not failed(b)]
    if not both:
        return UNDECIDABLE, lines, "no matched pair in which neither the capped nor the workload cell failed"
    alpha = _family(len(both))
    js = [all_of([compare(WORSE, f"{row} at {label}: cap -> workload", POSES, a, b, k_tol(a), alpha),
                  compare(WORSE, "", ATE, a, b, err_tol(a, ATE), alpha),
                  compare(WORSE, "", SPE, a, b, err_tol(a, SPE), alpha)]) for row, label, a, b in both]
    worse = [f"{row} at {label}" for (row, label, _, _), j in zip(both, js) if j.holds]
    return decide_some(js, lines + [j.line for j in js],
                       f"fewer poses and higher errors under the workload: {', '.join(worse)}",
                       "no system fared worse under the workload than under the cap")


def _gpu_reason(view: View, ctx: Context, experiment: str, suite: str, need: str) -> str | None:
    if ctx.gpu is False:
        return f"this host has no GPU ({need}{': ' + ctx.gpu_reason if ctx.gpu_reason else ''})"
    return _not_run(view, ctx, experiment, suite)


def _gpu_rows(view: View, ctx: Context, experiment: str) -> dict[str, dict[str, dict[str, Any]]]:
    return {row: cols for row, cols in sorted(view.rows(experiment).items()) if row.split()[0] in ctx.gpu_systems}


def check_e3_1(view: View, ctx: Context) -> Decision:
    """Criterion: under every SqueezeGPU setting, cuVSLAM's K, ATE and SPE are unchanged against its E1
    deadline cell: K within K_STABLE_REL (the paper's change is 0.2 %, 1 of 500 poses, and no margin
    equal to an observed change can ever be shown; 1 % is 5 poses), ATE and SPE within METRE_TOL."""
    if "cuvslam" in ctx.missing or not any(r.startswith("cuvslam") for r in view.rows("E3")):
        why = ctx.missing.get("cuvslam", "this project has no cuVSLAM adapter")
        return UNDECIDABLE, [], f"cuVSLAM is not installed ({why})" + ("; no GPU" if ctx.gpu is False else "")
    lines, js = [], []
    for row, cols in sorted(view.rows("E3").items()):
        if not row.startswith("cuvslam"):
            continue
        dl = view.rows("E1").get(row, {}).get("deadline")
        if dl is None:
            return UNDECIDABLE, [], "no E1 deadline cell for cuVSLAM to compare with"
        for label, c in cols.items():
            j = all_of([compare(UNCHANGED, f"{row}: deadline -> {label}", POSES, dl, c, k_tol(dl, K_STABLE_REL),
                                ALPHA),
                        compare(UNCHANGED, "", ATE, dl, c, METRE_TOL, ALPHA),
                        compare(UNCHANGED, "", SPE, dl, c, METRE_TOL, ALPHA)])
            j.line += _paper_across(row, (PAPER_E1, E1_COLUMNS, "deadline"), (PAPER_E3, E3_COLUMNS, label))
            js.append(j)
            lines.append(j.line)
    return decide_every(js, lines, "cuVSLAM's pose output and accuracy unchanged under every GPU workload",
                        "cuVSLAM changed under a GPU workload")


def kept_shares(light: dict[str, Any], heavy: dict[str, Any]) -> list[float | None]:
    """Per run, K at the heavier setting as a share (%) of K at the lighter one, the runs paired in order.

    Pairing the i-th run of each cell (independent runs, so any pairing is a
    fair draw) makes the ratios' spread carry both cells' spread."""
    a = [r.get("poses") for r in valid_runs(light) if run_succeeded(r)]
    b = [r.get("poses") for r in valid_runs(heavy) if run_succeeded(r)]
    return [None if x is None or y is None or not x else 100.0 * y / x for x, y in zip(a, b)]


def check_e3_2(view: View, ctx: Context) -> Decision:
    """Criterion: between two GPU systems' rows, the share of K kept from duty 0.25 to duty 0.95 (4096
    matrices, per run, neither cell failed) differs by more than KEPT_DIFF_PP (the paper: DROID-SLAM
    keeps 43 %, DPV-SLAM 34 %, VGGT-SLAM and MASt3R-SLAM all of theirs)."""
    if reason := _gpu_reason(view, ctx, "E3", "suites/e3_gpu.py", "SqueezeGPU needs one"):
        return UNDECIDABLE, [], reason
    kept: dict[str, tuple[list[float | None], bool]] = {}
    lines = []
    for row, cols in _gpu_rows(view, ctx, "E3").items():
        lo, hi = cols.get("duty 0.25"), cols.get("duty 0.95")
        if lo and hi and not failed(lo) and not failed(hi):
            kept[row] = (kept_shares(lo, hi), short(lo, hi))
            lines.append(f"{row}: K {_f(mean_value(lo, POSES), '.0f')} -> {_f(mean_value(hi, POSES), '.0f')}")
    if len(kept) < 2:
        return UNDECIDABLE, lines, "fewer than two GPU systems ran E3 here (the paper's are learning-based: " \
                                   "DROID-SLAM, DPV-SLAM, MASt3R-SLAM, VGGT-SLAM)"
    pairs = [(a, b) for i, a in enumerate(kept) for b in list(kept)[i + 1:]]
    alpha = _family(len(pairs))
    js = []
    for a, b in pairs:
        v = vd.compare_runs("K kept", kept[a][0], kept[b][0], KEPT_DIFF_PP, True, alpha, " %")
        js.append(judge(DIFFERS, f"K kept at duty 0.95, {a} -> {b}", v, True, kept[a][1] or kept[b][1]))
    lines += [j.line for j in js]
    return decide_some(js, lines, "the systems keep different shares of their pose output",
                       "every GPU system kept the same share of its pose output")


def check_e3_3(view: View, ctx: Context) -> Decision:
    """Criterion: for some GPU system's row, K at duty 0.95 falls from 4096 to 8192 matrices (by more
    than K_REL; neither cell failed)."""
    if reason := _gpu_reason(view, ctx, "E3", "suites/e3_gpu.py", "SqueezeGPU needs one"):
        return UNDECIDABLE, [], reason
    cases = [(row, cols["duty 0.95"], cols["8192 duty 0.95"]) for row, cols in _gpu_rows(view, ctx, "E3").items()
             if "duty 0.95" in cols and "8192 duty 0.95" in cols
             and not failed(cols["duty 0.95"]) and not failed(cols["8192 duty 0.95"])]
    if not cases:
        return UNDECIDABLE, [], "no GPU system ran both duty-0.95 settings here without failing"
    alpha = _family(len(cases))
    js = [compare(WORSE, f"{row}: 4096 -> 8192 at duty 0.95", POSES, a, b, k_tol(a), alpha) for row, a, b in cases]
    fewer = [row for (row, _, _), j in zip(cases, js) if j.holds]
    return decide_some(js, [j.line for j in js], f"larger matrices reduce pose output: {', '.join(fewer)}",
                       "larger matrices did not reduce any system's pose output")


def check_e4_1(view: View, ctx: Context) -> Decision:
    """Criterion: every row of a system doing no GPU computation loses no more frames beside SAM 3 than
    in its E1 deadline cell (at most LOSS_TOL more), with ATE and SPE unchanged (within METRE_TOL; the
    paper: 0.001 m)."""
    if reason := _gpu_reason(view, ctx, "E4", "suites/e4_cotenant.py", "SAM 3 runs on one"):
        return UNDECIDABLE, [], reason
    js = []
    for row, cols in sorted(view.rows("E4").items()):
        c, dl = cols.get("beside SAM 3"), view.rows("E1").get(row, {}).get("deadline")
        if c is None or dl is None or row.split()[0] in ctx.gpu_systems:
            continue
        j = all_of([not_worse(f"{row}: deadline -> beside SAM 3", LOSS, dl, c, LOSS_TOL, ALPHA),
                    compare(UNCHANGED, "", ATE, dl, c, METRE_TOL, ALPHA),
                    compare(UNCHANGED, "", SPE, dl, c, METRE_TOL, ALPHA)])
        j.line += _paper_across(row, (PAPER_E1, E1_COLUMNS, "deadline"), (PAPER_E4, E4_COLUMNS, "beside SAM 3"))
        js.append(j)
    if not js:
        return UNDECIDABLE, [], "no CPU system has both a 'beside SAM 3' cell and an E1 deadline cell " \
                                "(SAM 3 needs a GPU and its package)"
    return decide_every(js, [j.line for j in js], "the co-tenant left the CPU systems as they were",
                        "the co-tenant changed a system that does not compute on the GPU")


def gpu_busy(cell: dict[str, Any]) -> float | None:
    """The GPU's busy share (%) over the cell's runs, as NVML reads it for the whole device."""
    return mean_of(cell, "gpu_util_mean_pct") if any(_telemetry(r, "gpu_util_mean_pct") is not None
                                                      for r in valid_runs(cell)) else None


def matched_duties(busy: float, duties: list[tuple[str, float, dict[str, Any]]]) -> list[tuple[str, float,
                                                                                                  dict[str, Any]]]:
    """The E3 duty cycles whose runs kept the GPU about as busy: the nearest below and above, or the nearest."""
    below = [d for d in duties if d[1] <= busy]
    above = [d for d in duties if d[1] >= busy]
    if below and above:
        pick = [max(below, key=lambda d: d[1]), min(above, key=lambda d: d[1])]
    else:
        pick = [min(duties, key=lambda d: abs(d[1] - busy))]
    return list({d[0]: d for d in pick}.values())


def check_e4_2(view: View, ctx: Context) -> Decision:
    """Criterion: for every GPU system, the E3 duty cycles matched to the co-tenant are those whose runs
    kept this host's GPU about as busy as the runs beside SAM 3 did (NVML's device busy share, the
    system's own share on both sides: the nearest duty cycle below and above, not the paper's 0.75 and
    0.95); the frame loss beside SAM 3 lies between theirs, within LOSS_TOL either side."""
    if reason := _gpu_reason(view, ctx, "E4", "suites/e4_cotenant.py", "SAM 3 runs on one"):
        return UNDECIDABLE, [], reason
    lines, js, unmeasured = [], [], []
    for row, cols in _gpu_rows(view, ctx, "E4").items():
        c, e3 = cols.get("beside SAM 3"), view.rows("E3").get(row, {})
        shares = {k: gpu_busy(e3[k]) for k in E3_DUTY_COLUMNS if k in e3}
        if c is None or not shares:
            continue
        busy = gpu_busy(c)
        duties = [(k, b, e3[k]) for k, b in shares.items() if b is not None]
        if busy is None or len(duties) < len(shares):
            unmeasured.append(row)
            continue
        near = sorted(matched_duties(busy, duties), key=lambda d: mean_value(d[2], LOSS) or 0.0)
        low, high = near[0], near[-1]
        what = f"{row}: GPU {busy:.0f} % busy beside SAM 3, matched to E3 " + " and ".join(
            f"{k} ({b:.0f} % busy)" for k, b, _ in near)
        j = all_of([bound_cells(f"{what}; {low[0]} -> beside SAM 3", LOSS, low[2], c, LOSS_TOL, False, ALPHA),
                    bound_cells(f"{high[0]} -> beside SAM 3", LOSS, high[2], c, LOSS_TOL, True, ALPHA)])
        js.append(j)
        lines.append(j.line)
    if not js:
        why = (f"the GPU's busy share was not measured (NVML) in the E3 and E4 runs of {', '.join(unmeasured)}"
               if unmeasured else "no GPU system has both a SAM 3 cell and E3 duty-cycle cells")
        return UNDECIDABLE, lines, why
    return decide_every(js, lines, "the co-tenant's effect is that of the duty cycles with its share of the GPU",
                        "the co-tenant's effect differs from the duty cycles with its share of the GPU")


def _memory_excess(free: dict[str, Any], c: dict[str, Any]) -> tuple[float | None, str]:
    """How far (a fraction, > 0: above) the uncapped peaks exceed the budget's memory and GPU memory."""
    budget, mem, gmem = cap(c, "memory_mb"), peak(free, "mem_peak_mb"), peak(free, "gpu_mem_peak_mb")
    if budget is None or mem is None:
        return None, ""
    gpu_cap = cap(c, "gpu_memory_mb") if c.get("labels", {}).get("gpu_caps") else None
    excess = [mem / budget - 1.0] + ([gmem / gpu_cap - 1.0] if gpu_cap and gmem is not None else [])
    text = f"uncapped peak {mem:.0f} MB of {budget:.0f} MB" + (
        f", GPU {gmem:.0f} MB of {gpu_cap:.0f} MB" if gpu_cap and gmem is not None else "")
    return max(excess), text


def check_e5_1(view: View, ctx: Context) -> Decision:
    """Criterion: for every row whose uncapped cell did not fail, at every budget: when the uncapped
    memory peak (and GPU memory peak, where a GPU cap applied) fits the budget, the budget cell does not
    fail; when a peak exceeds it by more than MEMORY_MARGIN, the cell fails (a peak within that margin
    above is borderline, shown and not counted: the paper's DROID-SLAM ran at 8.3 of 8 GiB). Not
    decidable unless some row's peak exceeds some budget by more than the margin: a host where every
    system fits every budget cannot show what memory predicts."""
    if reason := _not_run(view, ctx, "E5", "suites/e5_budgets.py"):
        return UNDECIDABLE, [], reason
    lines, js, exceeding = [], [], 0
    for row, cols in sorted(view.rows("E5").items()):
        free = cols.get("uncapped")
        if free is None:
            continue
        if not short(free) and failed(free):
            lines.append(f"{row}: left out, it fails with nothing capped ({free.get('entry')})")
            continue
        for label, c in cols.items():
            excess, text = _memory_excess(free, c)
            if excess is None:
                continue
            ran = not failed(c)
            p = paper_entry(PAPER_E5, E5_COLUMNS, row, label)
            line = f"{row} at {label}: {text}, {'fits' if excess <= 0 else f'{100 * excess:.0f} % above'}; " \
                   f"{'ran' if ran else 'failed'} ({c.get('entry')})" + (f"; paper {p}" if p else "")
            if 0 < excess <= MEMORY_MARGIN:
                lines.append(line + " -- borderline, not counted")
                continue
            exceeding += excess > 0
            holds = None if short(free, c) else (ran if excess <= 0 else not ran)
            js.append(Judgement(holds, line + (f" -- fewer than {MIN_RUNS} valid runs a cell" if holds is None
                                               else ""), MIN_RUNS if holds is None else None))
            lines.append(js[-1].line)
    if not js:
        return UNDECIDABLE, lines, "no row has an uncapped cell with a memory peak and a budget cell"
    if not exceeding:
        return UNDECIDABLE, lines, (f"no row's uncapped memory peak exceeds a budget by more than "
                                    f"{_pct(MEMORY_MARGIN)}: the budgets cannot show here whether memory predicts "
                                    "the outcome")
    return decide_every(js, lines, "the uncapped memory peak predicted every budget's outcome",
                        "a budget's outcome disagreed with the uncapped memory peak")


def check_e5_2(view: View, ctx: Context) -> Decision:
    """Criterion: ORB-SLAM3 stereo's ATE or SPE at some budget rises over its uncapped value (by more
    than METRE_TOL), and every other classical row's ATE and SPE rise by no more than METRE_TOL at every
    budget. Not decidable without ORB-SLAM3 stereo and another classical row, or when no budget's CPU
    cap binds here (the budget then shrinks nothing ORB-SLAM3 uses)."""
    if reason := _not_run(view, ctx, "E5", "suites/e5_budgets.py"):
        return UNDECIDABLE, [], reason
    rows = {r: c for r, c in sorted(view.rows("E5").items()) if r.split()[0] in CLASSICAL and "uncapped" in c}
    budgets = {r: [(label, c) for label, c in cols.items() if label != "uncapped"] for r, cols in rows.items()}
    if "orbslam3 stereo" not in rows or len(rows) < 2:
        return UNDECIDABLE, [], "needs ORB-SLAM3 stereo and another classical row (ORB-SLAM3 stereo-inertial, " \
                                "OKVIS2) in E5"
    if not any(binding(c) for cells in budgets.values() for _, c in cells):
        return UNDECIDABLE, [f"{r} at {label} (CPU cap not binding): {rows[r]['uncapped'].get('entry')} -> "
                             f"{c.get('entry')}" + _paper(PAPER_E5, E5_COLUMNS, r, "uncapped", label)
                             for r, cells in budgets.items() for label, c in cells], \
            f"no budget's CPU cap binds ({_cores_reason(ctx)}; the budgets give 8 and 6)"
    stereo = budgets["orbslam3 stereo"]
    alpha = _family(2 * len(stereo))
    free = rows["orbslam3 stereo"]["uncapped"]
    loses = [any_of([compare(WORSE, f"orbslam3 stereo: uncapped -> {label}", ATE, free, c, METRE_TOL, alpha),
                     compare(WORSE, "", SPE, free, c, METRE_TOL, alpha)]) for label, c in stereo]
    keeps = [all_of([not_worse(f"{r}: uncapped -> {label}", ATE, rows[r]["uncapped"], c, METRE_TOL, ALPHA),
                     not_worse("", SPE, rows[r]["uncapped"], c, METRE_TOL, ALPHA)])
             for r, cells in budgets.items() if r != "orbslam3 stereo" for label, c in cells]
    lines = [j.line for j in loses + keeps]
    lost, kept = tri_any(loses), tri_all(keeps)
    if lost and kept:
        return REPRODUCED, lines, "only ORB-SLAM3 stereo lost accuracy at a budget"
    if lost is False:
        return NOT_REPRODUCED, lines, "ORB-SLAM3 stereo kept its accuracy at every budget"
    if kept is False:
        return NOT_REPRODUCED, lines, "another classical row also lost accuracy at a budget"
    both = [Judgement(lost, "", needs_some(loses), any(map(_said, loses))),
            Judgement(kept, "", needs_every(keeps), all(map(_said, keeps)))]
    return UNDECIDABLE, lines, open_reason(loses + keeps, needs=needs_every(both))


def _phase_values(rs: list[dict[str, Any]], phase: str, key: str) -> list[float | None]:
    return [{p["phase"]: p for p in r["phases"]}[phase].get(key) for r in rs]


def _e6_runs(cell: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in valid_runs(cell) if {"clean", "squeeze", "released"} <= {p.get("phase")
                                                                                  for p in r.get("phases") or []}]


def _e6_row(row: str, rs: list[dict[str, Any]]) -> Judgement:
    """A row recovers: the squeeze holds frames back, the released phase receives more again, nearly as
    many as the clean phase, and poses nearly as many of them."""
    few = len(rs) < MIN_RUNS
    clean, sq, rel = (_phase_values(rs, p, "received_pct") for p in ("clean", "squeeze", "released"))

    def cmp(kind: dict[str, bool], what: str, a: list[float | None], b: list[float | None]) -> Judgement:
        return judge(kind, what, vd.compare_runs("received", a, b, LOSS_TOL, False, ALPHA, " %"), False, few)

    return all_of([cmp(WORSE, f"{row}: clean -> squeeze, received", clean, sq),
                   cmp(BETTER, "squeeze -> released, received", sq, rel),
                   bound("clean -> released", "received", clean, rel, RECOVER_PP, False, ALPHA, " %", few),
                   bound("clean -> released", "posed", _phase_values(rs, "clean", "posed_pct"),
                         _phase_values(rs, "released", "posed_pct"), POSED_PP, False, ALPHA, " %", few)])


def _e6_run_line(row: str, r: dict[str, Any]) -> str:
    ph = {p["phase"]: p for p in r["phases"]}
    sq, rel, clean = ph["squeeze"], ph["released"], ph["clean"]
    saved = clean.get("saved_poses")
    return (f"{row} {r.get('run_id')}: clean {_f(clean.get('received_pct'), '.0f')} %, squeeze "
            f"{_f(sq.get('received_pct'), '.0f')} %, released {_f(rel.get('received_pct'), '.0f')} % received "
            f"({_f(rel.get('posed_pct'), '.0f')} % posed); {'map reset' if _reset(r) else 'no map reset'}; saved poses "
            f"from the clean phase: {'?' if saved is None else saved} of {clean.get('frames')} frames")


def _reset(run: dict[str, Any]) -> bool:
    return "map reset" in (run.get("failure") or "")


def check_e6_1(view: View, ctx: Context) -> Decision:
    """Criterion: for every row (its runs with the clean, squeeze and released phases), the squeeze's
    received share falls against the clean phase's (by more than LOSS_TOL); the released phase's rises
    again over the squeeze's, to no more than RECOVER_PP below the clean phase's, and its posed share is
    no more than POSED_PP below the clean phase's (the released phase against the clean phase, so a
    system slower than the camera even unconstrained can recover). Most runs reset the map, counted as
    k of n as the paper does (five of six), and no run that reset it kept a pose of the clean phase in
    its saved trajectory (counted in the saved file, not the live poses)."""
    if reason := _not_run(view, ctx, "E6", "suites/e6_recovery.py"):
        return UNDECIDABLE, [], reason
    lines, rows, all_runs = [], [], []
    for row, cols in sorted(view.rows("E6").items()):
        rs = [r for c in cols.values() for r in _e6_runs(c)]
        if not rs:
            continue
        all_runs += rs
        rows.append((row, _e6_row(row, rs)))
        lines += [_e6_run_line(row, r) for r in rs] + [rows[-1][1].line]
    if not all_runs:
        return UNDECIDABLE, lines, "no E6 run with the clean, squeeze and released phases"
    resets = _e6_resets(all_runs, few=any(len(_e6_runs(c)) < MIN_RUNS for cols in view.rows("E6").values()
                                          for c in cols.values() if _e6_runs(c)))
    lines.append(resets.line)
    js = [j for _, j in rows] + [resets]
    holds = tri_all(js)
    if holds:
        return REPRODUCED, lines, resets.line + "; every row recovered"
    if holds is False:
        parts = [f"{row} does not recover after the release" for row, j in rows if j.holds is False]
        return NOT_REPRODUCED, lines, "; ".join(parts + ([resets.line] if resets.holds is False else []))
    uncounted = "not counted per phase" in resets.line
    return UNDECIDABLE, lines, open_reason(js, "a reset run's saved trajectory was not counted per phase"
                                           if uncounted else "", every=True)


def _e6_resets(rs: list[dict[str, Any]], few: bool) -> Judgement:
    """Most runs reset the map (k of n, as the paper counts five of six), and none that did kept a pose of the
    clean phase in its saved trajectory; open when a reset run's saved file was not counted per phase, or
    when a cell has fewer than MIN_RUNS such runs (``few``)."""
    resets = [r for r in rs if _reset(r)]
    saved = [{p["phase"]: p for p in r["phases"]}["clean"].get("saved_poses") for r in resets]
    kept_past = sum(s not in (0, None) for s in saved)
    uncounted = None in saved
    line = f"{len(resets)} of {len(rs)} runs reset the map (the paper: 5 of 6)" + (
        f", {kept_past} of them kept clean-phase poses in the saved trajectory" if kept_past else "") + (
        "; a reset run's saved trajectory was not counted per phase" if uncounted else "")
    if few:
        return Judgement(None, f"{line} -- fewer than {MIN_RUNS} valid runs a cell", MIN_RUNS)
    return Judgement(None if uncounted else (2 * len(resets) > len(rs) and not kept_past), line, None)


FINDINGS: list[Finding] = [
    Finding("E1.1", "E1", "Several SLAM systems lose frames under the deadline even without resource caps.",
            check_e1_1.__doc__ or "", "EuRoC at 20 Hz: ORB-SLAM3 loses 15 %, ORB-SLAM3-I and OKVIS2-X 0 %; "
            "learning-based 16-75 %", check_e1_1),
    Finding("E1.2", "E1", "CPU caps above average CPU use can still increase frame loss.", check_e1_2.__doc__ or "",
            "DROID-SLAM averages < 2 cores, a 4-core cap raises its loss from 34 % to 50 % (peaks above 5 cores)",
            check_e1_2),
    Finding("E1.3", "E1", "Tight CPU caps can cause tracking failure, not just reduce pose output.",
            check_e1_3.__doc__ or "", "ORB-SLAM3 and ORB-SLAM3-I fail from 2 cores (tracking lost without "
            "relocalisation, or map resets); OKVIS2-X still reports 95 poses (81 % lost) at 0.5 cores", check_e1_3),
    Finding("E1.4", "E1", "SPE reveals increased position error under CPU caps that ATE alone misses.",
            check_e1_4.__doc__ or "", "VGGT-SLAM at 0.5 cores: K 41 -> 17, ATE 0.021 m unchanged, SPE 0.313 -> "
            "0.858 m; OKVIS2-X: ATE 0.027 -> 0.024, SPE 0.028 -> 0.088 m", check_e1_4),
    Finding("E2.1", "E2", "CPU caps and competing workloads can produce different tracking outcomes despite "
            "similar average CPU use.", check_e2_1.__doc__ or "", "ORB-SLAM3-I at ~1 core: the 1-core cap fails "
            "(88 / x), 30 workers succeed (28/0.026/0.030 [271])", check_e2_1),
    Finding("E2.2", "E2", "Some SLAM systems report fewer poses and higher errors under competing CPU workloads "
            "than under CPU caps.", check_e2_2.__doc__ or "", "DPV-SLAM at 1 core vs 23 workers: K 327 -> 283, "
            "ATE 0.497 -> 0.594 m, SPE 0.509 -> 0.668 m", check_e2_2),
    Finding("E3.1", "E3", "cuVSLAM's pose output and accuracy remain nearly unchanged under competing GPU "
            "workloads.", check_e3_1.__doc__ or "", "cuVSLAM: 499-500 poses against 500, ATE 0.070-0.071 m, SPE "
            "0.071 m", check_e3_1),
    Finding("E3.2", "E3", "Increasing the GPU workload's duty cycle affects pose output differently across the "
            "learning-based SLAM systems.", check_e3_2.__doc__ or "", "duty 0.25 -> 0.95: DROID-SLAM K 61 -> 26, "
            "DPV-SLAM 346 -> 116; VGGT-SLAM 34 at every duty", check_e3_2),
    Finding("E3.3", "E3", "Larger workload matrices can reduce pose output even when the duty cycle is "
            "unchanged.", check_e3_3.__doc__ or "", "duty 0.95, 4096 -> 8192: DROID-SLAM K 26 -> 20, DPV-SLAM "
            "116 -> 101", check_e3_3),
    Finding("E4.1", "E4", "The co-tenant does not affect the systems that do little or no computation on the GPU.",
            check_e4_1.__doc__ or "", "ORB-SLAM3, ORB-SLAM3-I, OKVIS2-X, cuVSLAM beside SAM 3 match their deadline "
            "cells to 0.001 m (orbslam3i 0/0.027/0.026 [396])", check_e4_1),
    Finding("E4.2", "E4", "For the systems that compute on the GPU, the co-tenant has the same effect as a "
            "synthetic workload with the same share of the GPU.", check_e4_2.__doc__ or "",
            "SAM 3 keeps the GPU 77 % busy; DPV-SLAM: 71 % lost beside it, 67 % / 77 % at duty 0.75 / 0.95",
            check_e4_2),
    Finding("E5.1", "E5", "A system's memory use predicts whether it runs at a budget.", check_e5_1.__doc__ or "",
            "the classical systems and DPV-SLAM fit both budgets and run at both; MASt3R-SLAM and VGGT-SLAM "
            "exceed the desktop's GPU memory and fail at both; DROID-SLAM (8.3 of 8 GiB) is borderline",
            check_e5_1),
    Finding("E5.2", "E5", "Of the classical systems, only ORB-SLAM3 without IMU loses accuracy as the budget "
            "shrinks.", check_e5_2.__doc__ or "", "ORB-SLAM3 ATE 0.073 -> 0.107 -> 0.148 m, K 424 -> 333 -> 273; "
            "ORB-SLAM3-I, OKVIS2-X, cuVSLAM within 0.002 m", check_e5_2),
    Finding("E6.1", "E6", "ORB-SLAM3 recovers after the cap lifts, but its saved trajectory no longer contains the "
            "frames from before recovery.", check_e6_1.__doc__ or "", "squeeze: 17-26 % received; released: 71-93 % "
            "received, 98-100 % posed; 5 of 6 runs reset the map, the saved trajectory starts after the release",
            check_e6_1),
]

#: how every criterion decides, said once beside the criteria (findings.md, the README)
METHOD = (f"Every \"rises\", \"falls\", \"differs\" and \"unchanged\" is a comparison of the two cells' per-run "
          f"values (Welch's interval, one-sided level {ALPHA:g}; success counts by Fisher's exact test) with the "
          f"tolerance named; a finding that one comparison suffices for tests each of its m comparisons at "
          f"{ALPHA:g}/m. A cell needs {MIN_RUNS} valid runs; a cell failed when more than half of its valid runs "
          "failed. A comparison that cannot tell makes the finding not decidable, with the repeats that would decide.")

_NAMES = (("LOSS_TOL", f"{LOSS_TOL:g} points"), ("KEPT_DIFF_PP", f"{KEPT_DIFF_PP:g} points"),
          ("RECOVER_PP", f"{RECOVER_PP:g} points"), ("POSED_PP", f"{POSED_PP:g} points"),
          ("METRE_TOL", f"{METRE_TOL:g} m"), ("CPU_MATCH", _pct(CPU_MATCH)), ("USE_MARGIN", _pct(USE_MARGIN)),
          ("MEMORY_MARGIN", _pct(MEMORY_MARGIN)), ("K_STABLE_REL", _pct(K_STABLE_REL)), ("K_REL", _pct(K_REL)),
          ("ERR_REL", _pct(ERR_REL)), ("MIN_RUNS", str(MIN_RUNS)))


def _criterion(doc: str) -> str:
    text = " ".join(doc.split()).removeprefix("Criterion: ")
    for name, value in _NAMES:
        text = re.sub(rf"\b{name}\b", value, text)
    return text


def evaluate(cells: list[dict[str, Any]], ctx: Context | None = None) -> list[Outcome]:
    """Every finding against the cells, in the paper's order.

    A check that raises is not a verdict: the others are still checked, then
    :class:`FindingCheckError` is raised with their outcomes and the errors."""
    ctx, view = ctx or Context(), View(cells)
    out, errors = [], {}
    for f in FINDINGS:
        try:
            verdict, lines, reason = f.check(view, ctx)
        except Exception as exc:  # a bug, or a malformed cell file: loudly, never "not decidable"
            errors[f.id] = exc
            continue
        out.append(Outcome(f.id, f.experiment, f.title, _criterion(f.criterion), verdict, lines, f.paper, reason))
    if errors:
        raise FindingCheckError(errors, out) from next(iter(errors.values()))
    return out
