"""ATE+SPE on a 100,000-pose trajectory: pytest-slamsqueeze against evo, same input, same run.

A squeeze suite evaluates every run of every cell, so metric time adds up;
this shows what the vectorised association and alignment buy over evo's
per-pose Python loops, and checks on the way that both give the same ATE.

    .venv/bin/python benchmarks/bench_metrics.py [--poses N] [--repeats R]

On a busy 2-core machine OPENBLAS_NUM_THREADS=1 steadies the (millisecond) figures.
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from evo.core import metrics as evo_metrics
from evo.core import sync as evo_sync
from evo.core.trajectory import PoseTrajectory3D

from pytest_slamsqueeze.evaluation.metrics import evaluate
from pytest_slamsqueeze.core.trajectory import Trajectory


def make_pair(n: int, seed: int = 0) -> tuple[Trajectory, Trajectory]:
    """100 Hz ground truth and an estimate in another frame, noisy, with jittered stamps."""
    rng = np.random.default_rng(seed)
    stamps = 1_403_715_273.0 + np.arange(n) * 0.01
    xyz = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)
    q = np.cumsum(rng.normal(scale=0.01, size=(n, 4)), axis=0) + [1.0, 0, 0, 0]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    gt = Trajectory(stamps, xyz, q)
    a = 0.7
    r = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    est_xyz = (xyz + rng.normal(scale=0.02, size=(n, 3))) @ r.T + [1.0, -2.0, 0.5]
    est = Trajectory(stamps + rng.uniform(-0.003, 0.003, n), est_xyz, q)
    return gt, est


def to_evo(t: Trajectory) -> PoseTrajectory3D:
    return PoseTrajectory3D(positions_xyz=t.xyz.copy(), orientations_quat_wxyz=t.quat_wxyz.copy(), timestamps=t.stamps.copy())


def evo_ate(ref: PoseTrajectory3D, est: PoseTrajectory3D, max_diff: float) -> float:
    """``evo_ape tum GT EST -a`` without the file reading: associate, align (SE3), APE translation RMSE."""
    r, e = evo_sync.associate_trajectories(ref, est, max_diff=max_diff)
    e.align(r, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((r, e))
    return ape.get_statistic(evo_metrics.StatisticsType.rmse)


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, result = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--evo-repeats", type=int, default=3)
    args = ap.parse_args()
    logging.getLogger("evo").setLevel(logging.ERROR)

    gt, est = make_pair(args.poses)
    ref_evo, est_evo = to_evo(gt), to_evo(est)  # associate_trajectories copies, so these stay untouched

    t_ours, ev = best_of(lambda: evaluate(gt, est, align="se3", max_diff=0.01), args.repeats)
    t_evo, ate_evo = best_of(lambda: evo_ate(ref_evo, est_evo, 0.01), args.evo_repeats)

    print(f"input: {len(gt)} ground-truth poses, {len(est)} estimated poses, SE(3), max |dt| 0.01 s")
    print(f"pytest-slamsqueeze ATE+SPE: {t_ours * 1e3:9.2f} ms  (ATE {ev.ate_m:.9f} m, SPE {ev.spe_m:.9f} m, "
          f"{ev.matched} matched, {ev.spe_samples} SPE samples; best of {args.repeats})")  # fmt: skip
    print(f"evo association+align+APE: {t_evo * 1e3:9.2f} ms  (ATE {ate_evo:.9f} m; best of {args.evo_repeats})")
    print(f"ratio evo / ours: {t_evo / t_ours:.1f}x   |ATE difference|: {abs(ev.ate_m - ate_evo):.3e} m")


if __name__ == "__main__":
    main()
