"""What `slamsqueeze build openvins` builds: the pinned OpenVINS source without ROS, then our runner.

The library (``libov_msckf_lib``: ov_core, ov_init and ov_msckf in one, GPL-3.0)
goes into ``<cache>/build/openvins-<key>/{src,build,install}``; the runner
(``runner/openvins_runner.cpp``) into ``runner-<key of its sources>/`` beside it
(see ``pytest_slamsqueeze.run.build``).
"""

from __future__ import annotations

from pathlib import Path

from pytest_slamsqueeze.run.build import RUNNER_APT, CmakeProject, RunnerProject

LIBRARY = CmakeProject(
    name="openvins",
    tarball="open_vins-6948812-src.tar.gz",
    sha256="d26923c7aa2142d43afb59d8cf90615e0850962bb73069a3588643007e67e053",
    source="open_vins/ov_msckf",
    flags=("-DENABLE_ROS=OFF", "-DENABLE_ARUCO_TAGS=OFF", "-DCMAKE_BUILD_TYPE=Release"),
    apt=("cmake", "g++", "libeigen3-dev", "libopencv-dev", "libceres-dev", "libboost-dev", "libboost-system-dev",
         "libboost-filesystem-dev", "libboost-thread-dev", "libboost-date-time-dev"),
    minutes="10 min on 2 idle cores",
)
RUNNER = RunnerProject(
    name="slamsqueeze_openvins_runner",
    source=Path(__file__).resolve().with_name("runner"),
    library=LIBRARY,
)


def apt_packages() -> tuple[str, ...]:
    return tuple(dict.fromkeys(LIBRARY.apt + RUNNER_APT))
