"""Trajectory metrics: ATE, SPE, pose count K and frame loss.

ATE has to be comparable with numbers people get from ``evo_ape``, so the
association and the alignment reproduce evo 1.38.1 exactly (same index pairs,
same Umeyama maths, same degenerate-rank rule); only the loops are replaced
by numpy so a 100,000-pose trajectory is evaluated in milliseconds.

SPE (the paper's Stale Pose Error, section "Error Under Dropped Frames")
charges a system for the time it reported nothing: every ground-truth sample
is compared with the latest estimate available at that moment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pytest_slamsqueeze.core.trajectory import Trajectory

ALIGNMENTS = ("se3", "sim3", "none")
EVO_MAX_DIFF = 0.01  # evo's default --t_max_diff
TUM_MAX_DIFF = 0.02  # the TUM RGB-D benchmark tools' association window


class AlignmentError(ValueError):
    """Too few or degenerate correspondences for an Umeyama alignment."""


# --------------------------------------------------------------------------- association


def _match_sorted(short: np.ndarray, long: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's binary-search path, one comparison per element, same tie rules.

    The expressions (and their float rounding) are those of
    ``evo.core.sync.matching_time_indices``: the insertion index is taken with
    ``side="right"`` and clamped, an upper neighbour wins only when strictly
    closer, the lower one wins ties.
    """
    n = len(long)
    in_range = ~((short < long[0] - max_diff) | (short > long[-1] + max_diff))
    idx = np.minimum(np.searchsorted(long, short, side="right"), n - 1)
    diff_ub = long[idx] - short
    diff_lb = np.where(idx > 0, short - long[np.maximum(idx - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
    ok = in_range & (take_ub | take_lb)
    best = np.where(take_ub, idx, idx - 1)
    return np.flatnonzero(ok), best[ok]


def _match_unsorted(short: np.ndarray, long: np.ndarray, max_diff: float) -> tuple[np.ndarray, np.ndarray]:
    """evo's linear fallback (``argmin |long - s|``, first index wins) via a sort.

    Rounding is monotone, so the smallest ``|long - s|`` is found at the sorted
    neighbours of ``s``; a stable sort puts equal stamps in file order, so the
    first of a run of duplicates is the lowest index ``argmin`` would return.
    Only if rounding makes a *different* value tie with the neighbour (huge
    stamps next to tiny ones) is the exact brute force used, for those stamps.
    """
    n = len(long)
    order = np.argsort(long, kind="stable")
    ls = long[order]
    p = np.searchsorted(ls, short, side="left")  # ls[p-1] < s <= ls[p]
    has_r, has_l = p < n, p > 0
    pr, pl = np.minimum(p, n - 1), np.maximum(p - 1, 0)
    start_l = np.searchsorted(ls, ls[pl], side="left")  # first of the left neighbour's run
    end_r = np.searchsorted(ls, ls[pr], side="right")  # one past the right neighbour's run
    dr = np.where(has_r, np.abs(ls[pr] - short), np.inf)
    dl = np.where(has_l, np.abs(ls[pl] - short), np.inf)
    d = np.minimum(dl, dr)
    orig_r = np.where(has_r, order[pr], n)
    orig_l = np.where(has_l, order[start_l], n)
    best = np.where(dl < dr, orig_l, np.where(dr < dl, orig_r, np.minimum(orig_l, orig_r)))
    # A farther distinct value that rounds to the same distance would also be a minimum.
    beyond_r = (end_r < n) & (np.abs(ls[np.minimum(end_r, n - 1)] - short) == d)
    beyond_l = has_l & (start_l > 0) & (np.abs(ls[np.maximum(start_l - 1, 0)] - short) == d)
    for i in np.flatnonzero(beyond_r | beyond_l):
        best[i] = int(np.argmin(np.abs(long - short[i])))
    ok = d <= max_diff
    return np.flatnonzero(ok), best[ok]


def associate(ref: Trajectory, est: Trajectory, max_diff: float = EVO_MAX_DIFF) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (into ``ref``, into ``est``) exactly as evo's ``associate_trajectories``.

    evo searches the trajectory with fewer poses in the longer one (the
    estimate counts as the shorter one on equal length), so every pose of the
    sparser trajectory is matched at most once; pairs come in the order of the
    shorter trajectory.
    """
    second_longer = len(est) > len(ref)
    short, long = (ref, est) if second_longer else (est, ref)
    empty = np.zeros(0, dtype=np.intp)
    if len(short) == 0 or len(long) == 0:
        return empty, empty.copy()
    match = _match_sorted if np.all(np.diff(long.stamps) >= 0) else _match_unsorted
    i_short, i_long = match(short.stamps, long.stamps, max_diff)
    i_short, i_long = i_short.astype(np.intp), i_long.astype(np.intp)
    return (i_short, i_long) if second_longer else (i_long, i_short)


# --------------------------------------------------------------------------- alignment


def umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``y ~ s R x + t`` (Umeyama 1991), bit for bit evo's ``umeyama_alignment``.

    ``x`` and ``y`` are (N, 3) here (evo takes them transposed). The rank
    check is evo's: fewer than m-1 singular values above machine epsilon
    means the points are (nearly) collinear and no rotation is determined.
    That threshold sits in rounding noise for collinear input, so the
    covariance is summed in evo's order (sequentially over the points, which
    numpy does when reducing over the slow axis) to make the same call.
    """
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"point sets must have equal (N, m) shapes, got {x.shape} and {y.shape}")
    n, m = x.shape
    if n == 0:
        raise AlignmentError("no point pairs to align")
    mean_x, mean_y = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mean_x, y - mean_y
    sigma_x = 1.0 / n * np.linalg.norm(xc) ** 2
    cov = np.multiply(1.0 / n, np.add.reduce(yc[:, :, None] * xc[:, None, :], axis=0))
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < m - 1:
        raise AlignmentError("degenerate covariance rank (points collinear or coincident)")
    s = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[m - 1, m - 1] = -1.0
    r = u @ s @ vt
    c = float(1 / sigma_x * np.trace(np.diag(d) @ s)) if with_scale else 1.0
    t = mean_y - np.multiply(c, r @ mean_x)
    return r, t, c


@dataclass
class Alignment:
    """A similarity transform ``p -> scale * R p + t`` taking the estimate into the ground-truth frame."""

    rotation: np.ndarray
    translation: np.ndarray
    scale: float = 1.0

    @classmethod
    def identity(cls) -> "Alignment":
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def fit(cls, est_xyz: np.ndarray, gt_xyz: np.ndarray, align: str) -> "Alignment":
        if align == "none":
            return cls.identity()
        if align not in ALIGNMENTS:
            raise ValueError(f"unknown alignment {align!r} (expected one of {', '.join(ALIGNMENTS)})")
        r, t, s = umeyama(est_xyz, gt_xyz, with_scale=(align == "sim3"))
        return cls(r, t, s)

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        return self.scale * (np.asarray(xyz, dtype=np.float64).reshape(-1, 3) @ self.rotation.T) + self.translation


# --------------------------------------------------------------------------- metrics


def _rms(errors: np.ndarray) -> float:
    return math.sqrt(float(np.mean(np.square(errors))))


def ate(
    gt: Trajectory, est: Trajectory, align: str = "se3", max_diff: float = EVO_MAX_DIFF
) -> tuple[float, Alignment, int]:
    """ATE (m), the alignment it used and the number of matched pairs.

    The alignment is fitted on the matched pairs only (as ``evo_ape -a``/``-as``)
    and is returned so that SPE can reuse it. Raises ``AlignmentError`` when
    nothing matches or the matches cannot be aligned.
    """
    return _ate_on_pairs(gt, est, *associate(gt, est, max_diff), align, max_diff)


def _ate_on_pairs(
    gt: Trajectory, est: Trajectory, i_gt: np.ndarray, i_est: np.ndarray, align: str, max_diff: float
) -> tuple[float, Alignment, int]:
    if len(i_gt) == 0:
        raise AlignmentError(f"no estimated pose within {max_diff:g} s of a ground-truth timestamp")
    p_gt, p_est = gt.xyz[i_gt], est.xyz[i_est]
    alignment = Alignment.fit(p_est, p_gt, align)
    errors = np.linalg.norm(alignment.apply(p_est) - p_gt, axis=1)
    return _rms(errors), alignment, len(i_gt)


def default_interval(gt: Trajectory) -> tuple[float, float] | None:
    if len(gt) == 0:
        return None
    return float(np.min(gt.stamps)), float(np.max(gt.stamps))


def spe(
    gt: Trajectory,
    est: Trajectory,
    alignment: Alignment | None = None,
    interval: tuple[float, float] | None = None,
) -> tuple[float | None, int]:
    """SPE (m) over the ground-truth samples in ``interval``, and how many samples there were.

    At each sample time t the latest estimate with stamp <= t is used (any
    estimate, also one from before the interval: it is what the system had at
    t). Before the system's first pose, the first ground-truth position of the
    interval stands in, i.e. the start position is taken as known; that error
    lives in the ground-truth frame and is not aligned. None if the interval
    holds no ground-truth sample.
    """
    alignment = alignment or Alignment.identity()
    if interval is None:
        interval = default_interval(gt)
        if interval is None:
            return None, 0
    t0, t1 = interval
    if t0 > t1:
        raise ValueError(f"interval start {t0} is after its end {t1}")
    g = gt if np.all(np.diff(gt.stamps) >= 0) else gt.sorted()
    keep = (g.stamps >= t0) & (g.stamps <= t1)
    stamps, p_gt = g.stamps[keep], g.xyz[keep]
    if len(stamps) == 0:
        return None, 0
    stale = np.broadcast_to(p_gt[0], p_gt.shape).copy()
    if len(est):
        e = est if np.all(np.diff(est.stamps) >= 0) else est.sorted()
        k = np.searchsorted(e.stamps, stamps, side="right") - 1  # latest pose at or before t
        have = k >= 0
        stale[have] = alignment.apply(e.xyz[k[have]])
    return _rms(np.linalg.norm(p_gt - stale, axis=1)), len(stamps)


def rpe(gt: Trajectory, est: Trajectory, max_diff: float = EVO_MAX_DIFF, delta: int = 1,
        scale: float = 1.0) -> tuple[float | None, int]:
    """RPE (m): evo's ``evo_rpe`` with its defaults (translation part, delta 1 frame, consecutive pairs).

    The poses are associated as ``evo_ape``/``evo_rpe`` do; over the matched
    pairs, in order, every ``delta``-th pose pair (i, i+delta) gives
    ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` and the error is the norm of E's
    translation, RMS over the pairs. An SE(3) alignment cannot change it;
    ``scale`` is Sim(3)'s (monocular). None with fewer than two matched poses.
    """
    i_gt, i_est = associate(gt, est, max_diff)
    if len(i_gt) < delta + 1:
        return None, 0
    ids = np.arange(0, len(i_gt), delta)
    a, b = ids[:-1], ids[1:]

    def rel_translation(t: Trajectory, idx: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
        from pytest_slamsqueeze.core.trajectory import quat_wxyz_to_rotation

        rot = quat_wxyz_to_rotation(t.quat_wxyz[idx])
        xyz = s * t.xyz[idx]
        r_rel = np.einsum("nji,njk->nik", rot[a], rot[b])  # R_i^T R_j
        t_rel = np.einsum("nji,nj->ni", rot[a], xyz[b] - xyz[a])  # R_i^T (p_j - p_i)
        return r_rel, t_rel

    rq, tq = rel_translation(gt, i_gt, 1.0)
    _, tp = rel_translation(est, i_est, scale)
    err = np.einsum("nji,nj->ni", rq, tp - tq)  # translation of Q_rel^-1 P_rel
    return _rms(np.linalg.norm(err, axis=1)), len(a)


def coverage_pct(gt: Trajectory, est: Trajectory, interval: tuple[float, float] | None,
                 within_s: float = 0.5) -> float | None:
    """Share (%) of the ground-truth samples in ``interval`` that have an estimated pose within ``within_s``.

    A run that tracked only the start of the sequence has a good ATE over the
    few poses it has; its coverage says how much of the sequence that ATE is about.
    """
    if interval is None or len(gt) == 0:
        return None
    stamps = np.sort(gt.stamps[(gt.stamps >= interval[0]) & (gt.stamps <= interval[1])])
    if len(stamps) == 0:
        return None
    if len(est) == 0:
        return 0.0
    e = np.sort(est.stamps)
    k = np.clip(np.searchsorted(e, stamps), 1, len(e) - 1) if len(e) > 1 else np.zeros(len(stamps), dtype=int)
    near = np.abs(e[k] - stamps)
    if len(e) > 1:
        near = np.minimum(near, np.abs(e[k - 1] - stamps))
    return 100.0 * float(np.mean(near <= within_s))


def frame_loss_pct(dropped: int, selected: int) -> float:
    """Dropped frames as a percentage of the selected frames (0 when none were selected)."""
    return 100.0 * dropped / selected if selected > 0 else 0.0


@dataclass
class Evaluation:
    """One trajectory's numbers; undefined values are None and ``reason`` says why."""

    ate_m: float | None
    spe_m: float | None
    poses: int
    matched: int
    alignment: str
    reason: str | None = None
    spe_samples: int = 0
    rpe_m: float | None = None
    coverage_pct: float | None = None
    scale: float | None = None
    max_diff: float = EVO_MAX_DIFF
    interval: tuple[float, float] | None = None
    transform: Alignment | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-safe: non-finite numbers become None (JSON has no NaN)."""

        def num(v: float | None) -> float | None:
            return float(v) if v is not None and math.isfinite(v) else None

        return {
            "ate_m": num(self.ate_m),
            "spe_m": num(self.spe_m),
            "rpe_m": num(self.rpe_m),
            "coverage_pct": num(self.coverage_pct),
            "poses": int(self.poses),
            "matched": int(self.matched),
            "alignment": self.alignment,
            "scale": num(self.scale),
            "spe_samples": int(self.spe_samples),
            "max_diff": float(self.max_diff),
            "interval": [float(self.interval[0]), float(self.interval[1])] if self.interval else None,
            "reason": self.reason,
        }


def evaluate(
    gt: Trajectory,
    est: Trajectory,
    align: str = "se3",
    max_diff: float = EVO_MAX_DIFF,
    interval: tuple[float, float] | None = None,
) -> Evaluation:
    """ATE and SPE with one shared alignment; never raises for a bad estimate.

    A run that produced nothing, or too little to align, is a result to
    report, not an error: the undefined metric is None with a reason. With no
    poses at all SPE is still defined (the stand-in covers every sample).
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {align!r} (expected one of {', '.join(ALIGNMENTS)})")
    interval = tuple(map(float, interval)) if interval is not None else default_interval(gt)
    reasons: list[str] = []
    ate_m: float | None = None
    alignment: Alignment | None = None
    matched = 0
    if len(gt) == 0:
        reasons.append("ground truth is empty")
    elif len(est) == 0:
        reasons.append("no estimated poses")
        alignment = Alignment.identity()
    else:
        i_gt, i_est = associate(gt, est, max_diff)
        matched = len(i_gt)
        try:
            ate_m, alignment, matched = _ate_on_pairs(gt, est, i_gt, i_est, align, max_diff)
        except AlignmentError as exc:
            if align == "none":
                alignment = Alignment.identity()
                reasons.append(str(exc))
            else:
                reasons.append(f"{align} alignment not possible over {matched} matched poses: {exc}")
    spe_m, samples = None, 0
    if alignment is not None and interval is not None:
        spe_m, samples = spe(gt, est, alignment, interval)
        if samples == 0:
            reasons.append(f"no ground-truth sample in interval [{interval[0]:.6f}, {interval[1]:.6f}]")
    rpe_m = None
    if ate_m is not None:
        rpe_m, _ = rpe(gt, est, max_diff, scale=alignment.scale if align == "sim3" and alignment else 1.0)
    return Evaluation(
        ate_m=ate_m,
        spe_m=spe_m,
        rpe_m=rpe_m,
        coverage_pct=coverage_pct(gt, est, interval),
        poses=len(est),
        matched=matched,
        alignment=align,
        reason="; ".join(reasons) or None,
        spe_samples=samples,
        scale=alignment.scale if alignment is not None and align == "sim3" else None,
        max_diff=max_diff,
        interval=interval,
        transform=alignment,
    )
