"""The paper's fourteen findings as checks on a session's cells.

Each finding is the paper's sentence, the criterion this module applies
(written next to its check, and in the README), the paper's own numbers, and
a check that reads the cell dicts a session wrote to ``cells/*.json``
(``Cell.to_dict`` plus ``run_results``). A check answers

* ``reproduced`` -- the cells show what the paper found, with the numbers;
* ``not reproduced`` -- the cells could show it and do not, with the numbers;
* ``not decidable here`` -- the cells cannot show it, and why (the experiment
  did not run, the host has too few cores for the cap to bind, the system is
  not installed, there is no GPU).

Rows are ``system sensor`` as in the tables; the paper's rows are mapped by
:data:`PAPER_ROWS` (ORB-SLAM3 stereo is the paper's "orbslam3", stereo-inertial
its "orbslam3i", OKVIS2 stereo-inertial its "okvis2x"), and where the paper
states numbers for a row, they are shown beside the measured ones.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

REPRODUCED = "reproduced"
NOT_REPRODUCED = "not reproduced"
UNDECIDABLE = "not decidable here"
VERDICTS = (REPRODUCED, NOT_REPRODUCED, UNDECIDABLE)

# -- tolerances (every criterion below names the ones it uses) -------------------------------
LOSS_PP = 1.0  # frame loss "rises" when it grows by more than 1 percentage point (5 of 500 frames)
LOSS_DIFF_PP = 10.0  # two outcomes "differ" in frame loss by more than 10 points
METRE_TOL = 0.002  # the paper's "within 0.002 m": ATE/SPE "unchanged"
REL = 0.10  # K "falls", SPE "rises" by more than 10 %
CPU_MATCH = 0.25  # "similar average CPU use": within 25 % of each other (E2's search aims at 5 %)

# the paper's rows that this project can run, and the (system, sensor) rows they are here
PAPER_ROWS = {("orbslam3", "stereo"): "orbslam3", ("orbslam3", "stereo-inertial"): "orbslam3i",
              ("okvis2", "stereo-inertial"): "okvis2x", ("cuvslam", "stereo"): "cuvslam"}
CLASSICAL = ("orbslam3", "okvis2", "okvis2x", "cuvslam", "openvins")

# The paper's tables (classical rows; the learning-based and Gaussian-splatting rows are not run here).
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
E5_COLUMNS = ["uncapped", "8 / 16 / 8", "6 / 4 / 4"]
PAPER_E5 = {
    "orbslam3i": "0/0.027/0.026 [396] | 0/0.027/0.025 [397] | 12/0.026/0.026 [373]",
    "orbslam3": "15/0.073/0.073 [424] | 33/0.107/0.111 [333] | 48/0.148/0.164 [273]",
    "okvis2x": "0/0.027/0.028 [498] | 1/0.026/0.027 [492] | 1/0.026/0.027 [494]",
}


def paper_entry(table: dict[str, str], columns: list[str], row: str, column: str) -> str | None:
    """The paper's entry for a row label of this project (``orbslam3 stereo``) and a column, or None."""
    system, _, sensor = row.partition(" ")
    name = PAPER_ROWS.get((system, sensor))
    if name not in table or column not in columns:
        return None
    return table[name].split(" | ")[columns.index(column)].strip()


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


def failed(cell: dict[str, Any]) -> bool:
    return bool(cell.get("failed"))


def failed_runs(cell: dict[str, Any]) -> tuple[int, int]:
    """(failed, valid) runs of the cell; a cell without per-run outcomes counts as one run, failed or not.
    Invalid runs (a constraint not in force) say nothing about tracking and are left out."""
    outcomes = [r.get("outcome") for r in runs(cell) if r.get("outcome") and r.get("valid", True)]
    if not outcomes:
        return (1, 1) if failed(cell) else (0, 1)
    return sum(o != "succeeded" for o in outcomes), len(outcomes)


def mostly_failed(cell: dict[str, Any]) -> bool:
    """At least half the runs failed: with three repeats, two failures are the cap's doing, not a fluke."""
    bad, n = failed_runs(cell)
    return 2 * bad >= n


