"""GPU caps: memory and compute through HAMi-core, memory through PyTorch where HAMi-core is absent.

cgroups cannot limit a GPU, so the paper caps GPU memory and compute with
HAMi-core (github.com/Project-HAMi/HAMi-core): ``LD_PRELOAD=libvgpu.so`` in
the runner's environment puts it between the CUDA runtime and the driver,
where it refuses allocations past ``CUDA_DEVICE_MEMORY_LIMIT`` and delays
kernel launches to hold ``CUDA_DEVICE_SM_LIMIT`` per cent of the SMs.

What HAMi-core's source says, and what this module does about it:

- Limits are read once, by the first process that creates the *shared
  region*, an mmap'd file (``CUDA_DEVICE_MEMORY_SHARED_CACHE``, default
  ``/tmp/cudevshr.cache``); a later process whose environment disagrees only
  logs "Limit inconsistency" and lives with the file's limits, and all
  processes that share the file share one memory budget. So every run gets a
  fresh cache file of its own under its run folder: runs neither inherit an
  earlier run's limits nor share its accounting, and the runner's child
  processes do share the run's budget, as they should.
- Releases that serialise their start-up through ``/tmp/vgpulock/lock``
  (hard-coded) loop forever ("unified_lock locked, waiting 1 second") when the
  directory is missing, and older ones take the lock by ``O_CREAT|O_EXCL``,
  so a process killed during start-up leaves a lock that costs the next one
  a minute. ``hami_env`` creates the directory (mode 1777, as HAMi's device
  plugin does) and removes a lock file that nobody holds and that is older
  than any start-up.
- Values: the memory limit is digits with an optional k/m/g suffix (we write
  whole MB, ``4096m``); an SM limit of 0 or >= 100 means "no limit", so a
  cap must be 1..99 to do anything (100 is accepted and means uncapped).
  Throttling is governed by ``GPU_CORE_UTILIZATION_POLICY`` (default: a switch
  in the shared region that HAMi's node monitor may turn off when it sees
  no contention); a benchmark's cap must hold regardless, so an SM cap sets
  ``force``.
- The shared region records the limits HAMi-core actually enforces, so
  ``read_back`` reads them from the run's cache file: a cap that did not take
  is seen without a GPU call from the pytest process.

Without HAMi-core, a PyTorch-based system can still have its memory capped
by ``torch.cuda.set_per_process_memory_fraction``: ``torch_fallback_env``
computes the fraction from the cap and the device's total memory (NVML), and
the runner calls ``apply_torch_fallback()`` at start. That cap covers only
PyTorch's caching allocator (not the CUDA context or other libraries), so
results mark it "torch fallback", never "hami".

Nothing here touches a GPU at import; without one, every question gets a
reason that starts with "no GPU:".
"""

from __future__ import annotations

import fcntl
import json
import os
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from pytest_slamsqueeze.core import capkinds
from pytest_slamsqueeze.core.files import write_json_atomic

HAMI_LOCK_DIR = Path("/tmp/vgpulock")  # hard-coded in HAMi-core's src/utils.c (unified_lock)
HAMI_LOCK_NAME = "lock"
HAMI_DEFAULT_CACHE = Path("/tmp/cudevshr.cache")  # MULTIPROCESS_SHARED_REGION_CACHE_DEFAULT
HAMI_CACHE_NAME = "cudevshr.cache"
#: a start-up holds the lock for a few seconds at most; an older, unheld lock is stale
LOCK_STALE_S = 60.0
SHARED_REGION_MAGIC = 19920718  # MULTIPROCESS_SHARED_REGION_MAGIC_FLAG
CUDA_DEVICE_MAX_COUNT = 16

TORCH_FRACTION_ENV = "SLAMSQUEEZE_TORCH_MEMORY_FRACTION"
TORCH_CAP_MB_ENV = "SLAMSQUEEZE_TORCH_MEMORY_MB"
GPU_CAP_REPORT_ENV = "SLAMSQUEEZE_GPU_CAP_REPORT"
GPU_CAP_REPORT_NAME = "gpu_cap.json"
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


