"""GPU caps: HAMi-core's environment and files, the host's reasons, the PyTorch fallback, read-back.

Without a GPU these check what can be checked here: the exact environment
the runner gets, the per-run shared-region file and the lock directory, the
errors for bad values and libraries, the fraction arithmetic, and the parse
of HAMi-core's shared region from a file laid out as HAMi-core writes it.
Tests that need a GPU (or HAMi-core itself) skip with the reason.
"""

from __future__ import annotations

import fcntl
import json
import os
import struct
import sys
import time
import types
from pathlib import Path

import pytest

from pytest_slamsqueeze.constraints import gpu
from pytest_slamsqueeze.constraints.gpu import (GPU_CAP_REPORT_ENV, TORCH_CAP_MB_ENV, TORCH_FRACTION_ENV, GpuCapError,
                                    GpuCapSupport, GpuDevice, apply_torch_fallback, check_hami_lib,
                                    clean_hami_lock, gpu_reason, hami_env, read_back, read_shared_region,
                                    torch_fallback_env)

CAPS = {"gpu_memory_mb": 4096, "gpu_sm_pct": 50}
HOST = GpuCapSupport.detect()
needs_gpu = pytest.mark.skipif(not HOST.available, reason=HOST.reason or "no GPU")


def fake_elf(path: Path, e_type: int = 3, hami: bool = True) -> Path:
    """A little-endian 64-bit ELF header of the given type, with HAMi-core's variable name inside."""
    header = b"\x7fELF" + bytes([2, 1, 1]) + bytes(9) + struct.pack("<HH", e_type, 62)
    path.write_bytes(header + bytes(64) + (b"CUDA_DEVICE_MEMORY_LIMIT\0" if hami else b"other\0"))
    return path


@pytest.fixture
def lib(tmp_path: Path) -> Path:
    return fake_elf(tmp_path / "libvgpu.so")


@pytest.fixture
def lock_dir(tmp_path: Path) -> Path:
    return tmp_path / "vgpulock"


# --------------------------------------------------------------------------- hami_env


def test_hami_env_is_exactly_the_caps_and_the_run_files(lib, tmp_path, lock_dir):
    run = tmp_path / "run"
    env = hami_env(CAPS, lib, run, lock_dir=lock_dir)
    assert env == {
        "LD_PRELOAD": str(lib.resolve()),
        "CUDA_DEVICE_MEMORY_LIMIT": "4096m",
        "CUDA_DEVICE_SM_LIMIT": "50",
        "CUDA_DEVICE_MEMORY_SHARED_CACHE": str(run / "hami" / "cudevshr.cache"),
        "GPU_CORE_UTILIZATION_POLICY": "force",
    }
    assert (run / "hami").is_dir() and not (run / "hami" / "cudevshr.cache").exists()
    assert lock_dir.is_dir() and (lock_dir.stat().st_mode & 0o7777) == 0o1777


def test_each_run_gets_its_own_fresh_cache(lib, tmp_path, lock_dir):
    a = hami_env(CAPS, lib, tmp_path / "a", lock_dir=lock_dir)
    b = hami_env(CAPS, lib, tmp_path / "b", lock_dir=lock_dir)
    assert a["CUDA_DEVICE_MEMORY_SHARED_CACHE"] != b["CUDA_DEVICE_MEMORY_SHARED_CACHE"]
    stale = Path(a["CUDA_DEVICE_MEMORY_SHARED_CACHE"])
    stale.write_bytes(b"old limits")  # a previous attempt of the same run left its region
    hami_env({"gpu_memory_mb": 1024}, lib, tmp_path / "a", lock_dir=lock_dir)
    assert not stale.exists()


def test_memory_only_and_compute_only(lib, tmp_path, lock_dir):
    mem = hami_env({"gpu_memory_mb": 8192}, lib, tmp_path, lock_dir=lock_dir)
    assert mem["CUDA_DEVICE_MEMORY_LIMIT"] == "8192m" and "CUDA_DEVICE_SM_LIMIT" not in mem
    assert "GPU_CORE_UTILIZATION_POLICY" not in mem
    sm = hami_env({"gpu_sm_pct": 25.0}, lib, tmp_path, lock_dir=lock_dir)
    assert sm["CUDA_DEVICE_SM_LIMIT"] == "25" and "CUDA_DEVICE_MEMORY_LIMIT" not in sm


