"""Container images for the Podman runtime, made offline: ``slamsqueeze containers build [NAME]``.

No container registry is reachable on many lab machines, so nothing is
pulled. The base image is a Debian root file system made by ``mmdebstrap``
from the host's own apt sources and ``podman import``-ed; each system's image
is ``containers/<name>/Containerfile`` built on it, with its Debian libraries
from apt and its Python wheels from PyPI (pinned to the versions this host
runs, so a container run and a local run use the same code), over the host's
network.

Every image carries a ``slamsqueeze.hash`` label: a hash of what went into
it (the base's packages, the Containerfile, the pinned requirements). A build
whose hash is already there is skipped; a run whose image has another hash
skips with "out of date", so a run never uses an image that does not match
its Containerfile. The package's own code is not in any image (it is
bind-mounted read-only, see ``podman``), so code changes need no rebuild.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from pytest_slamsqueeze import resources
from pytest_slamsqueeze.run.podman import IMAGE_PREFIX, INSTALL_HINT, podman_bin

CONTAINERS = resources.CONTAINERS
BASE = "base"
HASH_LABEL = "slamsqueeze.hash"
BUILD_CA = "/run/slamsqueeze-host-ca.crt"


def _lines(path: Path) -> list[str]:
    if not path.is_file():
        return []
    return [ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines() if ln.split("#", 1)[0].strip()]


def codename() -> str:
    try:
        for line in Path("/etc/os-release").read_text().splitlines():
            if line.startswith("VERSION_CODENAME="):
                return line.split("=", 1)[1].strip().strip('"') or "bookworm"
    except OSError:
        pass
    return "bookworm"


def names() -> list[str]:
    """The systems with a Containerfile, base first."""
    if not CONTAINERS.is_dir():
        return []
    found = sorted(p.parent.name for p in CONTAINERS.glob("*/Containerfile"))
    return [BASE] + [n for n in found if n != BASE]


def requirements(name: str) -> list[str]:
    """``containers/<name>/requirements.txt`` with each package pinned to the host's version."""
    out = []
    for req in _lines(CONTAINERS / name / "requirements.txt"):
        if any(op in req for op in "=<>~!"):
            out.append(req)
            continue
        try:
            out.append(f"{req}=={metadata.version(req)}")
        except metadata.PackageNotFoundError:
            out.append(req)
    return out


def content_hash(name: str) -> str:
    h = hashlib.sha256()
    h.update(f"base {codename()} {' '.join(_lines(CONTAINERS / BASE / 'debs.txt'))}\n".encode())
    if name != BASE:
        h.update((CONTAINERS / name / "Containerfile").read_bytes())
        h.update(" ".join(requirements(name)).encode())
    return h.hexdigest()[:16]


def image(name: str) -> str:
    return IMAGE_PREFIX + name


def built_hash(name: str, exe: str | None = None) -> str | None:
    exe = exe or podman_bin()
    if exe is None:
        return None
    res = subprocess.run([exe, "image", "inspect", "--format", f'{{{{index .Labels "{HASH_LABEL}"}}}}', image(name)],
                         capture_output=True, text=True, timeout=60)
    return res.stdout.strip() if res.returncode == 0 else None


def status(name: str) -> str | None:
    """None when the image is built from its current Containerfile, else why it cannot be used."""
    have = built_hash(name)
    if have is None:
        return f"container image {image(name)} is not built (slamsqueeze containers build {name})"
    if CONTAINERS.is_dir() and (CONTAINERS / name / "Containerfile").is_file() and have != content_hash(name):
        return (f"container image {image(name)} is out of date: its Containerfile or pinned requirements changed "
                f"(slamsqueeze containers build {name})")
    return None


@dataclass
class Built:
    name: str
    action: str  # built | up to date | failed
    seconds: float
    detail: str = ""

    def line(self) -> str:
        return f"{image(self.name)}: {self.action} ({self.seconds:.0f} s){': ' + self.detail if self.detail else ''}"


def _run(cmd: list[str], log: Path) -> None:
    with open(log, "ab") as fh:
        fh.write(("$ " + " ".join(cmd) + "\n").encode())
        fh.flush()
        res = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    if res.returncode != 0:
        tail = log.read_text(errors="replace").splitlines()[-5:]
        raise RuntimeError(f"{cmd[0]} {cmd[1]} exited {res.returncode}: " + " | ".join(tail))


