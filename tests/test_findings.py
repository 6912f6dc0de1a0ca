"""Each paper finding's criterion on hand-made cells: reproduced, not reproduced, not decidable."""

from __future__ import annotations

import json
import re
from typing import Any

import pytest

from pytest_slamsqueeze.evaluation import findings as fd
from pytest_slamsqueeze.reporting import findings as report

pytest_plugins = ["pytester"]

HOST2 = fd.Context(host_cores=2, gpu=False, gpu_reason="no GPU: NVML is not available",
                   missing={"cuvslam": "not in this project"})


def cell(exp: str, column: str, *, system: str = "orbslam3", sensor: str = "stereo", loss: float = 0.0,
         ate: float | None = 0.01, spe: float | None = 0.012, poses: float | None = 500, failed: bool = False,
         cpu: float | None = 0.9, caps: dict[str, float] | None = None, binding: bool | None = None,
         run_results: list[dict[str, Any]] | None = None, failures: list[str] | None = None, n: int = 3,
         losses: list[float] | None = None, telemetry: dict[str, Any] | None = None,
         **labels: Any) -> dict[str, Any]:
    """A cell of ``n`` runs around the given figures: loss by ±0.5 points (kept at or above 0), ATE and SPE
    by ±0.0002 m, K by ±1 (at most 500); ``losses`` gives each run's loss instead; ``failed``: every run
    failed, with ``failures`` (one per run, cycled) or ORB-SLAM3's lost-tracking text."""
    caps = caps or {}
    cap_binding = {"cpu": binding if binding is not None else caps.get("cpu", 99) < 2} if "cpu" in caps else {}
    uid = f"{exp}--{system}-{sensor}--{column}"
    entry = f"{loss:.0f} / x" if failed else f"{loss:.0f}/{ate:.3f}/{spe:.3f} [{poses:.0f}]"
    failures = failures or ["tracking lost at frame 9 without relocalisation"]
    if run_results is None:
        run_results = []
        for k in range(n):
            o = (-1, 0, 1)[k % 3] if n > 1 else 0
            d = min(0.5, loss, 100 - loss)
            dk = 0 if poses is None else min(1, poses - 1, 500 - poses)
            run_results.append({
                "run_id": f"r{k + 1}", "valid": True, "outcome": "failed" if failed else "succeeded",
                "failure": failures[k % len(failures)] if failed else None,
                "frame_loss_pct": losses[k] if losses else loss + o * d,
                "ate_m": None if failed or ate is None else ate + o * 0.0002,
                "spe_m": None if failed or spe is None else spe + o * 0.0002,
                "poses": None if failed or poses is None else poses + o * dk,
                "delivered": 500, "tracking_s": 25.0,
                "telemetry": {"slam": {"cpu_mean_cores": cpu, "cpu_peak_cores_1s": 1.8, "mem_peak_mb": 400.0,
                                       **(telemetry or {})}}})
    return {"key": f"{system}-{sensor}", "uid": uid, "system": system, "dataset": "synthetic:x", "column": column,
            "labels": {"experiment": exp, "sensor": sensor, "caps": caps, "cap_binding": cap_binding,
                       "rate_hz": 20.0, **labels},
            "failed": failed, "frame_loss_pct": loss, "ate_m": None if failed else ate,
            "spe_m": None if failed else spe, "poses": None if failed else poses, "cpu_mean_cores": cpu,
            "entry": entry, "failures": [r.get("failure") for r in run_results if r.get("failure")],
            "runs": [r.get("run_id") for r in run_results], "run_results": run_results}


def one(cells: list[dict[str, Any]], fid: str, ctx: fd.Context = HOST2) -> fd.Outcome:
    return next(o for o in fd.evaluate(cells, ctx) if o.id == fid)


def e1(**override: dict[str, Any]) -> list[dict[str, Any]]:
    """An E1 row on a 2-core host: 4 and 2 cores do not bind, 1 and 0.5 do."""
    cols = {
        "no deadline": dict(caps={}, deadline=False),
        "deadline": dict(caps={}, loss=0.0, cpu=0.8),
        "4 cores": dict(caps={"cpu": 4}),
        "2 cores": dict(caps={"cpu": 2}),
        "1 core": dict(caps={"cpu": 1}, loss=12.0, poses=476, spe=0.013),
        "0.5 cores": dict(caps={"cpu": 0.5}, loss=53.0, poses=236, ate=0.010, spe=0.031),
    }
    for name, kw in override.items():
        cols[name] = {**cols[name], **kw}
    return [cell("E1", name, **kw) for name, kw in cols.items()]


