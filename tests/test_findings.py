"""Each paper finding's criterion on hand-made cells: reproduced, not reproduced, not decidable."""

from __future__ import annotations

import json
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
         run_results: list[dict[str, Any]] | None = None, failures: list[str] | None = None,
         **labels: Any) -> dict[str, Any]:
    caps = caps or {}
    cap_binding = {"cpu": binding if binding is not None else caps.get("cpu", 99) < 2} if "cpu" in caps else {}
    uid = f"{exp}--{system}-{sensor}--{column}"
    entry = f"{loss:.0f} / x" if failed else f"{loss:.0f}/{ate:.3f}/{spe:.3f} [{poses:.0f}]"
    return {"key": f"{system}-{sensor}", "uid": uid, "system": system, "dataset": "synthetic:x", "column": column,
            "labels": {"experiment": exp, "sensor": sensor, "caps": caps, "cap_binding": cap_binding,
                       "rate_hz": 20.0, **labels},
            "failed": failed, "frame_loss_pct": loss, "ate_m": None if failed else ate,
            "spe_m": None if failed else spe, "poses": None if failed else poses, "cpu_mean_cores": cpu,
            "entry": entry, "failures": failures or (["tracking lost at frame 9 without relocalisation"]
                                                     if failed else []),
            "runs": ["r1"], "run_results": run_results or [{"run_id": "r1", "delivered": 500, "tracking_s": 25.0,
                                                            "telemetry": {"slam": {"cpu_peak_cores_1s": 1.8,
                                                                                   "mem_peak_mb": 400.0}}}]}


def one(cells: list[dict[str, Any]], fid: str, ctx: fd.Context = HOST2) -> fd.Outcome:
    return next(o for o in fd.evaluate(cells, ctx) if o.id == fid)


def e1(**override: dict[str, Any]) -> list[dict[str, Any]]:
    """An E1 row on a 2-core host: 4 and 2 cores do not bind, 1 and 0.5 do."""
    cols = {
        "no deadline": dict(caps={}, deadline=False),
        "deadline": dict(caps={}, loss=0.0, cpu=0.8),
        "4 cores": dict(caps={"cpu": 4}),
        "2 cores": dict(caps={"cpu": 2}),
        "1 core": dict(caps={"cpu": 1}, loss=5.0, poses=476, spe=0.013),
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
    assert all(o.criterion and "REL" not in o.criterion and "METRE_TOL" not in o.criterion for o in outcomes)


def test_skip_reasons_explain_an_experiment_without_cells():
    ctx = fd.Context(host_cores=2, skips={"E6": ["orbslam3: pyorbslam3 is not installed"]})
    assert one([], "E6.1", ctx).reason == "every E6 cell skipped: orbslam3: pyorbslam3 is not installed"


# -- E1.1 --------------------------------------------------------------------------------------
def test_e1_1_reproduced_when_only_the_deadline_loses_frames():
    o = one(e1(deadline=dict(caps={}, loss=15.0)), "E1.1")
    assert o.verdict == fd.REPRODUCED, o
    assert "paper 0/0.072/0.072 [500] -> 15/0.073/0.073 [424]" in o.measured[0]


def test_e1_1_not_reproduced_when_frames_are_lost_without_the_deadline():
    o = one(e1(**{"no deadline": dict(caps={}, deadline=False, loss=3.0)}), "E1.1")
    assert o.verdict == fd.NOT_REPRODUCED and "without the deadline" in o.reason


def test_e1_1_not_reproduced_when_a_slow_system_loses_nothing():
    slow = [{"run_id": "r1", "delivered": 500, "tracking_s": 40.0}]  # 80 ms per frame against 50 ms
    o = one(e1(**{"no deadline": dict(caps={}, deadline=False, run_results=slow)}), "E1.1")
    assert o.verdict == fd.NOT_REPRODUCED and "slower than the camera" in o.reason


def test_e1_1_not_decidable_when_every_system_keeps_up():
    o = one(e1(), "E1.1")
    assert o.verdict == fd.UNDECIDABLE and "keeps up with the camera" in o.reason
    assert "50.0 ms ms camera period" not in o.measured[0] and "50.0 ms camera period" in o.measured[0]


# -- E1.2 --------------------------------------------------------------------------------------
def test_e1_2_reproduced_by_a_binding_cap_above_the_mean_use():
    o = one(e1(), "E1.2")  # 1-core cap, mean use 0.8: loss 0 -> 5 %
    assert o.verdict == fd.REPRODUCED and "1 core" in o.reason


def test_e1_2_not_reproduced_when_the_cap_above_the_mean_changes_nothing():
    o = one(e1(**{"1 core": dict(caps={"cpu": 1}, loss=0.5)}), "E1.2")
    assert o.verdict == fd.NOT_REPRODUCED


def test_e1_2_not_decidable_when_the_mean_use_exceeds_every_binding_cap():
    o = one(e1(deadline=dict(caps={}, cpu=1.5)), "E1.2")
    assert o.verdict == fd.UNDECIDABLE and "this host has 2 cores" in o.reason


# -- E1.3 --------------------------------------------------------------------------------------
def test_e1_3_reproduced_when_a_tight_cap_fails_the_cell():
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, failed=True, loss=70.0,
                                    failures=["map reset: tracking lost at frame 17"])}), "E1.3")
    assert o.verdict == fd.REPRODUCED
    assert "map reset" in o.measured[0] and "paper at 0.5 cores: 94 / x" in o.measured[0]


