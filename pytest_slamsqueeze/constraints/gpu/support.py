"""What this host can do about GPU caps: a visible NVIDIA GPU (NVML), HAMi-core, the torch fallback."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Mapping
from pytest_slamsqueeze.constraints.gpu.hami import HAMI_HINT, check_hami_lib, gpu_caps


@dataclass
class GpuDevice:
    index: int
    name: str
    uuid: str
    total_mb: float


def nvml() -> Any:
    import pynvml

    pynvml.nvmlInit()
    return pynvml


def nvml_text(x: Any) -> str:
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
            nv = nvml()
        except Exception as exc:  # ImportError, NVMLError_LibraryNotFound, NVMLError_DriverNotLoaded
            return cls(reason=f"no GPU: NVML is not available ({type(exc).__name__}: {exc})")
        try:
            devices = []
            for i in range(nv.nvmlDeviceGetCount()):
                h = nv.nvmlDeviceGetHandleByIndex(i)
                devices.append(GpuDevice(index=i, name=nvml_text(nv.nvmlDeviceGetName(h)),
                                         uuid=nvml_text(nv.nvmlDeviceGetUUID(h)),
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