# --------------------------------------------------------------------------- the host


@dataclass
class GpuDevice:
    index: int
    name: str
    uuid: str
    total_mb: float


def _nvml() -> Any:
    import pynvml

    pynvml.nvmlInit()
    return pynvml


def _text(x: Any) -> str:
    return x.decode() if isinstance(x, bytes) else str(x)


@dataclass
class GpuCapSupport:
    """What this host offers for GPU caps: NVML and its devices, or why not."""

    devices: list[GpuDevice] = field(default_factory=list)
    reason: str = ""  # why there is no GPU, "" when there is one

    @property
    def available(self) -> bool:
        return bool(self.devices)

    @classmethod
    def detect(cls) -> "GpuCapSupport":
        try:
            nv = _nvml()
        except Exception as exc:  # ImportError, NVMLError_LibraryNotFound, NVMLError_DriverNotLoaded
            return cls(reason=f"no GPU: NVML is not available ({type(exc).__name__}: {exc})")
        try:
            devices = []
            for i in range(nv.nvmlDeviceGetCount()):
                h = nv.nvmlDeviceGetHandleByIndex(i)
                devices.append(GpuDevice(index=i, name=_text(nv.nvmlDeviceGetName(h)),
                                         uuid=_text(nv.nvmlDeviceGetUUID(h)),
                                         total_mb=nv.nvmlDeviceGetMemoryInfo(h).total / 2**20))
        except Exception as exc:
            return cls(reason=f"no GPU: NVML failed to list devices ({type(exc).__name__}: {exc})")
        finally:
            try:
                nv.nvmlShutdown()
            except Exception:
                pass
        return cls(devices=devices, reason="" if devices else "no GPU: NVML reports no device")

    def visible_device(self, environ: Mapping[str, str] | None = None) -> GpuDevice | None:
        """The device a CUDA program sees as device 0, honouring ``CUDA_VISIBLE_DEVICES``."""
        if not self.devices:
            return None
        env = os.environ if environ is None else environ
        first = env.get("CUDA_VISIBLE_DEVICES", "").split(",")[0].strip()
        if first == "":
            return self.devices[0]
        if first.isdigit():
            return next((d for d in self.devices if d.index == int(first)), None)
        return next((d for d in self.devices if d.uuid.startswith(first) or first in d.uuid), None)

    def reason_for(self, caps: Mapping[str, Any], hami_lib: str | os.PathLike[str] | None,
                   torch_fallback: bool = False) -> str | None:
        """Why these caps cannot be given here, or None when they can.

        A missing GPU or a missing HAMi-core is a reason (the test skips); a
        bad value or a wrong library path raises ``GpuCapError`` (the test
        fails), because a misconfiguration must not pass as a skip.
        """
        g = gpu_caps(caps)
        if not g:
            return None
        if hami_lib is not None and str(hami_lib) != "":
            check_hami_lib(hami_lib)
        if not self.available:
            return self.reason
        if hami_lib is not None and str(hami_lib) != "":
            return None
        if torch_fallback and "gpu_sm_pct" not in g:
            return None
        if torch_fallback:
            return f"a GPU compute cap (gpu_sm_pct) needs HAMi-core; PyTorch can only cap memory: {HAMI_HINT}"
        return f"GPU caps need HAMi-core: {HAMI_HINT}"

    def mode(self, caps: Mapping[str, Any], hami_lib: str | os.PathLike[str] | None,
             torch_fallback: bool = False) -> str | None:
        """How the caps would be enforced: "hami", "torch fallback", or None (none requested, or impossible)."""
        if not gpu_caps(caps) or self.reason_for(caps, hami_lib, torch_fallback) is not None:
            return None
        return "hami" if hami_lib else "torch fallback"


def gpu_reason(caps: Mapping[str, Any], hami_lib: str | os.PathLike[str] | None, *,
               torch_fallback: bool = False, support: GpuCapSupport | None = None) -> str | None:
    """``GpuCapSupport.reason_for`` on this host (detected once per call unless ``support`` is given)."""
    if not gpu_caps(caps):
        return None
    return (support or GpuCapSupport.detect()).reason_for(caps, hami_lib, torch_fallback)


