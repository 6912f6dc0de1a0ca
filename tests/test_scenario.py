"""Scenario files: the valid ones become the model the orchestrator applies,
and every malformed one is refused before anything starts, at its file, line
and field (issue 3: "at least 20 malformed scenario files each get an error
naming the file, line and field")."""

from __future__ import annotations

import dataclasses
import textwrap
from pathlib import Path

import pytest

from pytest_slamsqueeze.constraints import scenario
from pytest_slamsqueeze.constraints.scenario import Scenario, ScenarioError, ScenarioPhase

SUITE = Path(__file__).resolve().parent.parent / "suites" / "scenarios"

E6 = """\
name: e6-recovery
deadline: true
phases:
  - name: clean
    until_frame: 30%
  - name: squeeze
    until_frame: 50%
    caps: {cpu: 0.5}
  - name: released
"""


def write(tmp_path: Path, text: str, name: str = "scenario.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_e6_loads_into_the_model(tmp_path: Path) -> None:
    path = write(tmp_path, E6, "e6.yaml")
    s = scenario.load(path)
    assert s == Scenario(name="e6-recovery", deadline=True, source=str(path), phases=[
        ScenarioPhase(name="clean", until_share=0.3),
        ScenarioPhase(name="squeeze", until_share=0.5, caps={"cpu": 0.5}),
        ScenarioPhase(name="released"),
    ])
    assert [(p.name, p.until_frame, p.caps) for p in s.resolve(200)] == [
        ("clean", 60, {}), ("squeeze", 100, {"cpu": 0.5}), ("released", None, {})]
    assert [p.until_frame for p in s.resolve(500)] == [150, 250, None]


def test_frame_indices_durations_workloads_and_defaults(tmp_path: Path) -> None:
    text = """\
    phases:
      - name: warm-up
        duration_s: 12.5
      - name: step
        until_frame: 100
        caps: {cpu: 2, memory_mb: 4096, gpu_sm_pct: 50}
        workloads:
          - {kind: stress-cpu, workers: 4}
          - {kind: squeezegpu, duty_cycle: 0.5, matmul_n: 8192, device: cpu, name: gpu-load}
          - {kind: stress-vm, workers: 1, bytes: 50%}
        on_exit: pause
      - name: late
        until_frame: 200
        workloads:
          - {kind: stress-stream, workers: 2, l3_size: 32M}
          - {kind: cotenant, model: sam3, prompt: person}
      - name: rest
    """
    s = scenario.load(write(tmp_path, textwrap.dedent(text), "mixed-step.yaml"))
    assert s.name == "mixed-step" and s.slug == "mixed-step" and s.deadline is True and s.experiment is None
    warm, step, late, rest = s.phases
    assert warm.duration_s == 12.5 and warm.until_frame is None
    assert step.caps == {"cpu": 2.0, "memory_mb": 4096.0, "gpu_sm_pct": 50.0} and step.on_exit == "pause"
    assert step.workloads[1] == {"kind": "squeezegpu", "duty_cycle": 0.5, "matmul_n": 8192, "device": "cpu",
                                 "name": "gpu-load"}
    assert late.on_exit == "stop" and rest.caps == {} and rest.workloads == []
    resolved = s.resolve(300)
    assert [(p.duration_s, p.until_frame, p.on_exit) for p in resolved] == [
        (12.5, None, "stop"), (None, 100, "pause"), (None, 200, "stop"), (None, None, "stop")]


def test_one_phase_file_equals_inline(tmp_path: Path) -> None:
    """A marker and a file that say the same thing give the orchestrator the same phases."""
    text = """\
    deadline: false
    phases:
      - name: run
        caps: {cpu: 0.5, memory_mb: 200}
        workloads:
          - {kind: stress-cpu, workers: 8}
    """
    from_file = scenario.load(write(tmp_path, textwrap.dedent(text), "same.yaml"))
    marker = scenario.inline({"cpu": 0.5, "memory_mb": 200}, [{"kind": "stress-cpu", "workers": 8}],
                             deadline=False, name="same")
    assert from_file.phases == marker.phases
    assert dataclasses.replace(from_file, source=None) == marker
    assert from_file.resolve(100) == marker.resolve(100)


def test_inline_checks_workloads_like_files() -> None:
    with pytest.raises(ScenarioError, match=r"workloads\[0\]\.worker: unknown field .*did you mean 'workers'"):
        scenario.inline({}, [{"kind": "stress-cpu", "worker": 4}])
    with pytest.raises(ScenarioError, match=r"cap cpu must be a number > 0 \(cores\), got True"):
        scenario.inline({"cpu": True})


@pytest.mark.parametrize("path", sorted(SUITE.glob("*.yaml")), ids=lambda p: p.name)
def test_suite_scenarios_validate(path: Path) -> None:
    s = scenario.load(path)
    assert s.phases and s.phases[-1].until_frame is None and s.phases[-1].until_share is None
    for n in (300, 500, 2000):
        ends = [p.until_frame for p in s.resolve(n) if p.until_frame is not None]
        assert ends == sorted(set(ends)) and all(0 < e < n for e in ends)


def test_suite_files_are_the_paper_scenarios() -> None:
    e6 = scenario.load(SUITE / "e6_recovery.yaml")
    assert [(p.name, p.until_share, p.caps) for p in e6.phases] == [
        ("clean", 0.3, {}), ("squeeze", 0.5, {"cpu": 0.5}), ("released", None, {})]
    step = scenario.load(SUITE / "cpu_step.yaml")
    assert [(p.until_frame, p.caps) for p in step.resolve(500)] == [(100, {}), (200, {"cpu": 0.5}), (None, {})]
    pause = scenario.load(SUITE / "cotenant_pause.yaml")
    assert any(p.on_exit == "pause" and p.workloads for p in pause.phases)


def test_loads_names_its_source() -> None:
    s = scenario.loads("phases:\n  - name: only\n", "inline-text.yaml")
    assert s.name == "inline-text" and s.source == "inline-text.yaml"
    with pytest.raises(ScenarioError, match=r"^inline-text\.yaml:2: phases\[0\]\.name: expected a non-empty name"):
        scenario.loads("phases:\n  - name: ''\n", "inline-text.yaml")


@pytest.mark.parametrize(("text", "n_frames", "needle"), [
    ("phases:\n  - {name: a, until_frame: 600}\n  - {name: b}\n", 500,
     "s.yaml:2: phases[0].until_frame: expected a frame inside the selection of 500 frames (1 to 499), got frame 600"),
    ("phases:\n  - {name: a, until_frame: 1%}\n  - {name: b}\n", 50,
     "s.yaml:2: phases[0].until_frame: expected a frame inside the selection of 50 frames (1 to 49), got frame 0 (1% of 50)"),
    ("phases:\n  - {name: a, until_frame: 200}\n  - {name: b, until_frame: 50%}\n  - {name: c}\n", 300,
     "s.yaml:3: phases[1].until_frame: expected a frame after 200 (where phase 'a' ends), got frame 150 (50% of 300)"),
    ("phases:\n  - {name: a, until_frame: 40%}\n  - {name: b, until_frame: 41%}\n  - {name: c}\n", 10,
     "s.yaml:3: phases[1].until_frame: expected a frame after 4 (where phase 'a' ends), got frame 4 (41% of 10)"),
])
def test_resolve_refuses_ends_outside_or_out_of_order(tmp_path: Path, text: str, n_frames: int, needle: str) -> None:
    path = write(tmp_path, text, "s.yaml")
    s = scenario.load(path)
    with pytest.raises(ScenarioError) as info:
        s.resolve(n_frames)
    assert str(info.value) == f"{tmp_path}/{needle}"


def test_unreadable_and_non_utf8_files(tmp_path: Path) -> None:
    missing = tmp_path / "missing.yaml"
    with pytest.raises(ScenarioError, match="missing.yaml: cannot read the scenario file"):
        scenario.load(missing)
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"phases:\n  - name: caf\xe9\n")
    with pytest.raises(ScenarioError) as info:
        scenario.load(bad)
    assert f"{bad}:2: phases[0].name: expected UTF-8 text, got byte 0xe9" == str(info.value)