def cap(cell: dict[str, Any], key: str = "cpu") -> float | None:
    return (cell.get("labels", {}).get("caps") or {}).get(key)


def binding(cell: dict[str, Any]) -> bool:
    """A CPU cap that can bind on this host (4 cores on a 2-core host limits nothing)."""
    b = cell.get("labels", {}).get("cap_binding") or {}
    return cap(cell) is not None and bool(b.get("cpu", False))


def runs(cell: dict[str, Any]) -> list[dict[str, Any]]:
    return cell.get("run_results") or []


def peak(cell: dict[str, Any], key: str) -> float | None:
    values = [(r.get("telemetry") or {}).get("slam", {}).get(key) for r in runs(cell)]
    values = [v for v in values if v is not None]
    return max(values) if values else None


def frame_time_ms(cell: dict[str, Any]) -> float | None:
    """Mean time per delivered frame over the cell's runs (tracking window, else wall time)."""
    times = []
    for r in runs(cell):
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


def _rises(new: float | None, old: float | None) -> bool:
    return new is not None and old is not None and new > old * (1 + REL) and new > old + METRE_TOL


def _unchanged_or_lower(new: float | None, old: float | None) -> bool:
    return new is not None and old is not None and (new <= old * (1 + REL) or new <= old + METRE_TOL)


# -- findings ----------------------------------------------------------------------------------
Check = Callable[[View, Context], tuple[str, list[str], str | None]]  # verdict, measured lines, reason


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


def _not_run(view: View, ctx: Context, experiment: str, suite: str) -> str | None:
    if view.rows(experiment):
        return None
    if ctx.skips.get(experiment):
        return f"every {experiment} cell skipped: " + "; ".join(dict.fromkeys(ctx.skips[experiment]))
    return f"no {experiment} cells in this session (run {suite})"


def _cores_reason(ctx: Context) -> str:
    return f"this host has {ctx.host_cores} cores" if ctx.host_cores else "the host's cores are unknown"


def check_e1_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: without the deadline every row loses 0 % of frames; with it (uncapped), at least one row
    loses more than LOSS_PP, and every row slower than the camera (mean time per frame without the
    deadline above the camera period) does. Not decidable when no row loses frames and none is slower."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, zero_ok, losing, slow_keeping = [], True, [], []
    for row, cols in sorted(view.rows("E1").items()):
        free, dl = cols.get("no deadline"), cols.get("deadline")
        if free is None or dl is None:
            continue
        ms, rate = frame_time_ms(free), free.get("labels", {}).get("rate_hz")
        period = 1000.0 / rate if rate else None
        slow = ms is not None and period is not None and ms > period
        zero_ok &= (free.get("frame_loss_pct") or 0.0) == 0.0
        if (dl.get("frame_loss_pct") or 0.0) > LOSS_PP:
            losing.append(row)
        elif slow:
            slow_keeping.append(row)
        paper = f"; paper {paper_entry(PAPER_E1, E1_COLUMNS, row, 'no deadline')} -> " \
                f"{paper_entry(PAPER_E1, E1_COLUMNS, row, 'deadline')}" if paper_entry(PAPER_E1, E1_COLUMNS, row,
                                                                                          "deadline") else ""
        lines.append(f"{row}: no deadline {free.get('entry')} -> deadline {dl.get('entry')}; "
                     f"{_f(ms, '.1f')} ms per frame against a {_f(period, '.1f')} ms camera period{paper}")
    if not lines:
        return UNDECIDABLE, [], "no row has both the 'no deadline' and the 'deadline' cell"
    if not zero_ok:
        return NOT_REPRODUCED, lines, "frames were lost without the deadline"
    if slow_keeping:
        return NOT_REPRODUCED, lines, f"slower than the camera yet no loss: {', '.join(slow_keeping)}"
    if losing:
        return REPRODUCED, lines, f"the deadline alone loses frames for {', '.join(losing)}"
    return UNDECIDABLE, lines, "every system here keeps up with the camera, so the deadline has nothing to drop"


