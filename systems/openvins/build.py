"""Where OpenVINS and its runner are built, and how to tell whether they are.

The library (``libov_msckf_lib``, GPL-3.0) is built from the vendored source
tarball without ROS into ``<cache>/build/openvins-<key>/{src,build,install}``,
``key`` the first 12 hex digits of sha256 of the tarball's SHA-256 and the
cmake flags. The runner (our ``runner/openvins_runner.cpp``) is built against
that install into ``runner-<digest>/`` beside it, the digest taken over the
runner's sources and the contract header, so an edited runner is rebuilt.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

NAME = "openvins"
TARBALL = "open_vins-6948812-src.tar.gz"
TARBALL_SHA256 = "d26923c7aa2142d43afb59d8cf90615e0850962bb73069a3588643007e67e053"
SOURCE_SUBDIR = "open_vins/ov_msckf"  # the CMake project inside the unpacked tarball
FLAGS = ("-DENABLE_ROS=OFF", "-DENABLE_ARUCO_TAGS=OFF", "-DCMAKE_BUILD_TYPE=Release")
APT = ("cmake", "g++", "libeigen3-dev", "libopencv-dev", "libceres-dev", "libboost-dev", "libboost-system-dev",
       "libboost-filesystem-dev", "libboost-thread-dev", "libboost-date-time-dev", "nlohmann-json3-dev")
RUNNER = "slamsqueeze_openvins_runner"
RUNNER_SOURCES = Path(__file__).with_name("runner")
NATIVE = Path(__file__).resolve().parents[2] / "native"  # the contract header (native/slamsqueeze_runner.hpp)


def default_cache() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "slamsqueeze"


def key() -> str:
    return hashlib.sha256(f"{TARBALL_SHA256}\n{' '.join(FLAGS)}".encode()).hexdigest()[:12]


def build_dir(cache_dir: Path | None = None) -> Path:
    return Path(cache_dir or default_cache()) / "build" / f"{NAME}-{key()}"


def library(cache_dir: Path | None = None) -> Path:
    return build_dir(cache_dir) / "install" / "lib" / "libov_msckf_lib.so"


def runner_digest() -> str:
    h = hashlib.sha256()
    files = sorted(RUNNER_SOURCES.glob("*")) + [NATIVE / "slamsqueeze_runner.hpp", NATIVE / "deadline_iterator.hpp"]
    for path in files:
        if path.is_file():
            h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def runner_path(cache_dir: Path | None = None) -> Path:
    return build_dir(cache_dir) / f"runner-{runner_digest()}" / RUNNER


def missing(cache_dir: Path | None = None) -> str | None:
    lib, runner = library(cache_dir), runner_path(cache_dir)
    how = (f"run `slamsqueeze build {NAME}` (builds the vendored rpng/open_vins source {TARBALL} without ROS, "
           f"about 10-20 min on 2 cores; apt packages: {' '.join(APT)})")
    if not lib.is_file():
        return f"OpenVINS is not built (no {lib}): {how}"
    if not os.access(runner, os.X_OK):
        return f"the OpenVINS runner is not built for these sources (no {runner}): {how}; the library is cached"
    return None
