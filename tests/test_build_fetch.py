"""Pinned git sources and local checkouts in the C++ build cache (run/build.py), against a git server on 127.0.0.1.

The served repositories are made here: a two-file CMake library whose
``external/subdep`` is a submodule (another tiny repository), so every build
takes seconds. Never the internet: ``SLAMSQUEEZE_GIT_MIRROR`` points every
pinned URL at the local ``git daemon``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tarfile
import textwrap
import time
from pathlib import Path

import capability
import pytest

from pytest_slamsqueeze.cli import main as cli
from pytest_slamsqueeze.run import build
from pytest_slamsqueeze.run.adapter import load_adapter

pytestmark = [
    pytest.mark.skipif(shutil.which("git") is None, reason=capability.reason("git", "git is needed to fetch pinned sources")),
    pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("g++") is None,
                       reason=capability.reason("cxx", "cmake and g++ are needed to build C++ systems")),
]

SUB_CMAKE = """cmake_minimum_required(VERSION 3.16)
project(subdep CXX)
add_library(subdep STATIC subdep.cpp)
"""
TOP_CMAKE = """cmake_minimum_required(VERSION 3.16)
project(tiny CXX)
add_subdirectory(external/subdep)
add_library(tiny STATIC tiny.cpp)
target_include_directories(tiny PRIVATE external/subdep)
install(TARGETS tiny subdep ARCHIVE DESTINATION lib)
install(FILES tiny.hpp DESTINATION include)
"""
TINY_CPP = '#include "subdep.hpp"\nint tiny() { return subdep() + 2; }\n'
RUNNER_CMAKE = """cmake_minimum_required(VERSION 3.16)
project(tiny_runner CXX)
find_library(TINY tiny PATHS ${SLAMSQUEEZE_LIBRARY_PREFIX}/lib REQUIRED NO_DEFAULT_PATH)
find_library(SUBDEP subdep PATHS ${SLAMSQUEEZE_LIBRARY_PREFIX}/lib REQUIRED NO_DEFAULT_PATH)
add_executable(tiny_runner main.cpp)
target_include_directories(tiny_runner PRIVATE ${SLAMSQUEEZE_LIBRARY_PREFIX}/include)
target_link_libraries(tiny_runner PRIVATE ${TINY} ${SUBDEP})
"""
UPSTREAM = "https://example.invalid/someone/tinyproj"  # never reached: the mirror serves it
SUB_UPSTREAM = "https://example.invalid/other/subdep.git"
QUIET = lambda line: None  # noqa: E731


def git(cwd: Path, *args: str) -> str:
    out = subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "init.defaultBranch=main",
                          "-c", "protocol.file.allow=always", *args], cwd=cwd, check=True, capture_output=True,
                         text=True)
    return out.stdout.strip()


def commit_files(repo: Path, files: dict[str, str], message: str) -> str:
    for rel, text in files.items():
        (repo / rel).parent.mkdir(parents=True, exist_ok=True)
        (repo / rel).write_text(text)
    git(repo, "add", "--", *files, *(f for f in (".gitmodules", "resources") if (repo / f).exists()))
    git(repo, "commit", "-q", "-m", message)
    return git(repo, "rev-parse", "HEAD")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Served:
    """What the server holds: the top repository's two commits, the submodule's two, and the mirror URL."""

    def __init__(self, root: Path):
        self.root = root
        work = root / "work"
        sub = work / "subdep"
        sub.mkdir(parents=True)
        git(sub, "init", "-q")
        self.sub_old = commit_files(sub, {"CMakeLists.txt": SUB_CMAKE, "subdep.hpp": "int subdep();\n",
                                          "subdep.cpp": "int subdep() { return 39; }\n"}, "sub 1")
        self.sub = commit_files(sub, {"subdep.cpp": "int subdep() { return 40; }\n"}, "sub 2")
        top = work / "tinyproj"
        top.mkdir()
        git(top, "init", "-q")
        (top / ".gitmodules").write_text(f'[submodule "external/subdep"]\n\tpath = external/subdep\n'
                                         f"\turl = {SUB_UPSTREAM}\n")
        (top / "resources").mkdir()
        (top / "resources" / "keep.txt").write_text("the placeholder goes beside me\n")
        git(top, "update-index", "--add", "--cacheinfo", f"160000,{self.sub},external/subdep")
        self.first = commit_files(top, {"CMakeLists.txt": TOP_CMAKE, "tiny.hpp": "int tiny();\n",
                                        "tiny.cpp": TINY_CPP.replace("+ 2", "+ 1")}, "top 1")
        self.commit = commit_files(top, {"tiny.cpp": TINY_CPP}, "top 2")
        self.served = root / "served"
        self.served.mkdir()
        for repo in (sub, top):
            git(root, "clone", "-q", "--bare", str(repo), str(self.served / f"{repo.name}.git"))
        self.port = 0
        self.mirror = ""

    def source(self, commit: str | None = None, sub_commit: str | None = None) -> build.GitSource:
        return build.GitSource(UPSTREAM, commit or self.commit,
                               (build.Submodule("external/subdep", SUB_UPSTREAM, sub_commit or self.sub),))


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    served = Served(tmp_path_factory.mktemp("git"))
    proc = None
    for _ in range(5):  # the port is free when picked; another process could take it before the daemon binds
        served.port = free_port()
        proc = subprocess.Popen(["git", "daemon", "--export-all", "--reuseaddr", "--listen=127.0.0.1",
                                 f"--port={served.port}", f"--base-path={served.served}", str(served.served)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and proc.poll() is None:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", served.port)) == 0:
                    break
            time.sleep(0.05)
        else:
            proc.kill()
            proc.wait()
            continue
        break
    else:
        capability.skip("git", "git daemon did not start on 127.0.0.1")
    served.mirror = f"git://127.0.0.1:{served.port}/"
    try:
        yield served
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def env(server, monkeypatch, tmp_path):
    monkeypatch.delenv("SLAMSQUEEZE_VENDOR", raising=False)
    monkeypatch.setenv(build.MIRROR_ENV, server.mirror)
    for name in ("TINY_TARBALL", "TINY_GIT", "TINY_SOURCE"):
        monkeypatch.delenv(f"SLAMSQUEEZE_{name}", raising=False)
    return tmp_path


def project(server: Served, **kw) -> build.CmakeProject:
    fields = dict(name="tiny", tarball="", sha256="", source="tinyproj", flags=("-DCMAKE_BUILD_TYPE=Release",),
                  placeholders=("resources/empty.bin",), git=server.source())
    fields.update(kw)
    return build.CmakeProject(**fields)


def adapter_module(folder: Path, server: Served, runner_src: Path, **kw) -> None:
    """``tinymod:Tiny``, a user's NativeAdapter that declares only its build recipe."""
    extra = "".join(f", {k}={v!r}" for k, v in kw.items())
    (folder / "tinymod.py").write_text(textwrap.dedent(f"""
        from pathlib import Path
        from pytest_slamsqueeze.run import build
        from pytest_slamsqueeze.run.adapter import NativeAdapter

        GIT = build.GitSource({UPSTREAM!r}, {server.commit!r},
                              (build.Submodule("external/subdep", {SUB_UPSTREAM!r}, {server.sub!r}),))
        LIBRARY = build.CmakeProject("tiny", "", "", "tinyproj", ("-DCMAKE_BUILD_TYPE=Release",),
                                     placeholders=("resources/empty.bin",), git=GIT{extra})

        class Tiny(NativeAdapter):
            name = "tiny"
            sensors = ("stereo",)
            library = LIBRARY
            runner_project = build.RunnerProject("tiny_runner", Path({str(runner_src)!r}), LIBRARY)
        """))


