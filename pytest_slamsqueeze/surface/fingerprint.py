"""What a cell was measured on, as a fingerprint a baseline stores and a comparison checks.

Three parts (``evaluation/baseline.py`` says what each does to a comparison):

* ``identity``: the selected frames (stamps, file names and sizes: cheap to
  take, and any re-encoded or re-cut recording changes them), the ground
  truth (its poses' bytes), the system's name, the sensor, the caps, the
  camera's deadline (rate, buffer, policy, warm-up) and the scenario's
  phases with their workloads;
* ``subject``: the system's version (its packages) and its settings (what
  ``prepare`` returned, with every file and folder named in it replaced by
  its content hash: a cache's or a build's path differs by host, its content
  is what was run);
* ``environment``: cores this process may use, CPU model, kernel.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import platform
from pathlib import Path
from typing import Any

from pytest_slamsqueeze.constraints.caps import available_cores
from pytest_slamsqueeze.datasets.base import FrameRef, Sequence

_FILE_HASHES: dict[tuple[str, int, int], str] = {}


def _sha(data: bytes) -> str:
    return hashlib.sha1(data).hexdigest()[:16]


def file_hash(path: Path) -> str:
    """Content hash of a file, cached per (path, size, mtime) for the session."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    if key not in _FILE_HASHES:
        h = hashlib.sha1()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        _FILE_HASHES[key] = h.hexdigest()[:16]
    return _FILE_HASHES[key]


def selection_hash(frames: list[FrameRef]) -> str:
    h = hashlib.sha1()
    for f in frames:
        h.update(f"{f.stamp:.9f}".encode())
        for name, path in sorted(f.paths.items()):
            try:
                size = Path(path).stat().st_size
            except OSError:
                size = -1
            h.update(f"|{name}:{Path(path).name}:{size}".encode())
    return h.hexdigest()[:16]


def groundtruth_hash(sequence: Sequence) -> str | None:
    try:
        gt = sequence.groundtruth()
    except Exception:  # no ground truth: nothing to hash
        return None
    return _sha(gt.stamps.tobytes() + gt.xyz.tobytes() + gt.quat_wxyz.tobytes())


def folder_hash(path: Path) -> str:
    """Content hash of a folder: each file's path inside it and content hash, in order (symlinks followed)."""
    h = hashlib.sha1()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        h.update(f"{f.relative_to(path)}:{file_hash(f)}|".encode())
    return h.hexdigest()[:16]


def settings_hash(options: dict[str, Any]) -> str:
    """``prepare``'s options with every file or folder named in them replaced by its content hash (paths differ
    by host and by checkout; what is in them is what ran)."""
    def norm(v: Any) -> Any:
        if isinstance(v, str) and len(v) < 4096 and ("/" in v) and Path(v).is_file():
            return f"file:{file_hash(Path(v))}"
        if isinstance(v, str) and len(v) < 4096 and ("/" in v) and Path(v).is_dir():
            return f"dir:{folder_hash(Path(v))}"
        if isinstance(v, dict):
            return {k: norm(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [norm(x) for x in v]
        return v

    return _sha(json.dumps(norm(options), sort_keys=True, default=str).encode())


@functools.lru_cache(maxsize=None)
def system_version(cls: type) -> str:
    """Versions of the adapter's own distribution and of the packages it names in ``versions_of``.

    Cached for the session: ``packages_distributions`` reads every installed
    package's metadata (about 0.3 s, per cell before the cache).
    """
    names = []
    top = cls.__module__.split(".")[0]
    dists = importlib.metadata.packages_distributions().get(top, [])
    names += list(dists)
    names += list(getattr(cls, "versions_of", ()))
    out = []
    for name in dict.fromkeys(names):
        try:
            out.append(f"{name}=={importlib.metadata.version(name)}")
        except importlib.metadata.PackageNotFoundError:
            out.append(f"{name}==?")
    return ", ".join(out) or top


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "processor\t: arm")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _plain(obj: Any) -> Any:
    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) and not isinstance(obj, type) else str(obj)


def fingerprint(system: str, cls: type, options: dict[str, Any], sequence: Sequence, frames: list[FrameRef],
                caps: dict[str, Any], cores: int | None = None, sensor: str | None = None,
                deadline: Any = None, phases: list[Any] | None = None,
                runner: list[str] | None = None) -> dict[str, dict[str, Any]]:
    identity = {
        "dataset": selection_hash(frames),
        "groundtruth": groundtruth_hash(sequence),
        "system": system,
        "caps": json.dumps(caps, sort_keys=True, default=str),
    }
    if sensor is not None:
        identity["sensor"] = sensor
    if deadline is not None:
        identity["deadline"] = json.dumps(_plain(deadline), sort_keys=True, default=str)
    if phases is not None:
        identity["scenario"] = _sha(json.dumps([_plain(p) for p in phases], sort_keys=True, default=str).encode())
    subject = {"system_version": system_version(cls), "settings": settings_hash(options)}
    if runner and Path(runner[0]).is_file():
        # a C++ system's executable: built from a pinned tarball, the pinned commits or a developer's checkout
        # (slamsqueeze build --source), so two builds of one system are two subjects even with equal settings
        subject["runner"] = file_hash(Path(runner[0]))
    return {
        "identity": identity,
        "subject": subject,
        "environment": {"host_cores": cores if cores is not None else available_cores(), "cpu_model": cpu_model(),
                        "kernel": platform.release()},
    }
