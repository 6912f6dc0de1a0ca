"""Building C++ systems from pinned sources, once, into the squeeze cache.

A C++ SLAM system takes minutes to half an hour to build, so a build is
cached and never repeated by a test run: ``slamsqueeze build NAME`` builds it
(tests only look for the result, and skip with the command when it is not
there). A library lives in ``<cache>/build/<name>-<key>/{src,build,install}``;
the system's runner executable (the C++ program on
``native/slamsqueeze_runner.hpp``) is built beside it in
``runner-<key of its own sources and the library's key>/``, so editing the
runner rebuilds only the runner. ``<cache>`` is ``--squeeze-cache`` /
``SLAMSQUEEZE_CACHE`` / ``~/.cache/slamsqueeze``.

Where the sources come from (:class:`CmakeProject`), first found wins:

1. **A pinned tarball** (offline machines): ``--tarball``,
   ``SLAMSQUEEZE_<NAME>_TARBALL``, ``SLAMSQUEEZE_VENDOR`` (a folder) or
   ``../shared/vendor`` beside the checkout, checked against its pinned
   SHA-256. ``key`` = the first 12 hex digits of
   sha256(f"{tarball_sha256}\\n{flags}") (``flags``: the CMake flags joined by
   single spaces) -- the keys of every tarball build made before git sources
   existed.
2. **The pinned upstream commits, fetched with git** when no tarball is
   found (or always, with ``slamsqueeze build NAME --fetch``): a
   :class:`GitSource` is the repository URL, its full commit and each
   submodule's (path, URL, full commit). The fetch is ``git init`` +
   ``git fetch --depth 1 origin <commit>`` (a full fetch where the server
   refuses a commit by hash), a detached checkout, then each submodule the
   same way into its path -- from the URL pinned here, not ``.gitmodules``.
   Afterwards HEAD and every submodule's HEAD must be the pinned hashes (and
   the superproject's gitlink must agree with the pinned submodule commit),
   else the build is refused naming the repository and both hashes. ``key`` =
   key_of(sha256 of ``"git <commit>\\n<path> <commit>\\n..."``, flags): the
   commit set, not the URL, so a mirror gives the same key. The fetched tree
   is not the tarball's content (the vendored tarballs leave files out), so
   it is a different key; a cache holding either build is found
   (:meth:`CmakeProject.folder` prefers a finished tarball build, then a
   finished git build). Where the repositories come from:
   ``SLAMSQUEEZE_GIT_MIRROR`` (a base URL under which ``<name>.git`` live,
   ``<name>`` = the last part of the upstream URL: ``git://127.0.0.1:9418/``
   serves ``okvis2.git``, ``ceres-solver.git``, ...), or
   ``SLAMSQUEEZE_<NAME>_GIT`` (the top repository's URL, for one project).
3. **A local checkout**: ``slamsqueeze build NAME --source DIR`` (DIR: the
   checkout's top, as ``git clone`` makes it; CMake runs on the same
   sub-folder as in the tarball, e.g. ``DIR/ov_msckf`` for OpenVINS). Built
   out of tree from DIR, never copied: the CMake build folder is
   ``<cache>/build/<name>-tree-<sha of DIR's path and flags>/build``, shared
   by every state of that tree, so a change recompiles only what it touches;
   each state is installed into its own ``<name>-<key>/install``, ``key`` =
   key_of("tree " + identity, flags), identity = ``git <HEAD>`` when DIR is
   the top of a git work tree with a commit, plus, if anything is
   uncommitted, a digest of ``git diff HEAD --binary``, of the untracked
   files git does not ignore (path and content), and of each checked-out
   submodule's own identity; else ``files <digest of every file's path and
   content>`` (``.git`` folders left out). The project's ``placeholders``
   never count. The key is derived again on every build and every run: an
   unchanged tree finds its install ("up to date": no CMake, no make); a
   changed one builds a new install (an ignored file that changes the build
   is not seen -- git ignores it). A tree that changes while it builds is
   not stamped (build again).

A run uses the build of a local checkout when the adapter has one:
:class:`~pytest_slamsqueeze.run.adapter.NativeAdapter` reads its ``source``
class attribute, else ``SLAMSQUEEZE_<NAME>_SOURCE`` of the pytest process
(``SLAMSQUEEZE_OPENVINS_SOURCE=~/src/open_vins pytest suites/e1_cpu.py``),
and ``load_adapter("REF@DIR")`` is REF's adapter with ``source = DIR``. So a
merge gate builds both trees (``slamsqueeze build openvins --source
~/src/ov-main`` and ``--source ~/src/ov-branch``; two ``git worktree``s, so
neither build waits on a checkout) and runs them as the two sides of
``--squeeze-variant main:system=pytest_slamsqueeze.systems.openvins.adapter:OpenVins@$HOME/src/ov-main
--squeeze-variant branch:system=pytest_slamsqueeze.systems.openvins.adapter:OpenVins@$HOME/src/ov-branch``.
A variant's ``env.SLAMSQUEEZE_OPENVINS_SOURCE=...`` does *not* select a
build: a variant's environment reaches only the runner process, and the
runner executable is chosen in the pytest process.

A user's own C++ system gets the same: a NativeAdapter subclass that
declares ``library = CmakeProject(...)`` (tarball, git, or both) and
``runner_project = RunnerProject(...)`` is built by ``slamsqueeze build
module:Class`` (``--source DIR`` and ``--fetch`` included) and found by its
runs. The command line is :mod:`pytest_slamsqueeze.run.build_cli`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import json
import os
import re
import shutil
import subprocess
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
#: a base URL under which the git repositories live as ``<name>.git`` (a mirror, or a test's server)
MIRROR_ENV = "SLAMSQUEEZE_GIT_MIRROR"

Log = Callable[[str], None]
_FULL_HASH = re.compile(r"^[0-9a-f]{40}$")


class BuildError(RuntimeError):
    pass


class SourcesMissing(BuildError):
    """The pinned sources are not on this machine and could not be fetched."""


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


def _env_name(name: str) -> str:
    return re.sub(r"[^A-Z0-9]", "_", name.upper())


# -- git sources ---------------------------------------------------------------------------


def _check_hash(what: str, commit: str) -> None:
    if not _FULL_HASH.match(commit):
        raise ValueError(f"{what}: {commit!r} is not a full 40-digit commit hash (a pin must be exact)")


@dataclass(frozen=True)
class Submodule:
    """A submodule fetched at its pinned commit into ``path`` (inside the repository)."""

    path: str
    url: str
    commit: str

    def __post_init__(self) -> None:
        _check_hash(f"submodule {self.path}", self.commit)


@dataclass(frozen=True)
class GitSource:
    """A repository at a pinned full commit, with its submodules at theirs."""

    url: str
    commit: str
    submodules: tuple[Submodule, ...] = ()

    def __post_init__(self) -> None:
        _check_hash(self.url, self.commit)

    def identity(self) -> str:
        """The commit set: what a git build's key is made of (URLs are not: a mirror serves the same commits)."""
        return f"git {self.commit}\n" + "".join(f"{s.path} {s.commit}\n" for s in self.submodules)

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.identity().encode()).hexdigest()


