"""HAMi-core: the cap values it takes, its library, its lock, the runner's environment and its shared region."""

from __future__ import annotations

import fcntl
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from pytest_slamsqueeze.core import capkinds


HAMI_LOCK_DIR = Path("/tmp/vgpulock")  # hard-coded in HAMi-core's src/utils.c (unified_lock)
HAMI_LOCK_NAME = "lock"
HAMI_DEFAULT_CACHE = Path("/tmp/cudevshr.cache")  # MULTIPROCESS_SHARED_REGION_CACHE_DEFAULT
HAMI_CACHE_NAME = "cudevshr.cache"
#: a start-up holds the lock for a few seconds at most; an older, unheld lock is stale
LOCK_STALE_S = 60.0
SHARED_REGION_MAGIC = 19920718  # MULTIPROCESS_SHARED_REGION_MAGIC_FLAG
CUDA_DEVICE_MAX_COUNT = 16
HAMI_HINT = "pass --squeeze-hami-lib PATH"


class GpuCapError(ValueError):
    """A GPU cap that cannot be applied as written (bad value, missing or wrong library)."""


# --------------------------------------------------------------------------- values


def gpu_caps(caps: Mapping[str, Any]) -> dict[str, int]:
    """The GPU keys of ``caps``, checked by the cap registry: whole MB >= 1, whole per cent 1..100."""
    out: dict[str, int] = {}
    for key, value in capkinds.of(caps, capkinds.HAMI).items():
        try:
            out[key] = int(capkinds.KINDS[key].check(value))
        except capkinds.CapValueError as exc:
            hint = " (HAMi-core reads 0 as 'no limit')" if key == "gpu_sm_pct" else ""
            raise GpuCapError(f"{exc}{hint}") from None
    return out


