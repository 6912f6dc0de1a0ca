"""`slamsqueeze build openvins` from git (no tarball) and from a local checkout (--source), timed.

    .venv/bin/python benchmarks/bench_build_fetch.py [fetch|source|both] [--jobs N] [--work DIR] [--keep]

Both parts start from the vendored ``../shared/vendor/open_vins-*.tar.gz``
(no network here), unpacked into a temporary folder and committed as a git
repository, and build into a fresh cache in that folder (never the user's).

``fetch``: serves that repository with ``git daemon`` on 127.0.0.1 and runs
``slamsqueeze build <pin module>:LocalPin`` with ``SLAMSQUEEZE_GIT_MIRROR``
pointing at it. The commit made here is *not* upstream's 6948812 (no
upstream history, another author and date), so the build cannot be pinned
to OpenVINS's real commit: ``LocalPin`` is ``OpenVins`` with the same
recipe (flags, source folder, runner) but ``git`` pinned to the local
commit and no tarball -- the fetch, the verification of HEAD against the
pin, the build and the stamp are the code ``slamsqueeze build openvins``
runs on a machine without the tarball; only the pinned hash is the
benchmark's. Prints the fetch time, the library's build time (from the
stamp) and the whole command's, and whether the fetched tree holds exactly
the tarball's files.

``source``: ``slamsqueeze build openvins --source <the working tree>``
five times: the first build, again with nothing changed (up to date: no
CMake, no make), after appending a comment to one source file (an
incremental rebuild in the same build folder, into a new install, plus the
runner against it), again (up to date), and after ``git checkout`` of the
file (back to the first key: up to date). Prints each time, key and whether
make ran.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tarfile
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SLAMSQUEEZE = [sys.executable, "-m", "pytest_slamsqueeze.cli"]
GIT_ID = {"GIT_AUTHOR_NAME": "bench", "GIT_AUTHOR_EMAIL": "bench@localhost", "GIT_COMMITTER_NAME": "bench",
          "GIT_COMMITTER_EMAIL": "bench@localhost", "GIT_AUTHOR_DATE": "2025-11-30T00:00:00Z",
          "GIT_COMMITTER_DATE": "2025-11-30T00:00:00Z"}
EDITED = "ov_msckf/src/core/VioManager.cpp"


def git(cwd: Path, *args: str) -> str:
    return subprocess.run(["git", "-c", "init.defaultBranch=main", *args], cwd=cwd, check=True, text=True,
                          capture_output=True, env={**os.environ, **GIT_ID}).stdout.strip()


def make_repository(work: Path) -> tuple[Path, str]:
    """The vendored OpenVINS sources as a one-commit git repository: (its folder, the commit)."""
    tarballs = sorted((REPO.parent / "shared" / "vendor").glob("open_vins-*.tar.gz"))
    if not tarballs:
        sys.exit(f"no open_vins-*.tar.gz in {REPO.parent / 'shared' / 'vendor'}")
    with tarfile.open(tarballs[-1]) as tar:
        tar.extractall(work / "unpacked", filter="tar")
    tree = work / "unpacked" / "open_vins"
    git(tree, "init", "-q")
    git(tree, "add", "-A")
    git(tree, "commit", "-q", "-m", f"OpenVINS as vendored in {tarballs[-1].name}")
    return tree, git(tree, "rev-parse", "HEAD")


def serve(folder: Path) -> tuple[subprocess.Popen, str]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(["git", "daemon", "--export-all", "--reuseaddr", "--listen=127.0.0.1", f"--port={port}",
                             f"--base-path={folder}", str(folder)], stderr=subprocess.DEVNULL)
    for _ in range(100):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc, f"git://127.0.0.1:{port}/"
        time.sleep(0.05)
    proc.kill()
    sys.exit("git daemon did not start")


def slamsqueeze(args: list[str], env: dict[str, str] | None = None) -> tuple[float, str]:
    started = time.monotonic()
    proc = subprocess.run([*SLAMSQUEEZE, *args], cwd=REPO, text=True, capture_output=True,
                          env={**os.environ, **(env or {})})
    took = time.monotonic() - started
    if proc.returncode != 0:
        sys.exit(f"slamsqueeze {' '.join(args)} failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n"
                 f"{proc.stderr[-3000:]}")
    return took, proc.stdout + proc.stderr


def part_fetch(work: Path, tree: Path, commit: str, cache: Path, jobs: list[str]) -> None:
    served = work / "served"
    served.mkdir()
    git(work, "clone", "-q", "--bare", str(tree), str(served / "open_vins.git"))
    pins = work / "pins"
    pins.mkdir()
    (pins / "bench_openvins_pin.py").write_text(textwrap.dedent(f'''
        """OpenVINS's recipe pinned to the commit bench_build_fetch.py made from the vendored tarball."""
        import dataclasses
        from pytest_slamsqueeze.run import build
        from pytest_slamsqueeze.systems.openvins import build as ov
        from pytest_slamsqueeze.systems.openvins.adapter import OpenVins

        LIBRARY = dataclasses.replace(ov.LIBRARY, tarball="", sha256="", git=build.GitSource(ov.GIT.url, {commit!r}))

        class LocalPin(OpenVins):
            library = LIBRARY
            runner_project = dataclasses.replace(ov.RUNNER, library=LIBRARY)
        '''))
    daemon, mirror = serve(served)
    try:
        print(f"fetch: serving {tree} (commit {commit}, not upstream's 69488123: pinned by LocalPin) at {mirror}",
              flush=True)
        took, out = slamsqueeze(["build", "bench_openvins_pin:LocalPin", "--cache", str(cache), *jobs],
                                env={"SLAMSQUEEZE_GIT_MIRROR": mirror, "PYTHONPATH": str(pins)})
    finally:
        daemon.terminate()
        daemon.wait()
    stamp_path = next((cache / "build").glob("openvins-*/install/.slamsqueeze-built.json"))
    stamp = json.loads(stamp_path.read_text())
    sys.path.insert(0, str(REPO))
    from pytest_slamsqueeze.run.build import _files_digest  # noqa: PLC0415

    fetched = stamp_path.parents[1] / "src" / "open_vins"
    same = _files_digest(fetched, set()) == _files_digest(tree, set())
    print(f"fetch: {stamp['git']} at {stamp['commit']} (HEAD verified) in {stamp['fetch_s']} s; library built in "
          f"{stamp['last_build_s']} s; the whole command (fetch, library, runner) {took:.0f} s; key {stamp['key']}")
    print(f"fetch: the fetched tree holds exactly the tarball's files: {'yes' if same else 'NO'}")
    print("fetch: " + out.strip().splitlines()[-1])


def part_source(tree: Path, cache: Path, jobs: list[str]) -> None:
    sys.path.insert(0, str(REPO))
    from pytest_slamsqueeze.systems.openvins.build import LIBRARY  # noqa: PLC0415

    argv = ["build", "openvins", "--source", str(tree), "--cache", str(cache), *jobs]
    edited = tree / EDITED
    rows = []

    def step(what: str) -> None:
        took, out = slamsqueeze(argv)
        key = LIBRARY.with_tree(tree).key
        compiled = sum("Building CXX object" in line for line in out.splitlines())
        ran = "up to date (no make)" if "up to date" in out and "$ make" not in out else f"make ran, {compiled} " \
              "objects compiled"
        rows.append((what, took, key, ran))
        print(f"source: {what:<38} {took:7.1f} s  key {key}  {ran}", flush=True)

    step("first build of the working tree")
    step("again, nothing changed")
    with open(edited, "a") as fh:
        fh.write("\n// an edit by bench_build_fetch.py\n")
    step(f"after editing {EDITED}")
    step("again, nothing changed")
    git(tree, "checkout", "--", EDITED)
    step("after git checkout of the edit")
    assert rows[0][2] == rows[4][2] and rows[2][2] != rows[0][2], "keys: " + ", ".join(r[2] for r in rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", nargs="?", choices=("fetch", "source", "both"), default="both")
    ap.add_argument("--jobs", "-j", type=int, default=None, help="compile jobs (default: every core)")
    ap.add_argument("--work", type=Path, default=None, help="where the temporary folder goes (default: $TMPDIR)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (repository, cache)")
    args = ap.parse_args()
    if shutil.which("git") is None:
        sys.exit("git is needed")
    if args.work is not None:
        Path(args.work).mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bench-build-fetch-", dir=args.work))
    jobs = ["--jobs", str(args.jobs)] if args.jobs else []
    try:
        tree, commit = make_repository(work)
        cache = work / "cache"
        if args.part in ("fetch", "both"):
            part_fetch(work, tree, commit, cache, jobs)
        if args.part in ("source", "both"):
            part_source(tree, cache, jobs)
    finally:
        if args.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