def repo_name(url: str) -> str:
    """``https://github.com/rpng/open_vins`` -> ``open_vins`` (what a mirror serves it as, plus ``.git``)."""
    last = url.rstrip("/").rsplit("/", 1)[-1].rsplit(":", 1)[-1]
    return last[:-4] if last.endswith(".git") else last


def mirrored(url: str, mirror: str | None = None) -> str:
    """``url`` under ``SLAMSQUEEZE_GIT_MIRROR`` (``<mirror>/<repo_name>.git``) when one is set, else ``url``."""
    base = mirror if mirror is not None else os.environ.get(MIRROR_ENV, "")
    return f"{base.rstrip('/')}/{repo_name(url)}.git" if base else url


def _git(args: Sequence[str], cwd: Path | None = None, check: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "GIT_TERMINAL_PROMPT": "0", "GIT_ASKPASS": "true"}
    proc = subprocess.run(["git", *args], cwd=cwd, capture_output=True, env=env)
    if check and proc.returncode != 0:
        raise BuildError(f"git {' '.join(args)} failed in {cwd}: {_tail(proc)}")
    return proc


def _tail(proc: subprocess.CompletedProcess) -> str:
    text = (proc.stderr or b"").decode(errors="replace").strip() or (proc.stdout or b"").decode(errors="replace").strip()
    return " / ".join(text.splitlines()[-3:]) or f"exit {proc.returncode}"