def test_all_fourteen_findings_are_reported_in_the_papers_order():
    outcomes = fd.evaluate([], HOST2)
    assert [o.id for o in outcomes] == ["E1.1", "E1.2", "E1.3", "E1.4", "E2.1", "E2.2", "E3.1", "E3.2", "E3.3",
                                        "E4.1", "E4.2", "E5.1", "E5.2", "E6.1"]
    assert {o.verdict for o in outcomes} == {fd.UNDECIDABLE}
    assert "run suites/e1_cpu.py" in outcomes[0].reason
    assert "no GPU" in next(o for o in outcomes if o.id == "E3.2").reason
    assert "cuVSLAM is not installed" in next(o for o in outcomes if o.id == "E3.1").reason


def test_criteria_name_their_tolerances_in_words():
    """No constant's name and no doubled unit ("10 points points") in the criteria users read."""
    for o in fd.evaluate([], HOST2):
        assert not re.search(r"\b[A-Z]+_[A-Z_]+\b", o.criterion), o.criterion
        assert "points points" not in o.criterion and "% %" not in o.criterion, o.criterion
    assert "5 points" in one([], "E1.1").criterion and "0.002 m" in one([], "E5.2").criterion


def test_skip_reasons_explain_an_experiment_without_cells():
    ctx = fd.Context(host_cores=2, skips={"E6": ["orbslam3: pyorbslam3 is not installed"]})
    assert one([], "E6.1", ctx).reason == "every E6 cell skipped: orbslam3: pyorbslam3 is not installed"


# -- repeats, intervals, errors ---------------------------------------------------------------
def test_no_finding_is_decided_from_fewer_than_three_valid_runs():
    cells = [cell("E1", "no deadline", caps={}, deadline=False, n=1), cell("E1", "deadline", caps={}, loss=40.0, n=2)]
    o = one(cells, "E1.1")
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("not decidable: needs 3 repeats"), o.reason
    assert "fewer than 3 valid runs a cell" in o.measured[0]
    # two valid runs and one whose cap did not take are two valid runs
    three = cell("E1", "deadline", caps={}, loss=40.0)
    three["run_results"][0]["valid"] = False
    o = one([cell("E1", "no deadline", caps={}, deadline=False), three], "E1.1")
    assert o.reason.startswith("not decidable: needs 3 repeats")


def test_a_comparison_that_cannot_tell_is_not_decidable_never_not_reproduced():
    """1-core loss 0, 12, 30 % against 0 % at the deadline: the mean rises 14 points, the runs cannot tell."""
    o = one(e1(**{"1 core": dict(caps={"cpu": 1}, losses=[0.0, 12.0, 30.0], loss=14.0)}), "E1.2")
    assert o.verdict == fd.UNDECIDABLE, o
    m = re.match(r"not decidable: needs (\d+) repeats a side", o.reason)
    assert m and int(m[1]) > 3, o.reason
    assert "cannot tell (needs" in o.measured[0] and "(90 % interval)" in o.measured[0]


def test_each_measured_line_shows_the_comparisons_interval():
    o = one(e1(deadline=dict(caps={}, loss=15.0)), "E1.1")
    assert "0 % -> 15 % (n=3/3), +15 % [" in o.measured[0] and "interval), tolerance 5 %: rises" in o.measured[0]


def test_a_check_that_raises_is_an_error_not_a_verdict(monkeypatch):
    """A malformed cell file (a loss that is text) raises FindingCheckError naming the finding; the others
    are still checked."""
    cells = e1(deadline=dict(caps={}, loss=15.0))
    cells[1]["run_results"][0]["frame_loss_pct"] = "fifteen"
    with pytest.raises(fd.FindingCheckError) as err:
        fd.evaluate(cells, HOST2)
    assert {"E1.1", "E1.2"} <= set(err.value.errors) and "E1.3" not in err.value.errors
    assert "E1.1" in str(err.value) and "not a verdict" in str(err.value)
    assert [o.id for o in err.value.outcomes][:2] == ["E1.3", "E1.4"]


def test_the_report_keeps_the_checked_findings_and_the_error_then_raises(tmp_path):
    (tmp_path / "cells").mkdir()
    cells = e1(deadline=dict(caps={}, loss=15.0))
    cells[1]["run_results"][0]["frame_loss_pct"] = "fifteen"
    for c in cells:
        (tmp_path / "cells" / f"{c['uid']}.json").write_text(json.dumps(c))
    with pytest.raises(fd.FindingCheckError):
        report.write(tmp_path, HOST2)
    data = json.loads((tmp_path / "findings.json").read_text())
    assert "E1.1" in data["errors"] and "could not convert string to float" in data["errors"]["E1.1"]
    assert "E1.1" not in [f["id"] for f in data["findings"]] and "E1.3" in [f["id"] for f in data["findings"]]
    assert "## Errors" in (tmp_path / "findings.md").read_text()


