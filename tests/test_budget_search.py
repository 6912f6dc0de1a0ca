"""The least-budget search end to end, with real CPU caps: a system whose CPU need is known.

The system burns ``CPU_S`` of CPU time a frame (tests/trivial_system.py's
``cpu_s``: its thread's clock, which a cap stretches) at a ``RATE`` Hz camera;
the runner spends some of its own on each frame too (reading and decoding a
96x64 stereo pair, writing its events: about 1 ms here), and 15-80 ms more on
the first (the image reader's first call), which one ``WARMUP`` frame keeps off
the camera's clock. The per-frame share is measured, not assumed: a
no-deadline cell (``test_overhead``) hands the frames over as fast as the
system takes them, so with no cap and nothing to wait for, the time from one
frame's hand-off to the next is a frame's CPU time ``q`` (``CPU_S`` and the
runner's).

The known answer, from ``q``. The camera's frames arrive ``1 / RATE`` apart,
the last one ``SPAN = (FRAMES - WARMUP - 1) / RATE`` after the first, and the
system asks for the next frame as it finishes one. Under a cap too tight to
keep up it is never idle, so by the last arrival it has finished
``floor(C / q)`` camera frames, where ``C`` is the CPU the cap gave it since
the camera started; it keeps those, the warmup frame, the one in hand and the
``CAPACITY`` frames the buffer then holds, and loses the rest. ``loss <= LOSS``
keeps ``NEED = ceil(FRAMES (1 - LOSS))`` frames, so it needs ``C >= (NEED -
WARMUP - 1 - CAPACITY) q``. The cap is CFS bandwidth (quota ``c x PERIOD``
each ``PERIOD``, 100 ms), and the runner is never idle from the cap's go on:
over any stretch ``T``, ``C`` is ``c T`` within ``c (1 - c) PERIOD`` (a period's
quota runs at a core's full speed before the group is throttled, so where the
stretch starts and ends in its period moves it by up to that). So the least
cap lies in ``[c_lo, c_hi]``: below ``c_lo`` no phase of the periods keeps
``NEED`` frames, from ``c_hi`` on every one does; a probe above ``c_hi`` must
pass, one below ``c_lo`` must fail, and the search's bracket must meet the band.
The runner's own share ``q - CPU_S`` is pure Python, whose speed moves with the
host's (``run/hostspeed.py``: this host has two speeds, 1.6x apart): each run's
host-speed figure scales it from the no-deadline runs to the probes'.

With the grid's step 0.1 and ``LOSS`` 15 % the band lies inside one step on
this project's host (q about 20.7-21.2 ms: about 0.32-0.35 cores), so the check
is sharp there: the bracket must be (0.3, 0.4]. Where a slower host puts a grid
point inside the band, either bracket beside it is right.

One pytester session runs the search as a marker and fixture, two
``slam_meets`` cells (one that meets ``loss <= 10 %`` at 1 core, one that does
not at 0.15), the no-deadline cell, and a growth gate against a baseline seeded
with a smaller budget: that test fails with the regression, the answer is in
its results.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import statistics
import textwrap
from pathlib import Path

import pytest

import capability
from pytest_slamsqueeze.constraints.caps.base import PERIOD_US
from pytest_slamsqueeze.datasets.synthetic import render
from pytest_slamsqueeze.evaluation.results import not_quiet
from pytest_slamsqueeze.surface.remote import host_label

pytest_plugins = ["pytester"]
TESTS = Path(__file__).resolve().parent
RATE, CPU_S, LOSS, FRAMES, CAPACITY, WARMUP = 20.0, 0.02, 15.0, 40, 2, 1
STEP = 0.1  # the grid 0.1, 0.2, ... 0.8: 8 points, so 4 probes at most (the top, then 3 of bisection)
PERIOD = PERIOD_US / 1e6  # the CPU cap's CFS period, s
SPAN = (FRAMES - WARMUP - 1) / RATE  # the camera's last frame arrives this long after its first
NEED = math.ceil(FRAMES * (1 - LOSS / 100) - 1e-9)  # frames kept for loss <= LOSS
FINISHED = NEED - WARMUP - 1 - CAPACITY  # camera frames finished by the last arrival (then the one in hand and
# the buffer's are kept too)

ADAPTER = '''
from trivial_system import TrivialPython


class CpuBurner(TrivialPython):
    name = "cpuburner"

    def prepare(self, sequence, frames, sensor, cache_dir):
        return {"cpu_s": %r, "first_stamp": frames[0].stamp}
''' % CPU_S

SUITE = '''
import pytest

@pytest.mark.slam(system="cpuburner:CpuBurner")
@pytest.mark.squeeze(search={"cpu": {"lo": 0.1, "hi": 0.8, "step": %r}, "thresholds": {"loss": %r},
                             "max_repeats": 6, "grow": 0.05}, experiment="budget")
def test_least(slam_budget):
    assert slam_budget["cpu"].probes

@pytest.mark.slam(system="cpuburner:CpuBurner")
@pytest.mark.squeeze(cpu=[1, 0.15], experiment="meets")
@pytest.mark.slam_meets(loss=10)
def test_meets(slam_run):
    pass

@pytest.mark.slam(system="cpuburner:CpuBurner")
@pytest.mark.squeeze(deadline=False, experiment="overhead")
def test_overhead(slam_run):
    assert all(r.delivered == %d for r in slam_run.runs)
''' % (STEP, LOSS, FRAMES)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return render(tmp_path_factory.mktemp("budget") / "seq", frames=FRAMES, width=96, height=64, seed=3)


# -- the known answer (see the module) -------------------------------------------------------------
def speed(run: dict) -> float:
    """The run's host-speed figure (ms of a fixed pure-Python loop, run/hostspeed.py: lower is faster)."""
    return float(run["telemetry"]["host_speed"]["speed_ms"])