def fetch_repository(url: str, commit: str, dest: Path, log: Log = print) -> None:
    """``git init`` ``dest``, fetch exactly ``commit`` from ``url`` and check it out (detached)."""
    if shutil.which("git") is None:
        raise SourcesMissing(f"git is not installed, so {url} at {commit} cannot be fetched (apt-get install git)")
    dest.mkdir(parents=True, exist_ok=True)
    _git(["init", "-q", "."], cwd=dest, check=True)
    _git(["remote", "add", "origin", url], cwd=dest, check=True)
    shallow = _git(["fetch", "-q", "--depth", "1", "origin", commit], cwd=dest)
    if shallow.returncode != 0:
        log(f"{url}: fetching {commit} alone failed ({_tail(shallow)}); fetching every branch and tag")
        full = _git(["fetch", "-q", "origin", "+refs/heads/*:refs/remotes/origin/*", "+refs/tags/*:refs/tags/*"],
                    cwd=dest)
        if full.returncode != 0:
            raise SourcesMissing(f"could not fetch {url} (for the pinned commit {commit}): {_tail(full)}")
    checkout = _git(["-c", "advice.detachedHead=false", "checkout", "-q", "--detach", commit], cwd=dest)
    if checkout.returncode != 0:
        raise BuildError(f"{url} has no commit {commit} (the pinned one): {_tail(checkout)}")


def head_of(repo: Path) -> str:
    proc = _git(["rev-parse", "HEAD"], cwd=repo)
    return proc.stdout.decode().strip() if proc.returncode == 0 else f"(none: {_tail(proc)})"


def verify_checkout(git: GitSource, top: Path, url: str | None = None) -> None:
    """Refuse a tree whose HEAD or a submodule's HEAD is not the pinned full hash."""
    got = head_of(top)
    if got != git.commit:
        raise BuildError(f"{url or git.url}: HEAD of {top} is {got}, not the pinned {git.commit}")
    for sub in git.submodules:
        got = head_of(top / sub.path)
        if got != sub.commit:
            raise BuildError(f"{mirrored(sub.url)} (submodule {sub.path}): HEAD is {got}, not the pinned {sub.commit}")


def fetch_git(git: GitSource, dest: Path, url: str | None = None, log: Log = print) -> None:
    """The repository and its submodules at their pinned commits into ``dest``, verified."""
    top_url = url or mirrored(git.url)
    log(f"fetching {top_url} at {git.commit}")
    fetch_repository(top_url, git.commit, dest, log)
    for sub in git.submodules:
        link = _git(["ls-tree", "HEAD", "--", sub.path], cwd=dest).stdout.decode().split()
        if len(link) >= 3 and link[1] == "commit" and link[2] != sub.commit:
            raise BuildError(f"{top_url} at {git.commit} pins its submodule {sub.path} at {link[2]}, not at "
                             f"{sub.commit} as pinned here: the pinned set is inconsistent")
        sub_url = mirrored(sub.url)
        log(f"fetching {sub_url} at {sub.commit} into {sub.path}")
        target = dest / sub.path
        if target.exists() and any(target.iterdir()):
            raise BuildError(f"{top_url} at {git.commit} has files in {sub.path}, where the submodule goes")
        fetch_repository(sub_url, sub.commit, target, log)
    verify_checkout(git, dest, top_url)


# -- local source trees --------------------------------------------------------------------


