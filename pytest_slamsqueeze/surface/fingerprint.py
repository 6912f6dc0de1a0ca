"""What a cell was measured on, as a fingerprint a baseline stores and a comparison checks.

Fields: the selected frames (stamps, file names and sizes: cheap to take, and
any re-encoded or re-cut recording changes them), the ground truth (its
poses' bytes), the system (its reference, the versions of its packages, and
its settings: what ``prepare`` returned, files hashed by content), the caps,
and the host (cores this process may use, CPU model). The run's own options
(rate, capacity, frames) are not in it: the cell id already carries the
constraint, and a changed camera rate is what a comparison is for.
"""

from __future__ import annotations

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


def settings_hash(options: dict[str, Any]) -> str:
    """``prepare``'s options with every file named in them replaced by its content hash (paths differ by host)."""
    def norm(v: Any) -> Any:
        if isinstance(v, str) and len(v) < 4096 and ("/" in v) and Path(v).is_file():
            return f"file:{file_hash(Path(v))}"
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


def fingerprint(system: str, cls: type, options: dict[str, Any], sequence: Sequence, frames: list[FrameRef],
                caps: dict[str, Any], cores: int | None = None) -> dict[str, Any]:
    return {
        "dataset": selection_hash(frames),
        "groundtruth": groundtruth_hash(sequence),
        "system": system,
        "system_version": system_version(cls),
        "settings": settings_hash(options),
        "caps": json.dumps(caps, sort_keys=True, default=str),
        "host_cores": cores if cores is not None else available_cores(),
        "cpu_model": cpu_model(),
    }
