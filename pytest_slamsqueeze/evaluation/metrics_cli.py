"""``slamsqueeze eval``: ATE and SPE of a trajectory file against ground truth, from the command line."""

from __future__ import annotations

import argparse
import json
import math
import sys

from pytest_slamsqueeze.core.trajectory import Trajectory, TrajectoryFormatError, read_stamps, read_trajectory
from pytest_slamsqueeze.evaluation.metrics import ALIGNMENTS, EVO_MAX_DIFF, Evaluation, TUM_MAX_DIFF, evaluate


def _load(path: str, fmt: str, times: str | None, flag: str) -> Trajectory:
    if fmt == "kitti":
        if times is None:
            raise TrajectoryFormatError(
                f"{path}: KITTI poses carry no timestamps; pass {flag} FILE (KITTI times.txt, one stamp per line)"
            )
        return read_trajectory(path, "kitti", read_stamps(times))
    return read_trajectory(path, fmt)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="slamsqueeze eval",
        description="ATE (evo-compatible) and SPE of an estimated trajectory against ground truth.",
    )
    fmts = ("tum", "euroc", "kitti")
    p.add_argument("--gt", required=True, help="ground-truth trajectory file")
    p.add_argument("--est", required=True, help="estimated trajectory file")
    p.add_argument("--gt-format", choices=fmts, default="tum")
    p.add_argument("--est-format", choices=fmts, default="tum")
    p.add_argument("--gt-times", help="timestamps for a KITTI ground truth (times.txt)")
    p.add_argument("--est-times", help="timestamps for a KITTI estimate (times.txt)")
    p.add_argument("--align", choices=ALIGNMENTS, default="se3", help="Umeyama alignment (default se3)")
    p.add_argument(
        "--t-max-diff",
        type=float,
        default=EVO_MAX_DIFF,
        metavar="S",
        help=f"max |dt| for association (default {EVO_MAX_DIFF}, evo's; TUM's tools use {TUM_MAX_DIFF})",
    )
    p.add_argument(
        "--interval", nargs=2, type=float, metavar=("T0", "T1"), help="SPE samples (default: the ground truth's span)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def _fmt(v: float | None) -> str:
    return "undefined" if v is None else f"{v:.6f} m"


def summary(ev: Evaluation) -> str:
    lines = [
        f"ATE ({ev.alignment}): {_fmt(ev.ate_m)}  [{ev.matched} of {ev.poses} poses matched, |dt| <= {ev.max_diff:g} s]",
        f"SPE: {_fmt(ev.spe_m)}  [{ev.spe_samples} ground-truth samples"
        + (f" in {ev.interval[0]:.6f} .. {ev.interval[1]:.6f}]" if ev.interval else "]"),
        f"RPE (evo_rpe, 1 frame): {_fmt(ev.rpe_m)}",
        f"coverage: {ev.coverage_pct:.1f} % of the ground-truth samples within 0.5 s of a pose"
        if ev.coverage_pct is not None else "coverage: undefined",
        f"poses K: {ev.poses}",
    ]
    if ev.scale is not None:
        lines.append(f"Sim(3) scale: {ev.scale:.6f}")
    if ev.reason:
        lines.append(f"note: {ev.reason}")
    return "\n".join(lines)


def eval_main(argv: list[str]) -> int:
    """``slamsqueeze eval``; exit 2 for unusable input, with file and line on stderr."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse already printed the usage message
        return int(exc.code or 0)
    if args.t_max_diff < 0 or not math.isfinite(args.t_max_diff):
        print("slamsqueeze eval: error: --t-max-diff must be a finite number >= 0", file=sys.stderr)
        return 2
    interval = tuple(args.interval) if args.interval else None
    if interval is not None and not interval[0] <= interval[1]:
        print(f"slamsqueeze eval: error: --interval {interval[0]} {interval[1]}: T0 must be <= T1", file=sys.stderr)
        return 2
    try:
        gt = _load(args.gt, args.gt_format, args.gt_times, "--gt-times")
        est = _load(args.est, args.est_format, args.est_times, "--est-times")
    except (TrajectoryFormatError, FileNotFoundError, OSError) as exc:
        print(f"slamsqueeze eval: error: {exc}", file=sys.stderr)
        return 2
    if len(gt) == 0:
        print(f"slamsqueeze eval: error: {args.gt}: ground truth holds no poses", file=sys.stderr)
        return 2
    ev = evaluate(gt, est, align=args.align, max_diff=args.t_max_diff, interval=interval)
    if args.json:
        print(json.dumps(ev.to_dict(), allow_nan=False))
    else:
        print(summary(ev))
    return 0
