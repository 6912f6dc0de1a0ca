"""The one comparison of two sets of runs, and the gate built on it: verdicts, intervals, the family, the holes.

Each "hole" test names what the gate did before (evaluation/baseline.py up
to stop 12): the old gate passed every one of these cells.
"""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest

from pytest_slamsqueeze.evaluation import baseline, gate
from pytest_slamsqueeze.evaluation import verdict as vd
from pytest_slamsqueeze.evaluation.results import NOT_QUIET, Cell, RunResult
from pytest_slamsqueeze.surface.fingerprint import settings_hash

pytest_plugins = ["pytester"]

FP = {"identity": {"dataset": "d1", "groundtruth": "g1", "system": "orbslam3", "caps": '{"cpu": 1}',
                   "sensor": "stereo"},
      "subject": {"system_version": "pyorbslam3==0.1.1", "settings": "s1"},
      "environment": {"host_cores": 2, "cpu_model": "Xeon", "kernel": "6.1"}}


def run(k: int, loss: float, ate: float | None = 0.012, ok: bool = True, mem: float = 400.0,
        valid: bool = True, cpu_s: float | None = None, delivered: int = 0) -> RunResult:
    return RunResult(run_id=f"r{k}", system="orbslam3", sensor="stereo", dataset="synthetic:x",
                     outcome="succeeded" if ok else "failed", failure=None if ok else "map reset",
                     frame_loss_pct=loss, ate_m=ate if ok else None, spe_m=0.02 if ok else None, poses=480 if ok else 0,
                     valid=valid, telemetry={"slam": {"mem_peak_mb": mem, "cpu_mean_cores": 0.9, "cpu_s": cpu_s}},
                     labels={"repeat": k}, delivered=delivered)


def cell(runs: list[RunResult], fp: dict | None = None, key: str = "orbslam3-stereo-synthetic-deadline",
         host: str = "board-a", nodeid: str = "suites/e1_cpu.py::test_e1[orbslam3-stereo-synthetic-deadline]") -> Cell:
    return Cell(key, "orbslam3", "synthetic:x", "deadline", runs,
                labels={"experiment": "E1", "sensor": "stereo", "fingerprint": json.loads(json.dumps(fp or FP)),
                        "host": host, "nodeid": nodeid})


def as_dict(c: Cell) -> dict:
    data = c.to_dict()
    data["run_results"] = [r.to_dict() for r in c.runs]
    return data


def stored(c: Cell, *earlier: Cell) -> dict:
    """``c`` as a baseline's current save, with ``earlier`` saves (oldest first) as its history."""
    return baseline.stored_cell(as_dict(c)) | {"history": [baseline.stored_cell(as_dict(e)) for e in earlier]}


def settled(c: Cell) -> dict:
    """``c`` saved after two earlier sessions that agree with it: a baseline that can decide."""
    return stored(c, c, c)


def three(*losses: float, **kw) -> Cell:
    return cell([run(k, loss, **kw) for k, loss in enumerate(losses, 1)])


# --------------------------------------------------------------------------- the comparison itself


def test_separated_repeats_regress_overlapping_ones_are_inconclusive_with_the_repeats_that_would_decide() -> None:
    v = vd.compare_runs("loss", [40, 44, 42], [80, 84, 79], tolerance=5, alpha=0.01, unit="%")
    assert v.verdict == vd.REGRESSED and v.effect == pytest.approx(39.0) and 0 < v.lo < v.effect < v.hi
    assert "REGRESSED" in v.line() and "98 % interval" in v.line()
    # the issue's A/A: 11.5 -> 18.5 % with the baseline's repeats 7-28 %: noise, not a verdict
    noisy = vd.compare_runs("loss", [7, 28, 19], [27, 29, 26], tolerance=5, alpha=0.01)
    assert noisy.verdict == vd.INCONCLUSIVE and noisy.lo < 0 < noisy.hi
    assert noisy.needs is not None and noisy.needs > 3 and f"needs {noisy.needs} repeats a side" in noisy.line()


def test_no_change_needs_the_whole_interval_inside_the_tolerance() -> None:
    assert vd.compare_runs("loss", [40, 42, 41], [41, 40, 42], 5, alpha=0.05).verdict == vd.NO_CHANGE
    assert vd.compare_runs("loss", [40, 42, 41], [41, 40, 42], 0.5, alpha=0.05).verdict == vd.INCONCLUSIVE
    assert vd.compare_runs("loss", [0, 0, 0], [0, 0, 0], 5).verdict == vd.NO_CHANGE