def _hash_entry(h: "hashlib._Hash", root: Path, rel: str) -> None:
    path = root / rel
    h.update(rel.encode() + b"\0")
    if path.is_symlink():
        h.update(b"link " + os.readlink(path).encode() + b"\0")
    elif path.is_file():
        h.update(bytes.fromhex(sha256_file(path)))
    else:
        h.update(b"gone\0")


def _files_digest(root: Path, exclude: set[str]) -> str:
    h = hashlib.sha256()
    for dirpath, dirnames, filenames in os.walk(root):
        base = Path(dirpath)
        dirnames[:] = sorted(d for d in dirnames if d != ".git")
        links = [d for d in dirnames if (base / d).is_symlink()]  # not followed: hashed as links
        for name in sorted([*filenames, *links]):
            rel = (base / name).relative_to(root).as_posix()
            if rel not in exclude:
                _hash_entry(h, root, rel)
    return h.hexdigest()


def _git_root(root: Path) -> bool:
    """``root`` is the top of a git work tree with at least one commit."""
    if shutil.which("git") is None:
        return False
    top = _git(["rev-parse", "--show-toplevel"], cwd=root)
    if top.returncode != 0 or Path(top.stdout.decode().strip()).resolve() != root.resolve():
        return False
    return _git(["rev-parse", "--verify", "-q", "HEAD"], cwd=root).returncode == 0


def tree_identity(root: Path, exclude: Sequence[str] = ()) -> str:
    """What a local checkout's key is made of: ``git <HEAD>[ +<digest of what is uncommitted>]``, else
    ``files <digest of every file>`` (not the top of a git work tree). ``exclude``: paths (relative to
    ``root``) that never count (the project's placeholders)."""
    root = Path(root).resolve()
    skip = set(exclude)
    if not _git_root(root):
        return f"files {_files_digest(root, skip)}"
    head = head_of(root)
    h = hashlib.sha256()
    diff = _git(["diff", "HEAD", "--binary", "--no-color", "--no-ext-diff", "--no-textconv",
                 "--ignore-submodules=all", "--", "."], cwd=root, check=True).stdout
    h.update(diff)
    dirty = bool(diff)
    untracked = _git(["ls-files", "-z", "--others", "--exclude-standard", "--", "."], cwd=root, check=True).stdout
    for rel in sorted(p.decode() for p in untracked.split(b"\0") if p):
        if rel.rstrip("/") in skip:
            continue
        if rel.endswith("/"):  # an untracked repository inside the tree: git lists only its folder
            h.update(f"{rel} {tree_identity(root / rel)}\n".encode())
        else:
            _hash_entry(h, root, rel)
        dirty = True
    staged = _git(["ls-files", "-z", "-s", "--", "."], cwd=root, check=True).stdout
    for entry in staged.split(b"\0"):
        meta, _, rel = entry.decode(errors="replace").partition("\t")
        if not meta.startswith("160000 "):
            continue
        pinned = meta.split()[1]
        sub = root / rel
        inner = (tree_identity(sub, [p[len(rel) + 1:] for p in skip if p.startswith(rel + "/")])
                 if (sub / ".git").exists() else "not checked out")
        h.update(f"\0{rel} {inner}\n".encode())
        dirty = dirty or inner != f"git {pinned}"
    return f"git {head}" + (f" +{h.hexdigest()[:16]}" if dirty else "")