def test_no_gpu_caps_need_nothing(tmp_path, lock_dir):
    assert hami_env({"cpu": 2, "memory_mb": 512}, None, tmp_path, lock_dir=lock_dir) == {}
    assert not lock_dir.exists()


@pytest.mark.parametrize("caps, needle", [
    ({"gpu_memory_mb": 0}, "gpu_memory_mb"),
    ({"gpu_memory_mb": -5}, "gpu_memory_mb"),
    ({"gpu_memory_mb": 1.5}, "gpu_memory_mb"),
    ({"gpu_memory_mb": "4096"}, "gpu_memory_mb"),
    ({"gpu_memory_mb": True}, "gpu_memory_mb"),
    ({"gpu_memory_mb": float("nan")}, "gpu_memory_mb"),
    ({"gpu_sm_pct": 0}, "gpu_sm_pct"),
    ({"gpu_sm_pct": 101}, "gpu_sm_pct"),
    ({"gpu_sm_pct": 33.3}, "gpu_sm_pct"),
])
def test_bad_values_are_errors_naming_the_key(caps, needle, lib, tmp_path, lock_dir):
    with pytest.raises(GpuCapError, match=needle):
        hami_env(caps, lib, tmp_path, lock_dir=lock_dir)
    with pytest.raises(GpuCapError, match=needle):
        gpu_reason(caps, None, support=GpuCapSupport(reason="no GPU: test"))


def test_missing_library_is_named(tmp_path, lock_dir):
    missing = tmp_path / "nowhere" / "libvgpu.so"
    with pytest.raises(GpuCapError, match=f"{missing}.*does not exist"):
        hami_env(CAPS, missing, tmp_path, lock_dir=lock_dir)
    with pytest.raises(GpuCapError, match="--squeeze-hami-lib PATH"):
        hami_env(CAPS, None, tmp_path, lock_dir=lock_dir)


def test_library_must_be_a_hami_shared_object(tmp_path):
    text = tmp_path / "notes.txt"
    text.write_text("not a library")
    with pytest.raises(GpuCapError, match="not an ELF shared object"):
        check_hami_lib(text)
    with pytest.raises(GpuCapError, match="not a shared object"):
        check_hami_lib(fake_elf(tmp_path / "exe", e_type=2))
    with pytest.raises(GpuCapError, match="not a file"):
        check_hami_lib(tmp_path)
    with pytest.raises(GpuCapError, match="not HAMi-core"):
        check_hami_lib(fake_elf(tmp_path / "libother.so", hami=False))
    real = next((p for p in (Path("/lib/x86_64-linux-gnu/libc.so.6"), Path("/usr/lib64/libc.so.6"),
                             Path("/lib/aarch64-linux-gnu/libc.so.6")) if p.exists()), None)
    if real is not None:  # a real shared object, just not HAMi-core
        with pytest.raises(GpuCapError, match="not HAMi-core"):
            check_hami_lib(real)


# --------------------------------------------------------------------------- the lock directory


def test_stale_unheld_lock_is_removed(lock_dir):
    lock_dir.mkdir()
    lock = lock_dir / "lock"
    lock.write_text("")
    old = time.time() - 3600
    os.utime(lock, (old, old))
    assert "removed stale" in clean_hami_lock(lock_dir)
    assert not lock.exists()


def test_recent_or_held_lock_is_kept(lock_dir):
    lock_dir.mkdir()
    lock = lock_dir / "lock"
    lock.write_text("")
    assert clean_hami_lock(lock_dir) is None and lock.exists()  # a start-up may be holding it right now
    old = time.time() - 3600
    os.utime(lock, (old, old))
    with open(lock) as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)  # a release that flock()s it: held, so in use whatever its age
        assert clean_hami_lock(lock_dir) is None
        assert lock.exists()


# --------------------------------------------------------------------------- reasons


def test_this_host_without_a_gpu_says_so():
    if HOST.available:
        pytest.skip(f"this host has a GPU: {HOST.devices[0].name}")
    reason = gpu_reason(CAPS, None)
    assert reason is not None and reason.startswith("no GPU:"), reason
    assert gpu_reason(CAPS, None, torch_fallback=True).startswith("no GPU:")
    assert gpu_reason({"cpu": 1}, None) is None  # nothing GPU-related asked


