"""Render a synthetic stereo + IMU sequence with exact ground truth, in the ASL/EuRoC layout.

Real recordings that fit in a repository are short and nearly still (the
shared EuRoC copy moves 1.7 cm); a benchmark needs minutes of motion with a
ground truth that is exact, not estimated. So the product renders its own: a
stereo rig flies a smooth analytic path inside a closed room whose six faces
carry a seeded procedural texture, and the IMU is the analytic derivative of
that same path. The result is written as an ASL folder, so the EuRoC reader,
the settings writer and every system adapter take it unchanged.

Rendering is exact per-pixel ray/plane intersection against the room's
axis-aligned faces. Texture is sampled from a mip-mapped atlas with a
per-pixel level of detail from the analytic pixel footprint (trilinear), so
distant or grazing surfaces do not alias into flickering corners that no real
camera would see. Determinism: the same seed and parameters give the same
bytes on the same platform (NumPy/OpenCV builds).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path

import numpy as np

from pytest_slamsqueeze.core.progress import report as report_progress
from pytest_slamsqueeze.datasets.synthetic_scene import (IMU_NOISE, Params, Renderer, frame_stamps_ns, imu_stamps_ns,
                                                          seconds)


# -- writing the ASL folder ------------------------------------------------------------


def _matrix_yaml(m: np.ndarray) -> str:
    rows = [", ".join(f"{v:.12g}" for v in row) for row in np.asarray(m)]
    return "T_BS:\n  cols: 4\n  rows: 4\n  data: [" + ",\n         ".join(rows) + "]\n"


def _camera_yaml(params: Params, name: str, t_bs: np.ndarray) -> str:
    f = params.focal()
    return (
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\n"
        f"comment: slamsqueeze synthetic {name} (rendered, pinhole, no distortion)\n\n"
        "# Sensor extrinsics wrt. the body-frame.\n"
        + _matrix_yaml(t_bs)
        + f"\n# Camera specific definitions.\nrate_hz: {params.rate_hz:g}\n"
        f"resolution: [{params.width}, {params.height}]\ncamera_model: pinhole\n"
        f"intrinsics: [{f:.12g}, {f:.12g}, {params.width / 2:.12g}, {params.height / 2:.12g}] #fu, fv, cu, cv\n"
        "distortion_model: radial-tangential\ndistortion_coefficients: [0.0, 0.0, 0.0, 0.0]\n"
    )


def _imu_yaml(params: Params) -> str:
    n = IMU_NOISE
    return (
        "%YAML:1.0\nsensor_type: imu\n"
        f"comment: slamsqueeze synthetic IMU ({'noisy' if params.imu_noise else 'noise-free'}; "
        "densities are those the noise option draws with)\n\n"
        + _matrix_yaml(np.eye(4))
        + f"rate_hz: {params.imu_rate_hz:g}\n\n"
        f"gyroscope_noise_density: {n['gyro_noise']:.6e}\ngyroscope_random_walk: {n['gyro_walk']:.6e}\n"
        f"accelerometer_noise_density: {n['acc_noise']:.6e}\naccelerometer_random_walk: {n['acc_walk']:.6e}\n"
    )


def imu_samples(renderer: Renderer, stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """IMU rows (gyro, accel) and the true biases (gyro, accel) at each IMU stamp, (N, 6) each.

    Noise-free by default; with ``imu_noise`` the readings carry white noise
    and random-walk biases at the densities ``imu0/sensor.yaml`` states, and
    the ground truth records the biases.
    """
    p, m = renderer.params, renderer.motion
    gyro, acc = m.imu(seconds(stamps_ns))
    bias_g, bias_a = np.zeros_like(gyro), np.zeros_like(acc)
    if p.imu_noise:
        rng = np.random.default_rng([p.seed, 1])
        dt = 1.0 / p.imu_rate_hz
        n = IMU_NOISE
        bias_g = rng.normal(0, 2e-3, 3) + np.cumsum(rng.normal(0, n["gyro_walk"] * math.sqrt(dt), gyro.shape), 0)
        bias_a = rng.normal(0, 2e-2, 3) + np.cumsum(rng.normal(0, n["acc_walk"] * math.sqrt(dt), acc.shape), 0)
        gyro = gyro + bias_g + rng.normal(0, n["gyro_noise"] / math.sqrt(dt), gyro.shape)
        acc = acc + bias_a + rng.normal(0, n["acc_noise"] / math.sqrt(dt), acc.shape)
    return np.concatenate([gyro, acc], axis=1), np.concatenate([bias_g, bias_a], axis=1)


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions are in the same hemisphere (q and -q are one rotation).

    A file that jumps from q to -q is correct but breaks anyone who
    interpolates or differentiates it.
    """
    q = np.array(q, dtype=np.float64)
    flips = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
    flips[flips == 0] = 1.0
    return q * np.cumprod(flips)[:, None]