def test_e1_3_counts_runs_two_failed_repeats_of_three_are_a_failure():
    """A cell that "succeeded" on its one surviving run (2 poses) still failed where it matters: 2 of 3 runs."""
    outcomes = [("failed", "finish() saved no poses to trajectory.txt; 43 live poses"), ("failed", "died"),
                ("succeeded", None)]
    rr = [{"run_id": f"r{k}", "outcome": o, "failure": f, "valid": True, "delivered": 50, "tracking_s": 25.0}
          for k, (o, f) in enumerate(outcomes, 1)]
    failures = [f for o, f in outcomes if o == "failed"]  # as Cell.to_dict lists them
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, loss=89.0, poses=2, run_results=rr, failures=failures)}),
            "E1.3")
    assert o.verdict == fd.REPRODUCED and "fails in 2 of 3 runs from the 0.5 cores cap" in o.measured[0]
    assert "43 live poses" in o.measured[0]
    rr[1] = {**rr[1], "outcome": "succeeded", "failure": None}  # one failure in three: not the cap's doing
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, loss=89.0, poses=2, run_results=rr)}), "E1.3")
    assert o.verdict == fd.NOT_REPRODUCED and "(1 of 3 runs failed)" in o.measured[0]
    rr[0] = {**rr[0], "valid": False}  # an invalid run says nothing about tracking
    assert fd.failed_runs(cell("E1", "x", run_results=rr)) == (0, 2)


def test_e1_3_not_reproduced_when_every_cap_only_reduces_poses():
    o = one(e1(), "E1.3")
    assert o.verdict == fd.NOT_REPRODUCED and "236" in o.measured[0]


def test_e1_3_not_decidable_without_a_binding_cap():
    cells = [c for c in e1() if c["column"] not in ("1 core", "0.5 cores")]
    assert one(cells, "E1.3").verdict == fd.UNDECIDABLE


# -- E1.4 --------------------------------------------------------------------------------------
def test_e1_4_reproduced_when_spe_rises_and_ate_does_not():
    o = one(e1(), "E1.4")  # 0.5 cores: K 500 -> 236, ATE 0.010, SPE 0.012 -> 0.031
    assert o.verdict == fd.REPRODUCED and "0.5 cores" in o.reason


