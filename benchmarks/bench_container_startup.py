"""Container start-up per run: the Podman runtime against the local one, same orchestrator, same spec.

Runs N short runs of a trivial system (``tests/podman_systems.py:Busy``, 1 ms
per frame, 10 frames, no deadline) through each runtime, alternating, and
prints per runtime: start-up (``podman run`` until the first process is in
the container's group; local: 0 by construction), time until the runner
reported ``ready`` (Python start-up + imports included) and the wall time of
the whole run (clean-up included).

    .venv/bin/python benchmarks/bench_container_startup.py [--runs 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from pytest_slamsqueeze.constraints import cgroups  # noqa: E402
from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, RunSpec, SystemSpec  # noqa: E402
from pytest_slamsqueeze.datasets import open_dataset  # noqa: E402
from pytest_slamsqueeze.datasets.synthetic import ensure_rendered  # noqa: E402
from pytest_slamsqueeze.evaluation.results import read_events  # noqa: E402
from pytest_slamsqueeze.run import podman, podman_setup  # noqa: E402
from pytest_slamsqueeze.run.adapter import load_adapter  # noqa: E402
from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext  # noqa: E402

FRAMES = 10


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    reason = podman.missing()
    if reason:
        sys.exit(f"bench_container_startup: {reason}")
    work = Path(tempfile.mkdtemp(prefix="bench-startup-"))
    seq = open_dataset("synthetic", ensure_rendered(work / "seq", frames=FRAMES, seed=0))
    frames = seq.select(0, FRAMES)
    adapter = "podman_systems:Busy"
    cls = load_adapter(adapter)
    local = Orchestrator(cgroups.Session(register_atexit=False))
    spanning = cgroups.Session(podman_setup.spanning(cgroups.detect()), register_atexit=False)
    container = Orchestrator(spanning, runtime=podman.PodmanRuntime(spanning.id, lambda s: podman.image_for(cls),
                                                                     work / "cache"))
    rows: dict[str, list[tuple[float, float, float]]] = {"local": [], "podman": []}
    try:
        for k in range(args.runs):
            for name, orch in (("local", local), ("podman", container)):
                out = work / f"{name}-{k}"
                spec = RunSpec(f"bench-{name}-{k}", SystemSpec(cls.name, "stereo", adapter=adapter,
                                                               options={"busy_ms": 1}),
                               DatasetSpec("synthetic", str(seq.root), count=FRAMES),
                               DeadlineSpec(enabled=False), str(out),
                               env={"PYTHONPATH": str(ROOT / "tests")} if name == "local" else {})
                t0 = time.monotonic()
                r = orch.execute(spec, RunContext(seq, frames))
                wall = time.monotonic() - t0
                assert r.outcome == "succeeded", r.failure
                ready = read_events(out / "events.csv").ready
                startup = (r.telemetry.get("runtime") or {}).get("startup_s") or 0.0
                rows[name].append((startup, (ready - t0) if ready else float("nan"), wall))
    finally:
        local.cg.close()
        spanning.close()
    print(f"{args.runs} runs each, {FRAMES} frames of a 1 ms/frame system, no deadline")
    print(f"{'runtime':<8} {'start-up s (median, max)':>26} {'to ready s (median)':>20} {'run wall s (median)':>20}")
    for name, vals in rows.items():
        su = [v[0] for v in vals]
        print(f"{name:<8} {statistics.median(su):>14.3f} {max(su):>11.3f} "
              f"{statistics.median(v[1] for v in vals):>20.3f} {statistics.median(v[2] for v in vals):>20.3f}")


if __name__ == "__main__":
    main()
