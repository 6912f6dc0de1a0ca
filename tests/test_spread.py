"""Spread over repeats: tables, JUnit, hand-off jitter, coverage (the gate itself: tests/test_verdict.py)."""

from __future__ import annotations

import pytest

from pytest_slamsqueeze.evaluation.assertions import SlamAssertionError, assert_run
from pytest_slamsqueeze.evaluation.results import Cell, FrameEvents, RunResult, handoff_jitter_ms, spread_stats
from pytest_slamsqueeze.reporting import tables
from pytest_slamsqueeze.surface import junit


def run(k: int, loss: float, ate: float | None = 0.012, ok: bool = True, poses: int = 480,
        cov: float | None = 100.0) -> RunResult:
    return RunResult(run_id=f"r{k}", system="orbslam3", sensor="stereo", dataset="synthetic:x",
                     outcome="succeeded" if ok else "failed", failure=None if ok else "map reset",
                     frame_loss_pct=loss, ate_m=ate if ok else None, spe_m=0.02 if ok else None,
                     rpe_m=0.003 if ok else None, poses=poses if ok else 0, coverage_pct=cov if ok else None,
                     handoff_p50_ms=1.0 + k, handoff_p99_ms=10.0 * k, labels={"repeat": k})


def cell(runs: list[RunResult], key: str = "orbslam3-stereo-synthetic-deadline") -> Cell:
    return Cell(key, "orbslam3", "synthetic:x", "deadline", runs,
                labels={"experiment": "E1", "column_index": 1, "sensor": "stereo"})


def as_dict(c: Cell) -> dict:
    data = c.to_dict()
    data["run_results"] = [r.to_dict() for r in c.runs]
    return data


def deadline_cell() -> Cell:  # the "deadline" cell: 7 % loss in one run, 28 % in another
    return cell([run(1, 7, 0.011, poses=490), run(2, 28, 0.013, poses=430), run(3, 19, 0.012, poses=460)])


def test_spread_stats() -> None:
    st = spread_stats([7, 28, 19, None])
    assert st["n"] == 3 and st["median"] == 19 and st["mad"] == 9 and st["min"] == 7 and st["max"] == 28
    assert st["sd"] == pytest.approx(10.535653752852738)
    assert spread_stats([])["mean"] is None and spread_stats([4.0])["sd"] == 0.0


def test_tables_show_the_spread_by_option() -> None:
    (table,) = tables.tables([as_dict(deadline_cell())])
    assert "18/0.012/0.020 [460]" in tables.render_text(table)
    pm = tables.render_text(table, "pm")
    assert "18\u00b111/0.012\u00b10.001/0.020\u00b10.000 [460\u00b130]" in pm and "standard deviation" in pm
    assert "7\u201328/0.011\u20130.013/0.020\u20130.020 [430\u2013490]" in tables.render_text(table, "range")
    assert "18\u00b111/" in tables.render_markdown(table, "pm")
    tex = tables.render_latex(table, "pm")
    assert r"18$\pm$11/" in tex and "\u00b1" not in tex
    assert r"7--28/" in tables.render_latex(table, "range")
    rows = tables.render_csv(table, "pm").splitlines()
    header, line = rows[0].split(","), rows[1].split(",")
    got = dict(zip(header, line))
    assert got["frame_loss_pct_runs"] == "7;28;19" and got["frame_loss_pct_median"] == "19"
    assert got["frame_loss_pct_mad"] == "9" and got["handoff_p99_ms"] == "20"


def test_a_failed_run_counts_in_the_loss_spread_only() -> None:
    c = cell([run(1, 10), run(2, 60, ok=False)])
    assert c.values("frame_loss_pct") == [10, 60] and c.values("ate_m") == [0.012]
    assert c.entry("range") == "10\u201360/0.012/0.020 [480]"


def test_junit_carries_every_runs_values() -> None:
    props = junit.properties(deadline_cell())
    assert [props[f"slam.run{k}.frame_loss_pct"] for k in (1, 2, 3)] == ["7", "28", "19"]
    assert props["slam.run2.ate_m"] == "0.013" and props["slam.run3.outcome"] == "succeeded"
    assert props["slam.frame_loss_pct_median"] == "19" and props["slam.frame_loss_pct_mad"] == "9"
    assert props["slam.rpe_m"] == "0.003" and props["slam.handoff_p99_ms"] == "20"


def test_handoff_jitter_is_handoff_minus_scheduled_arrival() -> None:
    ev = FrameEvents()
    for i in range(100):  # every frame handed over 2 ms late, one 50 ms late
        ev.delivered[i] = {"stamp": i / 20, "arrival": 10 + i / 20, "t": 10 + i / 20 + (0.05 if i == 99 else 0.002)}
    p50, p99 = handoff_jitter_ms(ev)
    assert p50 == pytest.approx(2.0) and 2.0 < p99 <= 50.0
    ev.delivered = {0: {"stamp": 0, "arrival": None, "t": 1.0}}  # no deadline: no schedule
    assert handoff_jitter_ms(ev) == (None, None)


def test_a_run_that_tracked_only_the_start_does_not_pass_on_a_good_ate() -> None:
    short = cell([run(1, 0, 0.004, poses=60, cov=12.0)])
    with pytest.raises(SlamAssertionError, match="GT coverage .*12.0 %.*>= 80 %.*FAIL"):
        assert_run(short, max_ate_m=0.05)
    assert_run(short, max_ate_m=0.05, min_coverage_pct=10)  # said explicitly
    assert_run(cell([run(1, 0, 0.004)]), max_ate_m=0.05, max_rpe_m=0.01)
