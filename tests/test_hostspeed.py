"""The host-speed probe: a run whose host ran slower than for the session's other runs is marked, others are not.

The quiet-host check sees others' CPU time and steal, not a host whose core
got slower (a busy hyperthread sibling on the hypervisor's side, a lower
clock). A slower core does the probe's fixed work in more time, which is what
more work on the same core shows too: the tests make the host "slower" by
lengthening the probe's loop.

On this project's KVM guest the probe is bimodal (about 0.47 and 0.78 ms, in
spells of under a second to minutes): the old rule, the mean of two 5-ms
probes against the session's fastest probe, marked every run whose two probes
fell in the slow mode. Now a run's figure covers its whole length (in-run
samples), the reference is the session's median run with a robust spread,
and at the session's end ``rejudge`` judges every run against all of them.
"""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path

import pytest

from pytest_slamsqueeze.reporting.tables import entry
from pytest_slamsqueeze.run import hostspeed
from pytest_slamsqueeze.run.hostspeed import HostSpeed, Probe

sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, spec_for  # noqa: E402


def test_the_probe_times_its_work_by_the_wall_and_the_threads_cpu_clock():
    short, long = hostspeed.probe(5_000), hostspeed.probe(50_000)
    assert 0 < short.cpu_ms < long.cpu_ms and 0 < short.wall_ms < long.wall_ms, (short, long)
    assert 0 < hostspeed.probe_ms(5_000)


def test_a_probe_the_scheduler_held_up_reads_wall_time_its_cpu_time_does_not():
    """Another thread holding the GIL (as the scheduler giving the core to another process) makes the wall
    time longer; the thread's CPU time is what the core did, so the figure is the CPU time."""
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            pass

    t = threading.Thread(target=spin)
    t.start()
    try:
        held = hostspeed.probe(200_000, tries=1)
    finally:
        stop.set()
        t.join()
    assert held.wall_ms > 1.3 * held.cpu_ms, held


def test_a_run_is_judged_against_the_sessions_typical_run_with_its_spread():
    fast, slow = 0.47, 0.78  # the probe's two modes on this project's host
    record, warning = hostspeed.verdict(1.2, [0.5, 1.2], 1.5)
    assert warning is None and record == {"runs": 2}  # fewer than MIN_RUNS runs: nothing to tell it from
    session = [fast, 0.48, 0.46, 0.47, 0.49, 0.48, slow]
    record, warning = hostspeed.verdict(slow, session, 1.5)
    assert record["ratio"] == pytest.approx(slow / 0.48, abs=1e-3) and record["reference_ms"] == 0.48
    assert warning.startswith("host not quiet: a fixed CPU probe took 1.63x the session's typical run (0.78 ms")
    assert "median of 0.48 ms" in warning and "over 7 runs; threshold 1.5x" in warning
    assert hostspeed.verdict(0.49, session, 1.5)[1] is None
    assert hostspeed.verdict(slow, session, None)[1] is None  # 0 (off): the figures are still recorded
    bimodal = [fast, slow, fast, slow, slow, fast, slow, fast]  # half the session in a slower spell
    assert not [f for f in bimodal if hostspeed.verdict(f, bimodal, 1.5)[1]]  # no run stands out
    # the old rule marked every run whose two end probes fell in the slow mode: (0.78 + 0.78) / 2 > 1.5 x 0.47
    assert (slow + slow) / 2 > 1.5 * fast


def test_a_runs_figure_is_its_whole_length_not_its_two_ends():
    speed = HostSpeed(max_ratio=1.5)
    speed.start()
    speed.samples = [0.47] * 8  # in-run samples: the host was fast while the run went
    record, _ = speed.judge(Probe(0.79, 0.78), Probe(0.8, 0.78))  # both ends in a slow blip
    assert record["speed_ms"] == pytest.approx((0.47 * 7 + 0.78) / 8, abs=1e-3)  # 10 % trimmed from each end
    assert record["probe_ms"] == [0.79, 0.8] and record["cpu_ms"] == [0.78, 0.78] and len(record["samples_ms"]) == 8
    assert speed.samples == []
    speed.start()
    speed.sample()  # not yet: one a second
    assert speed.samples == []
    speed.sample(now=speed._next_sample)
    assert len(speed.samples) == 1 and speed.samples[0] > 0


