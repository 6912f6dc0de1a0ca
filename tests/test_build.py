"""The C++ build cache (run/build.py) on a tiny CMake library and runner, and `slamsqueeze build`/`systems`.

The real OKVIS2 build takes a quarter of an hour and is never run by a test;
a two-file CMake project goes through the same steps: tarball found and
checked, unpacked once, configured, built, installed, stamped, cached by key,
and a runner built against it that is rebuilt only when its own sources change.
"""

from __future__ import annotations

import hashlib
import io
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

from pytest_slamsqueeze.cli import main as cli
from pytest_slamsqueeze.run import build

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("g++") is None,
                                reason="cmake and g++ are needed to build C++ systems")

LIB_CMAKE = """cmake_minimum_required(VERSION 3.16)
project(tiny CXX)
add_library(tiny STATIC tiny.cpp)
install(TARGETS tiny ARCHIVE DESTINATION lib)
install(FILES tiny.hpp DESTINATION include)
"""
RUNNER_CMAKE = """cmake_minimum_required(VERSION 3.16)
project(tiny_runner CXX)
find_library(TINY tiny PATHS ${CMAKE_PREFIX_PATH}/lib REQUIRED NO_DEFAULT_PATH)
add_executable(tiny_runner main.cpp)
target_include_directories(tiny_runner PRIVATE ${CMAKE_PREFIX_PATH}/include)
target_link_libraries(tiny_runner PRIVATE ${TINY})
"""


def _tarball(path: Path) -> str:
    files = {"tiny/CMakeLists.txt": LIB_CMAKE, "tiny/tiny.cpp": "int tiny() { return 42; }\n",
             "tiny/tiny.hpp": "int tiny();\n"}
    with tarfile.open(path, "w:gz") as tar:
        for name, text in files.items():
            data = text.encode()
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    monkeypatch.delenv("SLAMSQUEEZE_VENDOR", raising=False)
    tarball = tmp_path / "tiny-1.tar.gz"
    sha = _tarball(tarball)
    project = build.CmakeProject(name="tiny", tarball=tarball.name, sha256=sha, source="tiny",
                                 flags=("-DCMAKE_BUILD_TYPE=Release",), placeholders=("resources/empty.bin",))
    runner_src = tmp_path / "runner"
    runner_src.mkdir()
    (runner_src / "CMakeLists.txt").write_text(RUNNER_CMAKE)
    (runner_src / "main.cpp").write_text('#include "tiny.hpp"\nint main() { return tiny() == 42 ? 0 : 1; }\n')
    runner = build.RunnerProject(name="tiny_runner", source=runner_src, library=project)
    return project, runner, tarball, tmp_path / "cache"


def test_key_is_the_tarball_hash_and_flags_as_documented():
    flags = ("-DA=1", "-DB=OFF")
    want = hashlib.sha256(b"abc\n-DA=1 -DB=OFF").hexdigest()[:12]
    assert build.key_of("abc", flags) == want
    p = build.CmakeProject("x", "x.tar.gz", "abc", "x", flags)
    assert p.folder(Path("/c")) == Path(f"/c/build/x-{want}")
    assert build.key_of("abc", ("-DA=1",)) != want and build.key_of("abd", flags) != want


def test_a_library_and_its_runner_build_once_into_the_cache(tiny, monkeypatch):
    project, runner, tarball, cache = tiny
    assert "was not found" in project.missing(cache) and project.env_var in project.missing(cache)
    with pytest.raises(build.BuildError, match="not found"):
        build.build_library(project, cache, log=lambda s: None)
    monkeypatch.setenv(project.env_var, str(tarball))
    assert "slamsqueeze build tiny" in project.missing(cache)
    assert "slamsqueeze build tiny" in runner.missing(cache)
    install = build.build_library(project, cache, log=lambda s: None)
    assert install == cache / "build" / f"tiny-{project.key}" / "install"
    assert (install / "lib" / "libtiny.a").is_file() and project.built(cache) and project.missing(cache) is None
    assert (project.source_dir(cache) / "resources" / "empty.bin").is_file()
    assert "runner is not built" in runner.missing(cache)
    binary = build.build_runner(runner, cache, log=lambda s: None)
    assert binary == runner.binary(cache) and runner.missing(cache) is None
    assert subprocess.run([str(binary)]).returncode == 0
    # again: nothing is rebuilt (make has nothing to do, the runner is cached by its sources)
    lines: list[str] = []
    before = (install / "lib" / "libtiny.a").stat().st_mtime_ns
    build.build_library(project, cache, log=lines.append)
    assert (install / "lib" / "libtiny.a").stat().st_mtime_ns == before
    assert not any("Building CXX" in line for line in lines)
    assert build.build_runner(runner, cache, log=lines.append) == binary
    # editing the runner gives it a new key and a new build; the library stays
    old_key = runner.key
    (runner.source / "main.cpp").write_text('#include "tiny.hpp"\nint main() { return tiny() == 42 ? 3 : 1; }\n')
    assert runner.key != old_key and "runner is not built" in runner.missing(cache)
    assert subprocess.run([str(build.build_runner(runner, cache, log=lambda s: None))]).returncode == 3


def test_a_tarball_with_another_hash_is_refused(tiny, monkeypatch):
    project, _, tarball, cache = tiny
    wrong = build.CmakeProject(**{**project.__dict__, "sha256": "0" * 64})
    monkeypatch.setenv(wrong.env_var, str(tarball))
    with pytest.raises(build.BuildError, match="is not the pinned"):
        build.build_library(wrong, cache, log=lambda s: None)


def test_the_build_and_systems_commands(capsys, tmp_path):
    assert cli(["build", "orbslam3"]) == 2
    assert "not a C++ system" in capsys.readouterr().err
    assert cli(["build", "no-such-system"]) == 2
    assert cli(["build", "okvis2", "--apt-packages"]) == 0
    assert "libceres-dev" in capsys.readouterr().out.split()
    assert cli(["systems", "--cache", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "orbslam3\n" in out and "okvis2\n" in out and "(C++)" in out
    okvis = out.split("okvis2\n", 1)[1].split("\n\n", 1)[0]
    assert "sensors: stereo-inertial" in okvis
    assert "cannot run here: okvis2 is not built in " + str(tmp_path / "build") in okvis
    assert "slamsqueeze build okvis2" in okvis or "SLAMSQUEEZE_OKVIS2_TARBALL" in okvis