def test_a_significant_change_smaller_than_the_tolerance_is_not_a_regression() -> None:
    v = vd.compare_runs("ate", [0.0100, 0.0101, 0.0100], [0.0120, 0.0121, 0.0120], tolerance=0.01, alpha=0.05)
    assert v.p is not None and v.p < 0.001 and v.verdict == vd.NO_CHANGE  # 2 mm, well inside 1 cm
    assert vd.compare_runs("ate", [0.0100, 0.0101, 0.0100], [0.0120, 0.0121, 0.0120], 0.001).verdict == vd.REGRESSED


def test_improved_and_the_direction_of_a_higher_is_better_metric() -> None:
    assert vd.compare_runs("loss", [60, 62, 61], [20, 21, 22], 5).verdict == vd.IMPROVED
    assert vd.compare_runs("poses", [480, 482, 481], [300, 310, 305], 10, higher_is_worse=False).verdict == vd.REGRESSED


def test_one_run_a_side_cannot_decide_however_far_apart() -> None:
    v = vd.compare_runs("loss", [10], [90], 5)
    assert v.verdict == vd.INCONCLUSIVE and v.needs == 3 and "no spread" in v.reason


def test_success_counts_by_the_exact_test() -> None:
    assert vd.compare_counts("success", 3, 3, 0, 3, 0.05).verdict == vd.REGRESSED  # Fisher p = 0.05
    drop = vd.compare_counts("success", 3, 3, 1, 3, 0.05)
    assert drop.verdict == vd.INCONCLUSIVE and drop.p == pytest.approx(0.2) and drop.needs and drop.needs > 3
    assert vd.compare_counts("success", 3, 3, 3, 3, 0.05).verdict == vd.NO_CHANGE
    assert vd.compare_counts("success", 0, 5, 5, 5, 0.05).verdict == vd.IMPROVED


def test_holm_adjusts_step_down() -> None:
    assert vd.holm([0.01, 0.04, None, 0.03]) == [pytest.approx(0.03), pytest.approx(0.06), None, pytest.approx(0.06)]


def test_the_family_keeps_an_aa_session_of_24_cells_from_failing_one_session_in_four() -> None:
    """Simulated A/A sessions: 24 cells x 4 metrics, 3 repeats a side, the same normal noise on both sides.
    At a per-comparison 0.05 most sessions see a false regression; at the family's Bonferroni level about
    alpha of them do (the tolerance is zero here, so only the statistics stand between noise and a verdict)."""
    rng = random.Random(19)
    sessions, cells, metrics = 200, 24, 4

    def false_sessions(alpha: float) -> int:
        bad = 0
        for _ in range(sessions):
            hit = False
            for _ in range(cells * metrics):
                a = [rng.gauss(40, 8) for _ in range(3)]
                b = [rng.gauss(40, 8) for _ in range(3)]
                hit |= vd.compare_runs("loss", a, b, 0.0, alpha=alpha).verdict == vd.REGRESSED
            bad += hit
        return bad

    assert false_sessions(0.05) > 0.8 * sessions
    assert false_sessions(vd.bonferroni(0.05, cells * metrics)) <= 0.09 * sessions


# --------------------------------------------------------------------------- across sessions (the stored baseline)


def test_one_saved_session_cannot_separate_the_code_from_the_day() -> None:
    """Measured (stop 19, saved-baseline A/A): stereo-inertial at 1 core lost 56/55/58 % in one session and
    36/34/30 % in the next, the same code, no run on a busy host. Judged by the within-session spread alone
    (what the gate did before) that is a significant 22-point "improvement", and the mirror image a false
    regression. With one save the comparison now says what it would need instead; the success count and a
    metric that became undefined still decide."""
    then, now = three(56, 55, 58), three(36, 34, 30)
    before = gate.compare_sides(gate.Comparison(now.key), stored(then)["runs"], [r.to_dict() for r in now.runs],
                                {"loss": 5}, 0.05)
    assert before.summary == "improved loss"  # the old reading: no between-session term
    cmp = baseline.compare(now, stored(then), {"loss": 5}, alpha=0.05)
    loss = next(v for v in cmp.verdicts if v.metric == "loss")
    assert loss.verdict == vd.INCONCLUSIVE and "holds 1 saved session(s)" in loss.reason
    assert "save 2 more" in loss.reason and cmp.summary == "inconclusive loss"
    gone = three(36, 34, 30, ate=None)
    for r in gone.runs:
        r.ate_m = None
    assert baseline.compare(gone, stored(then), {"ate": 0.01}).regressions == ["ate"]
    crashed = cell([run(k, 90, ok=False) for k in (1, 2, 3)])
    assert "success" in baseline.compare(crashed, stored(then), {"loss": 5}, alpha=0.05).regressions