# --------------------------------------------------------------------------- PyTorch fallback


def torch_fraction(cap_mb: float, total_mb: float) -> float:
    """The share of the device's memory that the cap allows, at most 1."""
    if not total_mb > 0:
        raise GpuCapError(f"device total memory must be > 0 MB, got {total_mb!r}")
    if not cap_mb > 0:
        raise GpuCapError(f"gpu_memory_mb must be > 0, got {cap_mb!r}")
    return min(1.0, cap_mb / total_mb)


def torch_fallback_env(caps: Mapping[str, Any], total_mb: float | None = None, run_dir: Path | None = None,
                       support: GpuCapSupport | None = None) -> dict[str, str]:
    """The runner's environment for capping PyTorch's memory (empty without a memory cap).

    ``total_mb`` is the device's memory; by default NVML's figure for the
    device the runner will see as cuda:0.
    """
    g = gpu_caps(caps)
    if "gpu_memory_mb" not in g:
        return {}
    if total_mb is None:
        sup = support or GpuCapSupport.detect()
        dev = sup.visible_device()
        if dev is None:
            raise GpuCapError(sup.reason or "no GPU: CUDA_VISIBLE_DEVICES names no device NVML knows")
        total_mb = dev.total_mb
    env = {TORCH_FRACTION_ENV: f"{torch_fraction(g['gpu_memory_mb'], total_mb):.6f}",
           TORCH_CAP_MB_ENV: str(g["gpu_memory_mb"])}
    if run_dir is not None:
        env[GPU_CAP_REPORT_ENV] = str(Path(run_dir) / GPU_CAP_REPORT_NAME)
    return env


def apply_torch_fallback(environ: Mapping[str, str] | None = None) -> dict[str, Any] | None:
    """Called by the runner at start: cap PyTorch's allocator if the orchestrator asked for it.

    Returns (and writes to ``$SLAMSQUEEZE_GPU_CAP_REPORT``) what was done, so
    results mark the cap "torch fallback" and say whether it took; None when
    no fallback was asked for. torch is imported only when it was.
    """
    env = os.environ if environ is None else environ
    text = env.get(TORCH_FRACTION_ENV)
    if not text:
        return None
    out: dict[str, Any] = {"mode": "torch fallback", "applied": False}
    try:
        fraction = float(text)
        if not 0.0 < fraction <= 1.0:
            raise ValueError
    except ValueError:
        out["reason"] = f"{TORCH_FRACTION_ENV}={text!r} is not a fraction within (0, 1]"
        return _report_cap(out, env)
    out["fraction"] = fraction
    cap_mb = env.get(TORCH_CAP_MB_ENV)
    out["cap_mb"] = int(cap_mb) if cap_mb and cap_mb.isdigit() else None
    try:
        import torch
    except ImportError as exc:
        out["reason"] = f"torch is not installed in the runner's environment ({exc})"
        return _report_cap(out, env)
    if not torch.cuda.is_available():
        out["reason"] = f"torch {torch.__version__} sees no CUDA device"
        return _report_cap(out, env)
    devices = []
    for i in range(torch.cuda.device_count()):
        total = torch.cuda.get_device_properties(i).total_memory
        # the cap in MB is exact on every visible device; the fraction was computed for cuda:0
        f = min(1.0, out["cap_mb"] * 2**20 / total) if out["cap_mb"] else fraction
        torch.cuda.set_per_process_memory_fraction(f, i)
        devices.append({"index": i, "fraction": round(f, 6), "total_mb": round(total / 2**20, 1)})
    out.update(applied=True, devices=devices)
    return _report_cap(out, env)


def _report_cap(out: dict[str, Any], env: Mapping[str, str]) -> dict[str, Any]:
    print(f"slamsqueeze: GPU memory cap by torch fallback: {json.dumps(out, sort_keys=True)}", file=sys.stderr)
    path = env.get(GPU_CAP_REPORT_ENV)
    if path:
        write_json_atomic(path, out)
    return out