def test_a_host_slower_than_for_the_sessions_other_runs_marks_the_run_and_says_so(session, tmp_path, monkeypatch):
    tum = fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)
    speed = HostSpeed(max_ratio=1.5)
    for k in range(3):
        fast = execute(session, spec_for(tmp_path / f"fast{k}", tum, work_ms=50), tum, speed=speed)
        assert fast.outcome == "succeeded" and not [w for w in fast.warnings if "CPU probe" in w], fast.warnings
    record = fast.telemetry["host_speed"]
    assert record["samples_ms"], record  # a 1.5-s run: sampled while it went
    monkeypatch.setattr(hostspeed, "ITERATIONS", hostspeed.ITERATIONS * 4)  # a core at a quarter of its speed
    slow = execute(session, spec_for(tmp_path / "slow", tum, work_ms=50), tum, speed=speed)
    record = slow.telemetry["host_speed"]
    assert slow.outcome == "succeeded" and record["ratio"] > 1.5 and record["runs"] == 4, record
    assert [w for w in slow.warnings if w.startswith("host not quiet: a fixed CPU probe took")], slow.warnings
    summary = (tmp_path / "slow" / "summary.json").read_text()
    assert '"host_speed"' in summary and "a fixed CPU probe took" in summary


def _cell(results: Path, name: str, figures: list[float], host: str = "vm") -> Path:
    """A cell file with one run per figure, each with its summary.json, as a session writes them."""
    runs = []
    for k, f in enumerate(figures):
        folder = results / "runs" / name / f"r{k + 1}"
        folder.mkdir(parents=True)
        run = {"run_id": f"{name}-r{k + 1}", "warnings": ["cleanup: something else"],
               "telemetry": {"host_speed": {"speed_ms": f, "probe_ms": [f, f]}},
               "artifacts": {"summary": str(folder / "summary.json")}}
        (folder / "summary.json").write_text(json.dumps(run))
        runs.append(run)
    path = results / "cells" / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"key": name, "system": "s", "dataset": "d", "column": name, "entry": "1/2/3 [4]",
                                "labels": {"host": host}, "run_results": runs}))
    return path


def test_the_sessions_first_runs_are_judged_at_its_end_in_the_cells_and_summaries(tmp_path):
    """Live, the first run (a slow one) had no runs to be told apart from; at the end it is marked, its
    table entry carries the !, and a stale probe warning of another run is taken back."""
    results = tmp_path / "results"
    first = _cell(results, "a-first", [1.2, 0.5])
    rest = _cell(results, "b-rest", [0.49, 0.5, 0.51, 0.5])
    data = json.loads(rest.read_text())
    data["run_results"][0]["warnings"].append(f"{hostspeed.PROBE_WARNING} 1.60x the session's fastest (...)")
    rest.write_text(json.dumps(data))
    assert not entry(json.loads(first.read_text())).endswith("!")
    out = hostspeed.rejudge(results, 1.5)
    assert (out["runs"], out["marked"]) == (6, 1) and out["hosts"]["vm"]["median_ms"] == 0.5
    assert "varied 2.45x over the session" in out["hosts"]["vm"]["note"]
    cell = json.loads(first.read_text())
    run = cell["run_results"][0]
    assert run["warnings"][0] == "cleanup: something else"  # other warnings stay
    assert run["warnings"][1].startswith("host not quiet: a fixed CPU probe took 2.40x the session's typical run")
    assert run["telemetry"]["host_speed"]["judged"] == "session" and run["telemetry"]["host_speed"]["runs"] == 6
    assert entry(cell).endswith(" !")
    summary = json.loads(Path(run["artifacts"]["summary"]).read_text())
    assert summary["warnings"] == run["warnings"] and summary["telemetry"]["host_speed"]["ratio"] == 2.4
    assert json.loads(rest.read_text())["run_results"][0]["warnings"] == ["cleanup: something else"]
    assert not entry(json.loads(rest.read_text())).endswith("!")
    assert hostspeed.rejudge(results, 1.5)["marked"] == 1  # idempotent


def test_the_end_of_session_judgement_keeps_hosts_apart_and_counts_a_shared_run_once(tmp_path):
    results = tmp_path / "results"
    _cell(results, "slow-host", [1.0, 1.01, 0.99], host="slow")  # a slower machine of a multi-host session
    fast = _cell(results, "fast-host", [0.5, 0.5, 0.51], host="fast")
    reused = json.loads(fast.read_text())  # the same runs in a second cell file (a reused cell)
    (results / "cells" / "fast-again.json").write_text(json.dumps(dict(reused, key="again")))
    out = hostspeed.rejudge(results, 1.5)
    assert out["marked"] == 0 and out["runs"] == 6 and out["hosts"]["fast"]["note"] is None
    old = tmp_path / "old"  # records from before speed_ms: the mean of the two end probes
    path = _cell(old, "old", [0.5, 0.5, 0.5, 0.5])
    data = json.loads(path.read_text())
    data["run_results"][0]["telemetry"]["host_speed"] = {"probe_ms": [1.2, 1.4], "best_ms": 0.5, "ratio": 2.6}
    path.write_text(json.dumps(data))
    assert hostspeed.rejudge(old, 1.5)["marked"] == 1
    assert "best_ms" not in json.loads(path.read_text())["run_results"][0]["telemetry"]["host_speed"]
