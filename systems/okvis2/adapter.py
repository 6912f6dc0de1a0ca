"""OKVIS2 (stereo-inertial), a C++ system: built from its pinned sources, run by its own C++ runner.

The pytest-process half lives here: whether it is built (``missing``), its
YAML configuration from the dataset's calibration (``prepare``), and the
runner's argv. Everything inside the caps is ``runner/okvis2_runner.cpp`` on
``native/slamsqueeze_runner.hpp``: OKVIS2's ThreadedSlam fed one delivered
frame at a time, with failure classified from OKVIS2's own tracking quality
(Lost to the end, or never initialised). ``slamsqueeze build okvis2`` builds
the library (once, from the pinned tarball or the pinned upstream commits, or a local checkout with
``--source DIR``; against Debian's ceres 2.1, ``-DUSE_SYSTEM_CERES=ON``, since the
vendored ceres is most of a 30-minute build) and the runner (a minute,
again whenever its sources change) into the squeeze cache.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pytest_slamsqueeze.core.files import content_file
from pytest_slamsqueeze.datasets.base import FrameRef, Sequence
from pytest_slamsqueeze.run import build
from pytest_slamsqueeze.run.adapter import NativeAdapter

from . import settings as settings_mod

HERE = Path(__file__).resolve().parent
FLAGS = ("-DCMAKE_BUILD_TYPE=Release", "-DBUILD_ROS2=OFF", "-DHAVE_LIBREALSENSE=OFF", "-DUSE_NN=OFF",
         "-DBUILD_TESTS=OFF", "-DDO_TIMING=OFF", "-DUSE_CUDA=OFF", "-DUSE_SYSTEM_CERES=ON")
APT = ("cmake", "g++", "make", "libgoogle-glog-dev", "libgflags-dev", "libopenblas-dev", "liblapack-dev",
       "libeigen3-dev", "libsuitesparse-dev", "libboost-dev", "libboost-filesystem-dev", "libopencv-dev",
       "libceres-dev", "nlohmann-json3-dev")
#: the upstream repository and the submodule commits that 464180a pins (the tarball is these, less the
#: files ../shared/vendor/README.md lists as left out)
GIT = build.GitSource(
    url="https://github.com/smartroboticslab/okvis2",
    commit="464180aa3cd868047842def80b7bce5b68f10457",
    submodules=(
        build.Submodule("external/ceres-solver", "https://github.com/ceres-solver/ceres-solver",
                        "85331393dc0dff09f6fb9903ab0c4bfa3e134b01"),
        build.Submodule("external/brisk", "https://github.com/smartroboticslab/brisk",
                        "1b96cd393c38fc9dd78ba472db3ade00877139e6"),
        build.Submodule("external/DBoW2", "https://github.com/dorian3d/DBoW2",
                        "3924753db6145f12618e7de09b7e6b258db93c6e"),
        build.Submodule("external/opengv", "https://github.com/laurentkneip/opengv",
                        "91f4b19c73450833a40e463ad3648aae80b3a7f3"),
        build.Submodule("external/googletest", "https://github.com/google/googletest",
                        "58d77fa8070e8cec2dc1ed015d66b454c8d78850"),
    ),
)
LIBRARY = build.CmakeProject(
    name="okvis2",
    tarball="okvis2-464180a-with-submodules.tar.gz",
    sha256="08c2ecc3006d73c93402b246513ec490b7348877fdfeef6be5d8c8fd5c23ea28",
    source="okvis2",
    flags=FLAGS,
    apt=APT,
    # okvis_frontend's post-build step copies the CNN weights even with USE_NN=OFF, which never reads them
    placeholders=("resources/fast-scnn.pt",),
    minutes="15 minutes on 2 cores",
    git=GIT,
)
RUNNER = build.RunnerProject(name="okvis2_runner", source=HERE / "runner", library=LIBRARY)


class Okvis2(NativeAdapter):
    name = "okvis2"
    sensors = ("stereo-inertial",)
    paper_sensors = ("stereo-inertial",)

    # the build recipe: missing/runner/build/apt_packages come from NativeAdapter, which also builds
    # and runs a local checkout (source, $SLAMSQUEEZE_OKVIS2_SOURCE, okvis2@DIR)
    library = LIBRARY
    runner_project = RUNNER

    # -- pytest process ----------------------------------------------------
    def prepare(self, sequence: Sequence, frames: list[FrameRef], sensor: str, cache_dir: Path) -> dict[str, Any]:
        calib = sequence.calibration()
        text = settings_mod.settings_text(calib, sequence.kind)
        path = content_file(cache_dir / "okvis2" / "settings", f"{sequence.kind}-{sensor}", text, ".yaml")
        assert calib.imu is not None  # settings_text refused a calibration without one
        resources = type(self).projects()[0].source_dir(cache_dir) / "resources"
        if not (resources / "small_voc.yml.gz").is_file():  # OKVIS2 throws a bare exception at start without it
            raise FileNotFoundError(f"OKVIS2's BRISK vocabulary {resources / 'small_voc.yml.gz'} is missing: "
                                    f"run `slamsqueeze build okvis2 --cache {cache_dir}`"
                                    + (f" --source {self.source_tree()}" if self.source_tree() else ""))
        return {
            "settings": str(path),
            # the BRISK vocabulary for loop closure ships with the sources
            "dbow_dir": str(resources),
            "T_BS_imu": calib.imu.T_BS,
        }
