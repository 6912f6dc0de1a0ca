"""Building C++ systems from pinned source tarballs, once, into the squeeze cache.

A C++ SLAM system takes minutes to half an hour to build, so a build is
cached and never repeated by a test run: ``slamsqueeze build NAME`` builds it
(tests only look for the result, and skip with the command when it is not
there). A library lives in ``<cache>/build/<name>-<key>/{src,build,install}``
with ``key`` = the first 12 hex digits of sha256(f"{tarball_sha256}\\n{flags}")
(``flags``: the CMake flags joined by single spaces), so new sources or new
flags build into a new folder and an old one is never half-overwritten.
The system's runner executable (the C++ program on
``native/slamsqueeze_runner.hpp``) is built beside it in
``runner-<key of its own sources>/``, so editing the runner rebuilds only the
runner. ``<cache>`` is ``--squeeze-cache`` / ``SLAMSQUEEZE_CACHE`` /
``~/.cache/slamsqueeze``.

Sources are never downloaded: the tarball is found through the project's
``SLAMSQUEEZE_<NAME>_TARBALL`` variable, ``SLAMSQUEEZE_VENDOR`` (a folder),
or ``../shared/vendor`` beside the checkout, and checked against its pinned
SHA-256.
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tarfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

from pytest_slamsqueeze import resources

NATIVE = resources.NATIVE
#: what the runner contract consists of: a change here rebuilds every runner
CONTRACT_FILES = (NATIVE / "slamsqueeze_runner.hpp", NATIVE / "deadline_iterator.hpp")
STAMP = ".slamsqueeze-built.json"
#: what every C++ runner needs besides the system's own packages
RUNNER_APT = ("g++", "make", "cmake", "nlohmann-json3-dev")

Log = Callable[[str], None]


class BuildError(RuntimeError):
    pass


class SourcesMissing(BuildError):
    """The pinned source tarball is not on this machine."""


def default_cache() -> Path:
    """``SLAMSQUEEZE_CACHE``, else ``$XDG_CACHE_HOME/slamsqueeze``, else ``~/.cache/slamsqueeze``."""
    if os.environ.get("SLAMSQUEEZE_CACHE"):
        return Path(os.environ["SLAMSQUEEZE_CACHE"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "slamsqueeze"


def key_of(tarball_sha256: str, flags: Sequence[str]) -> str:
    return hashlib.sha256(f"{tarball_sha256}\n{' '.join(flags)}".encode()).hexdigest()[:12]


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class CmakeProject:
    """A third-party CMake project from a pinned tarball."""

    name: str
    tarball: str  # file name, looked for in the vendor folders
    sha256: str
    source: str  # the folder (inside the unpacked tarball) holding the top CMakeLists.txt
    flags: tuple[str, ...]
    apt: tuple[str, ...] = ()  # Debian packages the build needs
    placeholders: tuple[str, ...] = ()  # files (relative to source) created empty before the build
    minutes: str = ""  # how long a build takes, for messages

    @property
    def env_var(self) -> str:
        return f"SLAMSQUEEZE_{self.name.upper().replace('-', '_')}_TARBALL"

    @property
    def key(self) -> str:
        return key_of(self.sha256, self.flags)

    def folder(self, cache_dir: Path | None = None) -> Path:
        return (cache_dir or default_cache()) / "build" / f"{self.name}-{self.key}"

    def install_dir(self, cache_dir: Path | None = None) -> Path:
        return self.folder(cache_dir) / "install"

    def source_dir(self, cache_dir: Path | None = None) -> Path:
        return self.folder(cache_dir) / "src" / self.source

    def built(self, cache_dir: Path | None = None) -> bool:
        return (self.install_dir(cache_dir) / STAMP).is_file()

    def find_tarball(self, explicit: str | Path | None = None) -> Path | None:
        """The tarball: ``explicit``, ``$SLAMSQUEEZE_<NAME>_TARBALL``, ``$SLAMSQUEEZE_VENDOR``, ../shared/vendor."""
        candidates: list[Path] = []
        for value in (explicit, os.environ.get(self.env_var)):
            if value:
                candidates.append(Path(value).expanduser())
        folders = [os.environ.get("SLAMSQUEEZE_VENDOR")]
        if os.environ.get("SLAMSQUEEZE_DATA"):
            folders.append(str(Path(os.environ["SLAMSQUEEZE_DATA"]).parent / "vendor"))
        top = resources.checkout()
        if top is not None:
            folders.append(str(top.parent / "shared" / "vendor"))
        candidates += [Path(f).expanduser() / self.tarball for f in folders if f]
        return next((c for c in candidates if c.is_file()), None)

    def where_to_get(self) -> str:
        return (f"the source tarball {self.tarball} (SHA-256 {self.sha256[:12]}...) was not found: put it in "
                f"../shared/vendor beside the checkout, or point {self.env_var} (or SLAMSQUEEZE_VENDOR, a folder) "
                f"at it, or pass --tarball to slamsqueeze build {self.name}")

    def missing(self, cache_dir: Path | None = None) -> str | None:
        """None when the library is built, else what is missing and the command that builds it."""
        if self.built(cache_dir):
            return None
        folder = self.folder(cache_dir)
        how = f"`slamsqueeze build {self.name}`" + (f" (about {self.minutes})" if self.minutes else "")
        if self.find_tarball() is None and not self.source_dir(cache_dir).is_dir():
            return f"{self.name} is not built in {folder}, and {self.where_to_get()}"
        return f"{self.name} is not built in {folder}: run {how} or ./install.sh --with-native-systems"


@dataclass(frozen=True)
class RunnerProject:
    """A system's C++ runner: a CMake project in the repository, built against its library."""

    name: str  # the executable's name
    source: Path  # folder with CMakeLists.txt
    library: CmakeProject
    cmake_args: tuple[str, ...] = ("-DCMAKE_BUILD_TYPE=Release",)
    extra: tuple[Path, ...] = field(default_factory=tuple)  # other files whose change rebuilds it

    def files(self) -> list[Path]:
        own = sorted(p for p in self.source.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
        return own + [*CONTRACT_FILES, *self.extra]

    @property
    def key(self) -> str:
        h = hashlib.sha256(f"{self.library.key}\n{' '.join(self.cmake_args)}\n".encode())
        for p in self.files():
            h.update(resources.label(p).encode() + b"\0")
            h.update(p.read_bytes())
        return h.hexdigest()[:12]

    def build_dir(self, cache_dir: Path | None = None) -> Path:
        return self.library.folder(cache_dir) / f"runner-{self.key}"

    def binary(self, cache_dir: Path | None = None) -> Path:
        return self.build_dir(cache_dir) / self.name

    def missing(self, cache_dir: Path | None = None) -> str | None:
        lib = self.library.missing(cache_dir)
        if lib:
            return lib
        if not self.binary(cache_dir).is_file():
            return (f"the {self.library.name} runner is not built for these sources ({self.binary(cache_dir)}): "
                    f"run `slamsqueeze build {self.library.name}` (the library is built; about a minute)")
        return None


# -- building ------------------------------------------------------------------------------


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _run(cmd: list[str], log_file: Path, log: Log, cwd: Path | None = None) -> None:
    log("$ " + " ".join(cmd))
    with open(log_file, "a") as fh:
        fh.write(f"\n$ {' '.join(cmd)}\n")
        fh.flush()
        proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        assert proc.stdout is not None
        tail: list[str] = []
        for line in proc.stdout:
            fh.write(line)
            tail = (tail + [line.rstrip()])[-15:]
            if line.startswith("[") or "error" in line.lower():  # make's progress lines and errors
                log(line.rstrip())
        code = proc.wait()
    if code != 0:
        raise BuildError(f"{cmd[0]} failed (exit {code}); log: {log_file}\n" + "\n".join(tail))


def _jobs(jobs: int | None) -> int:
    return jobs or max(1, len(os.sched_getaffinity(0)))


def build_library(project: CmakeProject, cache_dir: Path | None = None, tarball: str | Path | None = None,
                  jobs: int | None = None, log: Log = print) -> Path:
    """Unpack, configure, build and install ``project`` into its cache folder; returns the install dir.

    Safe to repeat: an unpacked tree is reused and CMake/make only redo what
    changed, so on a finished folder this is a configure and a no-op make.
    """
    folder = project.folder(cache_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with _locked(folder / ".build.lock"):
        src = project.source_dir(cache_dir)
        if not src.is_dir():
            found = project.find_tarball(tarball)
            if found is None:
                raise SourcesMissing(project.where_to_get())
            digest = sha256_file(found)
            if digest != project.sha256:
                raise BuildError(f"{found}: SHA-256 {digest} is not the pinned {project.sha256}")
            log(f"unpacking {found} into {folder / 'src'}")
            tmp = folder / f"src.partial-{os.getpid()}"
            shutil.rmtree(tmp, ignore_errors=True)
            tmp.mkdir()
            with tarfile.open(found) as tar:
                if hasattr(tarfile, "tar_filter"):  # Python >= 3.11.4: no absolute paths or links out
                    tar.extractall(tmp, filter="tar")
                else:
                    tar.extractall(tmp)
            (folder / "src").mkdir(exist_ok=True)
            for entry in tmp.iterdir():
                os.replace(entry, folder / "src" / entry.name)
            tmp.rmdir()
        for rel in project.placeholders:
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            (src / rel).touch(exist_ok=True)
        log_file = folder / "build.log"
        install = project.install_dir(cache_dir)
        started = time.monotonic()
        _run(["cmake", "-S", str(src), "-B", str(folder / "build"), *project.flags,
              f"-DCMAKE_INSTALL_PREFIX={install}"], log_file, log)
        _run(["make", "-C", str(folder / "build"), f"-j{_jobs(jobs)}"], log_file, log)
        _run(["make", "-C", str(folder / "build"), "install"], log_file, log)
        (install / STAMP).write_text(json.dumps({
            "name": project.name, "tarball_sha256": project.sha256, "flags": " ".join(project.flags),
            "key": project.key, "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "last_build_s": round(time.monotonic() - started, 1),
        }, indent=2))
    return install


def build_runner(runner: RunnerProject, cache_dir: Path | None = None, jobs: int | None = None,
                 log: Log = print) -> Path:
    """Build the system's runner executable against its installed library (cached by its sources)."""
    reason = runner.library.missing(cache_dir)
    if reason:
        raise BuildError(reason)
    out = runner.build_dir(cache_dir)
    binary = runner.binary(cache_dir)
    with _locked(runner.library.folder(cache_dir) / ".runner.lock"):
        if binary.is_file():
            return binary
        tmp = out.with_name(out.name + f".partial-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        log_file = tmp / "build.log"
        install = runner.library.install_dir(cache_dir)
        _run(["cmake", "-S", str(runner.source), "-B", str(tmp), *runner.cmake_args,
              f"-DCMAKE_PREFIX_PATH={install}", f"-DSLAMSQUEEZE_NATIVE_DIR={NATIVE}",
              f"-DSLAMSQUEEZE_LIBRARY_PREFIX={install}",
              f"-DSLAMSQUEEZE_LIBRARY_SOURCE={runner.library.source_dir(cache_dir)}"], log_file, log)
        _run(["make", "-C", str(tmp), f"-j{_jobs(jobs)}", runner.name], log_file, log)
        if not (tmp / runner.name).is_file():
            raise BuildError(f"the runner build made no {runner.name} in {tmp}")
        shutil.rmtree(out, ignore_errors=True)
        os.replace(tmp, out)
    return binary


# -- slamsqueeze build ---------------------------------------------------------------------


def build_main(argv: list[str]) -> int:
    """``slamsqueeze build NAME``: build a C++ system and its runner into the cache."""
    from pytest_slamsqueeze.run.adapter import NativeAdapter, known_systems, load_adapter

    native = sorted(n for n, ref in known_systems().items() if _is_native(ref))
    ap = argparse.ArgumentParser(prog="slamsqueeze build", description=build_main.__doc__)
    ap.add_argument("name", help=f"the system ({', '.join(native) or 'none registered'}), or 'all' for every C++ one")
    ap.add_argument("--cache", type=Path, default=None, help="squeeze cache (default: $SLAMSQUEEZE_CACHE or "
                    "~/.cache/slamsqueeze; the same as --squeeze-cache)")
    ap.add_argument("--tarball", default=None, help="the source tarball, if not in ../shared/vendor")
    ap.add_argument("--jobs", "-j", type=int, default=None, help="parallel compile jobs (default: every core)")
    ap.add_argument("--skip-missing-sources", action="store_true",
                    help="a system whose source tarball is not here is skipped (its cells skip saying so), not an error")
    ap.add_argument("--apt-packages", action="store_true",
                    help="print the Debian packages the build needs, one line, and exit")
    args = ap.parse_args(argv)
    names = native if args.name == "all" else [args.name]
    if args.name == "all" and args.tarball:
        print("slamsqueeze build: --tarball names one system's sources; give the system's name", file=sys.stderr)
        return 2
    classes = []
    for name in names:
        try:
            cls = load_adapter(name)
        except (ValueError, ImportError, AttributeError, TypeError) as exc:
            print(f"slamsqueeze build: {exc}", file=sys.stderr)
            return 2
        if not issubclass(cls, NativeAdapter):
            print(f"slamsqueeze build: {name} is not a C++ system (nothing to build); "
                  f"C++ systems: {', '.join(native) or 'none'}", file=sys.stderr)
            return 2
        classes.append((name, cls))
    if args.apt_packages:
        print(" ".join(dict.fromkeys(p for _, cls in classes for p in (*RUNNER_APT, *cls.apt_packages()))))
        return 0
    cache = (args.cache or default_cache()).expanduser()
    for name, cls in classes:
        started = time.monotonic()
        try:
            binary = cls.build(cache, tarball=args.tarball, jobs=args.jobs)
        except SourcesMissing as exc:
            print(f"slamsqueeze build {name}: {'skipped: ' if args.skip_missing_sources else ''}{exc}",
                  file=sys.stderr)
            if args.skip_missing_sources:
                continue
            return 1
        except BuildError as exc:
            print(f"slamsqueeze build {name}: {exc}", file=sys.stderr)
            return 1
        print(f"slamsqueeze build {name}: ready in {time.monotonic() - started:.0f} s: {binary}")
    return 0


def _is_native(ref: str) -> bool:
    from pytest_slamsqueeze.run.adapter import NativeAdapter, load_adapter

    try:
        return issubclass(load_adapter(ref), NativeAdapter)
    except Exception:  # a broken third-party entry point must not break the listing
        return False
