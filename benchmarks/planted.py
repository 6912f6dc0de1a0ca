"""A planted regression for measuring the gate's power: ORB-SLAM3 that burns CPU before every frame.

``burn_ms`` (an option; 0 by default) of busy CPU time in the tracking
thread before each frame, so a variant with ``option.burn_ms=30`` is a
branch that made tracking 30 ms a frame slower, and one with
``option.burn_ms=0`` is main. Run it through the interleaved A/B mode:

    PYTHONPATH=benchmarks pytest suites/e1_cpu.py --squeeze-systems planted:PlantedOrbSlam3 \\
        --squeeze-variant main:option.burn_ms=0 --squeeze-variant branch:option.burn_ms=30

CPU time (``time.thread_time``), not wall time: under a CPU cap the burn is
throttled like the system's own work, as a slower algorithm would be.
"""

from __future__ import annotations

import time
from typing import Any

from pytest_slamsqueeze.systems.orbslam3.adapter import OrbSlam3


class PlantedOrbSlam3(OrbSlam3):
    name = "orbslam3"  # the same rows and ids as ORB-SLAM3's, so the cells line up with main's

    def start(self, options: dict[str, Any], sensor: str, calibration: Any) -> None:
        self._burn_s = float(options.get("burn_ms", 0.0)) / 1000.0
        super().start(options, sensor, calibration)

    def track(self, frame: Any, images: Any, imu: Any) -> Any:
        if self._burn_s > 0:
            until = time.thread_time() + self._burn_s
            while time.thread_time() < until:
                pass
        return super().track(frame, images, imu)
