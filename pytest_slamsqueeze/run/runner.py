"""The runner process: one run spec in, files out.

It runs in the run's cgroup or container (under the CPU cap from the
orchestrator's ``go`` on, or from the spawn without a start gate), so it
does as little as it can besides feeding the system: it reads only delivered frames, and streams
every event to ``events.csv`` and every pose to ``poses_live.txt`` with a
flush per line, so a crash, an OOM kill or a timeout loses nothing already
produced. The orchestrator derives the drop log and the metrics from those
files; the runner never computes a metric.

``events.csv`` columns: ``event,index,stamp,arrival_s,time_s,state,pose_valid``
with ``event`` one of ``ready`` (the system is loaded; the clock may start, after the
orchestrator's ``go`` where the spec has a ``start_gate``),
``deliver`` (time_s = hand-off), ``drop`` (time_s = when dropped), ``done``
(time_s = when the system returned the frame, i.e. its next request) and
``end``. Times are CLOCK_MONOTONIC seconds, shared with the orchestrator.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import sys
import time
import traceback
from pathlib import Path
from typing import IO, Iterator

import numpy as np

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.run.adapter import load_adapter
from pytest_slamsqueeze.datasets import open_dataset
from pytest_slamsqueeze.run.deadline import DeadlineIterator, Delivery
from pytest_slamsqueeze.core.spec import GO_FILE, RUNNER_CONTRACT, RunSpec
from pytest_slamsqueeze.core.trajectory import format_tum_line

EVENTS_HEADER = "event,index,stamp,arrival_s,time_s,state,pose_valid\n"
EXIT_SYSTEM_ERROR = 3
EXIT_TERMINATED = 143
GO_TIMEOUT_S = 60.0


class _Terminated(Exception):
    pass


def _on_term(signum: int, _frame: object) -> None:
    raise _Terminated(signal.Signals(signum).name)


def _fmt(v: float | None) -> str:
    return "" if v is None else f"{v:.6f}"


class EventLog:
    """Line-buffered CSV: each line reaches the file (and the orchestrator) at once."""

    def __init__(self, path: Path) -> None:
        new = not path.exists()
        self._fh: IO[str] = open(path, "a", buffering=1, encoding="utf-8")
        if new:
            self._fh.write(EVENTS_HEADER)

    def write(self, event: str, index: int | str = "", stamp: float | None = None, arrival: float | None = None,
              t: float | None = None, state: str = "", pose_valid: str = "") -> None:
        stamp_s = "" if stamp is None else f"{stamp:.9f}"
        self._fh.write(f"{event},{index},{stamp_s},{_fmt(arrival)},{_fmt(t)},{state},{pose_valid}\n")

    def close(self) -> None:
        self._fh.close()


def await_go(path: Path, timeout_s: float = GO_TIMEOUT_S) -> None:
    """Wait, idle, for the orchestrator's go: the CPU cap is then in force and the clock may start.

    Polled every half millisecond: the wait lasts one orchestrator poll (a few
    ms) and must not delay the first frame more than that.
    """
    give_up = time.monotonic() + timeout_s
    while not path.exists():
        if time.monotonic() > give_up:
            raise RuntimeError(f"no go from the orchestrator ({path}) {timeout_s:g} s after ready")
        time.sleep(0.0005)


def _sequential(n: int) -> Iterator[Delivery]:
    """The paper's "no deadline" baseline: every frame, whenever the system asks."""
    for i in range(n):
        now = time.monotonic()
        yield Delivery(index=i, arrival=None, handoff=now, request=now)


def run(spec: RunSpec) -> int:
    out = Path(spec.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    events = EventLog(out / "events.csv")
    status: dict[str, object] = {"run_id": spec.run_id, "pid": os.getpid()}
    poses = open(out / "poses_live.txt", "a", buffering=1, encoding="utf-8")
    code = 0
    try:
        if "SLAMSQUEEZE_TORCH_MEMORY_FRACTION" in os.environ:  # a GPU memory cap without HAMi-core
            from pytest_slamsqueeze.constraints.gpu import apply_torch_fallback

            status["gpu_cap"] = apply_torch_fallback()
        sequence = open_dataset(spec.dataset.kind, spec.dataset.path)
        frames = sequence.select(spec.dataset.first, spec.dataset.count)
        sensor = spec.system.sensor
        adapter = load_adapter(spec.system.adapter or spec.system.name)()
        calibration = sequence.calibration()
        preloaded = [sequence.load(f, sensor) for f in frames] if spec.dataset.preload else None
        imu = sequence.imu() if sensor.endswith("inertial") else np.zeros((0, 7))
        adapter.start(spec.system.options, sensor, calibration)
        events.write("ready", t=time.monotonic())
        if spec.start_gate:
            await_go(out / GO_FILE)
        d = spec.deadline
        if d.enabled:
            rate = d.rate_hz or calibration.rate_hz
            deliveries: Iterator[Delivery] = iter(DeadlineIterator(
                len(frames), rate, capacity=d.capacity, policy=d.policy, warmup=d.warmup,
                on_drop=lambda i, arrival, t: events.write("drop", i, frames[i].stamp, arrival, t),
            ))
        else:
            deliveries = _sequential(len(frames))
        previous_stamp = frames[0].stamp - 1.0 / max(calibration.rate_hz, 1e-9)
        for delivery in deliveries:
            frame = frames[delivery.index]
            events.write("deliver", delivery.index, frame.stamp, delivery.arrival, delivery.handoff)
            images = preloaded[delivery.index] if preloaded is not None else sequence.load(frame, sensor)
            chunk = imu[(imu[:, 0] > previous_stamp) & (imu[:, 0] <= frame.stamp)] if len(imu) else imu
            previous_stamp = frame.stamp
            result = adapter.track(frame, images, chunk)
            events.write("done", delivery.index, frame.stamp, None, time.monotonic(), result.state,
                         "1" if result.pose_valid else "0")
            if result.pose_valid and result.xyz is not None and result.quat_wxyz is not None:
                poses.write(format_tum_line(frame.stamp, result.xyz, result.quat_wxyz))
        events.write("end", t=time.monotonic())
        adapter.finish(out / "trajectory.txt")
        status.update(failure=adapter.failure(), info=adapter.info())
    except _Terminated as exc:
        status["error"] = f"terminated by {exc}"
        code = EXIT_TERMINATED
    except Exception as exc:  # the system or the dataset failed: say so, keep the files
        status["error"] = f"{type(exc).__name__}: {exc}"
        status["traceback"] = traceback.format_exc()
        code = EXIT_SYSTEM_ERROR
    finally:
        events.close()
        poses.close()
        write_json_atomic(out / "status.json", status, sort_keys=False, default=str)
    return code


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv == ["--contract"]:
        print(json.dumps({"runner_contract": RUNNER_CONTRACT, "start_gate": True}))
        return 0
    if len(argv) != 1:
        print("usage: slamsqueeze run SPEC.json", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _on_term)
    signal.signal(signal.SIGINT, _on_term)
    spec = RunSpec.read(argv[0])
    return run(spec)


def exit_now(code: int) -> None:
    """End the runner process once its files are closed and status.json is written.

    The interpreter's teardown and the system's C++ destructors come after
    the run and measure nothing, yet the next run waits for them (about
    40 ms with ORB-SLAM3 loaded); C stdio is flushed first, so the system's
    last words reach runner.log.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass
    os._exit(code)


if __name__ == "__main__":
    exit_now(main())
