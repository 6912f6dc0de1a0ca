"""Plugged-in systems that fail: ORB-SLAM3 that segfaults or allocates at a chosen frame, and a
tiny system made for faults (``FaultSystem``) that needs no SLAM build.

Users plug in systems that crash; the orchestrator must keep everything the
runner streamed before the crash and record why the run failed. This adapter
is real ORB-SLAM3 until frame ``crash_at`` (from the options), where it kills
its own process with SIGSEGV, as a buggy native extension would.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from pytest_slamsqueeze.core.trajectory import format_tum_line, read_tum, write_tum
from pytest_slamsqueeze.run.adapter import SystemAdapter, TrackOutput

try:
    from pytest_slamsqueeze.systems.orbslam3.adapter import OrbSlam3
except ImportError:  # without pyorbslam3 the fault system below still works
    OrbSlam3 = SystemAdapter


class CrashingOrbSlam3(OrbSlam3):
    name = "crashing-orbslam3"

    def track(self, frame, images, imu):
        if frame.index >= int(self._options.get("crash_at", 20)):
            os.kill(os.getpid(), signal.SIGSEGV)
        return super().track(frame, images, imu)


class HungryOrbSlam3(OrbSlam3):
    """Real ORB-SLAM3 that, at frame ``allocate_at``, allocates and touches ``allocate_mb`` MB at once."""

    name = "hungry-orbslam3"

    def track(self, frame, images, imu):
        if frame.index == int(self._options.get("allocate_at", 30)):
            self._ballast = bytearray(int(self._options.get("allocate_mb", 500)) * 2**20)
            for i in range(0, len(self._ballast), 4096):  # touch every page: resident, not just reserved
                self._ballast[i] = 1
        return super().track(frame, images, imu)


class BlindOrbSlam3(OrbSlam3):
    """Real ORB-SLAM3 behind a covered lens (uniform grey frames): it never initialises, so no map has a
    keyframe, and ORB-SLAM3's trajectory save reads garbage (it segfaults or deadlocks)."""

    name = "blind-orbslam3"

    def track(self, frame, images, imu):
        return super().track(frame, {k: np.full_like(v, 128) for k, v in images.items()}, imu)


# --------------------------------------------------------------------------- a system made for faults


class FaultSystem(SystemAdapter):
    """A tiny system that needs no SLAM build: it reports the ground truth as its poses and fails on request.

    Options (from ``prepare``, which reads ``$FAULT_SYSTEM`` as JSON, or set in the spec):
    ``fault`` one of segfault, abort, sigkill, oom, hang, exception, exit, lost, no-save, hang-at-start,
    spawn-and-hang (a child process that hangs too); ``at`` the frame it happens at; ``work_ms``
    CPU work per frame; ``start_work_ms`` CPU work in ``start``; ``allocate_mb`` for oom.
    ``native/examples/fault_system.cpp`` is its C++ twin (the faults tests/test_fault_table.py injects).
    """

    name = "faults"
    sensors = ("mono", "stereo", "rgbd", "mono-inertial", "stereo-inertial", "rgbd-inertial")

    def prepare(self, sequence, frames, sensor, cache_dir):
        options = json.loads(os.environ.get("FAULT_SYSTEM") or "{}")
        try:
            gt = sequence.groundtruth()
        except Exception:  # a sequence without ground truth: the poses stay at the origin
            gt = None
        if gt is not None and len(gt):
            path = Path(cache_dir) / f"faults-gt-{abs(hash(str(sequence.root)))}.txt"
            path.parent.mkdir(parents=True, exist_ok=True)
            write_tum(path, gt)
            options["groundtruth"] = str(path)
        return options

    def start(self, options, sensor, calibration):
        self._options = options
        self._fault = options.get("fault")
        self._at = int(options.get("at", 10))
        self._poses = []
        self._gt = read_tum(options["groundtruth"]) if options.get("groundtruth") else None
        if self._fault == "hang-at-start":
            time.sleep(3600)
        _spin(float(options.get("start_work_ms", 0)))  # a start-up that loads something (a vocabulary)

    def track(self, frame, images, imu):
        if self._fault and frame.index >= self._at:
            self._inject(self._fault)
        _spin(float(self._options.get("work_ms", 2)))
        if self._gt is not None and len(self._gt):
            j = int(np.argmin(np.abs(self._gt.stamps - frame.stamp)))
            xyz, q = tuple(self._gt.xyz[j]), tuple(self._gt.quat_wxyz[j])
        else:
            xyz, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
        self._poses.append((frame.stamp, xyz, q))
        return TrackOutput(True, "OK", xyz, q)

    def _inject(self, fault):
        if fault == "segfault":
            os.kill(os.getpid(), signal.SIGSEGV)
        elif fault == "abort":
            os.abort()
        elif fault == "sigkill":
            os.kill(os.getpid(), signal.SIGKILL)
        elif fault == "oom":
            ballast = bytearray(int(self._options.get("allocate_mb", 300)) * 2**20)
            for i in range(0, len(ballast), 4096):
                ballast[i] = 1
            self._ballast = ballast
        elif fault == "hang":
            time.sleep(3600)
        elif fault == "spawn-and-hang":
            subprocess.Popen([sys.executable, "-c", "import time; time.sleep(3600)"])
            time.sleep(3600)
        elif fault == "exception":
            raise RuntimeError(f"injected fault at frame {self._at}")
        elif fault == "exit":
            os._exit(7)

    def failure(self):
        return "lost: injected tracking failure" if self._fault == "lost" else None

    def finish(self, trajectory_path):
        if self._fault == "no-save":
            return
        with open(trajectory_path, "w") as fh:
            for stamp, xyz, q in self._poses:
                fh.write(format_tum_line(stamp, xyz, q))


def _spin(ms: float) -> None:
    """Use ``ms`` of this thread's CPU time (a cap stretches the wall time it takes)."""
    end = time.thread_time() + ms / 1000
    while time.thread_time() < end:
        pass