def test_the_history_carries_the_day_to_day_drift_into_the_interval() -> None:
    """Three saves that moved 20 points from session to session, each tight within: today's 25-point move is
    within that drift, so inconclusive, and more repeats cannot help (the reason says so). Three saves that
    agree leave the interval as narrow as today's runs make it, so a 25-point regression is still caught."""
    drifting = stored(three(36, 34, 30), three(56, 55, 58), three(34, 37, 35))  # the current save, then its history
    now = three(58, 57, 60)
    cmp = baseline.compare(now, drifting, {"loss": 5}, alpha=0.05)
    loss = next(v for v in cmp.verdicts if v.metric == "loss")
    assert loss.verdict == vd.INCONCLUSIVE and loss.sessions == 3 and loss.between_sd > 8
    assert "more repeats today cannot decide it" in loss.reason and loss.needs is None
    assert "session-to-session sd 10.5% over 3 saves" in loss.line()
    quiet = settled(three(20, 21, 19))
    assert baseline.compare(three(45, 46, 44), quiet, {"loss": 5}, alpha=0.05).regressions == ["loss"]


def test_between_sessions_counts_a_step_once() -> None:
    """A merge between saves moved the cell 10 -> 30: successive differences see one jump of 20 in five,
    so V = 20^2 / 5 / 2 = 40, where the variance of all six means would be 120 (a step counted as noise in
    every session)."""
    step = [[9, 10, 11], [10, 9, 11], [11, 10, 9], [30, 29, 31], [31, 30, 29], [29, 31, 30]]
    b = vd.between_sessions(step)
    assert b.var == pytest.approx(20 ** 2 / 5 / 2) and b.df == 5 and b.sessions == 6
    assert vd.between_sessions([[9, 10, 11], [10, 11, 9], [11, 9, 10]]).var == 0.0
    assert vd.between_sessions([[None], [1.0, 2.0]]).sessions == 1  # a session with no defined value is out


def test_a_busy_side_decides_nothing_against_a_baseline() -> None:
    """Replayed over stop 19's sessions: a session on a host that helpers were building on lost 73 % at a
    2-core cap where every save had lost 1-5 %, every run marked by the quiet-host check: a "regression" of
    the host, not the code. Against a baseline, a marked side now decides nothing; the success count still
    does."""
    quiet = settled(three(3, 1, 5))
    busy = three(73, 75, 72)
    for r in busy.runs:
        r.warnings = [f"{NOT_QUIET}: a fixed CPU probe took 2.1x the session's fastest"]
    cmp = baseline.compare(busy, quiet, {"loss": 5}, alpha=0.05)
    loss = next(v for v in cmp.verdicts if v.metric == "loss")
    assert loss.verdict == vd.INCONCLUSIVE and "now ran on a busy host" in loss.reason and "now" in cmp.cautions
    assert baseline.compare(three(73, 75, 72), quiet, {"loss": 5}, alpha=0.05).regressions == ["loss"]


def test_a_host_slower_than_at_the_save_decides_nothing_against_it() -> None:
    """Measured over 25 sessions: the fixed CPU probe's session median ranged 0.41-1.02 ms with no steal and
    no other load, and ORB-SLAM3 stereo's loss at 0.5 cores followed it (r = 0.95). A session whose probe
    ran 1.4x slower than at the save is another host for a capped cell: a caution, and no verdict."""
    def at(c: Cell, ms: float) -> Cell:
        for r in c.runs:
            r.telemetry = dict(r.telemetry, host_speed={"speed_ms": ms})
        return c

    base = stored(at(three(50, 51, 49), 0.72), at(three(50, 49, 51), 0.70), at(three(51, 50, 49), 0.71))
    assert base["host_speed_ms"] == pytest.approx(0.72)
    slow = baseline.compare(at(three(84, 83, 85), 1.02), base, {"loss": 5}, alpha=0.05)
    assert slow.inconclusive == ["loss"] and "host slower" in slow.cautions
    assert "the host ran 1.42x slower than at the save" in next(v for v in slow.verdicts if v.metric == "loss").reason
    same = baseline.compare(at(three(84, 83, 85), 0.75), base, {"loss": 5}, alpha=0.05)
    assert same.regressions == ["loss"] and not same.cautions