def frame_cpu(runs: list[dict]) -> list[tuple[float, float]]:
    """Each no-deadline run's (q, speed): its CPU time a frame, the median time from one frame's hand-off to
    the next after the first (no cap, no camera: the runner never waits), and its host-speed figure."""
    out = []
    for run in runs:
        with open(run["artifacts"]["events"], newline="") as fh:
            handoffs = [float(e["time_s"]) for e in csv.DictReader(fh) if e["event"] == "deliver"]
        out.append((statistics.median(b - a for a, b in zip(handoffs[1:], handoffs[2:])), speed(run)))
    return out


def frame_cpu_range(measured: list[tuple[float, float]], speeds: list[float]) -> tuple[float, float]:
    """(least, most) CPU a frame on runs of the host-speed figures ``speeds``: the runner's own share in the
    no-deadline runs, per ms of their figure, times the probes' figures."""
    own = [(q - CPU_S) / s for q, s in measured]
    return CPU_S + min(own) * min(speeds), CPU_S + max(own) * max(speeds)


def cpu_by_span(c: float) -> tuple[float, float]:
    """(least, most) CPU a cap of ``c`` cores gives a never-idle system from the camera's start to its last
    arrival."""
    return c * SPAN - c * (1 - c) * PERIOD, c * SPAN + c * (1 - c) * PERIOD


def kept(q: float, cpu: float) -> int:
    """Frames kept by a system of ``q`` a frame given ``cpu`` from the camera's start to its last arrival."""
    return min(FRAMES, WARMUP + math.floor(cpu / q + 1e-9) + 1 + CAPACITY)


def loss_range(c: float, q: tuple[float, float]) -> tuple[float, float]:
    """(least, most) frame loss (%) a run under ``c`` cores can have, with ``q`` a frame in the range ``q``."""
    least, most = cpu_by_span(c)
    return 100.0 * (FRAMES - kept(q[0], most)) / FRAMES, 100.0 * (FRAMES - kept(q[1], least)) / FRAMES


