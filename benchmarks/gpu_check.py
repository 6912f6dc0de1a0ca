"""GPU check for SqueezeGPU and the GPU caps, for a machine with one NVIDIA GPU and PyTorch.

Run from the repository root (under 3 minutes; about one without HAMi-core):

    PYTHONUNBUFFERED=1 PYTHONPATH=. python3 benchmarks/gpu_check.py [--hami-lib PATH] [--out DIR]

1. SqueezeGPU on cuda at duty 0.25 / 0.50 / 0.95 (matmul_n 4096), a few
   seconds each, with NVML's device utilisation sampled every 50 ms beside
   it: the busy share SqueezeGPU reports should match both the duty cycle and
   NVML's figure (NVML counts time with any kernel running, so the two agree
   when one multiplication fills the GPU). The 0.50 run also holds
   ``--vram-mb 1024``, and its NVML memory shows whether that was resident.
2. The PyTorch fallback: a 1 GiB cap through
   ``torch.cuda.set_per_process_memory_fraction`` must refuse a 2 GiB tensor
   and allow a 256 MiB one.
3. With ``--hami-lib``: HAMi-core with a 1 GiB cap must refuse 2 GiB, allow
   256 MiB, report 1 GiB as the device's total, and record the limit in the
   run's shared region; with a 50 % SM cap, SqueezeGPU at duty 1.0 should
   show NVML utilisation near 50 % (against about 100 % uncapped).

``--device cpu`` runs step 1 on the CPU (no NVML figures), to try the script
on a machine without a GPU. Results also go to ``OUT/gpu_check.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pytest_slamsqueeze.constraints.gpu import (GpuCapSupport, hami_cache_path, hami_env, read_shared_region,  # noqa: E402
                                    torch_fallback_env)

ALLOC_PROBE = r"""
import json, os, sys
from pytest_slamsqueeze.constraints.gpu import apply_torch_fallback
applied = apply_torch_fallback()
import torch
out = {"fallback": applied, "total_mb": torch.cuda.mem_get_info()[1] / 2**20}
for mb in (256, 2048):  # 256 MB fits a 1 GiB cap even with the CUDA context counted (HAMi-core counts it)
    try:
        t = torch.empty(mb * 2**20, dtype=torch.uint8, device="cuda")
        t.fill_(1)
        torch.cuda.synchronize()
        out[f"alloc_{mb}mb"] = "ok"
        del t
        torch.cuda.empty_cache()
    except Exception as exc:  # torch.cuda.OutOfMemoryError, or HAMi-core's refusal as a RuntimeError
        out[f"alloc_{mb}mb"] = f"refused: {type(exc).__name__}: {str(exc).splitlines()[0][:160]}"
print("RESULT " + json.dumps(out))
"""


class NvmlSampler:
    """Device utilisation and one process's memory from NVML, every ``interval_s``, on a thread."""

    def __init__(self, interval_s: float = 0.05) -> None:
        self.interval_s = interval_s
        self.util: list[tuple[float, float]] = []
        self.mem_mb: list[float] = []
        self.pid: int | None = None
        self._stop = threading.Event()
        try:
            import pynvml

            pynvml.nvmlInit()
            self.nv = pynvml
            self.h = pynvml.nvmlDeviceGetHandleByIndex(0)
        except Exception as exc:
            self.nv = None
            self.reason = f"{type(exc).__name__}: {exc}"
        self._t = threading.Thread(target=self._loop, daemon=True)

    def _loop(self) -> None:
        while not self._stop.is_set():
            if self.nv is not None:
                try:
                    self.util.append((time.time(), float(self.nv.nvmlDeviceGetUtilizationRates(self.h).gpu)))
                    for p in self.nv.nvmlDeviceGetComputeRunningProcesses(self.h):
                        if p.pid == self.pid and p.usedGpuMemory:
                            self.mem_mb.append(p.usedGpuMemory / 2**20)
                except self.nv.NVMLError:
                    pass
            self._stop.wait(self.interval_s)

    def __enter__(self) -> "NvmlSampler":
        self._t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._t.join(timeout=2)

    def mean_util(self, t0: float, t1: float) -> float | None:
        xs = [u for t, u in self.util if t0 <= t <= t1]
        return round(sum(xs) / len(xs), 1) if xs else None


def env_with_repo(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra or {})
    return env


def squeeze(device: str, duty: float, seconds: float, out: Path, n: int = 4096, vram_mb: int = 0,
            extra_env: dict[str, str] | None = None) -> dict:
    report = out / f"squeeze-{duty:.2f}-{os.getpid()}-{time.monotonic_ns()}.json"
    cmd = [sys.executable, "-m", "pytest_slamsqueeze.constraints.workloads.squeezegpu", "--device", device,
           "--matmul-n", str(n), "--duty-cycle", str(duty), "--vram-mb", str(vram_mb),
           "--duration-s", str(seconds), "--report", str(report)]
    with NvmlSampler() as nv:
        proc = subprocess.Popen(cmd, env=env_with_repo(extra_env), stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)
        nv.pid = proc.pid
        try:
            text, _ = proc.communicate(timeout=seconds + 90)
        except subprocess.TimeoutExpired:
            proc.kill()
            text, _ = proc.communicate()
    try:
        rep = json.loads(report.read_text())
    except (OSError, ValueError):
        rep = {"state": "no report", "log": text[-2000:]}
    # the duty-cycled stretch only (not torch's import and CUDA's start), less NVML's first averaging window
    t1 = rep.get("updated_unix", time.time())
    t0 = t1 - rep.get("elapsed_s", seconds) + 0.5
    rep["nvml_util_mean_pct"] = nv.mean_util(t0, t1) if nv.nv is not None else None
    rep["nvml_mem_peak_mb"] = round(max(nv.mem_mb), 1) if nv.mem_mb else None
    rep["exit_code"] = proc.returncode
    return rep


