"""What `slamsqueeze build openvins` builds: the pinned OpenVINS source without ROS, then our runner.

The pinned source is the vendored tarball when one is found, else rpng/open_vins at the commit it was
made from, fetched with git; ``--source DIR`` builds a local checkout instead (DIR: the repository's top,
CMake runs on ``DIR/ov_msckf``).

The library (``libov_msckf_lib``: ov_core, ov_init and ov_msckf in one, GPL-3.0)
goes into ``<cache>/build/openvins-<key>/{src,build,install}``; the runner
(``runner/openvins_runner.cpp``) into ``runner-<key of its sources>/`` beside it
(see ``pytest_slamsqueeze.run.build``).
"""

from __future__ import annotations

from pathlib import Path

from pytest_slamsqueeze.run.build import RUNNER_APT, CmakeProject, GitSource, RunnerProject

#: the upstream commit the tarball was made from (it leaves out ov_data/ and docs/; no submodules)
GIT = GitSource(url="https://github.com/rpng/open_vins", commit="69488123ed9362dd44b6f28e7f4680abbff1442b")

LIBRARY = CmakeProject(
    name="openvins",
    tarball="open_vins-6948812-src.tar.gz",
    sha256="d26923c7aa2142d43afb59d8cf90615e0850962bb73069a3588643007e67e053",
    source="open_vins/ov_msckf",
    flags=("-DENABLE_ROS=OFF", "-DENABLE_ARUCO_TAGS=OFF", "-DCMAKE_BUILD_TYPE=Release"),
    apt=("cmake", "g++", "libeigen3-dev", "libopencv-dev", "libceres-dev", "libboost-dev", "libboost-system-dev",
         "libboost-filesystem-dev", "libboost-thread-dev", "libboost-date-time-dev"),
    minutes="10 min on 2 idle cores",
    git=GIT,
)
RUNNER = RunnerProject(
    name="slamsqueeze_openvins_runner",
    source=Path(__file__).resolve().with_name("runner"),
    library=LIBRARY,
)


def apt_packages() -> tuple[str, ...]:
    return tuple(dict.fromkeys(LIBRARY.apt + RUNNER_APT))
