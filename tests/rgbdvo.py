"""A first adapter as a new user writes it from the README's "Adding a system": real Python, no harness stub.

It reports a pose per frame (1 cm along x per frame, wobbling in y and z); its ``finish()``
forgets to save the trajectory, the mistake a first adapter makes. Tests load
it as ``rgbdvo:RgbdVo`` with this folder on PYTHONPATH.
"""

import math

from pytest_slamsqueeze.run.adapter import SystemAdapter, TrackOutput


class RgbdVo(SystemAdapter):
    name = "rgbdvo"
    sensors = ("stereo",)

    def start(self, options, sensor, calibration):
        self.n = 0

    def track(self, frame, images, imu):
        self.n += 1
        return TrackOutput(True, "OK", (0.01 * self.n, 0.02 * math.sin(self.n), 0.01 * math.cos(self.n)),
                           (1.0, 0.0, 0.0, 0.0))

    def finish(self, trajectory_path):
        pass  # forgot to save


class Nameless(RgbdVo):
    name = ""


class SavingVo(RgbdVo):
    """The same, with the trajectory saved: its runs succeed."""

    name = "savingvo"

    def start(self, options, sensor, calibration):
        super().start(options, sensor, calibration)
        self.lines = []

    def track(self, frame, images, imu):
        out = super().track(frame, images, imu)
        self.lines.append(f"{frame.stamp:.9f} {out.xyz[0]:.6f} {out.xyz[1]:.6f} {out.xyz[2]:.6f} 0 0 0 1\n")
        return out

    def finish(self, trajectory_path):
        trajectory_path.write_text("".join(self.lines))
