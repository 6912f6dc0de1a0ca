"""``--squeeze-isolate`` keeps isolating on every run, not only the first.

The orchestrator pins the harness (its main thread) to the harness core for a
run. It used to leave it pinned: the next run's pool (``sched_getaffinity``)
read that one core, the plan said "not isolated", the runner, stress-ng and
the host-speed probe ran wherever the harness's core let them, and
``available_cores()`` read 1 for the rest of the session. Three isolated runs
of the trivial Python system through one orchestrator: in each, the runner's
(and a workload's) affinity is read while it runs, and the harness's cores
are back after each run.

On a 2-core host a plan with a workload cannot be disjoint (it needs 3
cores), so there the workload test puts the workload on the system's core:
what it checks is that each run's stress-ng gets the plan's core, not the
harness's.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path
from typing import Any

import psutil
import pytest

import capability
from pytest_slamsqueeze.constraints.caps import available_cores
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run import watch
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
from fakes import fake_tum  # noqa: E402

FRAMES = 30
RUNS = 3


def _spec(out: Path, tum: Path, workloads: list[dict[str, Any]]) -> RunSpec:
    seq = open_dataset("tum", tum)
    return RunSpec(
        run_id=out.name, system=SystemSpec("trivial", "rgbd", adapter="trivial_system:TrivialPython",
                                           options={"busy_s": 0.02, "first_stamp": seq.frames[0].stamp}),
        dataset=DatasetSpec("tum", str(tum), count=FRAMES), deadline=DeadlineSpec(enabled=False, rate_hz=30.0),
        out_dir=str(out), phases=[Phase(caps={}, workloads=workloads)], timeout_s=60.0,
        env={"PYTHONPATH": str(TESTS)},
    )


def _affinities(pids: list[int]) -> set[tuple[int, ...]]:
    seen = set()
    for pid in pids:
        try:
            seen.add(tuple(sorted(psutil.Process(pid).cpu_affinity())))
        except psutil.Error:  # exited between the listing and the read
            continue
    return seen


def _isolated_runs(session, tmp_path: Path, workloads: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """RUNS isolated runs through one orchestrator; per run what was read while it ran and after."""
    tum = fake_tum(tmp_path / "rgbd_dataset_freiburg1_fake", frames=FRAMES)
    seq = open_dataset("tum", tum)
    orch = Orchestrator(session, isolate=True)
    seen: dict[str, dict[str, Any]] = {}

    def look(spec: RunSpec, progress: Any, elapsed: float) -> None:
        if progress.last_delivered < 5 or spec.run_id in seen:
            return
        group = session.groups[f"r-{spec.run_id}"]
        names = [n for n in session.groups if n.startswith(f"w-{spec.run_id}-")]
        seen[spec.run_id] = {"harness": tuple(sorted(os.sched_getaffinity(0))),
                             "runner": _affinities(group.pids()),
                             "workload": _affinities([p for n in names for p in session.groups[n].pids()])}

    orch.on_progress = look
    out = []
    for k in range(RUNS):
        r = orch.execute(_spec(tmp_path / f"iso{k}", tum, workloads), RunContext(seq, seq.select(0, FRAMES)))
        assert r.outcome == "succeeded" and r.valid, (k, r.failure, r.invalid_reason, r.warnings)
        out.append(dict(seen[r.run_id], plan=r.labels.get("isolation"), warnings=r.warnings,
                        after=os.sched_getaffinity(0), cores_after=available_cores()))
    return out


def test_every_isolated_run_puts_the_runner_on_the_systems_cores_and_gives_the_harness_back(session, tmp_path):
    if len(os.sched_getaffinity(0)) < 2:
        pytest.skip("isolation needs 2 cores")
    cores = sorted(os.sched_getaffinity(0))
    runs = _isolated_runs(session, tmp_path, [])
    for k, run in enumerate(runs):
        assert run["plan"] == {"harness": cores[:1], "system": cores[1:], "workloads": []}, (k, run)
        assert not [w for w in run["warnings"] if "--squeeze-isolate" in w], (k, run["warnings"])
        assert run["harness"] == tuple(cores[:1]), (k, run)  # pinned while the run goes...
        assert run["runner"] == {tuple(cores[1:])}, (k, run)  # ...the runner on the system's cores
        assert run["after"] == set(cores) and run["cores_after"] == len(cores), (k, run)  # ...and given back


def test_every_isolated_run_puts_its_workload_on_the_workloads_cores(session, tmp_path, monkeypatch):
    if shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "stress-ng is not installed")
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("isolation needs 2 cores")
    if len(cores) < 3:  # no disjoint plan with a workload here: share the system's core, still not the harness's
        monkeypatch.setattr(watch, "isolate", lambda cpus, has_workloads: watch.Isolation(
            sorted(cpus)[:1], sorted(cpus)[1:], sorted(cpus)[1:]))
    plan = watch.isolate(cores, True)
    runs = _isolated_runs(session, tmp_path, [{"kind": "stress-cpu", "workers": 1}])
    for k, run in enumerate(runs):
        assert not [w for w in run["warnings"] if "--squeeze-isolate" in w], (k, run["warnings"])
        assert run["harness"] == tuple(plan.harness), (k, run)
        assert run["runner"] == {tuple(plan.system)}, (k, run)
        assert run["workload"] == {tuple(plan.workloads)}, (k, run)
        assert run["after"] == set(cores), (k, run)
