"""SqueezeGPU: its duty-cycle arithmetic on a virtual clock, and the real process on the CPU.

The virtual-clock tests give exact busy shares for given multiplication
times; the process tests run the module for real (numpy, and torch's CPU
path where torch is importable) and check what it reports against the duty
cycle and against its measured CPU use.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from pytest_slamsqueeze.constraints.gpu import GpuCapSupport
from pytest_slamsqueeze.constraints.workloads import WorkloadContext, WorkloadError, create
from pytest_slamsqueeze.constraints.workloads.process import SpecError
from pytest_slamsqueeze.constraints.workloads.squeezegpu import DutyCycler, main, percentile

MODULE = "pytest_slamsqueeze.constraints.workloads.squeezegpu"
HAVE_TORCH = importlib.util.find_spec("torch") is not None


class VirtualClock:
    """A clock that moves only when work or sleep says so; ``oversleep`` models a late wake-up."""

    def __init__(self) -> None:
        self.t = 0.0
        self.sleeps: list[float] = []
        self.oversleep: list[float] = []  # extra seconds added to successive sleeps, then 0

    def clock(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt + (self.oversleep.pop(0) if self.oversleep else 0.0)

    def work(self, durations: list[float] | float):
        it = iter(durations) if isinstance(durations, list) else None

        def unit() -> None:
            self.t += next(it) if it is not None else durations
        return unit


def cycle(duty: float, unit_s: float | list[float], periods: int, vc: VirtualClock | None = None):
    vc = vc or VirtualClock()
    c = DutyCycler(duty, vc.work(unit_s), clock=vc.clock, sleep=vc.sleep)
    return c.run(periods=periods), vc


# --------------------------------------------------------------------------- virtual clock


@pytest.mark.parametrize("duty, pattern, units", [
    (0.0, [0.0], 0),
    (0.25, [0.3, 0.2], 25),   # 3 x 10 ms overshoots by 5 ms; the debt shortens the next period to 2
    (0.5, [0.5], 50),
    (0.95, [1.0, 0.9], 95),   # the 10th unit ends on the boundary; its 5 ms debt costs the next one unit
    (1.0, [1.0], 100),
])
def test_exact_shares_for_10ms_multiplications(duty, pattern, units):
    st, vc = cycle(duty, 0.010, 10)
    expected = (pattern * 10)[:10]
    assert st.shares == pytest.approx(expected, abs=1e-9)
    s = st.summary()
    assert s["busy_share"] == pytest.approx(duty, abs=1e-9)
    assert s["period_share_mean"] == pytest.approx(duty, abs=1e-9)
    assert s["periods"] == 10 and s["multiplications"] == units
    assert st.elapsed_s == pytest.approx(1.0, abs=1e-9)
    assert st.late_periods == 0
    if duty == 1.0:
        assert not vc.sleeps  # never idles
    if duty == 0.0:
        assert vc.sleeps == pytest.approx([0.1] * 10)


def test_percentiles_of_an_alternating_pattern():
    st, _ = cycle(0.25, 0.010, 10)
    s = st.summary()
    assert s["period_share_p5"] == pytest.approx(0.2) and s["period_share_p95"] == pytest.approx(0.3)


def test_long_multiplication_against_the_budget_is_repaid_not_repeated():
    # 30 ms units at 0.95: 4 units (120 ms) straddle the boundary; debt builds, then three short periods repay it
    st, _ = cycle(0.95, 0.030, 12)
    assert st.shares == pytest.approx([1, 1, 1, 0.9, 0.9, 0.9] * 2, abs=1e-9)
    assert st.summary()["busy_share"] == pytest.approx(0.95, abs=1e-9)


def test_overrun_longer_than_a_period_is_spread_over_the_periods_it_covers():
    # one 250 ms multiplication at duty 0.5: busy 100 % for 2.5 periods, then idle until the debt is paid
    st, _ = cycle(0.5, 0.250, 10)
    assert st.shares == pytest.approx([1, 1, 0.5, 0, 0] * 2, abs=1e-9)
    assert st.units == 2
    assert st.summary()["busy_share"] == pytest.approx(0.5, abs=1e-9)
    assert st.late_periods == 2  # period 1 of each cycle was entered after it had ended


def test_multiplication_of_a_whole_second_at_half_duty():
    st, _ = cycle(0.5, 1.0, 20)
    assert st.shares == pytest.approx([1.0] * 10 + [0.0] * 10, abs=1e-9)
    assert st.summary()["busy_share"] == pytest.approx(0.5, abs=1e-9)


def test_uneven_units_converge_to_the_duty_cycle():
    st, _ = cycle(0.5, 0.007, 200)  # 7 ms does not divide 50 ms: per-period error, no drift
    assert st.summary()["busy_share"] == pytest.approx(0.5, abs=0.007 / 20)
    assert all(0.49 - 1e-9 <= x <= 0.57 + 1e-9 for x in st.shares)


def test_late_wakeups_do_not_shift_or_shrink_the_budget():
    vc = VirtualClock()
    vc.oversleep = [0.003] * 100  # every sleep wakes 3 ms late
    st, _ = cycle(0.5, 0.010, 10, vc)
    assert st.shares == pytest.approx([0.5] * 10, abs=1e-9)


def test_a_stall_is_forgiven_not_caught_up_in_a_burst():
    vc = VirtualClock()
    vc.oversleep = [0.0, 0.0, 1.0]  # the third sleep (end of period 2) lasts a second longer: a freeze
    st, _ = cycle(0.5, 0.010, 20, vc)
    assert st.shares[:3] == pytest.approx([0.5] * 3)
    assert st.shares[3:13] == pytest.approx([0.0] * 10)  # the frozen second, counted honestly
    assert st.shares[13:] == pytest.approx([0.5] * 7)  # then the duty cycle again, no catch-up above it
    assert st.late_periods == 10


def test_stop_ends_within_a_period_and_drops_the_incomplete_one():
    vc = VirtualClock()
    c = DutyCycler(0.5, vc.work(0.010), clock=vc.clock, sleep=vc.sleep)
    st = c.run(should_stop=lambda: vc.t >= 0.32)
    assert len(st.shares) == 3 and st.shares == pytest.approx([0.5] * 3)
    assert st.busy_s == pytest.approx(0.17)  # 3 x 50 ms + 2 units of the period it stopped in


def test_on_period_is_called_once_per_complete_period():
    vc = VirtualClock()
    seen: list[int] = []
    c = DutyCycler(0.5, vc.work(0.010), clock=vc.clock, sleep=vc.sleep)
    c.run(periods=5, on_period=lambda st: seen.append(len(st.shares)))
    assert seen == [1, 2, 3, 4, 5]


@pytest.mark.parametrize("duty", [-0.01, 1.01, math.nan, "0.5"])
def test_cycler_rejects_a_duty_outside_0_1(duty):
    with pytest.raises(ValueError, match="duty cycle"):
        DutyCycler(duty, lambda: None)


def test_cycler_rejects_a_bad_period():
    with pytest.raises(ValueError, match="period"):
        DutyCycler(0.5, lambda: None, period_s=0)


def test_percentile_matches_numpy():
    import numpy as np  # a dependency of the package: its absence is an error, not a skip
    xs = [0.3, 0.1, 0.9, 0.5, 0.5, 0.2, 1.0]
    for q in (0, 5, 50, 95, 100):
        assert percentile(xs, q) == pytest.approx(float(np.percentile(xs, q)))
    assert percentile([], 5) is None


# --------------------------------------------------------------------------- arguments


@pytest.mark.parametrize("args, needle", [
    (["--duty-cycle", "1.5"], "--duty-cycle"),
    (["--duty-cycle", "-0.1"], "--duty-cycle"),
    (["--duty-cycle", "nan"], "--duty-cycle"),
    (["--duty-cycle", "half"], "--duty-cycle"),
    (["--matmul-n", "0"], "--matmul-n"),
    (["--matmul-n", "4k"], "--matmul-n"),
    (["--vram-mb", "-1"], "--vram-mb"),
    (["--device", "tpu"], "--device"),
    (["--period-s", "0"], "--period-s"),
    (["--duration-s", "-2"], "--duration-s"),
])
def test_bad_arguments_exit_2_naming_the_option(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err


# --------------------------------------------------------------------------- the real process


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.mark.parametrize("backend", [
    "numpy",
    pytest.param("torch", marks=pytest.mark.skipif(not HAVE_TORCH, reason="torch is not installed")),
])
def test_real_run_on_cpu_achieves_the_duty_cycle(tmp_path, backend):
    report = tmp_path / "r.json"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", MODULE, "--device", "cpu", "--backend", backend, "--matmul-n", "256",
         "--duty-cycle", "0.5", "--duration-s", "1.5", "--threads", "1", "--report", str(report)],
        capture_output=True, text=True, timeout=60, env=_env())
    wall = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(report.read_text())
    assert rep["state"] == "finished" and rep["backend"] == backend and rep["device"] == "cpu"
    assert rep["periods"] == 15
    assert abs(rep["busy_share"] - 0.5) <= 0.1, rep
    assert abs(rep["period_share_mean"] - 0.5) <= 0.1
    assert rep["period_share_p5"] <= rep["period_share_mean"] <= rep["period_share_p95"]
    assert rep["multiplications"] > 15 and rep["gflops"] > 0
    # one thread: CPU time accrues while multiplying and not while asleep. On an idle host cpu_s is about
    # busy_s (0.5 core); on a loaded one the thread also waits for a core while "busy", so only bound it
    assert 0.2 * rep["busy_s"] <= rep["cpu_s"] <= 1.1 * rep["busy_s"] + 0.05, rep
    assert rep["cpu_share"] <= 0.6, rep
    child_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    assert child_cpu < 0.8 * wall, (child_cpu, wall)
    last = json.loads(proc.stdout.strip().splitlines()[-1])
    assert last["busy_share"] == rep["busy_share"]


def _wait_for(pred, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _report(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def test_sigterm_exits_cleanly_with_a_final_report(tmp_path):
    report = tmp_path / "r.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", MODULE, "--device", "cpu", "--backend", "numpy", "--matmul-n", "128",
         "--duty-cycle", "0.25", "--threads", "1", "--report", str(report)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env())
    try:
        assert _wait_for(lambda: (_report(report) or {}).get("periods", 0) >= 3), "no running report"
        assert _report(report)["state"] == "running"
        t = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
        assert time.monotonic() - t < 1.0  # it was asleep or mid-multiplication; either ends at once
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    rep = json.loads(report.read_text())
    assert rep["state"] == "terminated"
    assert abs(rep["busy_share"] - 0.25) <= 0.1
    assert not (tmp_path / "r.json.part").exists()


def _skip_on_a_gpu_host() -> None:
    if GpuCapSupport.detect().available:  # NVML, not torch: importing torch here would cost seconds
        pytest.skip("this host has an NVIDIA GPU")


def test_cuda_without_a_gpu_fails_naming_what_is_missing(tmp_path):
    _skip_on_a_gpu_host()
    report = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", MODULE, "--device", "cuda", "--matmul-n", "64",
                           "--duration-s", "0.2", "--report", str(report)],
                          capture_output=True, text=True, timeout=60, env=_env())
    assert proc.returncode == 3
    msg = proc.stderr
    if HAVE_TORCH:
        assert "sees no CUDA GPU" in msg, msg
    else:
        assert "needs PyTorch" in msg and "not installed" in msg, msg
    rep = json.loads(report.read_text())
    assert rep["state"] == "unavailable" and rep["error"] in msg


# --------------------------------------------------------------------------- the workload


def test_workload_start_stop_leaves_no_process(tmp_path):
    ctx = WorkloadContext(out_dir=tmp_path)
    # numpy: the torch path is covered above, and importing torch would double this test's time
    w = create({"kind": "squeezegpu", "matmul_n": 128, "duty_cycle": 0.5, "vram_mb": 1, "device": "cpu",
                "backend": "numpy", "threads": 1}, "sq", ctx)
    w.start(None)
    try:
        assert w.running()
        pids = w.pids()
        assert pids
        assert _wait_for(lambda: (w.report() or {}).get("periods", 0) >= 5), w.log_tail()
    finally:
        w.stop()
    assert not w.running()
    assert not [p for p in pids if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
    info = w.info()
    assert info["state"] == "exited" and info["exit_code"] == 0 and info["report_state"] == "terminated"
    assert abs(info["busy_share"] - 0.5) <= 0.1, info
    assert info["backend"] == "numpy"
    assert (tmp_path / "workload-sq.log").exists()
    w.stop()  # idempotent
    assert w.info()["exit_code"] == 0


@pytest.mark.parametrize("spec, needle", [
    ({"duty_cycle": 1.5}, "duty_cycle"),
    ({"duty_cycle": True}, "duty_cycle"),
    ({"matmul_n": 0}, "matmul_n"),
    ({"vram_mb": -1}, "vram_mb"),
    ({"device": "tpu"}, "device"),
    ({"dtype": "int8"}, "dtype"),
    ({"colour": "red"}, "colour"),
])
def test_workload_spec_errors_name_the_field(tmp_path, spec, needle):
    with pytest.raises(SpecError, match=needle):
        create({"kind": "squeezegpu", "device": "cpu", **spec}, "sq", WorkloadContext(out_dir=tmp_path))


def test_workload_on_cuda_without_a_gpu_says_what_is_missing(tmp_path):
    _skip_on_a_gpu_host()
    with pytest.raises(WorkloadError, match="PyTorch|NVIDIA GPU"):
        create({"kind": "squeezegpu", "device": "cuda"}, "sq", WorkloadContext(out_dir=tmp_path))