@pytest.fixture
def runner_src(tmp_path):
    src = tmp_path / "runner"
    src.mkdir()
    (src / "CMakeLists.txt").write_text(RUNNER_CMAKE)
    (src / "main.cpp").write_text('#include "tiny.hpp"\nint main() { return tiny(); }\n')
    return src


@pytest.fixture
def tinymod(env, server, runner_src, monkeypatch):
    adapter_module(env, server, runner_src)
    monkeypatch.syspath_prepend(str(env))
    sys.modules.pop("tinymod", None)
    yield load_adapter("tinymod:Tiny")
    sys.modules.pop("tinymod", None)


# -- fetching ------------------------------------------------------------------------------


def test_a_users_system_is_fetched_at_its_pinned_commits_built_and_found(tinymod, env, server, capsys):
    cache = env / "cache"
    lib = tinymod.library
    assert "fetches " + server.mirror + "tinyproj.git" in tinymod.missing(cache)
    assert cli(["build", "tinymod:Tiny", "--cache", str(cache)]) == 0
    out = capsys.readouterr().out
    assert f"fetching {server.mirror}tinyproj.git at {server.commit}" in out
    assert f"fetching {server.mirror}subdep.git at {server.sub} into external/subdep" in out
    folder = cache / "build" / f"tiny-{lib.git_key}"
    src = folder / "src" / "tinyproj"
    assert build.head_of(src) == server.commit and build.head_of(src / "external" / "subdep") == server.sub
    assert (src / "resources" / "empty.bin").is_file()  # the placeholders work for a git source too
    stamp = json.loads((folder / "install" / build.STAMP).read_text())
    assert stamp["commit"] == server.commit and stamp["submodules"] == {"external/subdep": server.sub}
    assert stamp["key"] == lib.git_key == lib.key
    # the key is the commit set and the flags, not the URL
    digest = hashlib.sha256(f"git {server.commit}\nexternal/subdep {server.sub}\n".encode()).hexdigest()
    assert lib.git_key == build.key_of(digest, lib.flags)
    assert tinymod.missing(cache) is None and lib.folder(cache) == folder
    binary = tinymod.runner(cache)[0]
    assert subprocess.run([binary]).returncode == 42  # subdep 40 at the pinned commit + 2 at the pinned top
    # again: nothing is fetched
    assert cli(["build", "tinymod:Tiny", "--cache", str(cache)]) == 0
    assert "fetching" not in capsys.readouterr().out