def truth_rows(renderer: Renderer, stamps_ns: np.ndarray, imu_ns: np.ndarray, biases: np.ndarray) -> np.ndarray:
    """ASL ground truth (p, q_wxyz, v, b_w, b_a) at ``stamps_ns``; biases interpolated from the IMU's."""
    from pytest_slamsqueeze.core.trajectory import rotation_to_quat_wxyz

    m = renderer.motion
    t = seconds(stamps_ns)
    q = continuous_quaternions(rotation_to_quat_wxyz(m.rotation(t)))
    b = np.stack([np.interp(t, seconds(imu_ns), biases[:, k]) for k in range(6)], axis=1)
    return np.concatenate([m.position(t), q, m.position(t, 1), b], axis=1)


def _write_rows(path: Path, header: str, stamps_ns: np.ndarray, values: np.ndarray) -> None:
    lines = [header]
    for s, row in zip(stamps_ns, values):
        lines.append(f"{int(s)}," + ",".join(f"{v:.17g}" for v in row))
    path.write_text("\n".join(lines) + "\n")


IMU_HEADER = (
    "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],"
    "a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
)
GT_HEADER = (
    "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
    "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
    "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
)


def _usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, e.g. under taskset or a cgroup)."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity else os.cpu_count() or 1


def _write_sequence(tmp: Path, params: Params, progress: bool, jobs: int | None) -> dict:
    import cv2

    started = time.perf_counter()
    renderer = Renderer(params)
    mav0 = tmp / "mav0"
    stamps = frame_stamps_ns(params)
    depth_lo, depth_hi = math.inf, 0.0
    for cam, t_bs in zip(("cam0", "cam1"), renderer.t_bs):
        (mav0 / cam / "data").mkdir(parents=True)
        (mav0 / cam / "sensor.yaml").write_text(_camera_yaml(params, cam, t_bs))
        (mav0 / cam / "data.csv").write_text(
            "#timestamp [ns],filename\n" + "".join(f"{s},{s}.png\n" for s in stamps)
        )

    def one(i: int) -> tuple[float, float]:
        s = int(stamps[i])
        images, depths = renderer.stereo(i, s)
        for cam, img in zip(("cam0", "cam1"), images):
            cv2.imwrite(str(mav0 / cam / "data" / f"{s}.png"), img, [cv2.IMWRITE_PNG_COMPRESSION, 3])
        return float(depths[0].min()), float(depths[0].max())

    # NumPy, remap and PNG encoding release the GIL: threads use every core, and
    # each frame's output depends only on its index, so the bytes do not depend on jobs
    jobs = max(1, min(jobs or _usable_cpus(), 8))
    with ThreadPoolExecutor(jobs) as pool:
        for i, (lo, hi) in enumerate(pool.map(one, range(params.frames))):
            depth_lo, depth_hi = min(depth_lo, lo), max(depth_hi, hi)
            report_progress("rendering the synthetic sequence (frames)", i + 1, params.frames)
            if progress and (i + 1) % 50 == 0:
                print(f"  rendered {i + 1}/{params.frames} frames", file=sys.stderr)
    render_s = time.perf_counter() - started

    imu_ns = imu_stamps_ns(params, int(stamps[-1]))
    (mav0 / "imu0").mkdir()
    (mav0 / "imu0" / "sensor.yaml").write_text(_imu_yaml(params))
    imu, biases = imu_samples(renderer, imu_ns)
    _write_rows(mav0 / "imu0" / "data.csv", IMU_HEADER, imu_ns, imu)
    # truth at every IMU and camera stamp (the same set at 20 Hz / 200 Hz)
    gt_ns = np.union1d(imu_ns, stamps)
    truth = truth_rows(renderer, gt_ns, imu_ns, biases)
    gt_dir = mav0 / "state_groundtruth_estimate0"
    gt_dir.mkdir()
    _write_rows(gt_dir / "data.csv", GT_HEADER, gt_ns, truth)
    (gt_dir / "sensor.yaml").write_text(
        "%YAML:1.0\nsensor_type: visual-inertial\ncomment: exact ground truth of the rendered body (IMU) frame\n"
        + _matrix_yaml(np.eye(4))
    )
    (mav0 / "body.yaml").write_text("%YAML:1.0\ncomment: slamsqueeze synthetic stereo rig\n")
    if progress:
        print(f"  images rendered in {render_s:.1f} s", file=sys.stderr)
    return dict(  # no timings here: the folder must be the same bytes on every render
        cam0_depth_m=[round(depth_lo, 4), round(depth_hi, 4)],
        motion=renderer.motion.to_dict(),
    )