def test_one_definition_of_a_failed_cell():
    """More than half of the valid runs failed: two of three is failed, one of three is not."""
    c = cell("E1", "x")
    assert not fd.failed(c)
    c["run_results"][0].update(outcome="failed", failure="died")
    assert not fd.failed(c)
    c["run_results"][1].update(outcome="failed", failure="died")
    assert fd.failed(c) and fd.failed_runs(c) == (2, 3)
    c["run_results"][1]["valid"] = False  # an invalid run measures nothing
    assert fd.failed_runs(c) == (1, 2) and not fd.failed(c)


# -- E1.1 --------------------------------------------------------------------------------------
def test_e1_1_reproduced_when_only_the_deadline_loses_frames():
    o = one(e1(deadline=dict(caps={}, loss=15.0)), "E1.1")
    assert o.verdict == fd.REPRODUCED, o
    assert "paper 0/0.072/0.072 [500] -> 15/0.073/0.073 [424]" in o.measured[0]


def test_e1_1_not_reproduced_when_frames_are_lost_without_the_deadline():
    o = one(e1(**{"no deadline": dict(caps={}, deadline=False, loss=3.0)}), "E1.1")
    assert o.verdict == fd.NOT_REPRODUCED and "without the deadline" in o.reason


def test_e1_1_not_reproduced_when_a_slow_system_loses_nothing():
    slow = [{"run_id": f"r{k}", "outcome": "succeeded", "frame_loss_pct": 0.0, "delivered": 500, "tracking_s": 40.0}
            for k in range(3)]  # 80 ms per frame against 50 ms
    o = one(e1(**{"no deadline": dict(caps={}, deadline=False, run_results=slow)}), "E1.1")
    assert o.verdict == fd.NOT_REPRODUCED and "slower than the camera" in o.reason


def test_e1_1_not_decidable_when_every_system_keeps_up():
    o = one(e1(), "E1.1")
    assert o.verdict == fd.UNDECIDABLE and "keeps up with the camera" in o.reason
    assert "50.0 ms ms camera period" not in o.measured[0] and "50.0 ms camera period" in o.measured[0]


# -- E1.2 --------------------------------------------------------------------------------------
def test_e1_2_reproduced_by_a_binding_cap_above_the_mean_use_with_the_peak_above_it():
    o = one(e1(), "E1.2")  # 1-core cap, mean use 0.8 (1.25 x 0.8 = 1), 1 s peak 1.8: loss 0 -> 12 %
    assert o.verdict == fd.REPRODUCED and "1 core" in o.reason, o
    assert "mean use 0.80, 1 s peak 1.80 cores" in o.measured[0]


def test_e1_2_not_reproduced_when_the_cap_above_the_mean_changes_nothing():
    o = one(e1(**{"1 core": dict(caps={"cpu": 1}, loss=0.5)}), "E1.2")
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e1_2_not_decidable_when_the_mean_use_exceeds_every_binding_cap():
    o = one(e1(deadline=dict(caps={}, cpu=1.5)), "E1.2")
    assert o.verdict == fd.UNDECIDABLE and "this host has 2 cores; a cap at or above them cannot bind" in o.reason


def test_e1_2_needs_a_margin_above_the_mean_and_a_peak_above_the_cap():
    # mean use 0.9: a 1-core cap lies only 11 % above it, not 25 %
    o = one(e1(deadline=dict(caps={}, cpu=0.9)), "E1.2")
    assert o.verdict == fd.UNDECIDABLE and "no binding CPU cap lies 25 % above" in o.reason
    # the 1 s peak (0.95 cores) never exceeds the 1-core cap: no burst to throttle, nothing tested
    o = one(e1(deadline=dict(caps={}, cpu=0.6, telemetry={"cpu_peak_cores_1s": 0.95})), "E1.2")
    assert o.verdict == fd.UNDECIDABLE and "does not exceed it" in o.measured[0]


# -- E1.3 --------------------------------------------------------------------------------------
def test_e1_3_reproduced_when_a_tight_cap_fails_tracking():
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, failed=True, loss=70.0,
                                    failures=["map reset: tracking lost at frame 17"])}), "E1.3")
    assert o.verdict == fd.REPRODUCED, o
    assert "tracking lost in 3 of 3 runs at 0.5 cores" in o.measured[0] and "map reset" in o.measured[0]
    assert "in 0 of 3 without a cap" in o.measured[0] and "paper 94 / x" in o.measured[0]


def _runs(*outcomes: tuple[str, str | None]) -> list[dict[str, Any]]:
    return [{"run_id": f"r{k}", "outcome": o, "failure": f, "valid": True, "delivered": 50, "tracking_s": 25.0,
             "frame_loss_pct": 89.0, "poses": 2 if o == "succeeded" else 0}
            for k, (o, f) in enumerate(outcomes, 1)]


