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


def run_harness(seq, frames, sensor: str, options: dict, out: Path, cgroups=None) -> dict:
    """One run as a test runs it (in a cgroup where the host has them), and what the harness itself cost.

    Beside the system's per-frame time (deliver -> done, which also holds the
    frame's read), two costs that belong to the harness alone, free of the
    system's run-to-run noise: the CPU this (the orchestrator's) process used
    while the system tracked (its polling and telemetry, in cores and against
    the system's own CPU use), and the runner's own time between one frame's
    done and the next frame's deliver (logging, the pose line, the iterator).
    """
    import os

    from pytest_slamsqueeze.core.spec import DatasetSpec, DeadlineSpec, Phase, RunSpec, SystemSpec
    from pytest_slamsqueeze.evaluation.results import read_events
    from pytest_slamsqueeze.run.orchestrator import Orchestrator, RunContext

    spec = RunSpec(run_id=out.name, system=SystemSpec("orbslam3", sensor, options=dict(options)),
                   dataset=DatasetSpec(seq.kind, str(seq.root), count=len(frames)),
                   deadline=DeadlineSpec(enabled=False, rate_hz=seq.calibration().rate_hz), out_dir=str(out),
                   phases=[Phase(caps={})], timeout_s=1800.0)
    marks: list[tuple[float, float]] = []  # (monotonic, this process's CPU s) while frames flow

    def on_progress(_spec, progress, _elapsed) -> None:
        if progress.last_delivered >= 0:
            t = os.times()
            marks.append((time.monotonic(), t.user + t.system))

    orchestrator = Orchestrator(cgroups)
    orchestrator.on_progress = on_progress
    spawned = time.monotonic()
    result = orchestrator.execute(spec, RunContext(seq, frames))
    if not result.succeeded:
        raise SystemExit(f"harness run failed: {result.failure}")
    ev = read_events(out / "events.csv")
    order = sorted(i for i in ev.delivered if i in ev.done)
    times = [ev.done[i]["t"] - ev.delivered[i]["t"] for i in order]
    gaps = [ev.delivered[b]["t"] - ev.done[a]["t"] for a, b in zip(order, order[1:])]
    span = marks[-1][0] - marks[0][0] if len(marks) > 1 else 0.0
    harness_cores = (marks[-1][1] - marks[0][1]) / span if span > 0 else None
    return {"startup_s": (ev.ready or spawned) - spawned, "per_frame_s": times, "wall_s": result.wall_s,
            "gap_s": gaps, "harness_cores": harness_cores, "system_cores": result.cpu_mean_cores,
            "cgroup": cgroups is not None}


def cgroup_session():
    """A cgroup session as the plugin opens one (root, cgroups present), else None: runs then go uncontained."""
    try:
        from pytest_slamsqueeze.constraints import cgroups as cg

        return cg.Session(cg.detect(), register_atexit=True)
    except Exception as exc:  # no root, no cgroups: the orchestrator falls back to psutil telemetry
        print(f"no cgroup session ({exc}); the harness runs without one", file=sys.stderr)
        return None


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
        cgroups = cgroup_session()
        run = {"bare": lambda r: run_bare(spec_path, Path(tmp) / f"bare{r}.json"),
               "harness": lambda r: run_harness(seq, frames, args.sensor, options, Path(tmp) / f"harness{r}",
                                                cgroups)}
        for r in range(args.rounds):
            for name in (("bare", "harness") if r % 2 == 0 else ("harness", "bare")):
                with lock:
                    rows[name].append(run[name](r))
            for name in rows:
                m, md = stats(rows[name][-1]["per_frame_s"])
                print(f"round {r + 1} {name:<8} mean {m:6.2f} ms  median {md:6.2f} ms  "
                      f"start-up {rows[name][-1]['startup_s']:.2f} s", flush=True)
        if cgroups is not None:
            cgroups.close()
    pooled = {k: [t for row in v for t in row["per_frame_s"]] for k, v in rows.items()}
    (bm, bmd), (hm, hmd) = stats(pooled["bare"]), stats(pooled["harness"])
    bs = statistics.fmean(r["startup_s"] for r in rows["bare"])
    hs = statistics.fmean(r["startup_s"] for r in rows["harness"])
    print(f"ORB-SLAM3 {args.sensor} on {kind}:{Path(path).name}, {len(frames)} frames x {args.rounds} rounds each")
    print(f"bare loop   mean {bm:.2f} ms/frame  median {bmd:.2f}  start-up {bs:.2f} s")
    print(f"harness     mean {hm:.2f} ms/frame  median {hmd:.2f}  start-up {hs:.2f} s")
    per_round = [tuple(hv / bv for hv, bv in zip(stats(h["per_frame_s"]), stats(b["per_frame_s"])))
                 for b, h in zip(rows["bare"], rows["harness"])]
    rm, rmd = statistics.median(r[0] for r in per_round), statistics.median(r[1] for r in per_round)
    print(f"ratio harness/bare: mean {hm / bm:.3f}  median {hmd / bmd:.3f}  start-up {hs / bs:.3f}")
    print("per round (mean, median): " + "  ".join(f"{a:.3f}/{b:.3f}" for a, b in per_round))
    print(f"median of the per-round ratios: mean {rm:.3f}  median {rmd:.3f}")
    h = rows["harness"]
    gap_ms = 1000 * statistics.fmean(g for row in h for g in row["gap_s"])
    hc = [row["harness_cores"] for row in h if row["harness_cores"] is not None]
    sc = [row["system_cores"] for row in h if row["system_cores"]]
    share = statistics.fmean(hc) / statistics.fmean(sc) if hc and sc else None
    print(f"harness itself ({'in a cgroup' if h[0]['cgroup'] else 'no cgroups: psutil telemetry'}): "
          f"runner {gap_ms:.3f} ms between frames ({gap_ms / hm:.2%} of a frame); orchestrator "
          f"{statistics.fmean(hc) if hc else float('nan'):.4f} cores while the system used "
          f"{statistics.fmean(sc) if sc else float('nan'):.3f}"
          + (f" ({share:.2%} of the system's CPU)" if share is not None else ""))
    if args.json:
        args.json.write_text(json.dumps({"bare_mean_ms": bm, "bare_median_ms": bmd, "harness_mean_ms": hm,
                                         "harness_median_ms": hmd, "ratio_mean": hm / bm, "ratio_median": hmd / bmd,
                                         "bare_startup_s": bs, "harness_startup_s": hs,
                                         "per_round_ratio_mean": [r[0] for r in per_round],
                                         "per_round_ratio_median": [r[1] for r in per_round],
                                         "round_median_ratio_mean": rm, "round_median_ratio_median": rmd,
                                         "runner_gap_ms": gap_ms, "orchestrator_cores": hc, "system_cores": sc,
                                         "orchestrator_share_of_system_cpu": share}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
