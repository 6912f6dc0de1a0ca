"""OpenVINS (rpng/open_vins, an MSCKF filter) through its C++ runner.

The runner (``runner/openvins_runner.cpp``, on ``native/slamsqueeze_runner.hpp``)
feeds ``ov_msckf::VioManager`` and links ``libov_msckf_lib``, which
``slamsqueeze build openvins`` builds from the vendored source without ROS.
This class is the pytest-process half: it says whether the runner is built
and writes the settings from the sequence's calibration (``settings.py``).

OpenVINS initialises statically (at rest, then a jerk) or dynamically
(moving from the start), never both; the choice is made per sequence from
whether it starts at rest (:func:`settings.starts_at_rest`), or forced with
``SLAMSQUEEZE_OPENVINS_INIT=static|dynamic``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.datasets.base import DatasetError, FrameRef, Sequence
from pytest_slamsqueeze.run.adapter import NativeAdapter

from . import build as build_mod
from . import settings as settings_mod

INIT_ENV = "SLAMSQUEEZE_OPENVINS_INIT"


class OpenVins(NativeAdapter):
    name = "openvins"
    sensors = settings_mod.SENSORS
    paper_sensors = ("stereo-inertial",)

    # the build recipe: missing/runner/build/apt_packages come from NativeAdapter, which also builds
    # and runs a local checkout (source, $SLAMSQUEEZE_OPENVINS_SOURCE, openvins@DIR)
    library = build_mod.LIBRARY
    runner_project = build_mod.RUNNER

    def prepare(self, sequence: Sequence, frames: list[FrameRef], sensor: str, cache_dir: Path) -> dict[str, Any]:
        calib = sequence.calibration()
        mode = os.environ.get(INIT_ENV, "auto")
        at_rest: bool | None = None
        if mode == "auto":
            try:
                groundtruth = sequence.groundtruth()
            except (DatasetError, OSError):
                groundtruth = None
            at_rest = settings_mod.starts_at_rest(frames[0].stamp, sequence.imu(), groundtruth)
        dynamic = settings_mod.dynamic_initialisation(mode, at_rest)
        config = settings_mod.write_settings(cache_dir / "openvins" / "settings", calib, sensor, dynamic,
                                             prefix=f"{sequence.kind}-{sensor}-")
        why = (f"{INIT_ENV}={mode}" if mode != "auto"
               else "the sequence starts at rest" if at_rest else "the sequence moves from its first frame")
        assert calib.imu is not None  # write_settings refused a calibration without one
        return {
            "config": str(config),
            # the folders the runner reads (a container runtime mounts the paths named here):
            # the two kalibr files beside the config, and libov_msckf_lib, which the runner links
            "settings_dir": str(config.parent),
            "library_dir": str(type(self).projects()[0].install_dir(cache_dir)),
            "T_BI": calib.imu.T_BS,
            "initialisation": f"{'dynamic' if dynamic else 'static'} ({why})",
        }