def least_cap(q: tuple[float, float]) -> tuple[float, float]:
    """``(c_lo, c_hi)``: below c_lo no run keeps NEED frames, from c_hi on every run does (the roots of
    ``c SPAN -+ c (1 - c) PERIOD = FINISHED q``)."""
    low, high = FINISHED * q[0], FINISHED * q[1]
    b = SPAN + PERIOD
    c_lo = (b - math.sqrt(b * b - 4 * PERIOD * low)) / (2 * PERIOD)
    b = SPAN - PERIOD
    c_hi = (-b + math.sqrt(b * b + 4 * PERIOD * high)) / (2 * PERIOD)
    return c_lo, c_hi


def not_quiet_summary(runs: list[dict]) -> str:
    """How many runs the quiet-host check marked, by why (run/watch.py, run/hostspeed.py), with the largest
    figures: what the skip says, so a busy host is told from one that marks the test's own load."""
    marked = [[w for w in r.get("warnings") or [] if not_quiet([w])] for r in runs]
    host = [(r.get("telemetry") or {}).get("host") or {} for r in runs]
    kinds = {"others' CPU": "cores used outside", "CPU steal": "CPU steal", "a slower host": "fixed CPU probe"}
    counts = ", ".join(f"{name} in {sum(any(text in w for w in ws) for ws in marked)}" for name, text in kinds.items())
    return (f"host not quiet in {sum(bool(ws) for ws in marked)} of {len(runs)} runs ({counts}; at most "
            f"{max((h.get('others_cores') or 0 for h in host), default=0):.2f} cores outside the runs and "
            f"{max((h.get('steal_pct') or 0 for h in host), default=0):.1f} % steal)")


def test_the_known_answers_arithmetic() -> None:
    """The model's numbers on this project's figures (21 ms a frame), and the host-speed scaling."""
    assert (NEED, FINISHED, SPAN) == (34, 30, 1.9)
    q = (0.021, 0.021)
    c_lo, c_hi = least_cap(q)
    assert 0.32 < c_lo < c_hi < 0.345
    assert cpu_by_span(c_lo)[1] == pytest.approx(30 * 0.021) == cpu_by_span(c_hi)[0]  # each end: NEED just kept
    assert loss_range(c_hi + 1e-6, q)[1] <= LOSS < loss_range(c_lo - 1e-6, q)[0]  # outside: certain
    assert loss_range(c_lo + 1e-6, q)[0] <= LOSS < loss_range(c_hi - 1e-6, q)[1]  # inside: either
    assert loss_range(0.3, q)[0] > LOSS and loss_range(0.4, q)[1] < LOSS  # so the bracket is (0.3, 0.4]
    assert loss_range(0.8, q) == (0.0, 0.0) and loss_range(0.15, q)[0] > 50
    measured = [(0.021, 0.5), (0.0213, 0.6)]  # q, host speed (ms)
    assert frame_cpu_range(measured, [0.5, 0.75]) == pytest.approx((0.02 + 0.001 / 0.5 * 0.5,
                                                                    0.02 + 0.0013 / 0.6 * 0.75))