def test_a_save_that_measured_something_else_is_no_sample_of_the_drift() -> None:
    """The history's saves with another identity (other frames, caps) are left out of the estimate."""
    other = three(90, 91, 89)
    other.labels["fingerprint"]["identity"]["caps"] = '{"cpu": 0.5}'
    base = stored(three(20, 21, 19), other, three(20, 19, 21))
    assert len(baseline.saved_sessions(base)) == 2
    assert baseline.compare(three(45, 46, 44), base, {"loss": 5}).inconclusive == ["loss"]  # 2 usable saves


# --------------------------------------------------------------------------- the gate's holes


def test_hole_a_metric_that_becomes_undefined_is_a_regression() -> None:
    """Before: ``if new is None: continue`` -- ATE undefined in every run now (nothing associates) read ok."""
    now = three(20, 21, 19, ate=None)
    for r in now.runs:
        r.ate_m = None
    cmp = baseline.compare(now, stored(three(20, 21, 19)), {"loss": 5, "ate": 0.01})
    assert cmp.regressions == ["ate"] and "undefined in every run now" in "\n".join(cmp.lines)


def test_hole_a_drop_in_the_success_count_is_judged_by_the_exact_test() -> None:
    """Before: 3/3 -> 1/3 was no regression (``cell.failed`` needed every run to fail) and the medians came
    from the survivor alone. Now the count is a verdict of its own; 3/3 -> 0/3 regresses at 0.05."""
    base = stored(three(20, 21, 19))
    one_left = cell([run(1, 20), run(2, 60, ok=False), run(3, 70, ok=False)])
    cmp = baseline.compare(one_left, base, {"loss": 5}, alpha=0.05)
    success = next(v for v in cmp.verdicts if v.metric == "success")
    assert success.verdict == vd.INCONCLUSIVE and cmp.summary.startswith("inconclusive")
    none_left = cell([run(k, 90, ok=False) for k in (1, 2, 3)])
    assert "success" in baseline.compare(none_left, base, {"loss": 5}, alpha=0.05).regressions


def test_hole_saving_a_subset_updates_only_those_cells_and_keeps_a_history(tmp_path: Path) -> None:
    """Before: one file, overwritten with whatever an interrupted, -x or -k session had run."""
    a = three(20, 21, 19)
    b = cell(three(50, 52, 51).runs, key="orbslam3-stereo-synthetic-cpu1")
    saved, skipped = baseline.save([as_dict(a), as_dict(b)], tmp_path, "main")
    assert len(saved) == 2 and not skipped
    baseline.save([as_dict(three(30, 31, 29))], tmp_path, "main")  # a -k session: cell a only
    cells = baseline.load(tmp_path, "main", "board-a")
    assert set(cells) == {a.uid, b.uid}
    assert [r["frame_loss_pct"] for r in cells[b.uid]["runs"]] == [50, 52, 51]  # untouched
    assert [r["frame_loss_pct"] for r in cells[a.uid]["runs"]] == [30, 31, 29] and len(cells[a.uid]["history"]) == 1
    assert [round(v) for _, v in baseline.trend(tmp_path, "main", "board-a", a.uid)] == [20, 30]


def test_hole_invalid_runs_are_not_saved(tmp_path: Path) -> None:
    void = cell([run(1, 0, valid=False), run(2, 0, valid=False)])
    saved, skipped = baseline.save([as_dict(void)], tmp_path, "main")
    assert saved == [] and "no valid run" in skipped[0]


def test_hole_baselines_are_keyed_by_host(tmp_path: Path) -> None:
    """Before: keyed by uid only, so a second board's save replaced the first's cell."""
    baseline.save([as_dict(three(20, 21, 19))], tmp_path, "main")
    other = three(70, 71, 69)
    other.labels["host"] = "board-b"
    baseline.save([as_dict(other)], tmp_path, "main")
    uid = other.uid
    assert [r["frame_loss_pct"] for r in baseline.load(tmp_path, "main", "board-a")[uid]["runs"]] == [20, 21, 19]
    assert [r["frame_loss_pct"] for r in baseline.load(tmp_path, "main", "board-b")[uid]["runs"]] == [70, 71, 69]
    assert baseline.hosts(tmp_path, "main") == ["board-a", "board-b"]
    assert baseline.load(tmp_path, "main", "board-c") == {}