def test_a_server_that_refuses_a_commit_by_hash_gets_a_full_fetch(env, server, monkeypatch):
    # protocol v0 and a commit that no branch points at: upload-pack refuses it alone
    monkeypatch.setenv("GIT_CONFIG_COUNT", "1")
    monkeypatch.setenv("GIT_CONFIG_KEY_0", "protocol.version")
    monkeypatch.setenv("GIT_CONFIG_VALUE_0", "0")
    lines: list[str] = []
    dest = env / "old"
    build.fetch_git(server.source(server.first), dest, log=lines.append)
    assert build.head_of(dest) == server.first
    assert any("fetching every branch and tag" in line and "alone failed" in line for line in lines)


def test_a_wrong_pinned_commit_is_refused_naming_it(env, server):
    wrong = "0123456789abcdef0123456789abcdef01234567"
    with pytest.raises(build.BuildError, match=f"has no commit {wrong}"):
        build.fetch_git(server.source(wrong), env / "a", log=QUIET)
    # a submodule's pinned commit must be the one the superproject's commit records
    with pytest.raises(build.BuildError, match=f"pins its submodule external/subdep at {server.sub}, not at {wrong}"):
        build.fetch_git(server.source(sub_commit=wrong), env / "b", log=QUIET)
    with pytest.raises(build.BuildError, match=f"pins its submodule external/subdep at {server.sub}, not at "
                                               f"{server.sub_old}"):
        build.fetch_git(server.source(sub_commit=server.sub_old), env / "c", log=QUIET)
    # after a fetch every HEAD is checked against the pinned hash, and a mismatch names both
    build.fetch_git(server.source(), env / "d", log=QUIET)
    with pytest.raises(build.BuildError, match=f"HEAD of .* is {server.commit}, not the pinned {server.first}"):
        build.verify_checkout(server.source(server.first), env / "d")
    with pytest.raises(ValueError, match="not a full 40-digit"):
        build.GitSource(UPSTREAM, server.commit[:12])


