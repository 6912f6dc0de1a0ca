"""SqueezeGPU's work: square matrix multiplications on a CUDA device (PyTorch) or the CPU (numpy)."""

from __future__ import annotations

import importlib.util
from typing import Protocol


class BackendUnavailable(RuntimeError):
    """The requested device or library is not on this host; the message names what is missing."""


class Backend(Protocol):
    name: str  # "torch" or "numpy"
    device: str
    flops_per_unit: float

    def step(self) -> None:
        """One multiplication, finished on the device before it returns."""


def nvml_reason() -> str:
    try:
        import pynvml

        pynvml.nvmlInit()
        try:
            count = pynvml.nvmlDeviceGetCount()
        finally:
            pynvml.nvmlShutdown()
        return f"NVML sees {count} GPU(s)"
    except Exception as exc:  # NVMLError_LibraryNotFound without a driver, ImportError without the package
        return f"no NVIDIA driver or GPU: {type(exc).__name__}: {exc}"


class TorchBackend:
    name = "torch"

    def __init__(self, device: str, n: int, vram_mb: int, dtype: str) -> None:
        try:
            import torch
        except ImportError as exc:
            raise BackendUnavailable(f"--device {device} needs PyTorch, which is not installed "
                                     f"({exc}); install torch, or use --device cpu (numpy)") from exc
        self._torch = torch
        if device.startswith("cuda"):
            if not torch.cuda.is_available():
                build = ("a CPU-only build" if torch.version.cuda is None
                         else f"built for CUDA {torch.version.cuda}")
                raise BackendUnavailable(f"--device {device}: PyTorch {torch.__version__} ({build}) sees no "
                                         f"CUDA GPU; {nvml_reason()}")
            index = int(device.split(":", 1)[1]) if ":" in device else 0
            if index >= torch.cuda.device_count():
                raise BackendUnavailable(f"--device {device}: only {torch.cuda.device_count()} CUDA device(s)")
        self.device = device
        dt = getattr(torch, dtype)
        try:
            gen = torch.Generator(device=device).manual_seed(0)
            self.a = torch.rand(n, n, dtype=dt, device=device, generator=gen)
            self.b = torch.rand(n, n, dtype=dt, device=device, generator=gen)
            self.c = torch.empty(n, n, dtype=dt, device=device)
            # filled, so the pages are really resident, not just reserved
            self.extra = torch.ones(vram_mb * 2**20, dtype=torch.uint8, device=device) if vram_mb else None
        except RuntimeError as exc:  # torch.cuda.OutOfMemoryError is a RuntimeError
            raise BackendUnavailable(f"cannot allocate the matrices and {vram_mb} MB extra on {device}: "
                                     f"{exc}") from exc
        self._cuda = device.startswith("cuda")
        self.flops_per_unit = 2.0 * n**3
        self.step()  # first call pays for cuBLAS handles and kernels selection: keep it out of the timing

    def step(self) -> None:
        self._torch.matmul(self.a, self.b, out=self.c)
        if self._cuda:
            self._torch.cuda.synchronize(self.device)


class NumpyBackend:
    name = "numpy"
    device = "cpu"

    def __init__(self, n: int, vram_mb: int, dtype: str) -> None:
        import numpy as np

        if dtype == "bfloat16":
            raise BackendUnavailable("numpy has no bfloat16; use --dtype float32 or float16, or install torch")
        rng = np.random.default_rng(0)
        self._np = np
        self.a = rng.random((n, n), dtype=np.float32).astype(dtype)
        self.b = rng.random((n, n), dtype=np.float32).astype(dtype)
        self.c = np.empty((n, n), dtype=dtype)
        self.extra = np.ones(vram_mb * 2**20, dtype=np.uint8) if vram_mb else None
        self.flops_per_unit = 2.0 * n**3
        self.step()

    def step(self) -> None:
        self._np.matmul(self.a, self.b, out=self.c)


def make_backend(device: str, n: int, vram_mb: int, dtype: str = "float32", backend: str = "auto") -> Backend:
    """torch where it is installed (cuda needs it), numpy for ``cpu`` without it."""
    if backend == "numpy":
        if device != "cpu":
            raise BackendUnavailable(f"--backend numpy runs on the CPU only, not --device {device}")
        return NumpyBackend(n, vram_mb, dtype)
    have_torch = importlib.util.find_spec("torch") is not None
    if backend == "torch" or device != "cpu" or have_torch:
        return TorchBackend(device, n, vram_mb, dtype)
    return NumpyBackend(n, vram_mb, dtype)