def _describe(params: Params, stats: dict) -> tuple[str, str]:
    import yaml

    record = {"generator": "pytest-slamsqueeze synthetic", "params": asdict(params), "key": params_key(params), **stats}
    readme = (
        f"Synthetic stereo + IMU sequence rendered by pytest-slamsqueeze (seed {params.seed}).\n\n"
        f"{params.frames} stereo frames, {params.width}x{params.height} 8-bit grey, {params.rate_hz:g} Hz; "
        f"IMU at {params.imu_rate_hz:g} Hz ({'with' if params.imu_noise else 'without'} noise); "
        "exact ground truth of the body (IMU) frame in mav0/state_groundtruth_estimate0/data.csv.\n"
        f"Scene: a closed {' x '.join(f'{v:g}' for v in params.room)} m room with procedural texture; "
        f"cameras at T_BS in mav0/cam*/sensor.yaml, baseline {params.baseline_m:g} m.\n"
        "Layout: ASL / EuRoC MAV. Regenerate with:\n"
        f"  slamsqueeze synth OUT_DIR --frames {params.frames} --seed {params.seed}\n"
        "synthetic.yaml records every parameter.\n"
    )
    return yaml.safe_dump(json.loads(json.dumps(record)), sort_keys=False), readme


def params_key(params: Params) -> str:
    return hashlib.sha256(json.dumps(asdict(params), sort_keys=True).encode()).hexdigest()[:16]


def render(
    out_dir: str | Path,
    frames: int = 500,
    seed: int = 0,
    rate_hz: float = 20.0,
    width: int = 752,
    height: int = 480,
    progress: bool = False,
    jobs: int | None = None,
    **extra,
) -> Path:
    """Render the sequence into ``out_dir`` (an ASL folder with ``mav0/``) and return it.

    The folder is assembled beside ``out_dir`` and moved into place at the
    end, so a reader never sees half a sequence. An existing earlier render
    (it has ``synthetic.yaml``) is replaced; any other non-empty folder is
    left alone and refused.
    """
    params = Params(frames=frames, seed=seed, rate_hz=rate_hz, width=width, height=height, **extra)
    params.check()
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not (out / "synthetic.yaml").is_file():
        raise FileExistsError(f"{out} exists, is not empty and is not a synthetic render; not overwriting it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.partial-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        stats = _write_sequence(tmp, params, progress, jobs)
        meta, readme = _describe(params, stats)
        (tmp / "README.txt").write_text(readme)
        (tmp / "synthetic.yaml").write_text(meta)  # written last: its presence marks a complete render
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def ensure_rendered(out_dir: str | Path, progress: bool = False, jobs: int | None = None, **kwargs) -> Path:
    """``out_dir`` if it already holds a complete render with these parameters, else render it."""
    import yaml

    out = Path(out_dir)
    want = params_key(Params(**kwargs))
    meta = out / "synthetic.yaml"
    if meta.is_file():
        try:
            if (yaml.safe_load(meta.read_text()) or {}).get("key") == want:
                return out
        except yaml.YAMLError:
            pass
    return render(out, progress=progress, jobs=jobs, **kwargs)


def synth_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="slamsqueeze synth", description="Render a synthetic ASL stereo + IMU sequence.")
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--frames", type=int, default=500, help="stereo frames (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0, help="scene, motion and noise seed (default: %(default)s)")
    ap.add_argument("--rate", type=float, default=20.0, help="camera rate in Hz (default: %(default)s)")
    ap.add_argument("--width", type=int, default=752, help="image width (default: %(default)s)")
    ap.add_argument("--height", type=int, default=480, help="image height (default: %(default)s)")
    ap.add_argument("--imu-noise", action="store_true", help="add the ADIS16448's noise and bias walk to the IMU")
    ap.add_argument("--image-noise", type=float, default=1.0,
                    help="per-pixel noise std in grey levels (default: %(default)s)")
    args = ap.parse_args(argv)
    started = time.perf_counter()
    try:
        out = render(args.out_dir, frames=args.frames, seed=args.seed, rate_hz=args.rate, width=args.width,
                     height=args.height, imu_noise=args.imu_noise, image_noise=args.image_noise, progress=True)
    except (ValueError, FileExistsError) as exc:
        print(f"slamsqueeze synth: {exc}", file=sys.stderr)
        return 2
    print(f"{out}: {args.frames} stereo frames in {time.perf_counter() - started:.1f} s")
    return 0
