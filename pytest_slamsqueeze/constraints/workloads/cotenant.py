"""A real co-tenant: another perception job on the robot that reads the same camera frames.

stress-ng loads a machine evenly; a real neighbour does not. It wakes per
frame, touches the same image files (page cache, disk) as the SLAM system and
uses memory bandwidth and CPU in bursts that depend on the scene. The paper's
E4 runs SAM 3 (text-prompted segmentation) on the GPU beside the SLAM system;
this module is that neighbour, as its own process:

``python -m pytest_slamsqueeze.constraints.workloads.cotenant --dataset KIND:PATH
--first N --count M --stats FILE [--model flow|sam3] [--prompt WORD]``

- ``flow`` (default, CPU): dense optical flow (Farneback) between consecutive
  frames plus corner detection, the front end of a visual odometry or
  obstacle pipeline. Each frame is read from disk as a subscriber would
  receive it, and a statistic of the result is kept so no work can be
  skipped. No sleeps: it uses what it needs.
- ``sam3`` (GPU): SAM 3 from ``facebookresearch/sam3`` segments each frame for
  ``--prompt``. It needs the package, PyTorch with CUDA, a GPU and a local
  checkpoint; it never downloads weights, and says what is missing instead.

Both loop over the selection for as long as the run lasts, write their
statistics atomically about once a second, exit cleanly on SIGTERM, and exit
by themselves if the process that started them dies.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterator

from pytest_slamsqueeze.core.files import write_json_atomic
from pytest_slamsqueeze.constraints.workloads.base import WorkloadContext, WorkloadError
from pytest_slamsqueeze.constraints.workloads.process import ProcessWorkload
from pytest_slamsqueeze.constraints.workloads.base import MODELS
SAM3_REPO = "facebook/sam3"  # the Hugging Face repository the sam3 package loads from
SAM3_CKPT = "sam3.pt"
SAM3_INSTALL = "install it with `pip install git+https://github.com/facebookresearch/sam3`, beside PyTorch with CUDA"
#: exit status of the module when the model cannot run here (missing package, GPU, weights)
EXIT_UNAVAILABLE = 3
STATS_EVERY_S = 1.0


class ModelUnavailable(RuntimeError):
    """The model cannot run on this host; the message says what is missing."""


# --------------------------------------------------------------------------- availability


def sam3_checkpoint(explicit: str | None = None) -> str:
    """A local SAM 3 checkpoint: the given path, ``$SAM3_CHECKPOINT``, or the Hugging Face cache.

    Only looks; downloading multi-gigabyte weights in the middle of a benchmark
    run would be both slow and a surprise.
    """
    path = explicit or os.environ.get("SAM3_CHECKPOINT")
    if path:
        if not Path(path).is_file():
            raise ModelUnavailable(f"SAM 3 checkpoint not found: {path}")
        return path
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:
        cached = None
    else:
        cached = try_to_load_from_cache(SAM3_REPO, SAM3_CKPT)
    if isinstance(cached, str) and Path(cached).is_file():
        return cached
    raise ModelUnavailable(
        f"SAM 3 weights are not available locally: pass a checkpoint ('checkpoint' in the spec, "
        f"--checkpoint, or $SAM3_CHECKPOINT) or put {SAM3_REPO}/{SAM3_CKPT} in the Hugging Face cache "
        "(the co-tenant does not download weights)")


def sam3_unavailable(checkpoint: str | None = None, *, probe_cuda: bool = False) -> str | None:
    """Why SAM 3 cannot run here, or None. Cheap unless ``probe_cuda`` (which imports torch)."""
    if importlib.util.find_spec("sam3") is None:
        return f"SAM 3 is not installed: the 'sam3' package is missing; {SAM3_INSTALL}"
    if importlib.util.find_spec("torch") is None:
        return "SAM 3 needs PyTorch: the 'torch' package is missing"
    if probe_cuda:
        import torch

        if not torch.cuda.is_available():
            return "SAM 3 needs a CUDA GPU: torch.cuda.is_available() is False on this host"
    elif not any(Path("/dev").glob("nvidia[0-9]*")):
        return "SAM 3 needs a CUDA GPU: no NVIDIA device (/dev/nvidia*) on this host"
    try:
        sam3_checkpoint(checkpoint)
    except ModelUnavailable as e:
        return str(e)
    return None


# --------------------------------------------------------------------------- models


class FlowModel:
    """Dense optical flow against the previous frame plus Shi-Tomasi corners, on grey images."""

    name = "flow"

    def __init__(self) -> None:
        import cv2

        from pytest_slamsqueeze.datasets.base import read_image

        self.cv2 = cv2
        self._read_image = read_image
        self.prev: Any = None
        self.flow: Any = None

    def read(self, path: Path) -> Any:
        return self._read_image(path, self.cv2.IMREAD_GRAYSCALE)

    def step(self, image: Any) -> dict[str, float]:
        cv2 = self.cv2
        prev = self.prev if self.prev is not None and self.prev.shape == image.shape else image
        # The previous field seeds the next one, as a tracking front end would do.
        flags = cv2.OPTFLOW_USE_INITIAL_FLOW if self.flow is not None and self.flow.shape[:2] == image.shape else 0
        self.flow = cv2.calcOpticalFlowFarneback(prev, image, self.flow if flags else None,
                                                 0.5, 3, 15, 3, 5, 1.2, flags)
        magnitude = cv2.magnitude(self.flow[..., 0], self.flow[..., 1])
        corners = cv2.goodFeaturesToTrack(image, maxCorners=1000, qualityLevel=0.01, minDistance=7)
        self.prev = image
        return {"flow_px": float(magnitude.mean()), "features": 0.0 if corners is None else float(len(corners))}


class Sam3Model:
    """SAM 3 image model with a text prompt (the README's ``Sam3Processor`` API), on CUDA."""

    name = "sam3"

    def __init__(self, prompt: str, checkpoint: str | None = None) -> None:
        reason = sam3_unavailable(checkpoint, probe_cuda=True)
        if reason:
            raise ModelUnavailable(reason)
        import torch
        from PIL import Image
        from sam3.model.sam3_image_processor import Sam3Processor
        from sam3.model_builder import build_sam3_image_model

        self.torch = torch
        self.Image = Image
        self.prompt = prompt
        model = build_sam3_image_model(checkpoint_path=sam3_checkpoint(checkpoint), load_from_HF=False,
                                       device="cuda")
        self.processor = Sam3Processor(model)

    def read(self, path: Path) -> Any:
        return self.Image.open(path).convert("RGB")

    def step(self, image: Any) -> dict[str, float]:
        with self.torch.inference_mode():
            state = self.processor.set_image(image)
            out = self.processor.set_text_prompt(state=state, prompt=self.prompt)
        scores = out["scores"]
        n = int(len(scores))
        best = float(scores.max()) if n else 0.0
        self.torch.cuda.synchronize()  # the frame's work is done when the GPU is done
        return {"objects": float(n), "best_score": best}


# --------------------------------------------------------------------------- the loop


class Stats:
    """Running figures, written as JSON by rename so a reader never sees half a file."""

    def __init__(self, path: Path, model: str, selection: int) -> None:
        self.path = path
        self.data: dict[str, Any] = {
            "model": model, "pid": os.getpid(), "status": "starting", "selection": selection,
            "frames_processed": 0, "loops": 0, "mean_ms_per_frame": None, "last_ms": None,
            "cpu_s": 0.0, "started": time.time(), "updated": time.time(), "result": {},
        }
        self._ms_total = 0.0
        self._sums: dict[str, float] = {}
        self._written = 0.0

    def frame(self, ms: float, result: dict[str, float]) -> None:
        d = self.data
        d["frames_processed"] += 1
        self._ms_total += ms
        d["mean_ms_per_frame"] = round(self._ms_total / d["frames_processed"], 3)
        d["last_ms"] = round(ms, 3)
        for k, v in result.items():
            self._sums[k] = self._sums.get(k, 0.0) + v
        d["result"] = {f"mean_{k}": round(v / d["frames_processed"], 4) for k, v in self._sums.items()}

    def write(self, status: str | None = None, force: bool = False, **extra: Any) -> None:
        now = time.monotonic()
        if not force and now - self._written < STATS_EVERY_S:
            return
        self._written = now
        if status:
            self.data["status"] = status
        self.data.update(extra)
        self.data["cpu_s"] = round(time.process_time(), 3)
        self.data["updated"] = time.time()
        write_json_atomic(self.path, self.data, indent=1, sort_keys=False)


def frame_paths(dataset: str, first: int, count: int | None) -> list[Path]:
    """The selection's images of the dataset's first stream (left camera, or the RGB image)."""
    from pytest_slamsqueeze.datasets import open_dataset, parse_dataset_arg

    kind, path = parse_dataset_arg(dataset)
    frames = open_dataset(kind, path).select(first, count)
    return [next(iter(f.paths.values())) for f in frames]


def run(paths: list[Path], model: Any, stats: Stats, stop: Callable[[], bool]) -> None:
    """Process the frames in order, and again from the first after the last, until ``stop()``."""
    def cycle() -> Iterator[Path]:
        while True:
            yield from paths
            stats.data["loops"] += 1

    stats.write("running", force=True)
    for path in cycle():
        if stop():
            break
        t0 = time.perf_counter()
        result = model.step(model.read(path))
        stats.frame((time.perf_counter() - t0) * 1000.0, result)
        stats.write()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pytest_slamsqueeze.constraints.workloads.cotenant",
                                 description="A real co-tenant: perception on the SLAM system's frames, looped.")
    ap.add_argument("--dataset", required=True, help="KIND:PATH, as --squeeze-dataset")
    ap.add_argument("--first", type=int, default=0, help="first frame of the selection (default: %(default)s)")
    ap.add_argument("--count", type=int, default=None, help="frames in the selection (default: all)")
    ap.add_argument("--stats", required=True, type=Path, help="JSON file rewritten about once a second")
    ap.add_argument("--model", choices=MODELS, default="flow", help="default: %(default)s")
    ap.add_argument("--prompt", default="chair", help="text prompt for sam3 (default: %(default)s)")
    ap.add_argument("--checkpoint", default=None,
                    help="local SAM 3 checkpoint (default: $SAM3_CHECKPOINT, else the Hugging Face cache)")
    args = ap.parse_args(argv)

    stopping = False

    def on_term(signum: int, _frame: Any) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    parent = os.getppid()
    stats = Stats(args.stats, args.model, 0)
    try:
        paths = frame_paths(args.dataset, args.first, args.count)
        stats.data["selection"] = len(paths)
        model: Any = FlowModel() if args.model == "flow" else Sam3Model(args.prompt, args.checkpoint)
    except ModelUnavailable as e:
        stats.write("unavailable", force=True, error=str(e))
        print(f"cotenant: {e}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    except Exception as e:  # a bad dataset: say so in the stats as well as on stderr
        stats.write("error", force=True, error=f"{type(e).__name__}: {e}")
        print(f"cotenant: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    # An orphan (the orchestrator was killed) has nobody to measure it: leave.
    orphaned = lambda: os.getppid() != parent  # noqa: E731
    try:
        run(paths, model, stats, lambda: stopping or orphaned())
    except Exception as e:
        stats.write("error", force=True, error=f"{type(e).__name__}: {e}")
        raise
    stats.write("orphaned" if orphaned() and not stopping else "stopped", force=True)
    return 0


# --------------------------------------------------------------------------- the workload


class CoTenant(ProcessWorkload):
    """The co-tenant as a workload: the module above as a subprocess in the workload's cgroup.

    Spec keys (``schema.CoTenant``): ``kind: cotenant``; ``model`` (``flow`` or ``sam3``; default
    ``flow``); ``prompt`` (sam3, default ``chair``); ``checkpoint`` (sam3, a
    local weights file); ``name``, the workload's label within its phase.
    """

    def __init__(self, spec: dict[str, Any], name: str, ctx: WorkloadContext) -> None:
        super().__init__(name, ctx)
        m = self.checked(spec, "cotenant")
        where = self.where
        self.model: str = m.model
        self.prompt: str = m.prompt
        self.checkpoint: str | None = m.checkpoint
        model = self.model
        if not ctx.dataset_kind or not ctx.dataset_path:
            raise WorkloadError(f"{where}: the co-tenant reads the run's frames, but the run names no dataset")
        if model == "sam3":
            reason = sam3_unavailable(self.checkpoint)
            if reason:
                raise WorkloadError(reason)
        self.stats_path = Path(ctx.out_dir) / f"workload-{name}.json"

    def command(self) -> list[str]:
        cmd = [sys.executable, "-m", "pytest_slamsqueeze.constraints.workloads.cotenant",
               "--dataset", f"{self.ctx.dataset_kind}:{self.ctx.dataset_path}",
               "--first", str(self.ctx.first), "--stats", str(self.stats_path), "--model", self.model]
        if self.ctx.count is not None:
            cmd += ["--count", str(self.ctx.count)]
        if self.model == "sam3":
            cmd += ["--prompt", self.prompt]
            if self.checkpoint:
                cmd += ["--checkpoint", self.checkpoint]
        return cmd

    def stats(self) -> dict[str, Any]:
        try:
            return json.loads(self.stats_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}

    def info(self) -> dict[str, Any]:
        out = self.exit_info()
        out["model"] = self.model
        stats = self.stats()
        for key in ("status", "frames_processed", "loops", "mean_ms_per_frame", "last_ms", "cpu_s",
                    "selection", "result", "error"):
            if key in stats:
                out[key] = stats[key]
        if out.get("state") == "exited" and out.get("exit_code") not in (0, None) and not out.get("killed"):
            out["log_tail"] = self.log_tail()
        return out


if __name__ == "__main__":
    sys.exit(main())