# -- projects ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CmakeProject:
    """A third-party CMake project from pinned sources: a tarball, a git commit set, or both
    (the tarball first), or -- through :meth:`with_tree` -- a local checkout."""

    name: str
    tarball: str  # file name, looked for in the vendor folders ("": none)
    sha256: str  # the tarball's ("": none)
    source: str  # the folder (inside the unpacked tarball) holding the top CMakeLists.txt
    flags: tuple[str, ...]
    apt: tuple[str, ...] = ()  # Debian packages the build needs
    placeholders: tuple[str, ...] = ()  # files (relative to source) created empty before the build
    minutes: str = ""  # how long a build takes, for messages
    git: GitSource | None = None  # the upstream repository at the pinned commits (checked out as source's top)
    tree: str | None = None  # a local checkout built instead (see with_tree)
    tree_id: str = ""  # its identity when with_tree made this project

    # -- names ---------------------------------------------------------------------------
    @property
    def env_var(self) -> str:
        return f"SLAMSQUEEZE_{_env_name(self.name)}_TARBALL"

    @property
    def git_env_var(self) -> str:
        """The top repository's URL for this project alone (a mirror, a fork at the same commit)."""
        return f"SLAMSQUEEZE_{_env_name(self.name)}_GIT"

    @property
    def source_env_var(self) -> str:
        """A local checkout that runs of this system use (read by NativeAdapter)."""
        return f"SLAMSQUEEZE_{_env_name(self.name)}_SOURCE"

    @property
    def top(self) -> str:
        """The tarball's top folder, where a git checkout goes: ``open_vins`` of ``open_vins/ov_msckf``."""
        return Path(self.source).parts[0]

    @property
    def subdir(self) -> str:
        """The CMake folder inside the checkout: ``ov_msckf`` of ``open_vins/ov_msckf``; "" for the top."""
        return Path(*Path(self.source).parts[1:]).as_posix() if len(Path(self.source).parts) > 1 else ""

    def git_url(self) -> str:
        assert self.git is not None
        return os.environ.get(self.git_env_var) or mirrored(self.git.url)

    # -- keys and folders ----------------------------------------------------------------
    @property
    def tarball_key(self) -> str | None:
        return key_of(self.sha256, self.flags) if self.sha256 else None

    @property
    def git_key(self) -> str | None:
        return key_of(self.git.digest, self.flags) if self.git is not None else None

    @property
    def key(self) -> str:
        """The primary key: the tree's for a local checkout, else the tarball's, else the commit set's."""
        if self.tree is not None:
            return key_of(f"tree {self.tree_id}", self.flags)
        key = self.tarball_key or self.git_key
        if key is None:
            raise BuildError(f"{self.name}: neither a tarball nor a git source is pinned")
        return key

    def _candidates(self) -> list[tuple[str, str]]:
        if self.tree is not None:
            return [(self.key, "tree")]
        found = [(self.tarball_key, "tarball"), (self.git_key, "git")]
        return [(k, how) for k, how in found if k is not None]

    def _folder_for(self, key: str, cache_dir: Path | None) -> Path:
        return (cache_dir or default_cache()) / "build" / f"{self.name}-{key}"

    def folder(self, cache_dir: Path | None = None) -> Path:
        """The build's folder: a finished build of one of its sources (tarball first, then git), else one
        unpacked or fetched but unfinished, else the primary key's."""
        candidates = self._candidates()
        for test in (lambda f: (f / "install" / STAMP).is_file(), lambda f: (f / "src").is_dir()):
            for key, _ in candidates:
                if test(self._folder_for(key, cache_dir)):
                    return self._folder_for(key, cache_dir)
        return self._folder_for(self.key, cache_dir)

    def install_dir(self, cache_dir: Path | None = None) -> Path:
        return self.folder(cache_dir) / "install"

    def source_dir(self, cache_dir: Path | None = None) -> Path:
        if self.tree is not None:
            return Path(self.tree) / self.subdir
        return self.folder(cache_dir) / "src" / self.source

    def tree_build_dir(self, cache_dir: Path | None = None) -> Path:
        """A local checkout's CMake build folder, shared by all its states (incremental rebuilds)."""
        assert self.tree is not None
        where = hashlib.sha256(f"{self.tree}\n{' '.join(self.flags)}".encode()).hexdigest()[:12]
        return (cache_dir or default_cache()) / "build" / f"{self.name}-tree-{where}" / "build"

    def built(self, cache_dir: Path | None = None) -> bool:
        return (self.install_dir(cache_dir) / STAMP).is_file()

    def with_tree(self, tree: str | Path) -> "CmakeProject":
        """This project built from a local checkout ``tree`` (its top; CMake runs on ``tree/<subdir>``),
        keyed by the tree's content as it is now."""
        root = Path(tree).expanduser().resolve()
        if not (root / self.subdir / "CMakeLists.txt").is_file():
            where = f"{root}/{self.subdir}" if self.subdir else str(root)
            raise BuildError(f"{where} has no CMakeLists.txt: --source takes the checkout's top folder (for "
                             f"{self.name}: the folder holding {self.subdir or 'the top CMakeLists.txt'})")
        exclude = [(Path(self.subdir) / p).as_posix() for p in self.placeholders]
        return dataclasses.replace(self, tree=str(root), tree_id=tree_identity(root, exclude))

    # -- finding sources -----------------------------------------------------------------
    def find_tarball(self, explicit: str | Path | None = None) -> Path | None:
        """The tarball: ``explicit``, ``$SLAMSQUEEZE_<NAME>_TARBALL``, ``$SLAMSQUEEZE_VENDOR``, ../shared/vendor."""
        candidates: list[Path] = []
        for value in (explicit, os.environ.get(self.env_var)):
            if value:
                candidates.append(Path(value).expanduser())
        if self.tarball:
            folders = [os.environ.get("SLAMSQUEEZE_VENDOR")]
            if os.environ.get("SLAMSQUEEZE_DATA"):
                folders.append(str(Path(os.environ["SLAMSQUEEZE_DATA"]).parent / "vendor"))
            top = resources.checkout()
            if top is not None:
                folders.append(str(top.parent / "shared" / "vendor"))
            candidates += [Path(f).expanduser() / self.tarball for f in folders if f]
        return next((c for c in candidates if c.is_file()), None)

    def where_to_get(self) -> str:
        how = []
        if self.sha256:
            how.append(f"the source tarball {self.tarball} (SHA-256 {self.sha256[:12]}...) was not found: put it in "
                       f"../shared/vendor beside the checkout, or point {self.env_var} (or SLAMSQUEEZE_VENDOR, a "
                       f"folder) at it, or pass --tarball to slamsqueeze build {self.name}")
        if self.git is not None:
            how.append(f"`slamsqueeze build {self.name}` fetches {self.git_url()} at {self.git.commit[:12]} with git "
                       f"(a mirror: {MIRROR_ENV} or {self.git_env_var})")
        return "; or ".join(how) or f"{self.name} pins no sources"

    def missing(self, cache_dir: Path | None = None) -> str | None:
        """None when the library is built, else what is missing and the command that builds it."""
        if self.built(cache_dir):
            return None
        folder = self.folder(cache_dir)
        if self.tree is not None:
            return (f"{self.name} is not built for the tree {self.tree} as it is now ({self.tree_id}) in {folder}: "
                    f"run `slamsqueeze build {self.name} --source {self.tree}`")
        how = f"`slamsqueeze build {self.name}`" + (f" (about {self.minutes})" if self.minutes else "")
        if self.find_tarball() is None and not self.source_dir(cache_dir).is_dir():
            if self.git is None:
                return f"{self.name} is not built in {folder}, and {self.where_to_get()}"
            return (f"{self.name} is not built in {folder}: run {how}, which fetches {self.git_url()} at "
                    f"{self.git.commit[:12]} with git (no source tarball {self.tarball or ''} here)")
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
            tree = f" --source {self.library.tree}" if self.library.tree is not None else ""
            return (f"the {self.library.name} runner is not built for these sources ({self.binary(cache_dir)}): "
                    f"run `slamsqueeze build {self.library.name}{tree}` (the library is built; about a minute)")
        return None