def test_e1_4_not_reproduced_when_ate_rises_with_spe():
    o = one(e1(**{"0.5 cores": dict(caps={"cpu": 0.5}, loss=53.0, poses=236, ate=0.05, spe=0.06)}), "E1.4")
    assert o.verdict == fd.NOT_REPRODUCED


def test_e1_4_not_decidable_when_every_binding_cap_failed():
    failing = dict(failed=True, loss=90.0)
    o = one(e1(**{"1 core": dict(caps={"cpu": 1}, **failing), "0.5 cores": dict(caps={"cpu": 0.5}, **failing)}),
            "E1.4")
    assert o.verdict == fd.UNDECIDABLE


# -- E2 ----------------------------------------------------------------------------------------
def e2(capped: dict[str, Any], workload: dict[str, Any], binding: bool = True) -> list[dict[str, Any]]:
    ref = cell("E1", "1 core", caps={"cpu": 1}, binding=binding, **capped)
    wl = cell("E2", "1 core", note="30", e2_reference=ref["uid"], **workload)
    return [ref, wl]


def test_e2_1_reproduced_when_the_cap_fails_and_the_workload_does_not():
    o = one(e2(dict(failed=True, loss=88.0, cpu=1.0), dict(loss=28.0, cpu=0.95, poses=271)), "E2.1")
    assert o.verdict == fd.REPRODUCED
    assert "(30 workers)" in o.measured[0]


def test_e2_1_not_reproduced_when_cap_and_workload_agree():
    o = one(e2(dict(loss=20.0, cpu=1.0, poses=400), dict(loss=22.0, cpu=0.97, poses=395)), "E2.1")
    assert o.verdict == fd.NOT_REPRODUCED


def test_e2_1_not_decidable_when_the_cpu_use_was_not_matched_or_the_cap_does_not_bind():
    assert one(e2(dict(cpu=1.0), dict(cpu=0.4)), "E2.1").verdict == fd.UNDECIDABLE
    o = one(e2(dict(cpu=1.0), dict(cpu=1.0), binding=False), "E2.1")
    assert o.verdict == fd.UNDECIDABLE and "not binding" in o.measured[0]


def test_e2_2_reproduced_when_the_workload_gives_fewer_poses_and_larger_errors():
    o = one(e2(dict(cpu=1.0, poses=327, ate=0.497, spe=0.509), dict(cpu=1.0, poses=283, ate=0.594, spe=0.668)),
            "E2.2")
    assert o.verdict == fd.REPRODUCED


def test_e2_2_not_reproduced_when_the_workload_does_better():
    o = one(e2(dict(cpu=1.0, poses=300), dict(cpu=1.0, poses=400)), "E2.2")
    assert o.verdict == fd.NOT_REPRODUCED


def test_e2_2_not_decidable_when_one_side_failed():
    o = one(e2(dict(failed=True, cpu=1.0), dict(cpu=1.0)), "E2.2")
    assert o.verdict == fd.UNDECIDABLE and "both" in o.reason


# -- E3 / E4 -----------------------------------------------------------------------------------
GPU = fd.Context(host_cores=8, gpu=True, gpu_systems=("droid", "dpv"))


def test_e3_2_and_e3_3_on_gpu_rows():
    cells = []
    for system, k in (("droid", (61, 26, 20)), ("dpv", (346, 336, 330))):
        cells += [cell("E3", "duty 0.25", system=system, sensor="mono", poses=k[0]),
                  cell("E3", "duty 0.95", system=system, sensor="mono", poses=k[1]),
                  cell("E3", "8192 duty 0.95", system=system, sensor="mono", poses=k[2])]
    assert one(cells, "E3.2", GPU).verdict == fd.REPRODUCED  # 57 % fewer against 3 %
    assert one(cells, "E3.3", GPU).verdict == fd.REPRODUCED  # droid 26 -> 20
    flat = [c for c in cells if c["system"] == "dpv"] + [dict(c, system="droid2") for c in cells if
                                                          c["system"] == "dpv"]
    flat_ctx = fd.Context(host_cores=8, gpu=True, gpu_systems=("dpv", "droid2"))
    assert one(flat, "E3.2", flat_ctx).verdict == fd.NOT_REPRODUCED
    assert one(flat, "E3.3", flat_ctx).verdict == fd.NOT_REPRODUCED
    assert one(cells, "E3.2", HOST2).verdict == fd.UNDECIDABLE