def check_hami_lib(lib: str | os.PathLike[str] | None) -> Path:
    """The library as an absolute path, if it is a readable ELF shared object that looks like HAMi-core."""
    if lib is None or str(lib) == "":
        raise GpuCapError(f"GPU caps need HAMi-core: {HAMI_HINT}")
    path = Path(lib).expanduser()
    if not path.exists():
        raise GpuCapError(f"HAMi-core library {path} does not exist ({HAMI_HINT} with the built libvgpu.so)")
    if not path.is_file():
        raise GpuCapError(f"HAMi-core library {path} is not a file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GpuCapError(f"HAMi-core library {path} cannot be read: {exc}") from exc
    # e_ident: \x7fELF; e_type (offset 16, endianness from e_ident[5]) 3 = ET_DYN, a shared object
    if len(data) < 18 or data[:4] != b"\x7fELF":
        raise GpuCapError(f"HAMi-core library {path} is not an ELF shared object (no ELF header)")
    e_type = struct.unpack_from("<H" if data[5] == 1 else ">H", data, 16)[0]
    if e_type != 3:
        raise GpuCapError(f"HAMi-core library {path} is an ELF file but not a shared object (e_type {e_type})")
    if b"CUDA_DEVICE_MEMORY_LIMIT" not in data:
        raise GpuCapError(f"{path} is a shared object but not HAMi-core (it never reads CUDA_DEVICE_MEMORY_LIMIT)")
    return path.resolve()


# --------------------------------------------------------------------------- HAMi-core


def clean_hami_lock(lock_dir: Path = HAMI_LOCK_DIR, stale_after_s: float = LOCK_STALE_S) -> str | None:
    """Make the lock directory usable; remove a lock file nobody holds and no start-up could still own.

    Returns what it did, for the run's notes (None when nothing was needed).
    """
    did = None
    if not lock_dir.is_dir():
        try:
            lock_dir.mkdir(parents=True, exist_ok=True)
            os.chmod(lock_dir, 0o1777)  # every user's processes take the same lock
        except OSError as exc:
            raise GpuCapError(f"HAMi-core needs the directory {lock_dir} (it waits forever without it) "
                              f"and it cannot be created: {exc}") from exc
        did = f"created {lock_dir}"
    elif not os.access(lock_dir, os.W_OK | os.X_OK):
        raise GpuCapError(f"HAMi-core needs to create its lock in {lock_dir}, which this user cannot write "
                          "(make it mode 1777)")
    lock = lock_dir / HAMI_LOCK_NAME
    try:
        age = time.time() - lock.stat().st_mtime
    except FileNotFoundError:
        return did
    if age < stale_after_s:
        return did
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return did
    try:
        try:  # releases that flock() the file: a holder means it is in use, whatever its age
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            return did
        try:
            lock.unlink()
        except OSError as exc:
            raise GpuCapError(f"stale HAMi-core lock {lock} ({age:.0f} s old) cannot be removed: {exc}") from exc
        fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
    return f"removed stale {lock} ({age:.0f} s old)" if did is None else f"{did}; removed stale {lock}"


def hami_cache_path(run_dir: Path) -> Path:
    return Path(run_dir) / "hami" / HAMI_CACHE_NAME


def hami_env(caps: Mapping[str, Any], lib: str | os.PathLike[str] | None, run_dir: Path, *,
             lock_dir: Path = HAMI_LOCK_DIR) -> dict[str, str]:
    """The runner's extra environment for the GPU caps in ``caps`` (empty when there are none).

    Also prepares the files HAMi-core needs: a fresh per-run shared-region
    cache (an old one would impose its old limits) and a usable lock directory.
    """
    g = gpu_caps(caps)
    if not g:
        return {}
    path = check_hami_lib(lib)
    cache = hami_cache_path(run_dir)
    cache.parent.mkdir(parents=True, exist_ok=True)
    for stale in cache.parent.glob(HAMI_CACHE_NAME + "*"):
        stale.unlink()
    clean_hami_lock(lock_dir)
    env = {"LD_PRELOAD": str(path), "CUDA_DEVICE_MEMORY_SHARED_CACHE": str(cache)}
    if "gpu_memory_mb" in g:
        env["CUDA_DEVICE_MEMORY_LIMIT"] = f"{g['gpu_memory_mb']}m"
    if "gpu_sm_pct" in g:
        env["CUDA_DEVICE_SM_LIMIT"] = str(g["gpu_sm_pct"])
        env["GPU_CORE_UTILIZATION_POLICY"] = "force"
    return env


@dataclass
class SharedRegion:
    """The limits HAMi-core recorded in a shared-region cache file."""

    version: str
    layout: str
    memory_limit_bytes: list[int]
    sm_limit_pct: list[int]
    device_num: int


# (name, offset of device_num, offset of limit[]) for the shared_region_t layouts HAMi-core has used on
# 64-bit Linux (sem_t is 32 bytes): the current one; one with a second semaphore (sem_postinit) before
# device_num; a fork's pthread_mutex_t (40 bytes) in place of the semaphore; and the unversioned original.
_LAYOUTS = (("v1-sem", 56, 1600), ("v1-two-sems", 88, 1632), ("v1-mutex", 64, 1608), ("v0", 48, 1592))


def read_shared_region(path: Path) -> SharedRegion | None:
    """Parse the limits from a cache file; None if it is missing, uninitialised or of an unknown layout."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(4096)
    except OSError:
        return None
    if len(data) < 2048 or struct.unpack_from("<i", data, 0)[0] != SHARED_REGION_MAGIC:
        return None
    major, minor = struct.unpack_from("<II", data, 4)
    n = CUDA_DEVICE_MAX_COUNT
    for name, dev_off, lim_off in _LAYOUTS:
        if name == "v0" and major > 1:  # v0 has sm_init_flag (0 or 1) where later ones have major_version
            continue
        limits = list(struct.unpack_from(f"<{n}Q", data, lim_off))
        sms = list(struct.unpack_from(f"<{n}Q", data, lim_off + 8 * n))
        device_num = struct.unpack_from("<Q", data, dev_off)[0]
        # every sm_limit entry is 0..100 (HAMi-core fills all 16, default 100), device_num at most 16
        if all(s <= 100 for s in sms) and device_num <= n and any(s > 0 for s in sms):
            return SharedRegion(version=f"{major}.{minor}", layout=name, memory_limit_bytes=limits,
                                sm_limit_pct=[int(s) for s in sms], device_num=int(device_num))
    return None