def select(library: CmakeProject, runner: RunnerProject,
           tree: str | Path | None = None) -> tuple[CmakeProject, RunnerProject]:
    """The library and runner for a local checkout ``tree`` (keyed by its content now), or the pinned ones."""
    if tree is None or str(tree) == "":
        return library, runner
    lib = library.with_tree(tree)
    return lib, dataclasses.replace(runner, library=lib)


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


def _plan(project: CmakeProject, cache_dir: Path | None, tarball: str | Path | None, fetch: bool) -> tuple[str, str]:
    """(key, how the sources get there: "tarball" or "git") for building ``project`` now."""
    if fetch:
        if project.git_key is None:
            raise BuildError(f"{project.name} pins no git source to fetch")
        return project.git_key, "git"
    if tarball is not None and project.tarball_key is not None:
        return project.tarball_key, "tarball"
    candidates = project._candidates()
    for test in (lambda f: (f / "install" / STAMP).is_file(), lambda f: (f / "src").is_dir()):
        for key, how in candidates:
            if test(project._folder_for(key, cache_dir)):
                return key, how
    if project.tarball_key is not None and project.find_tarball(tarball) is not None:
        return project.tarball_key, "tarball"
    if project.git_key is not None:
        return project.git_key, "git"
    raise SourcesMissing(project.where_to_get())