def test_e1_3_counts_the_papers_failure_and_reports_other_failures_beside_it():
    """Two runs that died saving the trajectory are failures, not the paper's (lost tracking): reported beside,
    not counted; with them, the cell cannot say whether tracking was lost."""
    save = "finish() saved no poses to trajectory.txt; 43 live poses"
    rr = _runs(("failed", save), ("failed", "exit code -11 after 50 delivered frames"), ("succeeded", None))
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, run_results=rr)}), "E1.3")
    assert o.verdict == fd.UNDECIDABLE, o
    assert "other failures hide whether tracking was lost" in o.reason
    assert "tracking lost in 0 of 3 runs at 0.5 cores" in o.measured[0]
    assert f"other failures, reported beside it and not counted: {save}" in o.measured[0]
    # two of three lost tracking: the paper's failure, with the save crash beside it
    rr = _runs(("failed", "tracking lost at frame 9 without relocalisation"), ("failed", "map reset: lost at 20"),
               ("failed", save))
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, run_results=rr)}), "E1.3")
    assert o.verdict == fd.REPRODUCED and "tracking lost in 2 of 3 runs from" not in o.measured[0]
    assert "tracking lost in 2 of 3 runs at 0.5 cores" in o.measured[0] and "43 live poses" in o.measured[0]
    # one in three lost tracking, the others succeeded: not the cap's doing
    rr = _runs(("failed", "tracking lost at frame 9 without relocalisation"), ("succeeded", None),
               ("succeeded", None))
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, run_results=rr)}), "E1.3")
    assert o.verdict == fd.NOT_REPRODUCED and "tracking lost in 1 of 3 runs" in o.measured[0]


def test_e1_3_not_reproduced_when_every_cap_only_reduces_poses():
    o = one(e1(), "E1.3")
    assert o.verdict == fd.NOT_REPRODUCED and "236" in o.measured[0]


def test_e1_3_not_decidable_without_a_binding_cap():
    cells = [c for c in e1() if c["column"] not in ("1 core", "0.5 cores")]
    o = one(cells, "E1.3")
    assert o.verdict == fd.UNDECIDABLE and "no binding CPU cap" in o.reason


def test_e1_3_from_one_run_needs_three_repeats():
    o = one([cell("E1", "deadline", caps={}, n=1), cell("E1", "0.5 cores", caps={"cpu": 0.5}, n=1)], "E1.3")
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("not decidable: needs 3 repeats"), o.reason
    assert "hide" not in o.reason


def test_e1_3_leaves_out_a_row_whose_deadline_cell_failed():
    o = one(e1(deadline=dict(caps={}, failed=True, loss=60.0)), "E1.3")
    assert o.verdict == fd.UNDECIDABLE and o.measured[0].startswith("orbslam3 stereo: left out")


# -- E1.4 --------------------------------------------------------------------------------------
def test_e1_4_reproduced_when_spe_rises_and_ate_does_not():
    o = one(e1(), "E1.4")  # 0.5 cores: K 500 -> 236, ATE 0.010, SPE 0.012 -> 0.031
    assert o.verdict == fd.REPRODUCED and "0.5 cores" in o.reason, o
    line = next(m for m in o.measured if "0.5 cores" in m)
    assert "K: 500 -> 236" in line and "SPE: 0.012 m -> 0.031 m" in line and "ATE: 0.01 m -> 0.01 m" in line


def test_e1_4_not_reproduced_when_ate_rises_with_spe():
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, loss=53.0, poses=236, ate=0.05, spe=0.06)}), "E1.4")
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e1_4_not_decidable_when_every_binding_cap_failed():
    failing = dict(failed=True, loss=90.0)
    o = one(e1(**{"1 core": dict(caps={"cpu": 1}, **failing), "0.5 cores": dict(caps={"cpu": 0.5}, **failing)}),
            "E1.4")
    assert o.verdict == fd.UNDECIDABLE and "that did not fail" in o.reason


# -- E2 ----------------------------------------------------------------------------------------
def e2(capped: dict[str, Any], workload: dict[str, Any], binding: bool = True) -> list[dict[str, Any]]:
    ref = cell("E1", "1 core", caps={"cpu": 1}, binding=binding, **capped)
    wl = cell("E2", "1 core", note="30", e2_reference=ref["uid"], **workload)
    return [ref, wl]


def test_e2_1_reproduced_when_the_cap_fails_and_the_workload_does_not():
    o = one(e2(dict(failed=True, loss=88.0, cpu=1.0), dict(loss=28.0, cpu=0.95, poses=271)), "E2.1")
    assert o.verdict == fd.REPRODUCED, o
    assert "(30 workers)" in o.measured[0]
    assert any("runs succeeded: 0 of 3 -> 3 of 3" in m and "frame loss: 88 % -> 28 %" in m for m in o.measured)


