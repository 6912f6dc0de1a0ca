#!/usr/bin/env python3
"""Harness overhead: the system's per-frame time under the harness against a bare loop, in one run.

Both feed the same frames of the embedded synthetic sequence (or --dataset)
to the same system (ORB-SLAM3 stereo, same vocabulary and settings), uncapped,
with no deadline, each in a fresh process:

- bare:    a loop that reads each frame (``Sequence.load``: the PNG decode) and
           calls ``track``; per frame, read + track;
- harness: the orchestrator and the runner as a test runs them (no caps);
           per frame, ``deliver`` -> ``done`` in events.csv (the same read +
           track, plus whatever the runner does around them).

They alternate, and swap which goes first each round (bare, harness,
harness, bare, ...), so drift on a shared machine hits both alike. Printed:
mean and median ms per frame of each, the ratios harness / bare (pooled, and
the median of the per-round ratios, which one disturbed round cannot move
much), and the start-up of each (process start to the system ready for its
first frame: spawn, imports, adapter start with vocabulary and settings load).

usage: python benchmarks/bench_harness.py [--frames N] [--rounds R] [--json OUT]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def bare(args: list[str]) -> int:
    """Child process: the bare loop; writes per-frame seconds and its start-up to the given JSON."""
    spawned, spec_path, out_path = float(args[0]), args[1], args[2]
    import numpy as np

    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.run.adapter import load_adapter

    spec = json.loads(Path(spec_path).read_text())
    seq = open_dataset(spec["kind"], spec["path"])
    frames = seq.select(0, spec["frames"])
    adapter = load_adapter("orbslam3")()
    adapter.start(spec["options"], spec["sensor"], seq.calibration())
    ready = time.monotonic()
    imu = np.zeros((0, 7))
    times = []
    for f in frames:
        t0 = time.monotonic()
        images = seq.load(f, spec["sensor"])
        adapter.track(f, images, imu)
        times.append(time.monotonic() - t0)
    with tempfile.TemporaryDirectory() as tmp:
        adapter.finish(Path(tmp) / "trajectory.txt")
    Path(out_path).write_text(json.dumps({"startup_s": ready - spawned, "per_frame_s": times}))
    return 0


def run_bare(spec_path: Path, out: Path) -> dict:
    spawned = time.monotonic()
    subprocess.run([sys.executable, __file__, "--bare-child", f"{spawned:.9f}", str(spec_path), str(out)],
                   check=True, cwd=REPO)
    return json.loads(out.read_text())


def run_harness(seq, frames, sensor: str, options: dict, out: Path) -> dict:
    from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
    from pytest_slamsqueeze.evaluation.results import read_events
    from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

    spec = RunSpec(run_id=out.name, system=SystemSpec("orbslam3", sensor, options=dict(options)),
                   dataset=DatasetSpec(seq.kind, str(seq.root), count=len(frames)),
                   deadline=DeadlineSpec(enabled=False, rate_hz=seq.calibration().rate_hz), out_dir=str(out),
                   phases=[Phase(caps={})], timeout_s=1800.0)
    spawned = time.monotonic()
    result = Orchestrator(None).execute(spec, RunContext(seq, frames))
    if not result.succeeded:
        raise SystemExit(f"harness run failed: {result.failure}")
    ev = read_events(out / "events.csv")
    times = [ev.done[i]["t"] - ev.delivered[i]["t"] for i in sorted(ev.delivered) if i in ev.done]
    return {"startup_s": (ev.ready or spawned) - spawned, "per_frame_s": times, "wall_s": result.wall_s}


def stats(per_frame: list[float]) -> tuple[float, float]:
    ms = [1000 * t for t in per_frame]
    return statistics.fmean(ms), statistics.median(ms)


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--bare-child":
        return bare(sys.argv[2:])
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dataset", default=None, help="KIND:PATH (default: the embedded synthetic sequence)")
    ap.add_argument("--sensor", default="stereo")
    ap.add_argument("--frames", type=int, default=None, help="frames per run (default: all)")
    ap.add_argument("--rounds", type=int, default=2, help="bare+harness pairs (default: %(default)s)")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "slamsqueeze"))
    ap.add_argument("--json", type=Path, default=None, help="write the figures here too")
    ap.add_argument("--no-lock", action="store_true",
                    help="do not wait for the host's run lock (runs of other sessions may then overlap ours)")
    args = ap.parse_args()

    import filelock

    from bench_orbslam3 import dataset_arg

    from pytest_slamsqueeze.datasets import open_dataset
    from pytest_slamsqueeze.run.adapter import load_adapter

    cache = Path(args.cache)
    kind, path = dataset_arg(args.dataset, cache)
    seq = open_dataset(kind, path)
    frames = seq.select(0, args.frames)
    options = load_adapter("orbslam3")().prepare(seq, frames, args.sensor, cache)
    rows: dict[str, list[dict]] = {"bare": [], "harness": []}
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = Path(tmp) / "bare.json"
        spec_path.write_text(json.dumps({"kind": kind, "path": str(seq.root), "frames": len(frames),
                                         "sensor": args.sensor, "options": options}))
        # the host-wide run lock the sessions take: no run of theirs beside ours
        lock = contextlib.nullcontext() if args.no_lock else filelock.FileLock(cache / "run.lock")
        run = {"bare": lambda r: run_bare(spec_path, Path(tmp) / f"bare{r}.json"),
               "harness": lambda r: run_harness(seq, frames, args.sensor, options, Path(tmp) / f"harness{r}")}
        for r in range(args.rounds):
            for name in (("bare", "harness") if r % 2 == 0 else ("harness", "bare")):
                with lock:
                    rows[name].append(run[name](r))
            for name in rows:
                m, md = stats(rows[name][-1]["per_frame_s"])
                print(f"round {r + 1} {name:<8} mean {m:6.2f} ms  median {md:6.2f} ms  "
                      f"start-up {rows[name][-1]['startup_s']:.2f} s", flush=True)
    pooled = {k: [t for row in v for t in row["per_frame_s"]] for k, v in rows.items()}
    (bm, bmd), (hm, hmd) = stats(pooled["bare"]), stats(pooled["harness"])
    bs = statistics.fmean(r["startup_s"] for r in rows["bare"])
    hs = statistics.fmean(r["startup_s"] for r in rows["harness"])
    print(f"ORB-SLAM3 {args.sensor} on {kind}:{Path(path).name}, {len(frames)} frames x {args.rounds} rounds each")
    print(f"bare loop   mean {bm:.2f} ms/frame  median {bmd:.2f}  start-up {bs:.2f} s")
    print(f"harness     mean {hm:.2f} ms/frame  median {hmd:.2f}  start-up {hs:.2f} s")
    per_round = [(stats(h["per_frame_s"])[0] / stats(b["per_frame_s"])[0],
                  stats(h["per_frame_s"])[1] / stats(b["per_frame_s"])[1]) for b, h in zip(rows["bare"], rows["harness"])]
    rm, rmd = statistics.median(r[0] for r in per_round), statistics.median(r[1] for r in per_round)
    print(f"ratio harness/bare: mean {hm / bm:.3f}  median {hmd / bmd:.3f}  start-up {hs / bs:.3f}")
    print("per round (mean, median): " + "  ".join(f"{a:.3f}/{b:.3f}" for a, b in per_round))
    print(f"median of the per-round ratios: mean {rm:.3f}  median {rmd:.3f}")
    if args.json:
        args.json.write_text(json.dumps({"bare_mean_ms": bm, "bare_median_ms": bmd, "harness_mean_ms": hm,
                                         "harness_median_ms": hmd, "ratio_mean": hm / bm, "ratio_median": hmd / bmd,
                                         "bare_startup_s": bs, "harness_startup_s": hs,
                                         "per_round_ratio_mean": [r[0] for r in per_round],
                                         "per_round_ratio_median": [r[1] for r in per_round],
                                         "round_median_ratio_mean": rm, "round_median_ratio_median": rmd}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
