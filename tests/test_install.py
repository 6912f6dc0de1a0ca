"""A real install: the wheel, installed (not editable) into a fresh venv, used from an empty folder.

An editable install finds ``native/``, ``containers/`` and ``suites/`` beside
the package in the checkout; a user's ``pip install`` has no checkout. So
this test builds the wheel, installs it into a new venv whose only view of
this checkout's environment is its third-party packages (a path entry to
their site-packages, whose ``.pth`` files, the editable finder among them,
are not run), and from a folder with nothing beside it:
``slamsqueeze systems`` lists every system with its runtimes, the C++
trivial system builds with ``find_package(SlamsqueezeRunner)`` against the
installed headers, and E1 runs through ``pytest --pyargs`` on that system,
writing its results into the user's folder, not into site-packages.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import capability

REPO = Path(__file__).resolve().parents[1]


def _skip_unless_buildable() -> None:
    try:
        from importlib.metadata import version

        major = int(version("setuptools").split(".")[0])
    except Exception:  # noqa: BLE001 - no setuptools at all
        major = 0
    if major < 77:
        capability.skip("wheel", "building the wheel offline needs setuptools>=77 in this venv (pip install '.[test]')")
    for tool in ("cmake", "make", os.environ.get("CXX", "g++")):
        if shutil.which(tool) is None:
            capability.skip("cxx", f"no {tool} to build the C++ trivial system")
    if not Path("/usr/include/nlohmann/json.hpp").is_file():
        capability.skip("cxx", "nlohmann/json headers missing (apt-get install nlohmann-json3-dev)")


def _run(cmd: list[str], cwd: Path, env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)} exited {proc.returncode}\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}"
    return proc


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> dict[str, Path]:
    _skip_unless_buildable()
    top = tmp_path_factory.mktemp("install")
    dist, venv, project = top / "dist", top / "venv", top / "project"
    project.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(REPO)],
         top, env)
    (wheel,) = dist.glob("pytest_slamsqueeze-*.whl")
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], top, env)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps", "--no-index", str(wheel)],
         top, env)
    purelib = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                  capture_output=True, text=True, check=True).stdout.strip())
    (purelib / "_host_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    env = dict(env, PATH=f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}")
    return {"venv": venv, "python": python, "project": project, "env": env, "purelib": purelib}  # type: ignore[dict-item]


def test_the_installed_package_is_the_wheels_not_the_checkouts(installed) -> None:
    proc = _run([str(installed["python"]), "-c", "import pytest_slamsqueeze.resources as r; "
                 "print(r.PACKAGE); print(r.NATIVE); print(r.CONTAINERS); print(r.SUITES); print(r.checkout())"],
                installed["project"], installed["env"])
    package, native, containers, suites, checkout = proc.stdout.split()
    assert Path(package).is_relative_to(installed["purelib"]), package
    for folder in (native, containers, suites):
        assert Path(folder).is_relative_to(Path(package)) and Path(folder).is_dir(), folder
    assert checkout == "None"
    assert (Path(native) / "slamsqueeze_runner.hpp").is_file()
    assert (Path(containers) / "orbslam3" / "Containerfile").is_file()
    assert (Path(suites) / "e1_cpu.py").is_file() and (Path(suites) / "scenarios" / "e6_recovery.yaml").is_file()


def test_slamsqueeze_systems_lists_every_system_from_an_install(installed) -> None:
    proc = _run(["slamsqueeze", "systems"], installed["project"], installed["env"])
    assert "Traceback" not in proc.stdout + proc.stderr
    for name in ("orbslam3", "okvis2", "openvins"):
        assert f"\n{name}\n" in f"\n{proc.stdout}", proc.stdout
    # the Containerfiles came with the wheel, so the Podman runtime is offered as in a checkout
    assert proc.stdout.count("runtimes: local, podman") == 3, proc.stdout


def test_a_cpp_system_builds_on_the_installed_contract_and_runs_e1(installed) -> None:
    project, env = installed["project"], installed["env"]
    cmake_dir = _run(["slamsqueeze", "native", "--cmake-dir"], project, env).stdout.strip()
    examples = Path(_run(["slamsqueeze", "native", "--examples-dir"], project, env).stdout.strip())
    assert Path(cmake_dir).is_relative_to(installed["purelib"])
    source = project / "trivial"
    shutil.copytree(examples, source)  # a user's own project, outside the installation
    _run(["cmake", "-S", str(source), "-B", str(source / "build"), f"-DSlamsqueezeRunner_DIR={cmake_dir}"],
         project, env)
    _run(["make", "-C", str(source / "build")], project, env)
    binary = source / "build" / "trivial_system"
    assert binary.is_file()
    (project / "my_system.py").write_text(textwrap.dedent(f'''
        from pytest_slamsqueeze.run.adapter import NativeAdapter

        class Trivial(NativeAdapter):
            name = "my-trivial"
            sensors = ("stereo", "stereo-inertial")

            @classmethod
            def missing(cls, cache_dir=None):
                return None

            @classmethod
            def runner(cls, cache_dir):
                return [{str(binary)!r}]
    '''))
    junit = project / "e1.xml"
    proc = subprocess.run(
        [str(installed["python"]), "-m", "pytest", "--pyargs", "pytest_slamsqueeze.suites.e1_cpu", "--squeeze-systems", "my_system:Trivial",
         "--squeeze-frames", "20", "-k", "(deadline and not no-deadline) or cpu1", "-p", "no:cacheprovider",
         f"--junitxml={junit}", "-q"],
        cwd=project, env=dict(env, PYTHONPATH=str(project)), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]
    cases = [c for c in ET.parse(junit).getroot().iter("testcase") if c.get("name", "").startswith("test_e1")]
    names = sorted(c.get("name") for c in cases)
    assert len(names) == 2 and all("my-trivial" in n for n in names), names
    assert not [c for c in cases if c.find("failure") is not None or c.find("error") is not None or
                c.find("skipped") is not None], ET.tostring(ET.parse(junit).getroot())[:3000]
    results = list((project / ".slamsqueeze").glob("*/results.json"))
    assert len(results) == 1, list(project.rglob("*.json"))[:20]
    cells = [json.loads(p.read_text()) for p in (results[0].parent / "cells").glob("*.json")]
    assert len(cells) == 2 and all(len(c["run_results"]) == 3 for c in cells), [c.get("key") for c in cells]
    assert not list(installed["purelib"].rglob(".slamsqueeze")), "results were written into the installation"