def test_e2_1_not_reproduced_when_cap_and_workload_agree():
    o = one(e2(dict(loss=20.0, cpu=1.0, poses=400), dict(loss=22.0, cpu=0.97, poses=395)), "E2.1")
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e2_1_k_alone_is_not_a_different_outcome():
    o = one(e2(dict(loss=20.0, cpu=1.0, poses=400), dict(loss=21.0, cpu=1.0, poses=250)), "E2.1")
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e2_1_an_outcome_difference_at_three_repeats_needs_more():
    """0 of 3 against 3 of 3 at the same loss: Fisher's one-sided p is 0.05, not below it: four repeats decide."""
    o = one(e2(dict(failed=True, loss=30.0, cpu=1.0), dict(loss=30.0, cpu=1.0)), "E2.1")
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("not decidable: needs 4 repeats"), o.reason


def test_e2_1_not_decidable_when_the_cpu_use_was_not_matched_or_the_cap_does_not_bind():
    o = one(e2(dict(cpu=1.0), dict(cpu=0.4)), "E2.1")
    assert o.verdict == fd.UNDECIDABLE and "matched its CPU use" in o.reason
    o = one(e2(dict(cpu=1.0), dict(cpu=1.0), binding=False), "E2.1")
    assert o.verdict == fd.UNDECIDABLE and "not binding" in o.measured[0]


def test_e2_2_reproduced_when_the_workload_gives_fewer_poses_and_larger_errors():
    o = one(e2(dict(cpu=1.0, poses=327, ate=0.497, spe=0.509), dict(cpu=1.0, poses=283, ate=0.594, spe=0.668)),
            "E2.2")
    assert o.verdict == fd.REPRODUCED, o


def test_e2_2_not_reproduced_when_the_workload_does_better():
    o = one(e2(dict(cpu=1.0, poses=300), dict(cpu=1.0, poses=400)), "E2.2")
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e2_2_not_decidable_when_one_side_failed():
    o = one(e2(dict(failed=True, cpu=1.0), dict(cpu=1.0)), "E2.2")
    assert o.verdict == fd.UNDECIDABLE and "neither the capped nor the workload cell failed" in o.reason


# -- E3 / E4 -----------------------------------------------------------------------------------
GPU = fd.Context(host_cores=8, gpu=True, gpu_systems=("droid", "dpv"))


def test_e3_2_and_e3_3_on_gpu_rows():
    cells = []
    for system, k in (("droid", (61, 26, 20)), ("dpv", (346, 336, 330))):
        cells += [cell("E3", "duty 0.25", system=system, sensor="mono", poses=k[0]),
                  cell("E3", "duty 0.95", system=system, sensor="mono", poses=k[1]),
                  cell("E3", "8192 duty 0.95", system=system, sensor="mono", poses=k[2])]
    o = one(cells, "E3.2", GPU)
    assert o.verdict == fd.REPRODUCED, o  # 43 % kept against 97 %
    assert any("K kept at duty 0.95, dpv mono -> droid mono" in m and "interval" in m for m in o.measured)
    assert one(cells, "E3.3", GPU).verdict == fd.REPRODUCED  # droid 26 -> 20
    flat = [c for c in cells if c["system"] == "dpv"] + [dict(c, system="droid2") for c in cells if
                                                          c["system"] == "dpv"]
    flat_ctx = fd.Context(host_cores=8, gpu=True, gpu_systems=("dpv", "droid2"))
    assert one(flat, "E3.2", flat_ctx).verdict == fd.NOT_REPRODUCED
    assert one(flat, "E3.3", flat_ctx).verdict == fd.NOT_REPRODUCED
    o = one(cells, "E3.2", HOST2)
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("this host has no GPU")


def test_e3_1_keeps_k_within_one_percent_and_the_errors_within_two_millimetres():
    ctx = fd.Context(host_cores=8, gpu=True)
    base = [cell("E1", "deadline", system="cuvslam", ate=0.070, spe=0.071)]
    same = base + [cell("E3", "duty 0.25", system="cuvslam", poses=499, ate=0.071, spe=0.071)]
    assert one(same, "E3.1", ctx).verdict == fd.REPRODUCED
    fewer = base + [cell("E3", "duty 0.25", system="cuvslam", poses=480, ate=0.071, spe=0.071)]  # 4 % fewer
    o = one(fewer, "E3.1", ctx)
    assert o.verdict == fd.NOT_REPRODUCED and "K: 500 -> 480" in o.measured[0], o


def test_e4_1_compares_the_sam3_cell_with_the_deadline_cell():
    base = [cell("E1", "deadline", loss=0.0)]
    same = base + [cell("E4", "beside SAM 3", loss=0.0, ate=0.0105)]
    worse = base + [cell("E4", "beside SAM 3", loss=20.0)]
    ctx = fd.Context(host_cores=8, gpu=True)
    assert one(same, "E4.1", ctx).verdict == fd.REPRODUCED
    assert one(worse, "E4.1", ctx).verdict == fd.NOT_REPRODUCED
    o = one(same, "E4.1", HOST2)
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("this host has no GPU")


