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

The package: ``hami`` (values, library, lock, environment, shared region),
``support`` (what the host has), ``fallback`` (PyTorch) and ``readback``.
"""

from pytest_slamsqueeze.constraints.gpu.hami import (CUDA_DEVICE_MAX_COUNT, GpuCapError, HAMI_CACHE_NAME,
                                                     HAMI_DEFAULT_CACHE, HAMI_HINT, HAMI_LOCK_DIR, HAMI_LOCK_NAME,
                                                     LOCK_STALE_S, SHARED_REGION_MAGIC, SharedRegion, check_hami_lib,
                                                     clean_hami_lock, gpu_caps, hami_cache_path, hami_env,
                                                     read_shared_region)
from pytest_slamsqueeze.constraints.gpu.support import (GpuCapSupport, GpuDevice, gpu_reason, nvml, nvml_text)
from pytest_slamsqueeze.constraints.gpu.fallback import (GPU_CAP_REPORT_ENV, GPU_CAP_REPORT_NAME, TORCH_CAP_MB_ENV,
                                                         TORCH_FRACTION_ENV, apply_torch_fallback, report_cap,
                                                         torch_fallback_env, torch_fraction)
from pytest_slamsqueeze.constraints.gpu.readback import (read_back)

__all__ = [
    "CUDA_DEVICE_MAX_COUNT", "GPU_CAP_REPORT_ENV", "GPU_CAP_REPORT_NAME", "GpuCapError", "GpuCapSupport",
    "GpuDevice", "HAMI_CACHE_NAME", "HAMI_DEFAULT_CACHE", "HAMI_HINT", "HAMI_LOCK_DIR", "HAMI_LOCK_NAME",
    "LOCK_STALE_S", "SHARED_REGION_MAGIC", "SharedRegion", "TORCH_CAP_MB_ENV", "TORCH_FRACTION_ENV",
    "apply_torch_fallback", "check_hami_lib", "clean_hami_lock", "gpu_caps", "gpu_reason", "hami_cache_path",
    "hami_env", "nvml", "nvml_text", "read_back", "read_shared_region", "report_cap", "torch_fallback_env",
    "torch_fraction",
]