def test_the_search_finds_the_known_least_cap_and_gates_its_growth(pytester: pytest.Pytester, monkeypatch, tiny,
                                                                    tmp_path, backend) -> None:
    monkeypatch.setenv("PYTHONPATH", f"{pytester.path}:{TESTS}")
    pytester.makepyfile(cpuburner=ADAPTER, test_least=textwrap.dedent(SUITE))
    baselines = tmp_path / "baselines"
    host = host_label()
    uid = "budget--cpuburner-stereo-synthetic-deadline--cpu"
    seeded = baselines / "main" / host / "budgets" / f"{uid}.json"
    seeded.parent.mkdir(parents=True)
    earlier = {"budget": 0.1, "below": 0.0, "thresholds": [f"loss <= {LOSS:g} %"]}
    seeded.write_text(json.dumps({"uid": uid, "host": host, "identity": {}, "search": earlier,
                                  "history": [earlier, earlier]}))
    result = pytester.runpytest_subprocess(
        f"--squeeze-dataset=synthetic:{tiny}", f"--squeeze-rate={RATE:g}", f"--squeeze-warmup={WARMUP}",
        "--squeeze-repeats=3", f"--squeeze-baselines={baselines}", "--squeeze-compare=main", "--squeeze-save=next",
        "--squeeze-results=res", "--squeeze-plots=none", f"--squeeze-cache={tmp_path / 'cache'}",
        "-p", "no:cacheprovider", "-rA", timeout=400)
    out = result.stdout.str()
    if "cgroups" in out and "skipped" in out and "passed" not in out:
        capability.skip("cgroups", "the session could not cap the CPU")
    res = pytester.path / "res"
    record = json.loads((res / "budgets" / f"{uid}.json").read_text())
    s = record["search"]
    measured = f"{s['line']}\n" + "\n".join(f"  {p['value']:g}: {p['decision']} {p['why']}" for p in s["probes"])

    # every probe is a real capped cell of the results, one per look
    cells = [json.loads(p.read_text()) for p in (res / "cells").glob("*.json")]
    probes = [c for c in cells if c["labels"]["experiment"] == "budget-search"]
    assert sum(len(c["run_results"]) for c in probes) == s["runs"] == sum(p["runs"] for p in s["probes"])
    assert {c["labels"]["caps"]["cpu"] for c in probes} == {p["value"] for p in s["probes"]}
    assert len(s["probes"]) <= 4 and all(p["runs"] <= 6 for p in s["probes"])
    assert f"budget cpuburner-stereo-synthetic-deadline: {s['line'].split(';')[0]}" in out
    saved = json.loads((baselines / "next" / host / "budgets" / f"{uid}.json").read_text())
    assert saved["search"]["budget"] == s["budget"]  # --squeeze-save stored the search beside the cells
    ranking = (res / "tables" / "budget-ranking.md").read_text()  # the frontier and ranking, folder and page
    assert "| 1 | cpuburner stereo | " + (f"{s['budget']:g} cores |" if s["budget"] is not None else "none") in ranking
    assert '<section id="budgets">' in (res / "report.html").read_text()

    runs = [r for c in cells for r in c["run_results"]]
    if any(not_quiet(r.get("warnings")) for r in runs):  # the figures measured the neighbours too
        pytest.skip(f"{not_quiet_summary(runs)}, so the known answer cannot be checked: {measured}")
    result.assert_outcomes(passed=2, failed=2)  # the growth gate, and the cell at 0.15 cores
    # the known answer, from the no-deadline runs' CPU a frame (see the module)
    overhead = frame_cpu([r for c in cells if c["labels"]["experiment"] == "overhead" for r in c["run_results"]])
    q = frame_cpu_range(overhead, [speed(r) for c in probes for r in c["run_results"]])
    c_lo, c_hi = least_cap(q)
    losses = {c["labels"]["caps"]["cpu"]: [r["frame_loss_pct"] for r in c["run_results"]] for c in probes}
    known = (f"the least cap lies in [{c_lo:.3f}, {c_hi:.3f}] cores: {q[0] * 1e3:.2f}-{q[1] * 1e3:.2f} ms a frame "
             f"(the runner's own {', '.join(f'{(x - CPU_S) * 1e3:.2f}' for x, _ in overhead)} ms in the no-deadline "
             "runs); loss (%) by cap, the model's range and the runs': "
             + "; ".join(f"{v:g}: {loss_range(v, q)[0]:g}-{loss_range(v, q)[1]:g}, {losses[v]}" for v in sorted(losses))
             + f"\n{measured}")
    # a probe above the band must pass, one below it must fail, and the bracket meets the band
    for p in s["probes"]:
        least, most = loss_range(p["value"], q)
        assert not (most <= LOSS and p["decision"] == "fail") and not (least > LOSS and p["decision"] == "pass"), known
    assert s["status"] == "found" and s["below"] < c_hi and c_lo <= s["budget"], known
    assert s["resolved"] or s["undecided"], known  # one step wide, or spanning only undecided probes
    # the growth gate: the seeded baseline (3 saves at 0.1 cores) against today's bracket, 0.2 cores above it
    assert "least-budget gate budget--cpuburner-stereo-synthetic-deadline--cpu: REGRESSED cpu budget" in out, known
    assert "regressed against the baseline 'main' (cpu budget)" in out
    # slam_meets: 0.15 cores loses about half the frames, beyond 10 % at confidence
    assert "cpuburner-stereo-synthetic-cpu0.15: does not meet loss <= 10 %" in out
    # slam_meets: 1 core keeps every frame
    assert "PASSED test_least.py::test_meets[cpuburner-stereo-synthetic-cpu1]" in out