def e4_gpu_cells(duties: dict[str, tuple[float, float]], loss: float | None, busy: float | None
                 ) -> list[dict[str, Any]]:
    """dpv's E3 cells (label -> (loss, device busy %)) and, with ``loss``, its cell beside SAM 3."""
    cells = [cell("E3", label, system="dpv", loss=l, telemetry={"gpu_util_mean_pct": b})
             for label, (l, b) in duties.items()]
    if loss is not None:
        cells.append(cell("E4", "beside SAM 3", system="dpv", loss=loss,
                          telemetry={"gpu_util_mean_pct": busy} if busy is not None else {}))
    return cells


def test_e4_2_compares_the_co_tenant_with_the_duty_cycles_of_its_measured_gpu_share():
    paper = {"duty 0.75": (67.0, 82.0), "duty 0.95": (77.0, 96.0)}
    o = one(e4_gpu_cells(paper, 71.0, 84.0), "E4.2", GPU)
    assert o.verdict == fd.REPRODUCED, o
    assert o.measured[0].startswith("dpv stereo: GPU 84 % busy beside SAM 3, matched to E3 duty 0.75 (82 % busy) "
                                    "and duty 0.95 (96 % busy)")
    assert one(e4_gpu_cells(paper, 10.0, 84.0), "E4.2", GPU).verdict == fd.NOT_REPRODUCED
    o = one(e4_gpu_cells(paper, None, None), "E4.2", GPU)
    assert o.verdict == fd.UNDECIDABLE and o.reason == "no E4 cells in this session (run suites/e4_cotenant.py)"


def test_e4_2_matches_this_hosts_share_not_the_papers_duty_cycles():
    """Beside SAM 3 the GPU was 60 % busy here: the matched duty cycles are 0.25 and 0.50, not 0.75 and 0.95."""
    here = {"duty 0.25": (40.0, 50.0), "duty 0.50": (55.0, 70.0), "duty 0.75": (67.0, 85.0),
            "duty 0.95": (77.0, 97.0)}
    o = one(e4_gpu_cells(here, 48.0, 60.0), "E4.2", GPU)
    assert o.verdict == fd.REPRODUCED and "matched to E3 duty 0.25 (50 % busy) and duty 0.50" in o.measured[0], o
    o = one(e4_gpu_cells(here, 72.0, 60.0), "E4.2", GPU)  # what 0.75 / 0.95 would call a match
    assert o.verdict == fd.NOT_REPRODUCED, o


def test_e4_2_not_decidable_when_the_gpu_share_was_not_measured():
    o = one(e4_gpu_cells({"duty 0.75": (67.0, 82.0)}, 71.0, None), "E4.2", GPU)
    assert o.verdict == fd.UNDECIDABLE and "busy share was not measured" in o.reason


def test_e3_1_not_decidable_without_cuvslam():
    assert "cuVSLAM is not installed" in one([], "E3.1").reason


# -- E5 ----------------------------------------------------------------------------------------
def e5(sensor: str = "stereo", small_ok: bool = True, small_ate: float = 0.01, binding: bool = False,
       small_mb: float = 300, free_ok: bool = True):
    return [cell("E5", "uncapped", sensor=sensor, failed=not free_ok),
            cell("E5", "8 / 16 / 8", sensor=sensor, caps={"cpu": 8, "memory_mb": 16384}, binding=binding),
            cell("E5", "6 / 4 / 4", sensor=sensor, caps={"cpu": 6, "memory_mb": small_mb}, binding=binding,
                 failed=not small_ok, ate=small_ate, failures=["out of memory (cap 300 MB)"])]


def test_e5_1_memory_peak_predicts_the_outcome():
    # the uncapped peak is 400 MB: it fits 16 GiB and not 300 MB
    assert one(e5(small_ok=False), "E5.1").verdict == fd.REPRODUCED
    o = one(e5(small_ok=True), "E5.1")
    assert o.verdict == fd.NOT_REPRODUCED and "uncapped peak 400 MB of 300 MB, 33 % above; ran" in o.measured[1], o
    o = one([cell("E5", "uncapped")], "E5.1")
    assert o.verdict == fd.UNDECIDABLE and "no row has an uncapped cell with a memory peak and a budget" in o.reason


def test_e5_1_not_decidable_unless_some_peak_exceeds_some_budget():
    o = one(e5(small_mb=4096), "E5.1")  # 400 MB fits both budgets, and the cells ran: nothing to predict
    assert o.verdict == fd.UNDECIDABLE and "no row's uncapped memory peak exceeds a budget" in o.reason