# --------------------------------------------------------------------------- read back


def read_back(pids: set[int], caps: Mapping[str, Any], *, cache_file: Path | None = None,
              mode: str = "hami", context_allowance_mb: float | None = None) -> dict[str, Any]:
    """What can be verified of the GPU caps now: HAMi-core's recorded limits, and NVML's memory use.

    ``verified`` is True when every check passed, False when one failed (the
    cap did not take: the run is invalid), None when nothing could be checked
    (``reason`` says why). NVML shows only live processes, so call it while
    the runner runs. Under the torch fallback the CUDA context is outside the
    cap, hence ``context_allowance_mb`` (default 1024 MB there, 0 under HAMi,
    which counts the context against the limit).
    """
    g = gpu_caps(caps)
    out: dict[str, Any] = {"mode": mode, "caps": g, "checks": [], "verified": None, "reason": ""}
    if not g:
        out["reason"] = "no GPU caps requested"
        return out
    checks: list[dict[str, Any]] = out["checks"]
    reasons: list[str] = []
    if mode == "hami":
        region = read_shared_region(cache_file) if cache_file is not None else None
        if region is None:
            reasons.append(f"HAMi-core shared region {cache_file} not found or not readable "
                           "(it appears when the runner first calls CUDA)")
        else:
            out["shared_region"] = {"version": region.version, "layout": region.layout,
                                    "memory_limit_mb": region.memory_limit_bytes[0] / 2**20,
                                    "sm_limit_pct": region.sm_limit_pct[0]}
            if "gpu_memory_mb" in g:
                found = region.memory_limit_bytes[0] / 2**20
                checks.append({"check": "HAMi-core memory limit (device 0)", "expected_mb": g["gpu_memory_mb"],
                               "found_mb": found, "ok": found == g["gpu_memory_mb"]})
            if "gpu_sm_pct" in g:
                found_sm = region.sm_limit_pct[0]
                checks.append({"check": "HAMi-core SM limit (device 0)", "expected_pct": g["gpu_sm_pct"],
                               "found_pct": found_sm, "ok": found_sm == g["gpu_sm_pct"]})
    allowance = context_allowance_mb if context_allowance_mb is not None else (0.0 if mode == "hami" else 1024.0)
    try:
        nv = _nvml()
    except Exception as exc:
        reasons.append(f"no GPU: NVML is not available ({type(exc).__name__}: {exc})")
    else:
        try:
            devices = []
            for i in range(nv.nvmlDeviceGetCount()):
                h = nv.nvmlDeviceGetHandleByIndex(i)
                mem = nv.nvmlDeviceGetMemoryInfo(h)
                used = 0.0
                seen = False
                for getter in ("nvmlDeviceGetComputeRunningProcesses", "nvmlDeviceGetGraphicsRunningProcesses"):
                    try:
                        procs = getattr(nv, getter)(h)
                    except nv.NVMLError:
                        continue
                    for p in procs:
                        if p.pid in pids:
                            seen = True
                            used += (p.usedGpuMemory or 0) / 2**20
                devices.append({"index": i, "total_mb": mem.total / 2**20, "used_mb": mem.used / 2**20,
                                "runner_used_mb": used if seen else None})
                if seen and "gpu_memory_mb" in g:
                    limit = g["gpu_memory_mb"] + allowance
                    checks.append({"check": f"runner's GPU memory on device {i} within the cap",
                                   "limit_mb": limit, "found_mb": round(used, 1), "ok": used <= limit})
            out["devices"] = devices
            if not any(d["runner_used_mb"] is not None for d in devices):
                reasons.append("NVML lists none of the runner's processes on a GPU (not started on CUDA yet?)")
        except Exception as exc:
            reasons.append(f"NVML query failed ({type(exc).__name__}: {exc})")
        finally:
            try:
                nv.nvmlShutdown()
            except Exception:
                pass
    if checks:
        out["verified"] = all(c["ok"] for c in checks)
    out["reason"] = "; ".join(reasons)
    return out
