"""The CPU cap starts at the system's ready, and holds from the first frame on.

Start-up (interpreter, imports, vocabulary and settings) is in no metric, yet
under a 0.5-core cap it took 1.4-1.8 s of each run instead of 0.65 s. So the
orchestrator applies the first phase's CPU cap when the runner says ready,
reads it back, and only then writes ``go``; the runner delivers nothing
before. A cap that does not take voids the run before its first frame. A
runner that says it waits (``RUNNER --contract``: the Python runner, a C++
runner on the current ``native/slamsqueeze_runner.hpp``) is gated; one that
cannot (an older C++ runner, a container) is capped from its spawn, as before. Real cgroups, runner and telemetry, with the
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
from pytest_slamsqueeze.core.spec import SystemSpec
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run import contract
from pytest_slamsqueeze.evaluation.results import read_events
from pytest_slamsqueeze.run.runner import await_go

sys.path.insert(0, str(Path(__file__).parent))
from fakes import fake_tum  # noqa: E402
from test_faults import FRAMES, execute, runners_of, spec_for  # noqa: E402
from test_native_runner import build_trivial  # noqa: E402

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


@pytest.fixture(scope="module")
def binary() -> Path:
    return build_trivial()


def _assert_gated(r, out: Path) -> None:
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


def test_the_cpu_cap_starts_at_ready_and_holds_from_the_first_frame(session, tum, tmp_path):
    out = tmp_path / "gated"
    _assert_gated(execute(session, spec_for(out, tum, caps={"cpu": CAP}, start_work_ms=START_MS, work_ms=30), tum),
                  out)


def test_a_cpp_runner_on_the_header_waits_for_go_too(session, tum, tmp_path, binary):
    """native/examples/trivial_system.cpp: its start() burns the same CPU time, its frames 30 ms each."""
    out = tmp_path / "gated-cpp"
    seq = open_dataset("tum", tum)
    spec = dataclasses.replace(spec_for(out, tum, caps={"cpu": CAP}), system=SystemSpec(
        "trivial", "rgbd", runner=[str(binary)],
        options={"start_busy_s": START_MS / 1000, "busy_s": 0.03, "first_stamp": seq.frames[0].stamp}))
    assert contract.waits_for_go([str(binary)])
    _assert_gated(execute(session, spec, tum), out)


def _old_runner(tmp_path: Path) -> list[str]:
    """A runner that does not know the contract (as one built on an older header): ``--contract`` fails."""
    script = tmp_path / "old_runner"
    script.write_text(f'#!/bin/sh\n[ "$1" = --contract ] && exit 1\nexec {sys.executable} -m pytest_slamsqueeze.run.runner "$@"\n')
    script.chmod(0o755)
    return [str(script)]


@pytest.mark.parametrize("why", ["old runner", "--squeeze-cap-startup"])
def test_a_runner_that_cannot_wait_for_go_or_is_told_not_to_is_capped_from_its_spawn(session, tum, tmp_path, why):
    """A ``system.runner`` that does not answer ``--contract``, or the user's ``cap_startup``: no gate,
    the start-up runs under the cap."""
    out = tmp_path / "spawned"
    spec = spec_for(out, tum, caps={"cpu": CAP}, start_work_ms=START_MS)
    if why == "old runner":
        spec = dataclasses.replace(spec, system=dataclasses.replace(spec.system, runner=_old_runner(tmp_path)))
        assert not contract.waits_for_go(spec.system.runner)
    r = execute(session, spec, tum, cap_startup=why != "old runner")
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


@pytest.mark.parametrize("body, waits", [
    ('echo \'{"runner_contract": 2, "start_gate": true}\'', True),
    ('echo "usage: $0 SPEC.json" >&2; exit 2', False),  # an older runner: --contract is no spec
    ('echo \'{"runner_contract": 2, "start_gate": true}\'; exit 1', False),
    ('echo \'{"runner_contract": 1, "start_gate": true}\'', False),
    ('echo \'{"runner_contract": 2}\'', False),
    ("echo ready", False),
    ("sleep 5", False),  # past the probe's timeout
])
def test_only_a_runner_that_answers_the_contract_with_the_gate_is_gated(tmp_path, monkeypatch, body, waits):
    monkeypatch.setattr(contract, "PROBE_TIMEOUT_S", 0.5)
    script = tmp_path / "runner"
    script.write_text(f"#!/bin/sh\n{body}\n")
    script.chmod(0o755)
    assert contract.waits_for_go([str(script)]) is waits
    assert contract.waits_for_go([str(tmp_path / "no_such_runner")]) is False
