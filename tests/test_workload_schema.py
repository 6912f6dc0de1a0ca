"""One workload schema: a spec the scenario check accepts is one the workload classes run, and back.

Before the schema was shared, the scenario check accepted ``bytes: 50.5%``
(which stress-ng, and so the stress-vm class, refuses) and refused
``timeout_s``, ``period_s``, ``dtype``, ``backend`` and ``threads`` (which the
classes read)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.constraints import scenario
from pytest_slamsqueeze.constraints.scenario import ScenarioError
from pytest_slamsqueeze.constraints.workloads import WorkloadContext, create
from pytest_slamsqueeze.constraints.workloads.process import SpecError

needs_stress_ng = pytest.mark.skipif(shutil.which("stress-ng") is None,
                                     reason=capability.reason("stress-ng", "the stress-ng class needs stress-ng"))


def scenario_accepts(spec: dict) -> bool:
    try:
        scenario.inline({}, [spec])
    except ScenarioError:
        return False
    return True


def class_accepts(spec: dict, tmp_path: Path) -> bool:
    try:
        create(dict(spec), "w", WorkloadContext(out_dir=tmp_path))
    except SpecError:
        return False
    return True


@needs_stress_ng
def test_a_fractional_share_of_memory_is_refused_by_both(tmp_path: Path) -> None:
    spec = {"kind": "stress-vm", "workers": 1, "bytes": "50.5%"}
    assert not class_accepts(spec, tmp_path)
    with pytest.raises(ScenarioError, match=r"workloads\[0\]\.bytes: expected .*whole per cent.*got '50\.5%'"):
        scenario.inline({}, [spec])
    assert scenario_accepts({**spec, "bytes": "50%"}) and class_accepts({**spec, "bytes": "50%"}, tmp_path)


@pytest.mark.parametrize("spec", [
    {"kind": "stress-cpu", "workers": 1, "timeout_s": 60},
    {"kind": "stress-stream", "workers": 1, "timeout_s": 2.5},
    {"kind": "stress-vm", "workers": 1, "bytes": "64M", "timeout_s": 30},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "period_s": 0.2},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "dtype": "float16"},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "backend": "numpy"},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "threads": 2},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "timeout_s": 10},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "backend": "numpy", "device": "cuda:1"},
], ids=lambda s: f"{s['kind']}-{list(s)[-1]}")
def test_fields_the_classes_read_are_accepted_by_scenarios(spec: dict, tmp_path: Path) -> None:
    if spec["kind"].startswith("stress") and shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "the stress-ng class needs stress-ng")
    assert class_accepts(spec, tmp_path)
    assert scenario_accepts(spec)


@pytest.mark.parametrize("spec", [
    {"kind": "stress-cpu", "workers": 1, "method": "double; rm"},
    {"kind": "stress-stream", "workers": 1, "l3_size": "0M"},
    {"kind": "stress-vm", "workers": 1, "bytes": "0%"},
    {"kind": "stress-vm", "workers": 1, "bytes": "101%"},
    {"kind": "stress-cpu", "workers": 1, "timeout_s": 0},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "vram_mb": 1.5},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cuda:x"},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "dtype": "int8"},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "threads": 0},
    {"kind": "squeezegpu", "duty_cycle": 0.5, "device": "cpu", "period_s": -1},
], ids=lambda s: f"{s['kind']}-{list(s)[-1]}-{s[list(s)[-1]]}")
def test_values_one_refuses_the_other_refuses(spec: dict, tmp_path: Path) -> None:
    if spec["kind"].startswith("stress") and shutil.which("stress-ng") is None:
        capability.skip("stress-ng", "the stress-ng class needs stress-ng")
    assert not class_accepts(spec, tmp_path)
    assert not scenario_accepts(spec)