def _unpack(project: CmakeProject, folder: Path, tarball: str | Path | None, log: Log) -> dict:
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
    _move_in(tmp, folder / "src")
    return {"tarball_sha256": project.sha256}


def _fetch(project: CmakeProject, folder: Path, log: Log) -> dict:
    assert project.git is not None
    url = project.git_url()
    tmp = folder / f"src.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    started = time.monotonic()
    try:
        fetch_git(project.git, tmp / project.top, url=url, log=log)
    except BuildError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, SourcesMissing) and project.sha256:
            raise SourcesMissing(f"{exc}; offline, the pinned source tarball {project.tarball} (SHA-256 "
                                 f"{project.sha256[:12]}...) builds it: in ../shared/vendor, {project.env_var} or "
                                 "--tarball") from None
        raise
    fetched_s = round(time.monotonic() - started, 1)
    log(f"fetched {url} at {project.git.commit} and {len(project.git.submodules)} submodule(s) in {fetched_s} s, "
        "every HEAD the pinned commit")
    _move_in(tmp, folder / "src")
    return {"git": url, "commit": project.git.commit,
            "submodules": {s.path: s.commit for s in project.git.submodules}, "fetch_s": fetched_s}


def _move_in(tmp: Path, src: Path) -> None:
    src.mkdir(exist_ok=True)
    for entry in tmp.iterdir():
        os.replace(entry, src / entry.name)
    tmp.rmdir()


def _stamp(install: Path, project: CmakeProject, key: str, origin: dict, started: float) -> None:
    (install / STAMP).write_text(json.dumps({
        "name": project.name, **origin, "flags": " ".join(project.flags), "key": key,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "last_build_s": round(time.monotonic() - started, 1),
    }, indent=2))


def build_library(project: CmakeProject, cache_dir: Path | None = None, tarball: str | Path | None = None,
                  jobs: int | None = None, log: Log = print, fetch: bool = False) -> Path:
    """Unpack or fetch, configure, build and install ``project`` into its cache folder; returns the install dir.

    Safe to repeat: an unpacked tree is reused and CMake/make only redo what
    changed, so on a finished folder this is a configure and a no-op make.
    A local checkout (``project.tree``) whose state is already installed is
    not even configured ("up to date").
    """
    if project.tree is not None:
        return _build_tree(project, cache_dir, jobs, log)
    key, how = _plan(project, cache_dir, tarball, fetch)
    folder = project._folder_for(key, cache_dir)
    folder.mkdir(parents=True, exist_ok=True)
    with _locked(folder / ".build.lock"):
        src = folder / "src" / project.source
        stamp = folder / "install" / STAMP
        origin = json.loads(stamp.read_text()) if stamp.is_file() else {}
        if not src.is_dir():
            origin = _unpack(project, folder, tarball, log) if how == "tarball" else _fetch(project, folder, log)
        elif how == "tarball":
            origin = {"tarball_sha256": project.sha256}
        else:
            origin = {k: origin[k] for k in ("git", "commit", "submodules", "fetch_s") if k in origin} or {
                "commit": project.git.commit if project.git else None}
        for rel in project.placeholders:
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            (src / rel).touch(exist_ok=True)
        log_file = folder / "build.log"
        install = folder / "install"
        started = time.monotonic()
        _run(["cmake", "-S", str(src), "-B", str(folder / "build"), *project.flags,
              f"-DCMAKE_INSTALL_PREFIX={install}"], log_file, log)
        _run(["make", "-C", str(folder / "build"), f"-j{_jobs(jobs)}"], log_file, log)
        _run(["make", "-C", str(folder / "build"), "install"], log_file, log)
        _stamp(install, project, key, origin, started)
    return install