def test_e4_1_compares_the_sam3_cell_with_the_deadline_cell():
    base = [cell("E1", "deadline", loss=0.0)]
    same = base + [cell("E4", "beside SAM 3", loss=0.0, ate=0.0105)]
    worse = base + [cell("E4", "beside SAM 3", loss=20.0)]
    ctx = fd.Context(host_cores=8, gpu=True)
    assert one(same, "E4.1", ctx).verdict == fd.REPRODUCED
    assert one(worse, "E4.1", ctx).verdict == fd.NOT_REPRODUCED
    assert one(same, "E4.1", HOST2).verdict == fd.UNDECIDABLE


def test_e4_2_compares_the_co_tenant_with_the_e3_duty_cycles():
    cells = [cell("E3", "duty 0.75", system="dpv", loss=67.0), cell("E3", "duty 0.95", system="dpv", loss=77.0)]
    assert one(cells + [cell("E4", "beside SAM 3", system="dpv", loss=71.0)], "E4.2", GPU).verdict == fd.REPRODUCED
    assert one(cells + [cell("E4", "beside SAM 3", system="dpv", loss=10.0)], "E4.2",
               GPU).verdict == fd.NOT_REPRODUCED
    assert one(cells, "E4.2", GPU).verdict == fd.UNDECIDABLE


def test_e3_1_not_decidable_without_cuvslam():
    assert "cuVSLAM is not installed" in one([], "E3.1").reason


# -- E5 ----------------------------------------------------------------------------------------
def e5(sensor: str = "stereo", small_ok: bool = True, small_ate: float = 0.01, binding: bool = False):
    return [cell("E5", "uncapped", sensor=sensor),
            cell("E5", "8 / 16 / 8", sensor=sensor, caps={"cpu": 8, "memory_mb": 16384}, binding=binding),
            cell("E5", "6 / 4 / 4", sensor=sensor, caps={"cpu": 6, "memory_mb": 300}, binding=binding,
                 failed=not small_ok, ate=small_ate, failures=["out of memory (cap 300 MB)"])]


def test_e5_1_memory_peak_predicts_the_outcome():
    # the uncapped peak is 400 MB: it fits 16 GiB and not 300 MB
    assert one(e5(small_ok=False), "E5.1").verdict == fd.REPRODUCED
    o = one(e5(small_ok=True), "E5.1")
    assert o.verdict == fd.NOT_REPRODUCED and "exceeds 300 MB; ran" in o.measured[1]
    assert one([cell("E5", "uncapped")], "E5.1").verdict == fd.UNDECIDABLE


def test_e5_2_only_orbslam3_stereo_loses_accuracy():
    stereo_worse = e5(small_ate=0.05, binding=True)
    inertial_same = e5(sensor="stereo-inertial", binding=True)
    assert one(stereo_worse + inertial_same, "E5.2").verdict == fd.REPRODUCED
    inertial_worse = e5(sensor="stereo-inertial", small_ate=0.05, binding=True)
    assert one(stereo_worse + inertial_worse, "E5.2").verdict == fd.NOT_REPRODUCED
    o = one(e5(small_ate=0.05) + e5(sensor="stereo-inertial"), "E5.2")  # budgets above the host's 2 cores
    assert o.verdict == fd.UNDECIDABLE and "CPU cap binds" in o.reason
    assert "paper" in o.measured[0]