def test_a_devices_probes_stand_for_the_device_and_each_is_a_cell_of_its_own() -> None:
    """A search on a device's cell (``--squeeze-device``, ``squeeze(device=...)``): every probe keeps the
    device's record (its cells' ``labels.device``, the tables' note, the skip of a device this host cannot
    calibrate), with the searched cap in what the device applied, and a calibrated device's id part names
    the cap, so the probes' ids differ from the cell's and from each other."""
    from pytest_slamsqueeze.constraints import devices
    from pytest_slamsqueeze.constraints.scenario import inline
    from pytest_slamsqueeze.evaluation import budget
    from pytest_slamsqueeze.surface import budget_search, device_points
    from pytest_slamsqueeze.surface.matrix import MatrixPoint

    board = devices.parse_line("board: cores=2 speed=0.5 source=x", "ini", devices.registry())  # no memory cap
    scenario = devices.apply(inline({}, [], experiment="budget"), devices.Device(board, 0.5))
    point = MatrixPoint(system="cpuburner:CpuBurner", sensor="stereo", dataset=("synthetic", "embedded"),
                        scenario=scenario, experiment="budget")
    axis = budget.Axis("memory_mb", 256, 512, 256)
    probes = [budget_search._probe_point(point, axis, v, 3, 1) for v in axis.grid]
    for probe, value in zip(probes, axis.grid):
        label = device_points.labels(probe, False)["device"]
        assert label["name"] == "board" and label["caps"] == {"cpu": 1.0}  # the whole device, as the cell's
        assert label["applied"] == {"cpu": 1.0, "memory_mb": value} == probe.scenario.caps
        assert label["note"].startswith("board: 2 cores x 0.5 (fixed by the profile) = CPU cap 1 host cores; "
                                        f"memory {value:g} MB; "), label["note"]
    assert point.scenario.device["applied"] == {"cpu": 1.0}  # the cell's own record is left as it was
    assert len({point.id, *(p.id for p in probes)}) == 3
    # a calibrated device's cells are named in its units (device_points.on_devices): so are its probes
    point.scenario.device["slug"] = "board-deadline"
    named = [budget_search._probe_point(point, axis, v, 3, 1) for v in axis.grid]
    assert [p.id for p in named] == ["cpuburner-stereo-synthetic-board-deadline-mem256",
                                     "cpuburner-stereo-synthetic-board-deadline-mem512"]
    # a device this host cannot stand in for: its probes skip as its cells do
    point.scenario.device["unavailable"] = "device board: this host's calibration failed: no 7-Zip"
    assert device_points.skip_reason(budget_search._probe_point(point, axis, 256, 3, 1)) == \
        point.scenario.device["unavailable"]
    assert budget_search._probe_device(None, "memory_mb", 256) is None