def test_e5_1_leaves_out_rows_that_fail_uncapped_and_borderline_peaks():
    o = one(e5(free_ok=False, small_ok=True) + e5(sensor="stereo-inertial", small_ok=False), "E5.1")
    assert o.verdict == fd.REPRODUCED and o.measured[0].startswith("orbslam3 stereo: left out")
    o = one(e5(small_mb=380, small_ok=True), "E5.1")  # 400 MB against 380: 5 % above, ran: borderline
    assert o.verdict == fd.UNDECIDABLE and "borderline, not counted" in o.measured[1]


def test_e5_2_only_orbslam3_stereo_loses_accuracy():
    stereo_worse = e5(small_ate=0.05, binding=True)
    inertial_same = e5(sensor="stereo-inertial", binding=True)
    assert one(stereo_worse + inertial_same, "E5.2").verdict == fd.REPRODUCED
    inertial_worse = e5(sensor="stereo-inertial", small_ate=0.05, binding=True)
    assert one(stereo_worse + inertial_worse, "E5.2").verdict == fd.NOT_REPRODUCED
    o = one(e5(small_ate=0.05) + e5(sensor="stereo-inertial"), "E5.2")  # budgets at or above the host's 2 cores
    assert o.verdict == fd.UNDECIDABLE and "CPU cap binds" in o.reason
    assert "paper" in o.measured[0]


# -- E6 ----------------------------------------------------------------------------------------
def e6_run(squeeze_rx: float = 20, released_rx: float = 85, posed: float = 99, reset: bool = True,
           saved_clean: int | None = 0, clean_rx: float = 100, k: int = 1) -> dict[str, Any]:
    return {"run_id": f"r{k}", "outcome": "failed" if reset else "succeeded",
            "failure": "map reset: tracking lost at frame 160" if reset else None,
            "phases": [{"phase": "clean", "frames": 150, "received_pct": clean_rx, "posed_pct": 100,
                        "saved_poses": saved_clean},
                       {"phase": "squeeze", "frames": 100, "received_pct": squeeze_rx + k - 1, "posed_pct": 50},
                       {"phase": "released", "frames": 250, "received_pct": released_rx + k - 1, "posed_pct": posed}]}


def e6(n: int = 3, **kw: Any) -> list[dict[str, Any]]:
    return [cell("E6", "e6-recovery", failed=True, run_results=[e6_run(k=k, **kw) for k in range(1, n + 1)])]


def test_e6_1_reproduced_when_the_reset_deletes_the_clean_phase():
    o = one(e6(), "E6.1")
    assert o.verdict == fd.REPRODUCED, o
    assert "saved poses from the clean phase: 0 of 150" in o.measured[0]
    assert o.reason.startswith("3 of 3 runs reset the map (the paper: 5 of 6)")
    assert any("clean -> squeeze, received" in m and "interval" in m for m in o.measured)


def test_e6_1_counts_resets_as_k_of_n():
    rr = [e6_run(k=1), e6_run(k=2, reset=False, saved_clean=150), e6_run(k=3, reset=False, saved_clean=150)]
    o = one([cell("E6", "e6", run_results=rr)], "E6.1")
    assert o.verdict == fd.NOT_REPRODUCED and "1 of 3 runs reset the map" in o.reason, o


def test_e6_1_not_reproduced_without_a_reset_or_when_the_saved_file_keeps_the_clean_poses():
    assert one(e6(reset=False, saved_clean=150), "E6.1").verdict == fd.NOT_REPRODUCED
    o = one(e6(saved_clean=150), "E6.1")
    assert o.verdict == fd.NOT_REPRODUCED
    assert o.reason == "3 of 3 runs reset the map (the paper: 5 of 6), 3 of them kept clean-phase poses in the " \
                       "saved trajectory"
    o = one(e6(squeeze_rx=97), "E6.1")  # a squeeze that holds nothing back
    assert o.verdict == fd.NOT_REPRODUCED and "orbslam3 stereo does not recover" in o.reason


def test_e6_1_judges_the_released_phase_against_the_clean_phase():
    """This host's ORB-SLAM3 took 70 ms a frame against a 50 ms camera: the clean phase itself received 43 %;
    47 % after the release is recovery here."""
    o = one(e6(clean_rx=43, released_rx=46), "E6.1")
    assert o.verdict == fd.REPRODUCED, o
    o = one(e6(clean_rx=100, released_rx=46), "E6.1")  # 54 points below its clean phase: not recovered
    assert o.verdict == fd.NOT_REPRODUCED and "does not recover" in o.reason