def alloc_probe(extra_env: dict[str, str]) -> dict:
    proc = subprocess.run([sys.executable, "-c", ALLOC_PROBE], env=env_with_repo(extra_env),
                          capture_output=True, text=True, timeout=120)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    return {"error": f"exit {proc.returncode}", "log": (proc.stdout + proc.stderr)[-2000:]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hami-lib", default=os.environ.get("SLAMSQUEEZE_HAMI_LIB"))
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--matmul-n", type=int, default=4096)
    ap.add_argument("--out", type=Path, default=Path(os.environ.get("OUT") or tempfile.gettempdir()))
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    host = GpuCapSupport.detect()
    results: dict = {"host": {"devices": [d.__dict__ for d in host.devices], "reason": host.reason}}
    print(f"host: {host.devices or host.reason}")
    if args.device != "cpu" and not host.available:
        print(f"gpu_check: {host.reason}; nothing to check (try --device cpu)")
        return 2
    t_all = time.monotonic()

    print("\n1. SqueezeGPU busy share vs NVML utilisation")
    print(f"{'duty':>5} {'busy':>6} {'p5':>6} {'p95':>6} {'GFLOP/s':>9} {'mults':>6} {'NVML %':>7} {'mem MB':>8}")
    rows = []
    for duty in (0.25, 0.50, 0.95):
        rep = squeeze(args.device, duty, args.seconds, out, n=args.matmul_n, vram_mb=1024 if duty == 0.5 else 0)
        rows.append(rep)
        print(f"{duty:>5.2f} {rep.get('busy_share')!s:>6.6} {rep.get('period_share_p5')!s:>6.6} "
              f"{rep.get('period_share_p95')!s:>6.6} {rep.get('gflops')!s:>9.9} {rep.get('multiplications')!s:>6} "
              f"{rep.get('nvml_util_mean_pct')!s:>7} {rep.get('nvml_mem_peak_mb')!s:>8}"
              + ("" if rep.get("exit_code") == 0 else f"  exit {rep.get('exit_code')}: {rep.get('log', '')[-300:]}"))
    results["squeezegpu"] = rows
    if args.device == "cpu":
        print("\n(--device cpu: the cap checks need CUDA and are skipped)")
    else:
        print("\n2. PyTorch fallback, cap 1024 MB")
        fb = alloc_probe(torch_fallback_env({"gpu_memory_mb": 1024}, support=host, run_dir=out))
        results["torch_fallback"] = fb
        print(json.dumps(fb, indent=1))
        ok = fb.get("alloc_256mb") == "ok" and str(fb.get("alloc_2048mb", "")).startswith("refused")
        print(f"   torch fallback cap holds: {ok}")
        if args.hami_lib:
            print(f"\n3a. HAMi-core {args.hami_lib}, cap 1024 MB")
            run_dir = out / "hami-mem"
            env = hami_env({"gpu_memory_mb": 1024}, args.hami_lib, run_dir)
            hm = alloc_probe(env)
            region = read_shared_region(hami_cache_path(run_dir))
            hm["shared_region"] = None if region is None else region.__dict__
            results["hami_memory"] = hm
            print(json.dumps(hm, indent=1)[:3000])
            ok = hm.get("alloc_256mb") == "ok" and str(hm.get("alloc_2048mb", "")).startswith("refused")
            print(f"   HAMi-core memory cap holds: {ok}; device total seen inside: {hm.get('total_mb')} MB")
            print("\n3b. HAMi-core SM cap 50 %: SqueezeGPU at duty 1.0, uncapped then capped")
            free = squeeze("cuda", 1.0, args.seconds, out, n=args.matmul_n)
            capped = squeeze("cuda", 1.0, args.seconds, out, n=args.matmul_n,
                             extra_env=hami_env({"gpu_sm_pct": 50}, args.hami_lib, out / "hami-sm"))
            results["hami_sm"] = {"uncapped": free, "capped": capped}
            for label, rep in (("uncapped", free), ("capped 50%", capped)):
                print(f"   {label:>11}: NVML {rep.get('nvml_util_mean_pct')} %, GFLOP/s {rep.get('gflops')}, "
                      f"busy {rep.get('busy_share')}")
        else:
            print("\n3. HAMi-core: no --hami-lib (or SLAMSQUEEZE_HAMI_LIB) given, skipped")
    results["wall_s"] = round(time.monotonic() - t_all, 1)
    (out / "gpu_check.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"\ndone in {results['wall_s']} s; results in {out / 'gpu_check.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
