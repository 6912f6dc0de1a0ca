"""A plugged-in system that crashes: ORB-SLAM3 that segfaults at a chosen frame.

Users plug in systems that crash; the orchestrator must keep everything the
runner streamed before the crash and record why the run failed. This adapter
is real ORB-SLAM3 until frame ``crash_at`` (from the options), where it kills
its own process with SIGSEGV, as a buggy native extension would.
"""

from __future__ import annotations

import os
import signal

from pytest_slamsqueeze.systems.orbslam3.adapter import OrbSlam3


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