def test_e6_1_not_decidable_without_the_three_phases_or_three_runs():
    run = e6_run()
    run["phases"] = run["phases"][:1]
    o = one([cell("E6", "e6", run_results=[run])], "E6.1")
    assert o.verdict == fd.UNDECIDABLE and "no E6 run with the clean, squeeze and released phases" in o.reason
    o = one(e6(n=1), "E6.1")
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("not decidable: needs 3 repeats"), o.reason
    # one run without a reset is not "not reproduced": one run decides nothing
    o = one(e6(n=1, reset=False, saved_clean=12), "E6.1")
    assert o.verdict == fd.UNDECIDABLE and o.reason.startswith("not decidable: needs 3 repeats"), o.reason


# -- rendering ---------------------------------------------------------------------------------
def test_report_files_and_rerender_keep_the_context(tmp_path):
    (tmp_path / "cells").mkdir()
    for c in e1(deadline=dict(caps={}, loss=15.0)):
        (tmp_path / "cells" / f"{c['uid']}.json").write_text(json.dumps(c))
    outcomes = report.write(tmp_path, HOST2)
    data = json.loads((tmp_path / "findings.json").read_text())
    assert [f["verdict"] for f in data["findings"]][:2] == [fd.REPRODUCED, fd.NOT_REPRODUCED]  # 1 core: 15 -> 5 %
    assert data["context"]["host_cores"] == 2
    md = (tmp_path / "findings.md").read_text()
    assert "| E1.1 | reproduced |" in md and "## Criteria" in md
    again = report.write(tmp_path)  # the stored context: the same verdicts
    assert [o.verdict for o in again] == [o.verdict for o in outcomes]
    text = report.render_text(outcomes)
    assert text.startswith("Paper findings: ") and "paper: EuRoC at 20 Hz" in text


@pytest.mark.parametrize("family", ["xunit1", "xunit2"])
def test_junit_gets_one_testcase_per_finding(pytester, tmp_path, family):
    """A session that only skips still reports the findings: under --squeeze-findings junit, skipped (not
    decidable) testcases, which pytest counts as it counts its own."""
    pytester.makeini(f"[pytest]\njunit_family = {family}\n")
    pytester.makepyfile(test_x="""
        import pytest
        @pytest.mark.slam(system="no_such_module:NoSuchThing")
        @pytest.mark.squeeze(cpu=[0.5], experiment="E1", repeats=1)
        def test_e1(slam_run):
            pass
    """)
    xml = tmp_path / "out.xml"
    result = pytester.runpytest_subprocess(f"--junitxml={xml}", f"--squeeze-results={tmp_path / 'res'}",
                                           "--squeeze-findings=junit")
    result.stdout.fnmatch_lines(["*slamsqueeze findings*", "Paper findings: 0 reproduced*14 not decidable here"])
    text = xml.read_text()
    assert text.count('classname="slamsqueeze.findings.E') == 14
    assert "every E1 cell skipped" in text
    result.assert_outcomes(skipped=1 + 14)  # the JUnit file's counts are pytest's
    assert result.ret == pytest.ExitCode.OK  # not decidable is no failure


def test_phase_table_counts_the_saved_trajectory_per_phase():
    from pytest_slamsqueeze.reporting.report import phase_table

    c = cell("E6", "e6-recovery", failed=True, run_results=[e6_run()])
    c["run_results"][0]["phases"][2]["saved_poses"] = 240
    text = phase_table([c])
    assert "clean: 100% received, 100% posed, 0 in the saved trajectory" in text
    assert "released: 85% received, 99% posed, 240 in the saved trajectory" in text
    assert "squeeze: 20% received, 50% posed;" in text  # no count recorded: none shown


def test_a_busy_host_is_said_above_the_findings(tmp_path):
    busy = fd.Context(host_cores=2, not_quiet_runs=3, checked_runs=72)
    assert busy.busy().startswith("3 of 72 runs carried the quiet-host warning")
    # no run disturbed, however high the load the session's own runs and workloads made: no caveat
    assert fd.Context(host_cores=2, not_quiet_runs=0, checked_runs=72).busy() is None
    # write counts the marked runs in the cells it evaluates, into the caller's context
    (tmp_path / "cells").mkdir()
    marked = {"warnings": ["host not quiet: 6.0 % CPU steal (threshold 5 %)"]}
    for k, warnings in enumerate([[marked, marked, {"warnings": []}], [marked, {}]]):
        c = cell("E1", f"col{k}", run_results=warnings)
        (tmp_path / "cells" / f"c{k}.json").write_text(json.dumps(c))
    ctx = fd.Context(host_cores=2)
    outcomes = report.write(tmp_path, ctx)
    assert (ctx.not_quiet_runs, ctx.checked_runs) == (3, 5)
    assert report.render_text(outcomes, ctx).splitlines()[1].startswith("caveat: 3 of 5 runs")
    assert "Caveat: 3 of 5 runs" in (tmp_path / "findings.md").read_text()
    assert json.loads((tmp_path / "findings.json").read_text())["caveat"].startswith("3 of 5 runs")