def test_a_found_tarball_wins_over_git_and_keeps_its_key(env, server, monkeypatch):
    files = {"tinyproj/CMakeLists.txt": "cmake_minimum_required(VERSION 3.16)\nproject(t NONE)\n"
                                       "install(FILES CMakeLists.txt DESTINATION share)\n"}
    tarball = env / "tiny.tar.gz"
    with tarfile.open(tarball, "w:gz") as tar:
        for name, text in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(text)
            tar.addfile(info, io.BytesIO(text.encode()))
    sha = build.sha256_file(tarball)
    p = project(server, tarball=tarball.name, sha256=sha)
    assert p.key == p.tarball_key == build.key_of(sha, p.flags) != p.git_key
    cache = env / "cache"
    assert build._plan(p, cache, None, False) == (p.git_key, "git")  # no tarball anywhere: git
    monkeypatch.setenv(p.env_var, str(tarball))
    assert build._plan(p, cache, None, False) == (p.tarball_key, "tarball")
    lines: list[str] = []
    install = build.build_library(p, cache, log=lines.append)
    assert install == cache / "build" / f"tiny-{p.tarball_key}" / "install"
    assert not any("fetching" in line for line in lines)
    assert json.loads((install / build.STAMP).read_text())["tarball_sha256"] == sha
    assert build._plan(p, cache, None, True) == (p.git_key, "git")  # --fetch: git all the same


def test_an_existing_build_is_found_whichever_source_made_it(env, server):
    p = project(server, tarball="t.tar.gz", sha256="ab" * 32)
    cache = env / "cache"
    tar_folder, git_folder = (cache / "build" / f"tiny-{k}" for k in (p.tarball_key, p.git_key))
    assert p.folder(cache) == tar_folder  # nothing built: the primary (tarball) key
    (git_folder / "install").mkdir(parents=True)
    (git_folder / "install" / build.STAMP).write_text("{}")
    assert p.folder(cache) == git_folder and p.built(cache)
    (tar_folder / "install").mkdir(parents=True)
    (tar_folder / "install" / build.STAMP).write_text("{}")
    assert p.folder(cache) == tar_folder  # both: the tarball's, as before git sources existed


def test_the_bundled_systems_pin_their_upstream_commits_and_keep_their_keys():
    from pytest_slamsqueeze.systems.okvis2.adapter import LIBRARY as OKVIS2
    from pytest_slamsqueeze.systems.openvins.build import LIBRARY as OPENVINS

    # the keys of the tarball builds made before git sources existed
    assert OKVIS2.key == "5ea4b19e8b64" and OPENVINS.key == "1a0df1e1a518"
    assert OKVIS2.git.commit == "464180aa3cd868047842def80b7bce5b68f10457"
    assert {s.path: s.commit[:7] for s in OKVIS2.git.submodules} == {
        "external/ceres-solver": "8533139", "external/brisk": "1b96cd3", "external/DBoW2": "3924753",
        "external/opengv": "91f4b19", "external/googletest": "58d77fa"}
    assert OPENVINS.git.url == "https://github.com/rpng/open_vins"
    assert OPENVINS.git.commit == "69488123ed9362dd44b6f28e7f4680abbff1442b" and OPENVINS.subdir == "ov_msckf"
    assert build.mirrored(OKVIS2.git.submodules[0].url, "git://h:1/") == "git://h:1/ceres-solver.git"
    assert build.mirrored(OPENVINS.git.url, "") == OPENVINS.git.url


# -- local checkouts -----------------------------------------------------------------------