def test_a_wrong_library_path_is_an_error_even_without_a_gpu(tmp_path):
    with pytest.raises(GpuCapError, match="does not exist"):
        gpu_reason(CAPS, tmp_path / "missing.so", support=GpuCapSupport(reason="no GPU: test"))


def test_reasons_on_a_host_with_a_gpu(lib):
    host = GpuCapSupport(devices=[GpuDevice(0, "NVIDIA H100", "GPU-1234", 81559.0)])
    assert host.reason_for(CAPS, None) == "GPU caps need HAMi-core: pass --squeeze-hami-lib PATH"
    assert host.reason_for(CAPS, lib) is None
    assert host.mode(CAPS, lib) == "hami"
    mem = {"gpu_memory_mb": 4096}
    assert host.reason_for(mem, None, torch_fallback=True) is None
    assert host.mode(mem, None, torch_fallback=True) == "torch fallback"
    why = host.reason_for(CAPS, None, torch_fallback=True)
    assert "gpu_sm_pct" in why and "HAMi-core" in why
    assert host.mode({}, lib) is None


def test_visible_device_follows_cuda_visible_devices():
    host = GpuCapSupport(devices=[GpuDevice(0, "a", "GPU-aaaa", 16384.0), GpuDevice(1, "b", "GPU-bbbb", 81559.0)])
    assert host.visible_device({}).index == 0
    assert host.visible_device({"CUDA_VISIBLE_DEVICES": "1,0"}).index == 1
    assert host.visible_device({"CUDA_VISIBLE_DEVICES": "GPU-bbbb"}).index == 1
    assert host.visible_device({"CUDA_VISIBLE_DEVICES": "7"}) is None


# --------------------------------------------------------------------------- torch fallback


def test_fallback_fraction_from_the_cap_and_the_device_memory(tmp_path):
    env = torch_fallback_env({"gpu_memory_mb": 4096}, total_mb=16384, run_dir=tmp_path)
    assert env == {TORCH_FRACTION_ENV: "0.250000", TORCH_CAP_MB_ENV: "4096",
                   GPU_CAP_REPORT_ENV: str(tmp_path / "gpu_cap.json")}
    assert torch_fallback_env({"gpu_memory_mb": 32768}, total_mb=16384)[TORCH_FRACTION_ENV] == "1.000000"
    host = GpuCapSupport(devices=[GpuDevice(0, "H100", "GPU-1", 81559.0)])
    got = float(torch_fallback_env({"gpu_memory_mb": 8192}, support=host)[TORCH_FRACTION_ENV])
    assert got == pytest.approx(8192 / 81559.0, abs=1e-6)
    assert torch_fallback_env({"gpu_sm_pct": 50}, total_mb=16384) == {}
    with pytest.raises(GpuCapError, match="no GPU"):
        torch_fallback_env({"gpu_memory_mb": 4096}, support=GpuCapSupport(reason="no GPU: test"))


class FakeCuda:
    def __init__(self, totals: list[int]) -> None:
        self.totals = totals
        self.calls: list[tuple[float, int]] = []

    def is_available(self) -> bool:
        return True

    def device_count(self) -> int:
        return len(self.totals)

    def get_device_properties(self, i: int):
        return types.SimpleNamespace(total_memory=self.totals[i])

    def set_per_process_memory_fraction(self, fraction: float, device: int) -> None:
        self.calls.append((fraction, device))


def test_apply_torch_fallback_caps_every_visible_device(tmp_path, monkeypatch):
    cuda = FakeCuda([16 * 2**30, 80 * 2**30])
    monkeypatch.setitem(sys.modules, "torch", types.SimpleNamespace(cuda=cuda, __version__="fake"))
    env = torch_fallback_env({"gpu_memory_mb": 4096}, total_mb=16384, run_dir=tmp_path)
    out = apply_torch_fallback(env)
    assert out["mode"] == "torch fallback" and out["applied"] is True
    assert cuda.calls == [(pytest.approx(0.25), 0), (pytest.approx(0.05), 1)]
    assert json.loads((tmp_path / "gpu_cap.json").read_text())["applied"] is True


