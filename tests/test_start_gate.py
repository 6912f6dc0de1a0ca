"""The CPU cap starts at the system's ready, and holds from the first frame on.

Start-up (interpreter, imports, vocabulary and settings) is in no metric, yet
under a 0.5-core cap it took 1.4-1.8 s of each run instead of 0.65 s. So the
orchestrator applies the first phase's CPU cap when the runner says ready,
reads it back, and only then writes ``go``; the runner delivers nothing
before. A cap that does not take voids the run before its first frame. A
runner that cannot wait for ``go`` (a C++ runner, a container) is capped
from its spawn, as before. Real cgroups, runner and telemetry, with the
fault system (``crashing_system.FaultSystem``), whose start-up is busy.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import sys
from pathlib import Path

import pytest

from pytest_slamsqueeze.constraints.caps import CapNotApplied, CapSet
from pytest_slamsqueeze.evaluation.results import read_events
from pytest_slamsqueeze.run.runner import await_go

sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, runners_of, spec_for  # noqa: E402

START_MS = 600  # CPU time the start-up uses: 2 s at a 0.3-core cap, 0.6 s uncapped
CAP = 0.3


@pytest.fixture
def tum(tmp_path):
    return fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)


def _throttled_by(telemetry: Path, t: float) -> float:
    """The SLAM group's throttled periods counted by time ``t`` (the last sample at or before it)."""
    rows = [(float(r["t"]), float(r["nr_throttled"] or 0)) for r in csv.DictReader(open(telemetry))
            if r["group"] == "slam"]
    return max((n for s, n in rows if s <= t), default=0.0)


def test_the_cpu_cap_starts_at_ready_and_holds_from_the_first_frame(session, tum, tmp_path):
    out = tmp_path / "gated"
    r = execute(session, spec_for(out, tum, caps={"cpu": CAP}, start_work_ms=START_MS, work_ms=30), tum)
    assert r.outcome == "succeeded" and r.valid, (r.failure, r.invalid_reason)
    go = json.loads((out / "go").read_text())
    ev = read_events(out / "events.csv")
    first = min(d["t"] for d in ev.delivered.values())
    assert ev.ready <= go["capped"] <= first, (ev.ready, go, first)  # no frame before the cap read back
    assert go["cpu"] == pytest.approx(CAP) and r.telemetry["start_gate"] == go
    assert go["gate_s"] < 0.5, go  # one orchestrator poll, not a sleep
    assert json.loads((out / "spec.json").read_text())["start_gate"] is True
    telemetry = out / "telemetry.csv"
    assert _throttled_by(telemetry, ev.ready) == 0  # the busy start-up ran uncapped...
    assert _throttled_by(telemetry, float("inf")) > 0  # ...the frames' 30 ms each at 0.3 cores did not
    assert r.telemetry["slam"]["cpu_mean_cores"] <= CAP * 1.05


@pytest.mark.parametrize("why", ["own runner", "--squeeze-cap-startup"])
def test_a_runner_that_cannot_wait_for_go_or_is_told_not_to_is_capped_from_its_spawn(session, tum, tmp_path, why):
    """``system.runner`` set (as a C++ runner's is), or the user's ``cap_startup``: no gate, the
    start-up runs under the cap."""
    out = tmp_path / "spawned"
    spec = spec_for(out, tum, caps={"cpu": CAP}, start_work_ms=START_MS)
    if why == "own runner":
        spec = dataclasses.replace(spec, system=dataclasses.replace(
            spec.system, runner=[sys.executable, "-m", "pytest_slamsqueeze.run.runner"]))
    r = execute(session, spec, tum, cap_startup=why != "own runner")
    assert r.outcome == "succeeded" and r.valid, (r.failure, r.invalid_reason)
    assert not (out / "go").exists() and "start_gate" not in r.telemetry
    assert _throttled_by(out / "telemetry.csv", read_events(out / "events.csv").ready) > 0


def test_a_cpu_cap_that_does_not_take_at_ready_voids_the_run_before_any_frame(session, tum, tmp_path, monkeypatch):
    real = CapSet.set

    def refuse_cpu(self, caps):
        if "cpu" in caps:
            raise CapNotApplied("cpu: wrote 30000 100000, read back max 100000 (injected)")
        return real(self, caps)

    monkeypatch.setattr(CapSet, "set", refuse_cpu)
    out = tmp_path / "refused"
    r = execute(session, spec_for(out, tum, caps={"cpu": CAP}), tum)
    assert r.valid is False and r.outcome == "failed", r
    assert r.invalid_reason.startswith("cap did not take: cpu: wrote") and "(injected)" in r.invalid_reason
    assert not (out / "go").exists()
    assert read_events(out / "events.csv").delivered == {}  # not one frame went to an uncapped system
    assert not runners_of(out)


def test_the_runner_gives_up_when_no_go_comes(tmp_path):
    with pytest.raises(RuntimeError, match=r"no go from the orchestrator \(.*/go\) 0.05 s after ready"):
        await_go(tmp_path / "go", timeout_s=0.05)
    (tmp_path / "go").write_text("{}")
    await_go(tmp_path / "go", timeout_s=0.05)