def build_base(exe: str, log: Path) -> None:
    mm = shutil.which("mmdebstrap")
    if mm is None:
        raise RuntimeError(f"mmdebstrap is not installed ({INSTALL_HINT})")
    debs = _lines(CONTAINERS / BASE / "debs.txt")
    with tempfile.TemporaryDirectory(prefix="slamsqueeze-base-") as tmp:
        tar = str(Path(tmp) / "rootfs.tar")
        # no mirror argument: mmdebstrap uses the host's apt sources, so it works wherever apt does
        _run([mm, "--variant=minbase", "--include=" + ",".join(debs), codename(), tar], log)
        _run([exe, "import", "--change", f"LABEL {HASH_LABEL}={content_hash(BASE)}",
              "--change", 'CMD ["/bin/sh"]', tar, image(BASE)], log)


def host_ca_bundle() -> str | None:
    """The CA bundle the host's pip trusts (a lab's TLS-inspecting proxy signs PyPI with its own CA)."""
    import ssl

    for candidate in (os.environ.get("PIP_CERT"), os.environ.get("SSL_CERT_FILE"),
                      os.environ.get("REQUESTS_CA_BUNDLE"), ssl.get_default_verify_paths().cafile,
                      "/etc/ssl/certs/ca-certificates.crt"):
        if candidate and os.path.isfile(candidate):
            return candidate
    return None


def build_system(exe: str, name: str, log: Path) -> None:
    folder = CONTAINERS / name
    cmd = [exe, "build", "--network", "host", "--pull=never", "--label", f"{HASH_LABEL}={content_hash(name)}",
           "--build-arg", f"BASE={image(BASE)}", "--build-arg", "PIP_PACKAGES=" + " ".join(requirements(name))]
    ca = host_ca_bundle()
    if ca:  # mounted for the build only: pip trusts what the host trusts, the image keeps its own CAs
        cmd += ["--volume", f"{ca}:{BUILD_CA}:ro", "--build-arg", f"HOST_CA={BUILD_CA}"]
    _run(cmd + ["--tag", image(name), "--file", str(folder / "Containerfile"), str(folder)], log)


def build(name: str, force: bool = False, log: Path | None = None) -> Built:
    exe = podman_bin()
    started = time.monotonic()
    if exe is None:
        return Built(name, "failed", 0.0, f"podman is not installed ({INSTALL_HINT})")
    if name not in names():
        return Built(name, "failed", 0.0, f"no containers/{name}/Containerfile (known: {', '.join(names())})")
    if not force and built_hash(name, exe) == content_hash(name):
        return Built(name, "up to date", time.monotonic() - started)
    if log is None:  # one file per build, in the cache beside the other build logs: never a shared /tmp name
        from pytest_slamsqueeze.run.build import default_cache

        log = default_cache() / "containers" / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    log.write_text("")
    try:
        if name == BASE:
            build_base(exe, log)
        else:
            build_system(exe, name, log)
    except (RuntimeError, OSError) as exc:
        return Built(name, "failed", time.monotonic() - started, f"{exc} (log: {log})")
    return Built(name, "built", time.monotonic() - started)


def containers_main(argv: list[str] | None = None) -> int:
    """``slamsqueeze containers``: build the Podman images (``build [NAME ...]``) or list them."""
    ap = argparse.ArgumentParser(prog="slamsqueeze containers", description=containers_main.__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build", help="build the base image and each named system's image (default: all)")
    b.add_argument("names", nargs="*", help=f"images to build (known: {', '.join(names()) or 'none'})")
    b.add_argument("--force", action="store_true", help="rebuild even when the image is up to date")
    sub.add_parser("list", help="each image and whether it is built and current")
    args = ap.parse_args(argv)
    if args.command == "list":
        for n in names():
            print(f"{image(n)}: {status(n) or 'built, up to date (' + content_hash(n) + ')'}")
        return 0
    wanted = args.names or names()
    if any(n != BASE for n in wanted) and BASE not in wanted:
        wanted = [BASE] + wanted  # every image is built on the base
    failed = False
    for n in wanted:
        report = build(n, force=args.force and n in (args.names or wanted))
        print(f"slamsqueeze containers: {report.line()}", flush=True)
        if report.action == "failed":
            failed = True
            if n == BASE:
                break
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(containers_main())