def _search_record(folder: Path, host: str, need: float) -> dict:
    """A search's record as budget_search.run writes it (made-up probes: loss falls linearly to 0 at ``need``
    cores), in ``folder``'s budgets/ of a results folder that ran on ``host``."""
    from pytest_slamsqueeze.evaluation import budget

    def measure(value: float, n: int, look: int) -> tuple[list[dict], None]:
        loss = max(0.0, 100.0 * (1 - value / need))
        return [{"outcome": "succeeded", "valid": True, "frame_loss_pct": loss + 0.5 * k} for k in range(n)], None

    plan = budget.Plan(budget.Axis("cpu", 0.1, 0.8, 0.1), tuple(budget.parse_thresholds({"loss": LOSS})))
    uid = "budget--cpuburner-stereo-synthetic-deadline--cpu"
    record = {"uid": uid, "system": "cpuburner", "sensor": "stereo", "dataset": "synthetic:embedded",
              "setting": "deadline", "host": host, "identity": {}, "search": budget.search(plan, measure).to_dict()}
    (folder / "budgets").mkdir(parents=True, exist_ok=True)
    (folder / "budgets" / f"{uid}.json").write_text(json.dumps(record))
    (folder / "shard.json").write_text(json.dumps({"host": host}))
    return record


def test_merge_carries_the_searches_one_per_host_into_the_frontier_the_page_and_the_baseline(tmp_path) -> None:
    from pytest_slamsqueeze.cli import main as cli
    from pytest_slamsqueeze.evaluation import budget

    one = _search_record(tmp_path / "one", "board-1", 0.4)
    two = _search_record(tmp_path / "two", "board-2", 0.8)
    shutil.copytree(tmp_path / "one", tmp_path / "again")  # the same search twice: kept once
    merged = tmp_path / "merged"
    assert cli(["merge", str(tmp_path / "one"), str(tmp_path / "two"), str(tmp_path / "again"), "--into",
                str(merged), "--findings", "off", "--save", "main"]) == 0
    uid = one["uid"]
    assert sorted(p.name for p in (merged / "budgets").iterdir()) == [f"{uid}@board-1.json", f"{uid}@board-2.json"]
    assert json.loads((merged / "budgets" / f"{uid}@board-2.json").read_text()) == two
    assert any(f"budget {uid} (board-1): the same search" in d for d in json.loads(
        (merged / "merge.json").read_text())["duplicates"])
    ranking = (merged / "tables" / "budget-ranking.md").read_text()  # one row a host, from the least budget up
    first, second = (ranking.index(f"| {i} | cpuburner stereo @board-{i} | ") for i in (1, 2))
    assert first < second, ranking
    assert sorted(p.name for p in (merged / "plots").glob("budget-*.png")) == [
        f"budget-{uid}@board-1.png", f"budget-{uid}@board-2.png"]  # one plot each, neither drawn over the other
    page = (merged / "report.html").read_text()
    assert '<section id="budgets">' in page and f"{uid}@board-1: " in page and f"{uid}@board-2: " in page
    for host, record in (("board-1", one), ("board-2", two)):  # --save: each search beside its host's cells
        stored = budget.load(merged / "baselines", "main", host, uid)
        assert stored is not None and stored["search"]["budget"] == record["search"]["budget"]
    # one search run again on one host: refused, as its probe cells would be, unless --allow-repeats
    _search_record(tmp_path / "rerun", "board-1", 0.6)
    assert cli(["merge", str(tmp_path / "one"), str(tmp_path / "rerun"), "--into", str(tmp_path / "no"),
                "--findings", "off", "--plots", "none"]) == 2
    assert not (tmp_path / "no").exists()
    assert cli(["merge", str(tmp_path / "one"), str(tmp_path / "rerun"), "--into", str(tmp_path / "first"),
                "--findings", "off", "--plots", "none", "--allow-repeats"]) == 0
    assert json.loads((tmp_path / "first" / "budgets" / f"{uid}.json").read_text()) == one
    assert any("searched again" in d for d in json.loads((tmp_path / "first" / "merge.json").read_text())["dropped"])