def test_apply_torch_fallback_says_why_it_did_not(tmp_path, monkeypatch):
    assert apply_torch_fallback({}) is None  # nothing asked: torch is not even imported
    env = torch_fallback_env({"gpu_memory_mb": 4096}, total_mb=16384, run_dir=tmp_path)
    monkeypatch.setitem(sys.modules, "torch", None)  # import torch raises ImportError
    out = apply_torch_fallback(env)
    assert out["applied"] is False and "torch is not installed" in out["reason"]
    no_cuda = types.SimpleNamespace(cuda=types.SimpleNamespace(is_available=lambda: False), __version__="cpu")
    monkeypatch.setitem(sys.modules, "torch", no_cuda)
    out = apply_torch_fallback(env)
    assert out["applied"] is False and "no CUDA device" in out["reason"]
    assert json.loads((tmp_path / "gpu_cap.json").read_text())["applied"] is False
    assert "not a fraction" in apply_torch_fallback({TORCH_FRACTION_ENV: "1.5"})["reason"]


# --------------------------------------------------------------------------- read back


def write_region(path: Path, limit_mb: int, sm: int, *, dev_off: int = 56, lim_off: int = 1600,
                 version: tuple[int, int] = (1, 2)) -> Path:
    """A shared-region file with the header HAMi-core writes (magic, version, device_num, limits)."""
    buf = bytearray(8192)
    struct.pack_into("<iII", buf, 0, gpu.SHARED_REGION_MAGIC, *version)
    struct.pack_into("<Q", buf, dev_off, 1)
    buf[lim_off - 1536:lim_off - 1536 + 8] = b"GPU-1234"
    struct.pack_into("<16Q", buf, lim_off, *([limit_mb * 2**20] * 16))
    struct.pack_into("<16Q", buf, lim_off + 128, *([sm] * 16))
    path.write_bytes(bytes(buf))
    return path


def test_shared_region_limits_are_read_back(tmp_path):
    region = read_shared_region(write_region(tmp_path / "c.cache", 4096, 50))
    assert region.layout == "v1-sem" and region.version == "1.2" and region.device_num == 1
    assert region.memory_limit_bytes[0] == 4096 * 2**20 and region.sm_limit_pct[0] == 50
    other = read_shared_region(write_region(tmp_path / "d.cache", 2048, 100, dev_off=88, lim_off=1632))
    assert other.layout == "v1-two-sems" and other.memory_limit_bytes[0] == 2048 * 2**20
    (tmp_path / "e.cache").write_bytes(bytes(8192))  # created but never initialised
    assert read_shared_region(tmp_path / "e.cache") is None
    assert read_shared_region(tmp_path / "missing.cache") is None


def test_read_back_verifies_the_recorded_limits(tmp_path):
    good = read_back({os.getpid()}, CAPS, cache_file=write_region(tmp_path / "g.cache", 4096, 50))
    assert good["verified"] is True and len(good["checks"]) == 2
    bad = read_back({os.getpid()}, CAPS, cache_file=write_region(tmp_path / "b.cache", 8192, 100))
    assert bad["verified"] is False  # e.g. an old cache imposed other limits: the run is invalid
    assert [c["ok"] for c in bad["checks"]] == [False, False]
    none = read_back({os.getpid()}, CAPS, cache_file=tmp_path / "missing.cache")
    assert none["verified"] is None and "shared region" in none["reason"]
    if not HOST.available:
        assert "no GPU" in none["reason"]
    assert read_back(set(), {})["reason"] == "no GPU caps requested"


# --------------------------------------------------------------------------- on a GPU


@needs_gpu
def test_fallback_env_uses_this_gpus_memory():
    env = torch_fallback_env({"gpu_memory_mb": 1024})
    dev = HOST.visible_device()
    assert float(env[TORCH_FRACTION_ENV]) == pytest.approx(min(1.0, 1024 / dev.total_mb), abs=1e-6)


@needs_gpu
def test_read_back_sees_nvml_devices():
    out = read_back({os.getpid()}, {"gpu_memory_mb": 1024}, mode="torch fallback")
    assert out["devices"] and out["devices"][0]["total_mb"] > 0