# (id, YAML text, line of the offending node, field path in the message)
MALFORMED: list[tuple[str, str, int, str]] = [
    ("empty-file", "", 1, "(top level)"),
    ("only-comments", "# a scenario, one day\n", 1, "(top level)"),
    ("list-document", "- name: clean\n- name: squeeze\n", 1, "(top level)"),
    ("text-document", "just some words\n", 1, "(top level)"),
    ("unknown-top-key", "name: x\nphase:\n  - name: a\n", 2, "phase: unknown key"),
    ("missing-phases", "name: x\ndeadline: true\n", 1, "phases: expected a list of phases"),
    ("empty-phases", "name: x\nphases: []\n", 2, "phases: expected a non-empty list"),
    ("phases-mapping", "phases:\n  clean: {until_frame: 10}\n", 2, "phases: expected a non-empty list"),
    ("phase-is-text", "phases:\n  - clean\n", 2, "phases[0]: expected a phase"),
    ("phase-without-name", "phases:\n  - name: a\n    until_frame: 10\n  - caps: {cpu: 1}\n", 4, "phases[1]: expected a 'name'"),
    ("empty-phase-name", "phases:\n  - name: ''\n", 2, "phases[0].name"),
    ("number-phase-name", "phases:\n  - name: 3\n", 2, "phases[0].name: expected a non-empty name, got 3"),
    ("duplicate-phase-name", "phases:\n  - name: a\n    until_frame: 10\n  - name: a\n", 4, "phases[1].name"),
    ("unknown-phase-key", "phases:\n  - name: a\n    cap: {cpu: 1}\n", 3, "phases[0].cap: unknown key"),
    ("middle-phase-without-end", E6.replace("    until_frame: 50%\n", ""), 6, "phases[1]: expected an end"),
    ("last-phase-with-end", E6 + "    until_frame: 90%\n", 10, "phases[2].until_frame"),
    ("two-ends", "phases:\n  - name: a\n    until_frame: 10\n    duration_s: 5\n  - name: b\n", 4, "phases[0].duration_s"),
    ("zero-duration", "phases:\n  - name: a\n    duration_s: 0\n  - name: b\n", 3, "phases[0].duration_s"),
    ("negative-duration", "phases:\n  - name: a\n    duration_s: -2.5\n  - name: b\n", 3, "phases[0].duration_s"),
    ("text-duration", "phases:\n  - name: a\n    duration_s: ten\n  - name: b\n", 3, "phases[0].duration_s"),
    ("bool-duration", "phases:\n  - name: a\n    duration_s: yes\n  - name: b\n", 3, "phases[0].duration_s"),
    ("infinite-duration", "phases:\n  - name: a\n    duration_s: .inf\n  - name: b\n", 3, "phases[0].duration_s"),
    ("frame-zero", "phases:\n  - name: a\n    until_frame: 0\n  - name: b\n", 3, "phases[0].until_frame"),
    ("negative-frame", "phases:\n  - name: a\n    until_frame: -5\n  - name: b\n", 3, "phases[0].until_frame"),
    ("float-frame", "phases:\n  - name: a\n    until_frame: 30.5\n  - name: b\n", 3, "phases[0].until_frame"),
    ("fraction-not-percent", "phases:\n  - name: a\n    until_frame: 0.3\n  - name: b\n", 3, "phases[0].until_frame"),
    ("share-100", "phases:\n  - name: a\n    until_frame: 100%\n  - name: b\n", 3, "phases[0].until_frame: expected a share"),
    ("share-0", "phases:\n  - name: a\n    until_frame: 0%\n  - name: b\n", 3, "phases[0].until_frame: expected a share"),
    ("share-words", "phases:\n  - name: a\n    until_frame: 30 percent\n  - name: b\n", 3, "phases[0].until_frame"),
    ("indices-decrease", "phases:\n  - {name: a, until_frame: 200}\n  - {name: b, until_frame: 100}\n  - {name: c}\n",
     3, "phases[1].until_frame: expected a frame after 200"),
    ("indices-decrease-across-duration",
     "phases:\n  - {name: a, until_frame: 200}\n  - {name: b, duration_s: 3}\n  - {name: c, until_frame: 200}\n"
     "  - {name: d}\n", 4, "phases[2].until_frame: expected a frame after 200"),
    ("shares-repeat", "phases:\n  - {name: a, until_frame: 30%}\n  - {name: b, until_frame: 30%}\n  - {name: c}\n",
     3, "phases[1].until_frame: expected a share above 30%"),
    ("caps-not-mapping", "phases:\n  - name: a\n    caps: 0.5\n", 3, "phases[0].caps: expected a mapping of caps"),
    ("unknown-cap", "phases:\n  - name: a\n    caps:\n      cpus: 1\n", 4, "phases[0].caps.cpus: unknown key"),
    ("cap-as-words", E6.replace("{cpu: 0.5}", "{cpu: half}"), 8,
     "phases[1].caps.cpu: expected a number > 0 (cores), got 'half'"),
    ("cap-quoted-number", "phases:\n  - name: a\n    caps: {cpu: '0.5'}\n", 3, "phases[0].caps.cpu"),
    ("cap-negative", "phases:\n  - name: a\n    caps:\n      cpu: 1\n      memory_mb: -200\n", 5, "phases[0].caps.memory_mb"),
    ("cap-zero", "phases:\n  - name: a\n    caps: {disk_read_mbps: 0}\n", 3, "phases[0].caps.disk_read_mbps"),
    ("cap-bool", "phases:\n  - name: a\n    caps: {cpu: true}\n", 3, "phases[0].caps.cpu: expected a number > 0 (cores), got True"),
    ("cap-empty", "phases:\n  - name: a\n    caps:\n      cpu:\n", 4, "phases[0].caps.cpu: expected a number > 0 (cores), got nothing"),
    ("sm-over-100", "phases:\n  - name: a\n    caps: {gpu_sm_pct: 150}\n", 3, "phases[0].caps.gpu_sm_pct: expected a number > 0 and at most 100"),
    ("duplicate-cap", "phases:\n  - name: a\n    caps:\n      cpu: 1\n      cpu: 2\n", 5,
     "phases[0].caps.cpu: expected each key once, got it again (first at line 4)"),
    ("duplicate-cap-flow", "phases:\n  - name: a\n    caps: {cpu: 1, cpu: 2}\n", 3, "phases[0].caps.cpu: expected each key once"),
    ("duplicate-top-key", E6 + "phases:\n  - name: other\n", 10, "phases: expected each key once"),
    ("duplicate-phase-key", "phases:\n  - name: a\n    until_frame: 10\n    until_frame: 20\n  - name: b\n", 4,
     "phases[0].until_frame: expected each key once"),
    ("workloads-mapping", "phases:\n  - name: a\n    workloads:\n      kind: stress-cpu\n", 4, "phases[0].workloads: expected a list"),
    ("workload-is-text", "phases:\n  - name: a\n    workloads:\n      - stress-cpu\n", 4, "phases[0].workloads[0]: expected a workload"),
    ("workload-without-kind", "phases:\n  - name: a\n    workloads:\n      - workers: 4\n", 4, "phases[0].workloads[0]: missing 'kind'"),
    ("unknown-kind", "phases:\n  - name: a\n    workloads:\n      - kind: stress-gpu\n        workers: 4\n", 4,
     "phases[0].workloads[0].kind: expected one of stress-cpu"),
    ("stress-without-workers", "phases:\n  - name: a\n    workloads:\n      - {kind: stress-cpu}\n", 4,
     "phases[0].workloads[0]: missing 'workers'"),
    ("zero-workers", "phases:\n  - name: a\n    workloads:\n      - kind: stress-cpu\n        workers: 0\n", 5,
     "phases[0].workloads[0].workers: expected an integer >= 1"),
    ("fractional-workers", "phases:\n  - name: a\n    workloads:\n      - {kind: stress-stream, workers: 2.5}\n", 4,
     "phases[0].workloads[0].workers"),
    ("unknown-workload-field", "phases:\n  - name: a\n    workloads:\n      - kind: stress-cpu\n        workers: 4\n"
     "        threads: 2\n", 6, "phases[0].workloads[0].threads: unknown field for stress-cpu"),
    ("duty-over-1", "phases:\n  - name: a\n    workloads:\n      - {kind: squeezegpu, duty_cycle: 1.5}\n", 4,
     "phases[0].workloads[0].duty_cycle: expected a number from 0 to 1"),
    ("gpu-device", "phases:\n  - name: a\n    workloads:\n      - {kind: squeezegpu, duty_cycle: 0.5,\n"
     "         device: gpu}\n", 5, "phases[0].workloads[0].device: expected 'cuda' or 'cpu'"),
    ("negative-vram", "phases:\n  - name: a\n    workloads:\n      - {kind: squeezegpu, duty_cycle: 0.5, vram_mb: -1}\n",
     4, "phases[0].workloads[0].vram_mb"),
    ("vm-bytes-words", "phases:\n  - name: a\n    workloads:\n      - {kind: stress-vm, workers: 1, bytes: lots}\n", 4,
     "phases[0].workloads[0].bytes"),
    ("l3-size-spaced", "phases:\n  - name: a\n    workloads:\n      - {kind: stress-stream, workers: 1, l3_size: 32 MB}\n",
     4, "phases[0].workloads[0].l3_size"),
    ("unknown-cotenant", "phases:\n  - name: a\n    workloads:\n      - {kind: cotenant, model: yolo}\n", 4,
     "phases[0].workloads[0].model: expected 'flow' or 'sam3'"),
    ("duplicate-workload-name", "phases:\n  - name: a\n    workloads:\n      - {kind: stress-cpu, workers: 1, name: bg}\n"
     "      - {kind: stress-vm, workers: 1,\n         name: bg}\n", 6, "phases[0].workloads[1].name"),
    ("bad-on-exit", "phases:\n  - name: a\n    until_frame: 10\n    on_exit: freeze\n  - name: b\n", 4,
     "phases[0].on_exit: expected stop or pause, got 'freeze'"),
    ("on-exit-on-last-phase", "phases:\n  - name: a\n    until_frame: 10\n  - name: b\n    on_exit: pause\n", 5,
     "phases[1].on_exit"),
    ("deadline-not-bool", "deadline: 1\nphases:\n  - name: a\n", 1, "deadline: expected true or false, got 1"),
    ("empty-name", "name: ''\nphases:\n  - name: a\n", 1, "name: expected a non-empty name"),
    ("tab-indent", "phases:\n  - name: a\n\tuntil_frame: 10\n", 3, "phases[0]: expected spaces for indentation"),
    ("unclosed-flow", "phases:\n  - name: a\n    caps: {cpu: 0.5\n  - name: b\n", 4, "phases[0].caps"),
    ("colon-in-value", "phases:\n  - name: clean: yes\n", 2, "phases[0].name: expected valid YAML: mapping values"),
    ("two-documents", "phases:\n  - name: a\n---\nphases:\n  - name: b\n", 3, "(top level): expected one YAML document"),
    ("undefined-alias", "phases:\n  - name: a\n    caps: *squeeze\n", 3, "phases[0].caps: expected valid YAML"),
    ("python-tag", "phases:\n  - name: a\n    caps: {cpu: !!python/name:os.cpu_count ''}\n", 3, "phases[0].caps.cpu"),
    ("control-character", "phases:\n  - name: a\x07\n", 2, "phases[0].name: expected printable text"),
    ("mapping-key", "phases:\n  - ? [a, b]\n    : 1\n", 2, "phases[0]: expected a field name"),
]


def test_enough_distinct_malformed_cases() -> None:
    assert len({text for _, text, _, _ in MALFORMED}) == len(MALFORMED) >= 25


@pytest.mark.parametrize(("text", "line", "field"), [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_malformed_file_names_file_line_and_field(tmp_path: Path, text: str, line: int, field: str) -> None:
    path = write(tmp_path, text, "bad.yaml")
    with pytest.raises(ScenarioError) as info:
        scenario.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert field in message, message
    assert "expected" in message, message