def test_source_builds_a_checkout_by_its_content_and_reuses_an_unchanged_one(tinymod, env, server, capsys):
    tree = env / "checkout"
    build.fetch_git(server.source(), tree / "tinyproj", log=QUIET)  # a developer's clone, submodule included
    tree = tree / "tinyproj"
    cache = env / "cache"
    argv = ["build", "tinymod:Tiny", "--cache", str(cache), "--source", str(tree)]
    assert cli(argv) == 0
    out = capsys.readouterr().out
    assert "$ make" in out and "fetching" not in out
    first = tinymod.library.with_tree(tree)
    assert first.tree_id == f"git {server.commit}"  # clean: the placeholder it created does not count
    assert (tree / "resources" / "empty.bin").is_file()
    assert first.built(cache) and first.install_dir(cache) == cache / "build" / f"tiny-{first.key}" / "install"
    branch = load_adapter(f"tinymod:Tiny@{tree}")
    assert branch.source == str(tree) and branch.missing(cache) is None
    assert subprocess.run(branch.runner(cache)).returncode == 42
    assert tinymod.missing(cache) is not None  # the pinned sources are not built here

    # nothing changed: the same key, no CMake, no make
    assert cli(argv) == 0
    out = capsys.readouterr().out
    assert "up to date" in out and "$ cmake" not in out and "$ make" not in out

    # a dirty tree (an edit inside the submodule): a new key, an incremental build in the same build folder
    (tree / "external" / "subdep" / "subdep.cpp").write_text("int subdep() { return 50; }\n")
    dirty = tinymod.library.with_tree(tree)
    assert dirty.key != first.key and dirty.tree_id.startswith(f"git {server.commit} +")
    assert branch.missing(cache) is not None and "--source" in branch.missing(cache)
    assert cli(argv) == 0
    out = capsys.readouterr().out
    assert "$ make" in out and str(first.tree_build_dir(cache)) in out
    # incremental: the one changed source is compiled again, the rest is not
    assert "subdep.dir/subdep.cpp.o" in out and "tiny.dir/tiny.cpp.o" not in out
    assert subprocess.run(branch.runner(cache)).returncode == 52
    # an untracked file counts; reverting the edit finds the first build again
    (tree / "notes.txt").write_text("x")
    assert tinymod.library.with_tree(tree).key not in (first.key, dirty.key)
    (tree / "notes.txt").unlink()
    git(tree / "external" / "subdep", "checkout", "--", "subdep.cpp")
    assert tinymod.library.with_tree(tree).key == first.key
    assert subprocess.run(branch.runner(cache)).returncode == 42


def test_the_source_variable_selects_the_checkout_for_runs(tinymod, env, server, monkeypatch):
    tree = env / "plain"
    build.fetch_git(server.source(), tree, log=QUIET)
    monkeypatch.setenv(tinymod.library.source_env_var, str(tree))
    assert tinymod.library.source_env_var == "SLAMSQUEEZE_TINY_SOURCE"
    assert tinymod.source_tree() == str(tree)
    assert f"--source {tree.resolve()}" in tinymod.missing(env / "cache")
    lib, runner = tinymod.projects()
    assert lib.tree == str(tree.resolve()) and tinymod.runner(env / "cache") == [str(runner.binary(env / "cache"))]
    assert "tiny-" + lib.key in tinymod.runner(env / "cache")[0]


def test_a_folder_that_is_not_a_git_checkout_is_keyed_by_its_files(env, server):
    tree = env / "exported"
    (tree / "external" / "subdep").mkdir(parents=True)
    (tree / "CMakeLists.txt").write_text(TOP_CMAKE)
    (tree / "tiny.cpp").write_text(TINY_CPP)
    (tree / "external" / "subdep" / "subdep.cpp").write_text("int subdep() { return 40; }\n")
    p = project(server)
    one = p.with_tree(tree)
    assert one.tree_id.startswith("files ") and one.key == build.key_of(f"tree {one.tree_id}", p.flags)
    assert p.with_tree(tree).key == one.key  # nothing changed
    (tree / "resources").mkdir()
    (tree / "resources" / "empty.bin").touch()  # a placeholder never counts
    assert p.with_tree(tree).key == one.key
    (tree / "tiny.cpp").write_text(TINY_CPP + "\n")
    assert p.with_tree(tree).key != one.key
    with pytest.raises(build.BuildError, match="no CMakeLists.txt"):
        p.with_tree(env)


def test_the_build_cache_does_not_import_the_adapters_and_the_command_checks_its_arguments(tmp_path, capsys):
    code = ("import sys, pytest_slamsqueeze.run.build; "
            "assert 'pytest_slamsqueeze.run.adapter' not in sys.modules, 'run/build.py imports run/adapter.py'")
    subprocess.run([sys.executable, "-c", code], check=True)
    assert cli(["build", "all", "--source", str(tmp_path)]) == 2
    assert cli(["build", "openvins", "--source", str(tmp_path), "--fetch"]) == 2
    assert "neither --tarball nor --fetch" in capsys.readouterr().err
    assert cli(["build", "openvins", "--source", str(tmp_path), "--cache", str(tmp_path / "c")]) == 1
    assert "has no CMakeLists.txt: --source takes the checkout's top folder" in capsys.readouterr().err
    with pytest.raises(TypeError, match="declares no C\\+\\+ build recipe"):
        load_adapter(f"orbslam3@{tmp_path}")