def test_hole_a_selected_baseline_cell_that_compared_nothing_is_missing_a_deselected_one_is_listed() -> None:
    stored_cells = {"E1--x--deadline": {"nodeid": "t.py::test[x]"}, "E1--y--deadline": {"nodeid": "t.py::test[y]"},
                    "E2-search--z--1-core": {"nodeid": "t.py::test[z]"}}
    missing, deselected = baseline.missing_cells(stored_cells, {"E1--x--deadline"}, {"t.py::test[y]", "t.py::test[x]"})
    assert missing == ["E1--y--deadline (t.py::test[y])"] and deselected == []
    missing, deselected = baseline.missing_cells(stored_cells, {"E1--x--deadline"}, {"t.py::test[x]"})
    assert missing == [] and deselected == ["E1--y--deadline (t.py::test[y])"]


# --------------------------------------------------------------------------- fingerprint, bounds, resources


def test_identity_refuses_the_subject_is_what_changed_the_environment_only_cautions() -> None:
    base = stored(three(20, 21, 19))
    other_gt = three(20, 21, 19)
    other_gt.labels["fingerprint"]["identity"]["groundtruth"] = "g2"
    cmp = baseline.compare(other_gt, base, {"loss": 5})
    assert cmp.refused and cmp.mismatches == ["groundtruth"] and not cmp.verdicts
    assert "measured something else (groundtruth)" in cmp.refusal()
    branch = three(20, 21, 19)
    branch.labels["fingerprint"]["subject"]["settings"] = "s2"
    branch.labels["fingerprint"]["environment"].update(host_cores=16, cpu_model="EPYC")
    cmp = baseline.compare(branch, base, {"loss": 5})
    assert not cmp.refused and cmp.changes == ["settings"] and cmp.verdicts
    assert cmp.cautions == ["cpu_model differs", "host_cores differs"]


def test_settings_are_hashed_by_content_so_two_checkouts_of_one_tree_match(tmp_path: Path) -> None:
    for name in ("one", "two"):
        (tmp_path / name / "lib").mkdir(parents=True)
        (tmp_path / name / "lib" / "libslam.so").write_bytes(b"\x7fELF same")
    one, two = (settings_hash({"library_dir": str(tmp_path / n / "lib")}) for n in ("one", "two"))
    assert one == two
    (tmp_path / "two" / "lib" / "libslam.so").write_bytes(b"\x7fELF rebuilt")
    assert settings_hash({"library_dir": str(tmp_path / "two" / "lib")}) != one


def test_a_ceiling_is_judged_with_the_runs_spread() -> None:
    base = stored(three(20, 21, 19))
    far = cell([run(k, 20, ate=a) for k, a in enumerate((0.080, 0.082, 0.081), 1)])
    assert baseline.compare(far, base, {"ate<": 0.05}).regressions == ["ate<"]
    near = cell([run(k, 20, ate=a) for k, a in enumerate((0.030, 0.070, 0.052), 1)])
    assert baseline.compare(near, base, {"ate<": 0.05}).inconclusive == ["ate<"]


def test_a_merge_that_doubles_memory_is_caught() -> None:
    base = settled(cell([run(k, 20, mem=m) for k, m in enumerate((400, 410, 405), 1)]))
    now = cell([run(k, 20, mem=m) for k, m in enumerate((810, 820, 805), 1)])
    cmp = baseline.compare(now, base, {"loss": 5, "memory%": 10})
    assert cmp.regressions == ["memory"] and not baseline.compare(now, base, {"loss": 5}).regressed