def check_e1_2(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: for some row, a binding CPU cap above the row's mean CPU use in the uncapped deadline
    cell raises frame loss over that cell by more than LOSS_PP (the 1 s CPU peaks are shown: bursts
    exhaust the 100 ms quota). Not decidable when no binding cap lies above the mean use."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, raised, tested = [], [], 0
    for row, cols in sorted(view.rows("E1").items()):
        dl = cols.get("deadline")
        use = dl and dl.get("cpu_mean_cores")
        if not use:
            continue
        for label, c in cols.items():
            if not binding(c) or cap(c) <= use:
                continue
            tested += 1
            more = (c.get("frame_loss_pct") or 0.0) - (dl.get("frame_loss_pct") or 0.0)
            if more > LOSS_PP:
                raised.append(f"{row} at {label}")
            p = paper_entry(PAPER_E1, E1_COLUMNS, row, label)
            lines.append(f"{row}: {label} cap above its mean use {use:.2f} cores (1 s peak "
                         f"{_f(peak(dl, 'cpu_peak_cores_1s'), '.2f')}): loss {_f(dl.get('frame_loss_pct'), '.0f')} "
                         f"-> {_f(c.get('frame_loss_pct'), '.0f')} %" + (f"; paper {p}" if p else ""))
    if not tested:
        return UNDECIDABLE, lines, (f"no binding CPU cap lies above a system's mean CPU use ({_cores_reason(ctx)}; "
                                    "caps at or above it cannot bind)")
    if raised:
        return REPRODUCED, lines, f"loss rises under a cap above the mean use: {', '.join(raised)}"
    return NOT_REPRODUCED, lines, "no cap above the mean use raised frame loss"


def check_e1_3(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: some row whose uncapped deadline runs mostly succeed fails in at least half of its runs
    under a binding CPU cap (two of three repeats: a cell whose one surviving run gave two poses is a
    failure, not "fewer poses"); the failure reasons are shown. Not reproduced when every row still
    succeeds in most runs under every binding cap. Not decidable without a binding cap."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, failing, tested = [], [], 0
    for row, cols in sorted(view.rows("E1").items()):
        dl = cols.get("deadline")
        capped = sorted((c for c in cols.values() if binding(c)), key=lambda c: -cap(c))
        if dl is None or mostly_failed(dl) or not capped:
            continue
        tested += 1
        bad = [c for c in capped if mostly_failed(c)]
        if bad:
            failing.append(row)
            n_bad, n = failed_runs(bad[0])
            lines.append(f"{row}: fails in {n_bad} of {n} runs from the {bad[0]['column']} cap ({bad[0]['entry']}: "
                         f"{'; '.join(dict.fromkeys(bad[0].get('failures') or []))})")
        else:
            tight = capped[-1]
            n_bad, n = failed_runs(tight)
            lines.append(f"{row}: succeeds in most runs under every binding cap; at {tight['column']}: "
                         f"{tight['entry']}" + (f" ({n_bad} of {n} runs failed)" if n_bad else ""))
        p = paper_entry(PAPER_E1, E1_COLUMNS, row, capped[-1]["column"])
        if p:
            lines[-1] += f"; paper at {capped[-1]['column']}: {p}"
    if not tested:
        return UNDECIDABLE, lines, f"no binding CPU cap with a successful uncapped cell ({_cores_reason(ctx)})"
    if failing:
        return REPRODUCED, lines, f"tight caps make tracking fail: {', '.join(failing)}"
    return NOT_REPRODUCED, lines, "tight caps only reduced pose output here"


def check_e1_4(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: for some row and binding CPU cap, against the uncapped deadline cell (both succeeded):
    K falls by more than REL, SPE rises by more than REL and METRE_TOL, and ATE does not rise by more
    than REL or METRE_TOL."""
    if reason := _not_run(view, ctx, "E1", "suites/e1_cpu.py"):
        return UNDECIDABLE, [], reason
    lines, shown, tested = [], [], 0
    for row, cols in sorted(view.rows("E1").items()):
        dl = cols.get("deadline")
        if dl is None or failed(dl):
            continue
        for label, c in cols.items():
            if not binding(c) or failed(c):
                continue
            tested += 1
            k_falls = (c.get("poses") or 0) < (dl.get("poses") or 0) * (1 - REL)
            yes = k_falls and _rises(c.get("spe_m"), dl.get("spe_m")) and \
                _unchanged_or_lower(c.get("ate_m"), dl.get("ate_m"))
            if yes:
                shown.append(f"{row} at {label}")
            lines.append(f"{row} at {label}: K {_f(dl.get('poses'), '.0f')} -> {_f(c.get('poses'), '.0f')}, "
                         f"ATE {_f(dl.get('ate_m'))} -> {_f(c.get('ate_m'))} m, SPE {_f(dl.get('spe_m'))} -> "
                         f"{_f(c.get('spe_m'))} m" + (" (SPE rises, ATE does not)" if yes else ""))
    if not tested:
        return UNDECIDABLE, lines, f"no successful cell under a binding CPU cap ({_cores_reason(ctx)})"
    if shown:
        return REPRODUCED, lines, f"SPE rises where ATE does not: {', '.join(shown)}"
    return NOT_REPRODUCED, lines, "no binding cap made SPE rise without ATE"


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


def check_e2_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: pair each E2 cell (uncapped, N stress-ng workers) with the capped cell its search
    aimed at (same row and cap; CPU use within CPU_MATCH of each other, cap binding). Reproduced when
    some pair differs in outcome: one failed and the other succeeded, frame loss differs by more than
    LOSS_DIFF_PP, or K by more than REL."""
    usable, lines, reason = _e2_usable(view, ctx)
    if reason:
        return UNDECIDABLE, lines, reason
    differ = []
    for row, label, capped, wl in usable:
        la, lb = capped.get("frame_loss_pct") or 0.0, wl.get("frame_loss_pct") or 0.0
        ka, kb = capped.get("poses") or 0.0, wl.get("poses") or 0.0
        if failed(capped) != failed(wl) or abs(la - lb) > LOSS_DIFF_PP or abs(ka - kb) > REL * max(ka, kb, 1):
            differ.append(f"{row} at {label}")
    if differ:
        return REPRODUCED, lines, f"cap and workload differ at equal CPU use: {', '.join(differ)}"
    return NOT_REPRODUCED, lines, "caps and workloads gave the same outcome at equal CPU use"


def check_e2_2(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: for some pair of E2.1 where both succeeded, the workload cell reports fewer poses (by
    more than REL) and a higher ATE and SPE (each by more than METRE_TOL) than the capped cell."""
    usable, lines, reason = _e2_usable(view, ctx)
    if reason:
        return UNDECIDABLE, lines, reason
    both = [(r, l, a, b) for r, l, a, b in usable if not failed(a) and not failed(b)]
    if not both:
        return UNDECIDABLE, lines, "no matched pair in which both the capped and the workload cell succeeded"
    worse = [f"{r} at {l}" for r, l, a, b in both
             if (b.get("poses") or 0) < (a.get("poses") or 0) * (1 - REL)
             and (b.get("ate_m") or 0) > (a.get("ate_m") or 0) + METRE_TOL
             and (b.get("spe_m") or 0) > (a.get("spe_m") or 0) + METRE_TOL]
    if worse:
        return REPRODUCED, lines, f"fewer poses and higher errors under the workload: {', '.join(worse)}"
    return NOT_REPRODUCED, lines, "no system fared worse under the workload than under the cap"


def _gpu_reason(view: View, ctx: Context, experiment: str, suite: str, need: str) -> str | None:
    if ctx.gpu is False:
        return f"this host has no GPU ({need}{': ' + ctx.gpu_reason if ctx.gpu_reason else ''})"
    return _not_run(view, ctx, experiment, suite)


def _gpu_rows(view: View, ctx: Context, experiment: str) -> dict[str, dict[str, dict[str, Any]]]:
    return {row: cols for row, cols in view.rows(experiment).items() if row.split()[0] in ctx.gpu_systems}


def check_e3_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: cuVSLAM's E3 cells keep K within REL of its E1 deadline cell and ATE/SPE within
    METRE_TOL, under every SqueezeGPU setting."""
    if "cuvslam" in ctx.missing or not any(r.startswith("cuvslam") for r in view.rows("E3")):
        why = ctx.missing.get("cuvslam", "this project has no cuVSLAM adapter")
        return UNDECIDABLE, [], f"cuVSLAM is not installed ({why})" + ("; no GPU" if ctx.gpu is False else "")
    lines, stable = [], True
    for row, cols in view.rows("E3").items():
        if not row.startswith("cuvslam"):
            continue
        dl = view.rows("E1").get(row, {}).get("deadline")
        if dl is None:
            return UNDECIDABLE, [], "no E1 deadline cell for cuVSLAM to compare with"
        for label, c in cols.items():
            ok = not failed(c) and abs((c.get("poses") or 0) - (dl.get("poses") or 0)) <= REL * (dl.get("poses") or 1) \
                and abs((c.get("ate_m") or 0) - (dl.get("ate_m") or 0)) <= METRE_TOL \
                and abs((c.get("spe_m") or 0) - (dl.get("spe_m") or 0)) <= METRE_TOL
            stable &= ok
            lines.append(f"{row} {label}: {c.get('entry')} against {dl.get('entry')}")
    return (REPRODUCED if stable else NOT_REPRODUCED), lines, None


def check_e3_2(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: among at least two GPU systems' rows, the share of K lost from duty 0.25 to duty 0.95
    (4096 matrices) differs by more than LOSS_DIFF_PP points between two rows."""
    if reason := _gpu_reason(view, ctx, "E3", "suites/e3_gpu.py", "SqueezeGPU needs one"):
        return UNDECIDABLE, [], reason
    drops, lines = {}, []
    for row, cols in _gpu_rows(view, ctx, "E3").items():
        lo, hi = cols.get("duty 0.25"), cols.get("duty 0.95")
        if lo and hi and lo.get("poses"):
            drops[row] = 100.0 * (1 - (hi.get("poses") or 0) / lo["poses"])
            lines.append(f"{row}: K {lo.get('poses'):.0f} -> {hi.get('poses') or 0:.0f} ({drops[row]:.0f} % fewer)")
    if len(drops) < 2:
        return UNDECIDABLE, lines, "fewer than two GPU systems ran E3 here (the paper's are learning-based: " \
                                   "DROID-SLAM, DPV-SLAM, MASt3R-SLAM, VGGT-SLAM)"
    spread = max(drops.values()) - min(drops.values())
    return (REPRODUCED if spread > LOSS_DIFF_PP else NOT_REPRODUCED), lines, f"spread {spread:.0f} points"


def check_e3_3(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: for some GPU system's row, K at duty 0.95 with 8192 matrices is lower by more than
    REL than K at duty 0.95 with 4096 matrices."""
    if reason := _gpu_reason(view, ctx, "E3", "suites/e3_gpu.py", "SqueezeGPU needs one"):
        return UNDECIDABLE, [], reason
    lines, fewer = [], []
    for row, cols in _gpu_rows(view, ctx, "E3").items():
        a, b = cols.get("duty 0.95"), cols.get("8192 duty 0.95")
        if a and b:
            lines.append(f"{row}: K {_f(a.get('poses'), '.0f')} (4096) -> {_f(b.get('poses'), '.0f')} (8192)")
            if (b.get("poses") or 0) < (a.get("poses") or 0) * (1 - REL):
                fewer.append(row)
    if not lines:
        return UNDECIDABLE, lines, "no GPU system ran both duty-0.95 settings here"
    return (REPRODUCED if fewer else NOT_REPRODUCED), lines, None


def check_e4_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: every row of a system doing no GPU computation loses at most LOSS_PP more frames beside
    SAM 3 than in its E1 deadline cell, with ATE and SPE within METRE_TOL (the paper: 0.001 m)."""
    if reason := _gpu_reason(view, ctx, "E4", "suites/e4_cotenant.py", "SAM 3 runs on one"):
        return UNDECIDABLE, [], reason
    lines, same = [], True
    for row, cols in view.rows("E4").items():
        c, dl = cols.get("beside SAM 3"), view.rows("E1").get(row, {}).get("deadline")
        if c is None or dl is None or row.split()[0] in ctx.gpu_systems:
            continue
        ok = (not failed(c) and (c.get("frame_loss_pct") or 0) <= (dl.get("frame_loss_pct") or 0) + LOSS_PP
              and abs((c.get("ate_m") or 0) - (dl.get("ate_m") or 0)) <= METRE_TOL
              and abs((c.get("spe_m") or 0) - (dl.get("spe_m") or 0)) <= METRE_TOL)
        same &= ok
        lines.append(f"{row}: beside SAM 3 {c.get('entry')} against deadline {dl.get('entry')}")
    if not lines:
        return UNDECIDABLE, lines, "no CPU system has both a 'beside SAM 3' cell and an E1 deadline cell " \
                                   "(SAM 3 needs a GPU and its package)"
    return (REPRODUCED if same else NOT_REPRODUCED), lines, None


def check_e4_2(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: every GPU system's frame loss beside SAM 3 lies within LOSS_DIFF_PP of the range of its
    E3 losses at duty 0.75 and 0.95."""
    if reason := _gpu_reason(view, ctx, "E4", "suites/e4_cotenant.py", "SAM 3 runs on one"):
        return UNDECIDABLE, [], reason
    lines, close = [], True
    for row, cols in _gpu_rows(view, ctx, "E4").items():
        c, e3 = cols.get("beside SAM 3"), view.rows("E3").get(row, {})
        ref = [e3[k].get("frame_loss_pct") for k in ("duty 0.75", "duty 0.95") if k in e3]
        if c is None or len(ref) < 2:
            continue
        loss = c.get("frame_loss_pct") or 0
        close &= min(ref) - LOSS_DIFF_PP <= loss <= max(ref) + LOSS_DIFF_PP
        lines.append(f"{row}: beside SAM 3 {loss:.0f} % lost; E3 duty 0.75 / 0.95: {ref[0]:.0f} / {ref[1]:.0f} %")
    if not lines:
        return UNDECIDABLE, lines, "no GPU system has both a SAM 3 cell and E3 cells at duty 0.75 and 0.95"
    return (REPRODUCED if close else NOT_REPRODUCED), lines, None


def check_e5_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: for every row and budget, the uncapped cell's memory peak (and GPU memory peak, where
    a GPU cap applied) fits the budget's memory if and only if the budget cell succeeded."""
    if reason := _not_run(view, ctx, "E5", "suites/e5_budgets.py"):
        return UNDECIDABLE, [], reason
    lines, agree, tested = [], True, 0
    for row, cols in sorted(view.rows("E5").items()):
        free = cols.get("uncapped")
        if free is None:
            continue
        mem, gmem = peak(free, "mem_peak_mb"), peak(free, "gpu_mem_peak_mb")
        for label, c in cols.items():
            budget = cap(c, "memory_mb")
            if budget is None or mem is None:
                continue
            tested += 1
            gpu_cap = cap(c, "gpu_memory_mb") if c.get("labels", {}).get("gpu_caps") else None
            fits = mem <= budget and (gpu_cap is None or gmem is None or gmem <= gpu_cap)
            agree &= fits == (not failed(c))
            p = paper_entry(PAPER_E5, E5_COLUMNS, row, label)
            lines.append(f"{row} at {label}: uncapped peak {mem:.0f} MB"
                         + (f", GPU {gmem:.0f} MB" if gmem is not None else "")
                         + f" {'fits' if fits else 'exceeds'} {budget:.0f} MB; {'ran' if not failed(c) else 'failed'}"
                         f" ({c.get('entry')})" + (f"; paper {p}" if p else ""))
    if not tested:
        return UNDECIDABLE, lines, "no row has an uncapped cell with a memory peak and a budget cell"
    return (REPRODUCED if agree else NOT_REPRODUCED), lines, None


def check_e5_2(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: ORB-SLAM3 stereo's ATE or SPE at some budget exceeds its uncapped value by more than
    METRE_TOL, and every other classical row stays within METRE_TOL at every budget. Not decidable
    without ORB-SLAM3 stereo and another classical row, or when no budget's CPU cap binds here (the
    budget then shrinks nothing ORB-SLAM3 uses)."""
    if reason := _not_run(view, ctx, "E5", "suites/e5_budgets.py"):
        return UNDECIDABLE, [], reason
    rows = {r: c for r, c in view.rows("E5").items() if r.split()[0] in CLASSICAL and "uncapped" in c}
    lines, changed = [], {}
    for row, cols in sorted(rows.items()):
        free = cols["uncapped"]
        for label, c in cols.items():
            if label == "uncapped":
                continue
            worse = failed(c) or (c.get("ate_m") or 0) > (free.get("ate_m") or 0) + METRE_TOL \
                or (c.get("spe_m") or 0) > (free.get("spe_m") or 0) + METRE_TOL
            changed[row] = changed.get(row, False) or worse
            p = paper_entry(PAPER_E5, E5_COLUMNS, row, label)
            lines.append(f"{row} at {label}{'' if binding(c) else ' (CPU cap not binding)'}: {free.get('entry')} -> "
                         f"{c.get('entry')}" + (f"; paper {paper_entry(PAPER_E5, E5_COLUMNS, row, 'uncapped')} -> {p}"
                                                if p else ""))
    if "orbslam3 stereo" not in rows or len(rows) < 2:
        return UNDECIDABLE, lines, "needs ORB-SLAM3 stereo and another classical row (ORB-SLAM3 stereo-inertial, " \
                                   "OKVIS2) in E5"
    if not any(binding(c) for cols in rows.values() for c in cols.values()):
        return UNDECIDABLE, lines, f"no budget's CPU cap binds ({_cores_reason(ctx)}; the budgets give 8 and 6)"
    others = [r for r in rows if r != "orbslam3 stereo" and changed.get(r)]
    if changed.get("orbslam3 stereo") and not others:
        return REPRODUCED, lines, None
    return NOT_REPRODUCED, lines, ("ORB-SLAM3 stereo kept its accuracy" if not changed.get("orbslam3 stereo")
                                   else f"also lost accuracy: {', '.join(others)}")


def check_e6_1(view: View, ctx: Context) -> tuple[str, list[str], str | None]:
    """Criterion: in every run, the squeeze phase receives under 50 % of its frames; the released phase
    receives at least 70 % and poses at least 90 % of those; and in every run that reset its map the
    saved trajectory holds no pose from the clean phase (counted in the saved file, not the live poses).
    Reproduced when all hold and at least one run reset its map (the paper: five of six)."""
    if reason := _not_run(view, ctx, "E6", "suites/e6_recovery.py"):
        return UNDECIDABLE, [], reason
    lines, resets, total = [], 0, 0
    squeezed, recovered, kept_past, clean_received = 0, 0, 0, []
    for row, cols in sorted(view.rows("E6").items()):
        for label, c in cols.items():
            for r in runs(c):
                ph = {p["phase"]: p for p in r.get("phases") or []}
                if not {"clean", "squeeze", "released"} <= set(ph):
                    continue
                total += 1
                sq, rel, clean = ph["squeeze"], ph["released"], ph["clean"]
                reset = "map reset" in (r.get("failure") or "")
                resets += reset
                saved_clean = clean.get("saved_poses")
                squeezed += (sq.get("received_pct") or 0) < 50
                recovered += (rel.get("received_pct") or 0) >= 70 and (rel.get("posed_pct") or 0) >= 90
                kept_past += reset and saved_clean != 0
                clean_received.append(clean.get("received_pct") or 0)
                lines.append(f"{row} {r.get('run_id')}: squeeze {_f(sq.get('received_pct'), '.0f')} % received; "
                             f"released {_f(rel.get('received_pct'), '.0f')} % received, "
                             f"{_f(rel.get('posed_pct'), '.0f')} % posed; "
                             f"{'map reset' if reset else 'no map reset'}; saved poses from the clean phase: "
                             f"{'?' if saved_clean is None else saved_clean} of {clean.get('frames')} frames")
    if not total:
        return UNDECIDABLE, lines, "no E6 run with the clean, squeeze and released phases"
    if squeezed == total and recovered == total and not kept_past and resets:
        return REPRODUCED, lines, f"{resets} of {total} runs reset the map and lost the clean phase's poses"
    parts = [f"the squeeze held back most frames in {squeezed} of {total} runs",
             f"the released phase received >= 70 % and posed >= 90 % in {recovered} of {total}"]
    if recovered < total and max(clean_received) < 70:
        parts[-1] += (f" (the clean phase itself received {min(clean_received):.0f}-{max(clean_received):.0f} %: "
                      "the system is slower than the camera here even unconstrained)")
    parts.append(f"{resets} of {total} reset the map" + (f", {kept_past} of them kept clean-phase poses"
                                                          if kept_past else ""))
    return NOT_REPRODUCED, lines, "; ".join(parts)


FINDINGS: list[Finding] = [
    Finding("E1.1", "E1", "Several SLAM systems lose frames under the deadline even without resource caps.",
            check_e1_1.__doc__ or "", "EuRoC at 20 Hz: ORB-SLAM3 loses 15 %, ORB-SLAM3-I and OKVIS2-X 0 %; "
            "learning-based 16-75 %", check_e1_1),
    Finding("E1.2", "E1", "CPU caps above average CPU use can still increase frame loss.", check_e1_2.__doc__ or "",
            "DROID-SLAM averages < 2 cores, a 4-core cap raises its loss from 34 % to 50 % (peaks above 5 cores)",
            check_e1_2),
    Finding("E1.3", "E1", "Tight CPU caps can cause tracking failure, not just reduce pose output.",
            check_e1_3.__doc__ or "", "ORB-SLAM3 and ORB-SLAM3-I fail from 2 cores; OKVIS2-X still reports 95 "
            "poses (81 % lost) at 0.5 cores", check_e1_3),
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
            "workloads.", check_e3_1.__doc__ or "", "cuVSLAM: 499-500 poses, ATE 0.070-0.071 m, SPE 0.071 m",
            check_e3_1),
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
            "DPV-SLAM: 71 % lost beside SAM 3, 67 % / 77 % at duty 0.75 / 0.95", check_e4_2),
    Finding("E5.1", "E5", "A system's memory use predicts whether it runs at a budget.", check_e5_1.__doc__ or "",
            "the classical systems and DPV-SLAM fit both budgets and run at both; MASt3R-SLAM and VGGT-SLAM "
            "exceed the desktop's GPU memory and fail at both", check_e5_1),
    Finding("E5.2", "E5", "Of the classical systems, only ORB-SLAM3 without IMU loses accuracy as the budget "
            "shrinks.", check_e5_2.__doc__ or "", "ORB-SLAM3 ATE 0.073 -> 0.107 -> 0.148 m, K 424 -> 333 -> 273; "
            "ORB-SLAM3-I, OKVIS2-X, cuVSLAM within 0.002 m", check_e5_2),
    Finding("E6.1", "E6", "ORB-SLAM3 recovers after the cap lifts, but its saved trajectory no longer contains the "
            "frames from before recovery.", check_e6_1.__doc__ or "", "squeeze: 17-26 % received; released: 71-93 % "
            "received, 98-100 % posed; 5 of 6 runs reset the map, the saved trajectory starts after the release",
            check_e6_1),
]


def _criterion(doc: str) -> str:
    text = " ".join(doc.split())
    text = text.removeprefix("Criterion: ")
    for name, value in (("LOSS_DIFF_PP", f"{LOSS_DIFF_PP:g} points"), ("LOSS_PP", f"{LOSS_PP:g} point"),
                        ("METRE_TOL", f"{METRE_TOL:g} m"), ("CPU_MATCH", f"{CPU_MATCH:.0%}"), ("REL", f"{REL:.0%}")):
        text = re.sub(rf"\b{name}\b", value, text)
    return text


def evaluate(cells: list[dict[str, Any]], ctx: Context | None = None) -> list[Outcome]:
    """Every finding against the cells, in the paper's order."""
    ctx, view = ctx or Context(), View(cells)
    out = []
    for f in FINDINGS:
        try:
            verdict, lines, reason = f.check(view, ctx)
        except (KeyError, TypeError, ValueError, ZeroDivisionError) as exc:  # a malformed cell file
            verdict, lines, reason = UNDECIDABLE, [], f"the cells cannot be read for this finding: {exc!r}"
        out.append(Outcome(f.id, f.experiment, f.title, _criterion(f.criterion), verdict, lines, f.paper, reason))
    return out