# -- E6 ----------------------------------------------------------------------------------------
def e6_run(squeeze_rx: float = 20, released_rx: float = 85, posed: float = 99, reset: bool = True,
           saved_clean: int | None = 0, clean_rx: float = 100) -> dict[str, Any]:
    return {"run_id": "r1", "failure": "map reset: tracking lost at frame 160" if reset else None,
            "phases": [{"phase": "clean", "frames": 150, "received_pct": clean_rx, "posed_pct": 100,
                        "saved_poses": saved_clean},
                       {"phase": "squeeze", "frames": 100, "received_pct": squeeze_rx, "posed_pct": 50},
                       {"phase": "released", "frames": 250, "received_pct": released_rx, "posed_pct": posed}]}


def test_e6_1_reproduced_when_the_reset_deletes_the_clean_phase():
    o = one([cell("E6", "e6-recovery", failed=True, run_results=[e6_run()])], "E6.1")
    assert o.verdict == fd.REPRODUCED and "saved poses from the clean phase: 0 of 150" in o.measured[0]


def test_e6_1_not_reproduced_without_a_reset_or_when_the_saved_file_keeps_the_clean_poses():
    assert one([cell("E6", "e6", run_results=[e6_run(reset=False, saved_clean=150)])], "E6.1").verdict \
        == fd.NOT_REPRODUCED
    assert one([cell("E6", "e6", run_results=[e6_run(saved_clean=150)])], "E6.1").verdict == fd.NOT_REPRODUCED
    assert one([cell("E6", "e6", run_results=[e6_run(squeeze_rx=90)])], "E6.1").verdict == fd.NOT_REPRODUCED
    o = one([cell("E6", "e6", run_results=[e6_run(saved_clean=150)])], "E6.1")
    assert o.reason == ("the squeeze held back most frames in 1 of 1 runs; the released phase received >= 70 % and "
                        "posed >= 90 % in 1 of 1; 1 of 1 reset the map, 1 of them kept clean-phase poses")


def test_e6_1_says_when_the_system_is_slower_than_the_camera_even_in_the_clean_phase():
    """This host's ORB-SLAM3 took 70 ms a frame against a 50 ms camera: no phase could receive 70 %."""
    o = one([cell("E6", "e6", run_results=[e6_run(clean_rx=43, released_rx=47, reset=False, saved_clean=65)])],
            "E6.1")
    assert o.verdict == fd.NOT_REPRODUCED
    assert o.reason == ("the squeeze held back most frames in 1 of 1 runs; the released phase received >= 70 % and "
                        "posed >= 90 % in 0 of 1 (the clean phase itself received 43-43 %: the system is slower than "
                        "the camera here even unconstrained); 0 of 1 reset the map")


def test_e6_1_not_decidable_without_the_three_phases():
    run = e6_run()
    run["phases"] = run["phases"][:1]
    assert one([cell("E6", "e6", run_results=[run])], "E6.1").verdict == fd.UNDECIDABLE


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
    """A session that only skips still reports the findings: skipped (not decidable) testcases."""
    pytester.makeini(f"[pytest]\njunit_family = {family}\n")
    pytester.makepyfile(test_x="""
        import pytest
        @pytest.mark.slam(system="no_such_module:NoSuchThing")
        @pytest.mark.squeeze(cpu=[0.5], experiment="E1", repeats=1)
        def test_e1(slam_run):
            pass
    """)
    xml = tmp_path / "out.xml"
    result = pytester.runpytest_subprocess(f"--junitxml={xml}", f"--squeeze-results={tmp_path / 'res'}")
    result.stdout.fnmatch_lines(["*slamsqueeze findings*", "Paper findings: 0 reproduced*14 not decidable here"])
    text = xml.read_text()
    assert text.count('classname="slamsqueeze.findings.E') == 14
    assert "every E1 cell skipped" in text
    result.assert_outcomes(skipped=1)  # the findings do not change pytest's own counts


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