def _build_tree(project: CmakeProject, cache_dir: Path | None, jobs: int | None, log: Log) -> Path:
    """A local checkout: out-of-tree build in its shared build folder, installed per state (key)."""
    assert project.tree is not None
    build_dir = project.tree_build_dir(cache_dir)
    with _locked(build_dir.parent / ".build.lock"):
        if project.built(cache_dir):
            log(f"{project.name}: up to date: {project.tree} ({project.tree_id}) is built in {project.folder(cache_dir)}")
            return project.install_dir(cache_dir)
        src = project.source_dir(cache_dir)
        for rel in project.placeholders:
            if not (src / rel).exists():
                log(f"creating the empty placeholder {src / rel} (the build needs the file, not its content)")
                (src / rel).parent.mkdir(parents=True, exist_ok=True)
                (src / rel).touch()
        started = time.monotonic()
        log_file = build_dir.parent / "build.log"

        def configure(p: CmakeProject) -> None:
            p.folder(cache_dir).mkdir(parents=True, exist_ok=True)
            _run(["cmake", "-S", str(src), "-B", str(build_dir), *p.flags,
                  f"-DCMAKE_INSTALL_PREFIX={p.install_dir(cache_dir)}"], log_file, log)

        configure(project)
        # a configure step may write into the tree (OKVIS2 copies patched CMakeLists into its submodules):
        # the state that gets built is the one after it
        now = project.with_tree(project.tree)
        if now.key != project.key:
            log(f"the configure step changed the tree ({project.tree_id} -> {now.tree_id})")
            if now.built(cache_dir):
                log(f"{project.name}: up to date: {now.tree} ({now.tree_id}) is built in {now.folder(cache_dir)}")
                return now.install_dir(cache_dir)
            configure(now)
        _run(["make", "-C", str(build_dir), f"-j{_jobs(jobs)}"], log_file, log)
        _run(["make", "-C", str(build_dir), "install"], log_file, log)
        after = now.with_tree(now.tree)  # type: ignore[arg-type]
        if after.key != now.key:
            raise BuildError(f"{now.tree} changed while it was built ({now.tree_id} -> {after.tree_id}): "
                             "its install is not stamped; build again")
        _stamp(now.install_dir(cache_dir), now, now.key,
               {"tree": now.tree, "tree_id": now.tree_id, "build_dir": str(build_dir)}, started)
        return now.install_dir(cache_dir)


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


def build_system(library: CmakeProject, runner: RunnerProject, cache_dir: Path, tarball: str | Path | None = None,
                 jobs: int | None = None, source: str | Path | None = None, fetch: bool = False,
                 log: Log = print) -> Path:
    """The library (pinned, or the local checkout ``source``) and its runner; returns the runner."""
    library, runner = select(library, runner, source)
    if library.tree is not None and (tarball is not None or fetch):
        raise BuildError("--source builds a local checkout: it takes neither --tarball nor --fetch")
    install = build_library(library, cache_dir, tarball=tarball, jobs=jobs, log=log, fetch=fetch)
    if library.tree is not None:
        # the configure step may have moved the tree to another state: the runner goes with what was installed
        library, runner = select(library, runner, library.tree)
        if library.install_dir(cache_dir) != install:
            raise BuildError(f"{library.tree} changed after it was built: build again")
    return build_runner(runner, cache_dir, jobs=jobs, log=log)