def test_a_frame_that_costs_more_is_a_regression_where_the_cap_saturates_the_loss() -> None:
    """The planted 30 ms a frame at 0.5 cores (stop 20's series, ORB-SLAM3 stereo, 5 repeats a side):
    loss moved 84 -> 87 %, significant but inside its 5 points, so nothing regressed; each frame the
    system still took cost 163 -> 205 ms of CPU. These are that cell's runs (CPU s, frames delivered)."""
    a = [run(k, 100 - d / 2, cpu_s=c, delivered=d).to_dict()
         for k, (c, d) in enumerate(((5.3, 30), (5.1, 34), (5.1, 30), (5.4, 32), (5.1, 34)), 1)]
    b = [run(k, 100 - d / 2, cpu_s=c, delivered=d).to_dict()
         for k, (c, d) in enumerate(((5.3, 26), (5.2, 26), (5.2, 25), (5.3, 26), (5.2, 26)), 1)]
    tol = gate.parse_tolerance(gate.DEFAULT_TOLERANCE)
    level = vd.bonferroni(0.05, 8 * gate.comparisons_per_cell(tol))  # E1's 8 gated cells
    cmp = gate.compare_sides(gate.Comparison("stereo-cpu0.5", mode="ab"), a, b, tol, level)
    loss = next(v for v in cmp.verdicts if v.metric == "loss")
    assert loss.verdict == vd.INCONCLUSIVE and 2 < loss.effect < 5
    assert cmp.regressions == ["cpu_frame"]
    same = gate.compare_sides(gate.Comparison("stereo-cpu0.5", mode="ab"), a, a, tol, level)
    assert not same.regressed


def test_a_baseline_saved_before_a_frame_s_cost_was_kept_compares_the_rest() -> None:
    """Its records have no cpu_ms_per_frame: that is not 'undefined before, defined now' (an
    improvement), just not kept, so the metric is left out, said so, and the others are judged."""
    now = cell([run(k, 20, cpu_s=5.0, delivered=100) for k in (1, 2, 3)])
    base = settled(three(20, 21, 19))
    for rec in [base, *base["history"]]:
        for r in rec["runs"]:
            r.pop("cpu_ms_per_frame")
    cmp = baseline.compare(now, base, gate.parse_tolerance(gate.DEFAULT_TOLERANCE))
    assert "cpu_frame" not in [v.metric for v in cmp.verdicts] and "loss" in [v.metric for v in cmp.verdicts]
    assert any("cpu_frame" in ln and "saved before it was recorded" in ln for ln in cmp.lines)


def test_tolerances_are_practical_sizes_and_spread_is_refused_with_the_reason() -> None:
    assert gate.parse_tolerance("loss=5,ate%=20,ate<0.05,memory%=10,startup=1") == {
        "loss": 5, "ate%": 20, "ate<": 0.05, "memory%": 10, "startup": 1}
    with pytest.raises(ValueError, match="spread= is gone"):
        gate.parse_tolerance("loss=5,spread=2")
    assert gate.comparisons_per_cell({"loss": 5, "ate": 0.01, "ate<": 0.05}) == 4


def test_an_aa_pair_of_the_issue_is_not_a_regression_at_the_sessions_level() -> None:
    """The issue's false alarm: stereo-inertial at the non-binding 2-core cap, 10.5 -> 27 % with the
    baseline's repeats 1.5 points apart. Three repeats a side that overlap by that much cannot tell."""
    base = settled(three(9.5, 11.0, 10.5))
    now = three(12.0, 27.0, 42.0)
    cmp = baseline.compare(now, base, {"loss": 5}, alpha=vd.bonferroni(0.05, 16 * 2))
    assert not cmp.regressed and cmp.inconclusive == ["loss"]


def test_resource_thresholds_are_asserted_like_frame_loss() -> None:
    from pytest_slamsqueeze.evaluation.assertions import SlamAssertionError, assert_run

    c = cell([run(k, 20, mem=m) for k, m in enumerate((400, 810, 405), 1)])
    assert_run(c, max_mem_peak_mb=900, max_cpu_mean_cores=1.0)
    with pytest.raises(SlamAssertionError, match=r"memory peak +810.00 MB +<= 500 MB +FAIL"):
        assert_run(c, max_mem_peak_mb=500)
    with pytest.raises(TypeError, match="unknown threshold"):
        assert_run(c, max_memory=1)


def test_the_default_tolerance_is_parsed_like_a_given_one(pytester) -> None:
    """It was kept as the text 'loss=5,ate=0.01,spe=0.02', so a comparison without --squeeze-tolerance
    crashed on str.get."""
    from pytest_slamsqueeze.surface import options

    config = pytester.parseconfig()
    assert options.resolve(config)["tolerance"] == {"loss": 5.0, "ate": 0.01, "spe": 0.02, "cpu_frame": 1.0,
                                                    "cpu_frame%": 10.0}
